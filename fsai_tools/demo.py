"""``fsai demo``: the whole job on the bundled default, as a team would run it.

Simulate a bundled track, ingest it, and run each evaluation that exists, printing the
tables. The bag and dataset are cached in ``--work`` (keyed by seed and tool version);
``--out`` is owned and replaced by the demo.
"""

from __future__ import annotations

import json
import time
from collections.abc import Generator, Iterator
from concurrent.futures import Future
from pathlib import Path

import numpy as np

from fsai_tools import __version__, demo_side
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.datasets.export import export
from fsai_tools.datasets.ingest import IngestOptions, ingest
from fsai_tools.datasets.sim.simulate import SimOptions, simulate
from fsai_tools.demo_side import SideLane, SideResult, StepTimes, cpu_seconds, side_lane
from fsai_tools.outputs import atomic_output, check_output
from fsai_tools.overlay import show

DEMO_TRACK = 'small_track'
DEMO_SECONDS = 30.0


def _label_table(ds: Dataset) -> list[str]:
    lab = ds.labels
    cam = ds.rig.left.T_base_cam[:2, 3]
    rng = np.hypot(lab['pos_x'] - cam[0], lab['pos_y'] - cam[1])
    bins = [0, 5, 10, 15, 20, np.inf]
    names = ['0-5', '5-10', '10-15', '15-20', '20+']
    lines = ['| range (m) | labels | knocked over | truncated | occluded > 10 % |',
             '|---|---|---|---|---|']
    for lo, hi, name in zip(bins[:-1], bins[1:], names):
        sel = lab[(rng >= lo) & (rng < hi)]
        lines.append(f'| {name} | {len(sel)} | {int(sel["knocked_over"].sum())} | '
                     f'{int(sel["truncated"].sum())} | {int((sel["occluded"] > 0.1).sum())} |')
    return lines


def _checks_lines(depth: dict) -> list[str]:
    bad = [c for c in depth['checks'] if not c['ok']]
    out = [f'checks: {len(depth["checks"]) - len(bad)} of {len(depth["checks"])} hold']
    out += [f'  not: {c["check"]} in {c["bin"]} m' for c in bad]
    return out


def _learned(ds: Dataset, data: Path, tmp: Path, depth: dict, st: StepTimes, side: SideLane,
             reference: Future[SideResult]) -> Generator[str, None, bool]:
    """detect -> RekTNet -> every tier on the frames the ground-truth Table 1 used; yields
    lines (the reference's first, from the side lane), returns whether it ran (it needs the
    shipped weights). eval-detect runs in the side lane while RekTNet runs here."""
    import pandas as pd

    from fsai_tools.evals.depth import DepthOptions, run_eval_depth
    from fsai_tools.pipelines.detection.infer import detect
    from fsai_tools.report import side_by_side_markdown
    from fsai_tools.weights import DEFAULT_DETECTOR, SHIPPED, WEIGHTS_DIR

    yolo, kp = (WEIGHTS_DIR / SHIPPED[k] for k in (DEFAULT_DETECTOR, 'rektnet-sim'))
    if not (yolo.is_file() and kp.is_file()):
        yield from side.result(reference).lines
        yield ''
        yield f'no shipped weights in {WEIGHTS_DIR}: the learned pipeline is skipped'
        return False
    frames = sorted(int(f) for f in pd.read_parquet(tmp / 'depth' / 'estimates.parquet',
                                                    columns=['frame'])['frame'].unique())
    with st.step('detect'):
        det = detect(ds, yolo, tmp / 'detect', frames=frames)
    scored = side.submit(demo_side.eval_detect, data, tmp, det, frames)
    yield from side.result(reference).lines
    yield ''
    yield f'detect: shipped {yolo.stem} on the {len(frames)} frames Table 1 evaluated'
    with st.step('eval-depth --boxes --keypoints'):
        learned = run_eval_depth(DepthOptions(data, tmp / 'depth-learned', force=True,
                                              boxes=str(tmp / 'detect' / 'detections.parquet'),
                                              keypoints=str(kp)))
    yield from side.result(scored).lines
    md = side_by_side_markdown(depth, learned)
    (tmp / 'table1_gt_vs_learned.md').write_text(md)
    yield ''
    yield from md.splitlines()[2:]
    return True


