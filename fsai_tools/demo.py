"""``fsai demo``: the whole job on the bundled default, as a team would run it.

Simulate a bundled track, ingest it, and run each evaluation that exists, printing the
tables. The bag and dataset are cached in ``--work`` (keyed by seed and tool version);
``--out`` is owned and replaced by the demo.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from fsai_tools import __version__
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.datasets.export import export
from fsai_tools.datasets.ingest import IngestOptions, ingest
from fsai_tools.datasets.sim.simulate import SimOptions, simulate
from fsai_tools.outputs import atomic_output, check_output
from fsai_tools.overlay import show

DEMO_TRACK = 'small_track'
DEMO_SECONDS = 30.0


class StepTimes:
    """Wall time of each step of the demo, in the order they ran (``fsai demo --profile``)."""

    def __init__(self) -> None:
        self.times: list[tuple[str, float]] = []

    @contextmanager
    def step(self, name: str) -> Iterator[None]:
        """Time the block as the step ``name``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times.append((name, time.perf_counter() - t0))

    def lines(self, total_s: float) -> list[str]:
        """A table of the steps, their wall time and share of the whole demo."""
        out = ['| step | wall s | share |', '|---|---|---|']
        out += [f'| {n} | {t:.1f} | {100 * t / total_s:.0f} % |' for n, t in self.times]
        rest = total_s - sum(t for _, t in self.times)
        out.append(f'| other (imports, tables, rename) | {rest:.1f} | '
                   f'{100 * rest / total_s:.0f} % |')
        out.append(f'| total | {total_s:.1f} | 100 % |')
        return out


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


def _learned(ds: Dataset, data: Path, tmp: Path, depth: dict, st: StepTimes
             ) -> Iterator[str]:
    """detect -> RekTNet -> every tier on the frames the ground-truth Table 1 used; yields
    lines, returns whether it ran (it needs the shipped weights)."""
    import pandas as pd

    from fsai_tools.evals.depth import DepthOptions, run_eval_depth
    from fsai_tools.evals.detect import run_eval_detect
    from fsai_tools.pipelines.detection.infer import detect
    from fsai_tools.report import side_by_side_markdown
    from fsai_tools.weights import DEFAULT_DETECTOR, SHIPPED, WEIGHTS_DIR

    yolo, kp = (WEIGHTS_DIR / SHIPPED[k] for k in (DEFAULT_DETECTOR, 'rektnet-sim'))
    if not (yolo.is_file() and kp.is_file()):
        yield ''
        yield f'no shipped weights in {WEIGHTS_DIR}: the learned pipeline is skipped'
        return False
    frames = sorted(int(f) for f in pd.read_parquet(tmp / 'depth' / 'estimates.parquet',
                                                    columns=['frame'])['frame'].unique())
    yield ''
    yield f'detect: shipped {yolo.stem} on the {len(frames)} frames Table 1 evaluated'
    with st.step('detect'):
        det = detect(ds, yolo, tmp / 'detect', frames=frames)
    with st.step('eval-detect'):
        m = run_eval_detect(data, det.drop(columns=['det_id']), frames=frames)
    (tmp / 'detect' / 'metrics.json').write_text(json.dumps(
        {k: v for k, v in m.items() if k != 'pr_curve'}, indent=2, default=float))
    yield (f'eval-detect: mAP@0.5 {m["coco"]["map50"]:.3f}, mAP@0.5:0.95 '
           f'{m["coco"]["map50_95"]:.3f} (COCO) on {m["n_labels"]} labelled cones')
    with st.step('eval-depth --boxes --keypoints'):
        learned = run_eval_depth(DepthOptions(data, tmp / 'depth-learned', force=True,
                                              boxes=str(tmp / 'detect' / 'detections.parquet'),
                                              keypoints=str(kp)))
    md = side_by_side_markdown(depth, learned)
    (tmp / 'table1_gt_vs_learned.md').write_text(md)
    yield ''
    yield from md.splitlines()[2:]
    return True


