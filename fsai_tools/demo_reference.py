"""``fsai demo``'s lines for ``fsai reference``: the demo's recording referenced from its own
sensors, scored against the simulator's truth, and mono-bbox scored against both."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def reference_lines(data: Path, tmp: Path, depth: dict[str, Any]) -> Iterator[str]:
    """Reference the demo dataset (cached beside it in the work folder, no detector), and
    run mono-bbox on it with the demo's curve; yields the lines the demo prints."""
    import json

    from fsai_tools.evals.depth import DepthOptions, run_eval_depth
    from fsai_tools.evals.reference import ReferenceOptions, run_reference

    t0 = time.perf_counter()
    ref = Path(data).parent / 'reference'
    if (ref / 'reference.json').is_file():
        summary = json.loads((ref / 'reference.json').read_text())
    else:
        summary = run_reference(ReferenceOptions(data, ref, detector='none', force=True,
                                                 progress=False), log=lambda s: None)
    (tmp / 'reference.json').write_text(json.dumps(summary, indent=2, default=str))
    sc = summary.get('scores') or {}
    m, t = sc.get('map', {}), sc.get('trajectory', {})
    yield ''
    yield (f'reference (fsai reference, LiDAR + odometry in one GTSAM graph): '
           f'{summary["map"]["cones"]} cones, median σ {100 * summary["map"]["sigma_median_m"]:.1f}'
           f' cm; map error median {100 * (m.get("error_median_m") or float("nan")):.1f} cm, '
           f'ATE {100 * (t.get("ate_rmse_m") or float("nan")):.1f} cm against the simulator\'s '
           'truth')
    res = run_eval_depth(DepthOptions(ref, tmp / 'depth-reference', tiers=('mono-bbox',),
                                      curve=tmp / 'curve.json', force=True, progress=False,
                                      workers=1))  # mono-bbox is cheap: no process pool
    on_ref = {r['tier']: r for r in res['rows']}.get('mono-bbox')
    on_truth = {r['tier']: r for r in depth['rows']}.get('mono-bbox')
    if on_ref is not None and on_truth is not None:
        yield (f'mono-bbox average error: {on_ref["avg_error_pct"]:.2f} % against the reference, '
               f'{on_truth["avg_error_pct"]:.2f} % against the truth '
               f'({time.perf_counter() - t0:.1f} s)')
