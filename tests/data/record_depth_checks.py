"""Re-record tests/data/depth_checks_sim0.json (run when a change is meant to move them).

    .venv/bin/python tests/data/record_depth_checks.py
"""

import json
import tempfile
from pathlib import Path

from fsai_tools.datasets.ingest import IngestOptions, ingest
from fsai_tools.datasets.sim.simulate import SimOptions, simulate
from fsai_tools.evals.depth import DepthOptions, run_eval_depth


def main() -> None:
    """Simulate, ingest, evaluate, record."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        simulate(SimOptions(track='small_track', out=d / 'bag', seed=0, duration=8.0,
                            stack_output=True, progress=False))
        ingest([d / 'bag'], IngestOptions(out=d / 'dataset', progress=False))
        res = run_eval_depth(DepthOptions(d / 'dataset', d / 'run', progress=False))
    held = {f'{c["check"]} @ {c["bin"]}': c['ok'] for c in res['checks']}
    out = Path(__file__).with_name('depth_checks_sim0.json')
    out.write_text(json.dumps(held, indent=1, sort_keys=True) + '\n')
    print(f'{sum(held.values())} of {len(held)} checks hold; written to {out}')


if __name__ == '__main__':  # eval-depth spawns worker processes
    main()
