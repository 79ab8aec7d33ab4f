"""``fsai demo``'s second lane: the steps that keep one core busy run in one spawned process
beside the main line.

The main line (eval-depth with its frame pool, the detector, RekTNet) keeps both cores busy
most of the time; eval-slam with the drive, calib-check, the reference and eval-detect run on
one core each and need only the dataset and files the main line has already written. Run
beside it, their time goes into the cycles the main line leaves idle (imports, its
single-threaded stretches) instead of after it. Each side step writes its files into the
demo's temporary reports folder and returns the lines the demo prints, which the demo prints
in its usual order; the results are those of the same calls made in the main process.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd


def cpu_seconds() -> float:
    """CPU time of this process and of its children that have ended (user + system)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


@dataclass
class StepTime:
    """One step of the demo: where it ran, its wall time and CPU time."""

    name: str
    wall_s: float
    cpu_s: float
    lane: str = 'main'


class StepTimes:
    """Wall and CPU time of each step of the demo (``fsai demo --profile``)."""

    def __init__(self, lane: str = 'main') -> None:
        self.lane = lane
        self.times: list[StepTime] = []

    @contextmanager
    def step(self, name: str) -> Iterator[None]:
        """Time the block as the step ``name``."""
        t0, c0 = time.perf_counter(), cpu_seconds()
        try:
            yield
        finally:
            self.times.append(StepTime(name, time.perf_counter() - t0, cpu_seconds() - c0,
                                       self.lane))

    def lines(self, total_s: float, total_cpu_s: float) -> list[str]:
        """A table of the steps (wall and CPU time, the lane each ran in) and the totals."""
        out = ['| step | lane | wall s | CPU s |', '|---|---|---|---|']
        out += [f'| {t.name} | {t.lane} | {t.wall_s:.1f} | {t.cpu_s:.1f} |' for t in self.times]
        main = sum(t.wall_s for t in self.times if t.lane == 'main')
        out.append(f'| other (imports, tables, waiting for the side lane, rename) | main | '
                   f'{total_s - main:.1f} | |')
        out.append(f'| total | | {total_s:.1f} | {total_cpu_s:.1f} |')
        out.append(f'CPU {total_cpu_s:.0f} s in {total_s:.0f} s of wall time: '
                   f'{total_cpu_s / max(total_s, 1e-9):.2f} cores busy on average; the side '
                   'lane ran beside the main one (its wall times overlap the main steps)')
        return out


@dataclass
class SideResult:
    """What a side step gives back: its lines, its times and a value for the main line."""

    lines: list[str]
    times: list[StepTime] = field(default_factory=list)
    value: Any = None


def _init_side() -> None:
    """One thread for each library in the side process: the main line has the other core,
    and Open3D's RANSAC (calib-check, the reference's LiDAR tier) draws its samples in the
    same order on one OpenMP thread, whatever the machine's load (set before Open3D loads)."""
    import os

    os.environ['OMP_NUM_THREADS'] = '1'
    import cv2

    cv2.setNumThreads(1)


class SideLane:
    """One spawned worker process that runs side steps in the order they are submitted."""

    def __init__(self) -> None:
        self._pool = ProcessPoolExecutor(1, mp_context=mp.get_context('spawn'),
                                         initializer=_init_side)
        self.times: list[StepTime] = []

    def submit(self, fn: Callable[..., SideResult], *args: Any) -> Future[SideResult]:
        """Start ``fn(*args)`` in the side process (after the steps submitted before it)."""
        return self._pool.submit(fn, *args)

    def result(self, fut: Future[SideResult]) -> SideResult:
        """Wait for a side step; its times join the demo's profile. A toolkit error raised
        there is raised here, for the CLI to print in one line."""
        res = fut.result()
        self.times += res.times
        return res

    def close(self, cancel: bool = False) -> None:
        """Stop the worker (at once with ``cancel``: Ctrl-C or an error in the main line)."""
        if cancel:
            procs = list(getattr(self._pool, '_processes', {}).values())
            self._pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                p.terminate()
            for p in procs:          # a worker that handles SIGTERM (a toolkit signal
                p.join(5)            # handler, a call that swallows it) is killed
                if p.is_alive():
                    p.kill()
                    p.join(5)
            return
        self._pool.shutdown(wait=True)


@contextmanager
def side_lane() -> Iterator[SideLane]:
    """A :class:`SideLane` for the block, stopped at its end (at once on an error)."""
    lane = SideLane()
    try:
        yield lane
    except BaseException:
        lane.close(cancel=True)
        raise
    lane.close()


# ------------------------------------------------------------------ the steps run beside


def slam_and_drive(data: Path, tmp: Path) -> SideResult:
    """eval-slam on the dataset, then the planned drive on its map (``slam/``, ``drive/``)."""
    from fsai_tools.evals.control import demo_drive
    from fsai_tools.evals.slam import SlamOptions, run_eval_slam
    from fsai_tools.report import slam_markdown

    st = StepTimes('side')
    with st.step('eval-slam'):
        slam = run_eval_slam(SlamOptions(data, tmp / 'slam', force=True))
    lines = ['', *[ln for ln in slam_markdown(slam).splitlines()[2:] if ln.strip()][:-1]]
    t_drive = time.perf_counter()
    with st.step('plan + eval-control'):
        drive = demo_drive(data, tmp / 'slam', slam['rows'], tmp / 'drive')
    lines += ['', f'plan + eval-control (trackdrive, 2 laps, lap 1 planned online; judged on '
              f'the true cones; {time.perf_counter() - t_drive:.1f} s):', *drive]
    return SideResult(lines, st.times)


def calib_check(data: Path, tmp: Path) -> SideResult:
    """calib-check of the rig the run was recorded with, with the demo's curve (calib.json)."""
    import json

    from fsai_tools.evals.calib import CalibOptions, run_calib_check

    st = StepTimes('side')
    with st.step('calib-check'):
        cal = run_calib_check(CalibOptions(data, curve=tmp / 'curve.json')).to_json()
    cal.pop('corrected_rig')
    (tmp / 'calib.json').write_text(json.dumps(cal, indent=2, default=float))
    lines = ['', 'calib-check (the rig the run was recorded with):']
    lines += [f'  {c["status"].upper():12s} {c["name"]:13s} {c["value"]}' for c in cal['checks']]
    lines.append(f'  overall: {cal["overall"]}')
    return SideResult(lines, st.times)


def reference(data: Path, tmp: Path, depth: dict[str, Any]) -> SideResult:
    """The reference lines (``fsai reference`` cached beside the dataset, mono-bbox on it)."""
    from fsai_tools.demo_reference import reference_lines

    st = StepTimes('side')
    with st.step('reference'):
        lines = list(reference_lines(data, tmp, depth))
    return SideResult(lines, st.times)


def eval_detect(data: Path, tmp: Path, det: pd.DataFrame, frames: list[int]) -> SideResult:
    """eval-detect of the demo's detections (``detect/metrics.json``); the line it prints."""
    import json

    from fsai_tools.evals.detect import run_eval_detect

    st = StepTimes('side')
    with st.step('eval-detect'):
        m = run_eval_detect(data, det.drop(columns=['det_id']), frames=frames)
    (tmp / 'detect' / 'metrics.json').write_text(json.dumps(
        {k: v for k, v in m.items() if k != 'pr_curve'}, indent=2, default=float))
    return SideResult([f'eval-detect: mAP@0.5 {m["coco"]["map50"]:.3f}, mAP@0.5:0.95 '
                       f'{m["coco"]["map50_95"]:.3f} (COCO) on {m["n_labels"]} labelled cones'],
                      st.times)
