"""Frame synchronization: partners within the tolerance, the nearest beyond it, and the
warning when a sensor never falls within the tolerance (a clock offset)."""

from __future__ import annotations

from fsai_tools.datasets.sync import NEAREST_WINDOW_NS, FrameSync

MS = 1_000_000


def _run(cloud_offset_ms: float, tol_ms: float = 20.0) -> tuple[list, FrameSync]:
    sync = FrameSync(int(tol_ms * MS))
    for k in range(20):
        t = k * 100 * MS
        sync.add_left(t, f'left{k}')
        sync.add('cloud', t + int(cloud_offset_ms * MS), f'cloud{k}')
        sync.add('right', t, f'right{k}')
    return list(sync.release(None)), sync


def test_partners_within_tolerance_are_attached_and_no_warning() -> None:
    frames, sync = _run(12.0)
    assert all(f.best['cloud'][1] == 12 * MS for f in frames)
    assert all(f.beyond_tolerance('cloud') is None for f in frames)
    assert sync.tolerance_warnings() == []


def test_an_offset_beyond_tolerance_keeps_the_nearest_and_warns() -> None:
    frames, sync = _run(-35.0)
    assert all('cloud' not in f.best and 'right' in f.best for f in frames)
    near = [f.beyond_tolerance('cloud') for f in frames]
    assert all(n is not None and n[0] == -35 * MS for n in near)
    assert near[3][1] == 'cloud3'
    (warning,) = sync.tolerance_warnings()
    assert 'LiDAR cloud' in warning and '-35.0 ms' in warning and '--tolerance-ms 45' in warning


def test_nothing_near_at_all_is_said_too() -> None:
    sync = FrameSync(20 * MS)
    for k in range(5):
        sync.add_left(k * 100 * MS, k)
    sync.add('cloud', 400 * MS + NEAREST_WINDOW_NS + 1, 'late')
    frames = list(sync.release(None))
    assert all(f.beyond_tolerance('cloud') is None for f in frames)
    (warning,) = sync.tolerance_warnings()
    assert 'nor within 150 ms' in warning