def run_demo(out: Path, work: Path, seed: int = 0, profile: bool = False) -> Iterator[str]:
    """Run the demo, yielding the lines it prints; with ``profile``, a table of each step's
    wall time at the end."""
    start = time.perf_counter()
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
    with atomic_output(out, force=True, inputs=[work]) as tmp:
        yield from _reports(ds, data, tmp, st)
        _name_final_folder(tmp, Path(out))
    yield ''
    yield 'Labelled cones by range (ground truth of the simulated run):'
    yield from _label_table(ds)
    total = time.perf_counter() - start
    yield f'reports in {out} ({total:.0f} s)'
    yield f'see it in Foxglove: fsai export {data} --format foxglove --out demo.mcap --runs {out}'
    if profile:
        yield ''
        yield 'Wall time of each step (--profile):'
        yield from st.lines(total)


def _name_final_folder(tmp: Path, out: Path) -> None:
    """Reports that name a file of the demo's temporary folder name it where it will be."""
    for f in tmp.rglob('*'):
        if f.is_file() and f.suffix in ('.json', '.md', '.csv', '.yaml'):
            text = f.read_text()
            if str(tmp) in text:
                f.write_text(text.replace(str(tmp), str(out)))


def _reports(ds: Dataset, data: Path, tmp: Path, st: StepTimes) -> Iterator[str]:
    """Every evaluation of the demo, written into the reports folder being built."""
    frames = [int(f) for f in ds.frames['frame']]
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
    c = rep.curve.small
    yield ''
    yield (f'fit-curve: z = {c.a:.4g} * h^{c.b:.4g} on {c.n} cones ({c.n_rejected} rejected); '
           f'held-out average error {rep.heldout["avg_error_pct"]:.2f} %')
    with st.step('eval-depth'):
        depth = run_eval_depth(DepthOptions(data, tmp / 'depth', force=True, progress=True))
    md = table1_markdown(depth)
    yield ''
    yield from md.split('\n## Average error')[0].rstrip().splitlines()
    yield from _checks_lines(depth)
    from fsai_tools.demo_reference import reference_lines
    with st.step('reference'):
        yield from reference_lines(data, tmp, depth)
    evaluations = ['ingest', 'show', 'export tum', 'fit-curve', 'eval-depth', 'reference']
    learned = yield from _learned(ds, data, tmp, depth, st)
    if learned:
        evaluations += ['detect', 'eval-detect', 'eval-depth --boxes --keypoints']
    from fsai_tools.evals.slam import SlamOptions, run_eval_slam
    from fsai_tools.report import slam_markdown

    with st.step('eval-slam'):
        slam = run_eval_slam(SlamOptions(data, tmp / 'slam', force=True))
    yield ''
    yield from [ln for ln in slam_markdown(slam).splitlines()[2:] if ln.strip()][:-1]
    from fsai_tools.evals.control import demo_drive

    t_drive = time.perf_counter()
    with st.step('plan + eval-control'):
        drive = demo_drive(data, tmp / 'slam', slam['rows'], tmp / 'drive')
    yield ''
    yield (f'plan + eval-control (trackdrive, 2 laps, lap 1 planned online; judged on the '
           f'true cones; {time.perf_counter() - t_drive:.1f} s):')
    yield from drive
    from fsai_tools.evals.calib import CalibOptions, run_calib_check

    with st.step('calib-check'):
        cal = run_calib_check(CalibOptions(data, curve=tmp / 'curve.json')).to_json()
    cal.pop('corrected_rig')
    (tmp / 'calib.json').write_text(json.dumps(cal, indent=2, default=float))
    yield ''
    yield 'calib-check (the rig the run was recorded with):'
    for c in cal['checks']:
        yield f'  {c["status"].upper():12s} {c["name"]:13s} {c["value"]}'
    yield f'  overall: {cal["overall"]}'
    summary = {'dataset': str(data), **ds.summary(), 'tool': __version__,
               'evaluations': evaluations + ['eval-slam', 'calib-check']}
    (tmp / 'summary.json').write_text(json.dumps(summary, indent=2))
    (tmp / 'labels.md').write_text('\n'.join(['# Labelled cones by range', '', *table]) + '\n')