def run_demo(out: Path, work: Path, seed: int = 0, profile: bool = False) -> Iterator[str]:
    """Run the demo, yielding the lines it prints; with ``profile``, a table of each step's
    wall time at the end."""
    start, cpu0 = time.perf_counter(), cpu_seconds()
    st = StepTimes()
    check_output(Path(out), True, [work], 'dir', option='--out')
    cache = Path(work) / f'v{__version__}-{DEMO_TRACK}-seed{seed}'
    bag, data = cache / 'bag', cache / 'dataset'
    if not (bag / 'metadata.yaml').exists():
        yield f'simulating {DEMO_SECONDS:.0f} s on {DEMO_TRACK} (seed {seed}) -> {bag}'
        with st.step('simulate'):
            s = simulate(SimOptions(track=DEMO_TRACK, out=bag, seed=seed, duration=DEMO_SECONDS,
                                    stack_output=True, force=True))
        yield (f'  {s["frames"]} stereo frames, {s["clouds"]} clouds, {s["labels"]} labels, '
               f'{s["knocked_over"]} cones knocked over, {s["displaced"]} displaced')
    else:
        yield f'reusing the cached recording {bag}'
    if not (data / 'dataset.json').exists():
        with st.step('ingest'):
            report = ingest([bag], IngestOptions(out=data, force=True, progress=True))
        yield from report.lines()
    else:
        yield f'reusing the cached dataset {data}'
    ds = Dataset(data)
    with atomic_output(out, force=True, inputs=[work]) as tmp, side_lane() as side:
        yield from _reports(ds, data, tmp, st, side)
        _name_final_folder(tmp, Path(out))
    st.times += side.times
    yield ''
    yield 'Labelled cones by range (ground truth of the simulated run):'
    yield from _label_table(ds)
    total = time.perf_counter() - start
    yield f'reports in {out} ({total:.0f} s)'
    yield f'see it in Foxglove: fsai export {data} --format foxglove --out demo.mcap --runs {out}'
    if profile:
        yield ''
        yield 'Wall and CPU time of each step (--profile):'
        yield from st.lines(total, cpu_seconds() - cpu0)


def _name_final_folder(tmp: Path, out: Path) -> None:
    """Reports that name a file of the demo's temporary folder name it where it will be."""
    for f in tmp.rglob('*'):
        if f.is_file() and f.suffix in ('.json', '.md', '.csv', '.yaml'):
            text = f.read_text()
            if str(tmp) in text:
                f.write_text(text.replace(str(tmp), str(out)))


def _reports(ds: Dataset, data: Path, tmp: Path, st: StepTimes, side: SideLane
             ) -> Iterator[str]:
    """Every evaluation of the demo, written into the reports folder being built: eval-slam
    with the drive, calib-check, the reference and eval-detect in the side lane, the rest
    here; the lines come in the same order whichever lane made them."""
    frames = [int(f) for f in ds.frames['frame']]
    drive = side.submit(demo_side.slam_and_drive, data, tmp)
    with st.step('show'):
        show(ds, frames[:: max(1, len(frames) // 4)][:4], tmp / 'overlays')
    with st.step('export tum'):
        export('tum', data, tmp / 'tum', force=True)
    table = _label_table(ds)
    from fsai_tools.evals.depth import DepthOptions, run_eval_depth, run_fit_curve
    from fsai_tools.report import table1_markdown

    with st.step('fit-curve'):
        rep = run_fit_curve(data)
        rep.curve.save(tmp / 'curve.json')
        from fsai_tools.evals.depth import plot_curve
        plot_curve(rep, tmp / 'curve.png')
    calib = side.submit(demo_side.calib_check, data, tmp)
    c = rep.curve.small
    yield ''
    yield (f'fit-curve: z = {c.a:.4g} * h^{c.b:.4g} on {c.n} cones ({c.n_rejected} rejected); '
           f'held-out average error {rep.heldout["avg_error_pct"]:.2f} %')
    with st.step('eval-depth'):
        depth = run_eval_depth(DepthOptions(data, tmp / 'depth', force=True, progress=True))
    reference = side.submit(demo_side.reference, data, tmp, depth)
    md = table1_markdown(depth)
    yield ''
    yield from md.split('\n## Average error')[0].rstrip().splitlines()
    yield from _checks_lines(depth)
    evaluations = ['ingest', 'show', 'export tum', 'fit-curve', 'eval-depth', 'reference']
    learned = yield from _learned(ds, data, tmp, depth, st, side, reference)
    if learned:
        evaluations += ['detect', 'eval-detect', 'eval-depth --boxes --keypoints']
    yield from side.result(drive).lines
    yield from side.result(calib).lines
    summary = {'dataset': str(data), **ds.summary(), 'tool': __version__,
               'evaluations': evaluations + ['eval-slam', 'calib-check']}
    (tmp / 'summary.json').write_text(json.dumps(summary, indent=2))
    (tmp / 'labels.md').write_text('\n'.join(['# Labelled cones by range', '', *table]) + '\n')
