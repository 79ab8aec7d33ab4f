"""The SLAM variant registry: a new variant is one class and one entry (docs/architecture.md)."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from fsai_tools.geometry import se2_between, se2_compose
from fsai_tools.pipelines.slam import VARIANTS
from fsai_tools.pipelines.slam import variants as registry
from fsai_tools.pipelines.slam.base import SlamInputs, SlamResult
from fsai_tools.pipelines.slam.errors import SlamError, VariantUnavailable

PAGE = Path(__file__).resolve().parents[1] / 'docs' / 'architecture.md'


@dataclass(frozen=True)
class Broken:
    """A variant that cannot run here."""

    name: str = 'broken'
    description: str = 'always unavailable'

    def run(self, inputs: SlamInputs) -> SlamResult:
        raise VariantUnavailable('needs hardware this machine lacks')


def _readme_example() -> type:
    """The dead-reckoning class exactly as docs/architecture.md writes it."""
    text = PAGE.read_text()
    code = re.search(r'```python\n(# fsai_tools/pipelines/slam/dead_reckoning.py\n.*?)```', text,
                     re.DOTALL)
    assert code, 'docs/architecture.md lost its "adding a SLAM variant" example'
    ns: dict = {}
    exec(compile(code.group(1), str(PAGE), 'exec'), ns)   # noqa: S102 - our own docs page
    return ns['DeadReckoning']


def test_registry_names_and_contract() -> None:
    assert VARIANTS == ('ekf-nn', 'ekf-nn-maha', 'ekf-jcbb', 'mrpt-nn', 'mrpt-jcbb', 'recorded')
    for name, v in registry.REGISTRY.items():
        assert v.name == name and v.description and callable(v.run)
    assert issubclass(VariantUnavailable, SlamError)


def test_a_new_variant_is_one_class_and_one_entry(sim_dataset: Path, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from fsai_tools.cli import main

    dr = _readme_example()()
    monkeypatch.setitem(registry.REGISTRY, dr.name, dr)
    monkeypatch.setitem(registry.REGISTRY, 'broken', Broken())
    out = tmp_path / 'slam'
    assert main(['eval-slam', str(sim_dataset), '--out', str(out), '--variants',
                 'dead-reckoning,ekf-jcbb,broken']) == 0
    rows = {r['variant']: r for r in json.loads((out / 'slam.json').read_text())}
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['skipped_variants'] == {'broken': 'needs hardware this machine lacks'}
    assert (out / 'dead-reckoning.tum').is_file()
    # the same fields for every variant, the EKF's extra ones after them
    common = list(rows['dead-reckoning'])
    assert list(rows['ekf-jcbb'])[:len(common)] == common
    assert {'jcbb_fallbacks', 'mean_update_ms'} <= set(rows['ekf-jcbb']) - set(common)
    # dead reckoning drifts and has no map; the filter corrects the drift
    assert rows['dead-reckoning']['n_landmarks'] == 0
    assert rows['ekf-jcbb']['ate_rmse_m'] < rows['dead-reckoning']['ate_rmse_m']


def test_dead_reckoning_example_starts_at_the_true_pose() -> None:
    dr = _readme_example()()
    odo = np.array([[5.0, -2.0, 0.3], [6.0, -1.5, 0.5], [7.0, -0.5, 0.9]])
    pose0 = np.array([1.0, 2.0, -1.0])
    res = dr.run(SlamInputs(np.arange(3), odo, [], pose0, 0.1, 1.0, 20.0))
    assert np.allclose(res.poses[0], pose0)
    # increments are preserved: the same motion seen from either start
    assert np.allclose(se2_between(res.poses[1], res.poses[2]), se2_between(odo[1], odo[2]))
    assert np.allclose(se2_compose(res.poses[0], se2_between(odo[0], odo[2])), res.poses[2])
