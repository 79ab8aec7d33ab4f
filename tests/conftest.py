"""Shared fixtures: small real bags written with rosbags."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from bagfactory import messages, write_bag  # noqa: E402


@pytest.fixture(scope='session')
def bag_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder of the same short drive in every bag format."""
    d = tmp_path_factory.mktemp('bags')
    write_bag(d / 'drive.bag', 'ros1', messages(True))
    write_bag(d / 'drive_sqlite3', 'sqlite3', messages(False))
    write_bag(d / 'drive_mcap', 'mcap', messages(False))
    write_bag(d / 'drive_mcap_ros2.mcap', 'mcap_ros2', messages(False))
    return d


@pytest.fixture(scope='session')
def sim_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short simulated run (seed 0, 8 s on small_track, with stack output), ingested."""
    from fsai_tools.datasets.ingest import IngestOptions, ingest
    from fsai_tools.datasets.sim.simulate import SimOptions, simulate

    d = tmp_path_factory.mktemp('sim')
    simulate(SimOptions(track='small_track', out=d / 'bag', seed=0, duration=8.0,
                        stack_output=True, progress=False))
    ingest([d / 'bag'], IngestOptions(out=d / 'dataset', progress=False))
    return d / 'dataset'
