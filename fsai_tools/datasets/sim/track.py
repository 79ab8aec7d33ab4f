"""Tracks for the simulator: the bundled EUFS tracks, user CSVs, and seeded random ones.

A cone's track id is its index among the cone rows of the track file. The path the car
drives is built per event: loops follow the centreline between blue and yellow cones,
acceleration is driven straight, skidpad as the event is (two laps right, two left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.interpolate import splev, splprep
from scipy.spatial import cKDTree

from fsai_tools.datasets.mapcsv import MapError, read_map
from fsai_tools.errors import FsaiError

BUNDLED = ('small_track', 'FSDS_Training', 'peanut', 'acceleration', 'skidpad')


class TrackError(FsaiError):
    """A track cannot be loaded or driven."""


@dataclass
class Track:
    """Cones (cone_id, cls, x, y in the map frame) and the path the car follows."""

    name: str
    cones: pd.DataFrame
    path: np.ndarray          # (N, 2) points along the driven line, about 0.25 m apart
    closed: bool
    start: tuple[float, float, float]
    kind: str                 # 'loop', 'acceleration' or 'skidpad'

    @property
    def length(self) -> float:
        """Length of one pass along the path (m)."""
        d = np.diff(self.path, axis=0)
        return float(np.hypot(d[:, 0], d[:, 1]).sum())


def bundled_path(name: str) -> Path:
    """File of a bundled EUFS track."""
    return Path(str(resources.files('fsai_tools') / 'data' / 'tracks' / f'{name}.csv'))


def _resample(pts: np.ndarray, step: float, closed: bool, smooth: float = 0.0) -> np.ndarray:
    if closed:
        pts = np.vstack([pts, pts[:1]])
    seg = np.hypot(*np.diff(pts, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-6])
    pts = pts[keep]
    k = 3 if len(pts) > 4 else 1
    tck, _ = splprep([pts[:, 0], pts[:, 1]], s=smooth * len(pts), per=closed, k=k)
    dense = np.array(splev(np.linspace(0, 1, 4000), tck)).T
    length = np.hypot(*np.diff(dense, axis=0).T).sum()
    n = max(int(length / step), 8)
    out = np.array(splev(np.linspace(0, 1, n, endpoint=not closed), tck)).T
    return out


def _loop_path(cones: pd.DataFrame, start: tuple[float, float, float]) -> np.ndarray:
    blue = cones.loc[cones['cls'] == 'blue', ['x', 'y']].to_numpy(float)
    yellow = cones.loc[cones['cls'] == 'yellow', ['x', 'y']].to_numpy(float)
    if len(blue) < 3 or len(yellow) < 3:
        msg = 'a loop track needs at least 3 blue and 3 yellow cones'
        raise TrackError(msg)
    mids = []
    for a, b in ((blue, yellow), (yellow, blue)):
        _, j = cKDTree(b).query(a)
        mids.append((a + b[j]) / 2)
    mids = np.vstack(mids)
    # merge midpoints closer than 1 m
    tree = cKDTree(mids)
    taken = np.zeros(len(mids), bool)
    merged = []
    for i in range(len(mids)):
        if taken[i]:
            continue
        group = [g for g in tree.query_ball_point(mids[i], 1.0) if not taken[g]]
        taken[group] = True
        merged.append(mids[group].mean(axis=0))
    mids = np.array(merged)
    # order by a nearest-neighbour walk from the start, heading first
    x0, y0, yaw0 = start
    heading = np.array([math.cos(yaw0), math.sin(yaw0)])
    rel = mids - [x0, y0]
    ahead = rel @ heading
    score = np.hypot(*rel.T) - 0.5 * ahead
    order = [int(np.argmin(score))]
    left = set(range(len(mids))) - set(order)
    while left:
        cur = mids[order[-1]]
        nxt = min(left, key=lambda k: float(np.hypot(*(mids[k] - cur))))
        order.append(nxt)
        left.remove(nxt)
    path = _resample(mids[order], 0.25, closed=True, smooth=0.05)
    # drive with blue cones on the left (FS rules): reverse when most are on the right
    _, j = cKDTree(path).query(blue)
    tangent = np.gradient(path, axis=0)[j]
    rel = blue - path[j]
    if np.mean(tangent[:, 0] * rel[:, 1] - tangent[:, 1] * rel[:, 0] > 0) < 0.5:
        path = path[::-1].copy()
    return path


def _acceleration_path(cones: pd.DataFrame, start: tuple[float, float, float]) -> np.ndarray:
    x0, y0, yaw = start
    d = np.array([math.cos(yaw), math.sin(yaw)])
    far = float(((cones[['x', 'y']].to_numpy(float) - [x0, y0]) @ d).max())
    s = np.arange(0.0, far + 5.0, 0.25)
    return np.array([x0, y0]) + s[:, None] * d


def _skidpad_path(cones: pd.DataFrame, start: tuple[float, float, float]) -> np.ndarray:
    x0, y0, yaw = start
    fwd = np.array([math.cos(yaw), math.sin(yaw)])
    right = np.array([fwd[1], -fwd[0]])
    pts = cones.loc[cones['cls'].isin(['blue', 'yellow']), ['x', 'y']].to_numpy(float)
    rel = pts - [x0, y0]
    side = rel @ right
    centre_r = pts[side > 0].mean(axis=0)
    centre_l = pts[side < 0].mean(axis=0)
    cross = (centre_r + centre_l) / 2
    radius = float(np.hypot(*(centre_r - cross)))
    s = np.arange(0.0, float((cross - [x0, y0]) @ fwd), 0.25)
    path = [np.array([x0, y0]) + s[:, None] * fwd]
    n = int(2 * math.pi * radius / 0.25)
    # right circle clockwise, starting at the crossing; then the left one counter-clockwise
    for centre, sign in ((centre_r, -1.0), (centre_l, 1.0)):
        a0 = math.atan2(*(cross - centre)[::-1])
        ang = a0 + sign * np.linspace(0, 4 * math.pi, 2 * n, endpoint=False)
        path.append(centre + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1))
    s = np.arange(0.0, 20.0, 0.25)
    path.append(cross + s[:, None] * fwd)
    return np.vstack(path)


def _start_of(cones_file: pd.DataFrame) -> tuple[float, float, float] | None:
    starts = cones_file.attrs.get('car_start') or []
    if starts:
        x, y, yaw = starts[0]
        return float(x), float(y), float(yaw)
    return None


def load_track(spec: str) -> Track:
    """A bundled track by name, an EUFS/FSDS CSV path, or ``random:SEED``."""
    if spec.startswith('random:'):
        try:
            seed = int(spec.split(':', 1)[1])
        except ValueError:
            msg = f'--track {spec}: expected random:SEED with an integer seed'
            raise TrackError(msg) from None
        return random_track(seed)
    path = bundled_path(spec) if spec in BUNDLED else Path(spec)
    if not path.is_file():
        msg = f'--track {spec}: not a bundled track ({", ".join(BUNDLED)}) nor a CSV file'
        raise TrackError(msg)
    try:
        cones = read_map(path)
    except MapError as err:
        raise TrackError(str(err)) from None
    if 'lat' in cones:
        msg = f'{path}: a latitude/longitude map cannot be simulated; give x, y in metres'
        raise TrackError(msg)
    name = path.stem
    start = _start_of(cones)
    kind = 'skidpad' if 'skidpad' in name.lower() else (
        'acceleration' if 'accel' in name.lower() else 'loop')
    if start is None:
        big = cones.loc[cones['cls'].isin(['large_orange', 'orange']), ['x', 'y']].to_numpy(float)
        sx, sy = big.mean(axis=0) if len(big) else cones[['x', 'y']].to_numpy(float).mean(axis=0)
        start = (float(sx), float(sy), 0.0)
    if kind == 'skidpad':
        path_pts, closed = _skidpad_path(cones, start), False
    elif kind == 'acceleration':
        path_pts, closed = _acceleration_path(cones, start), False
    else:
        path_pts, closed = _loop_path(cones, start), True
        # the start pose: the path point nearest the car_start, heading along the path
        i = int(np.argmin(np.hypot(*(path_pts - start[:2]).T)))
        path_pts = np.roll(path_pts, -i, axis=0)
        d = path_pts[1] - path_pts[0]
        start = (float(path_pts[0, 0]), float(path_pts[0, 1]), math.atan2(d[1], d[0]))
    cones = cones[['cone_id', 'cls', 'x', 'y']].reset_index(drop=True)
    return Track(name, cones, path_pts, closed, start, kind)


def random_track(seed: int, width: float = 3.5, spacing: float = 4.5) -> Track:
    """A closed autocross-style track: width >= 3 m, cone spacing <= 5 m, seeded."""
    rng = np.random.default_rng(seed)
    for _ in range(200):
        n = 400
        t = np.linspace(0, 2 * math.pi, n, endpoint=False)
        r = np.full(n, rng.uniform(28, 40))
        for k, amp in ((2, rng.uniform(2, 7)), (3, rng.uniform(1, 5)), (4, rng.uniform(0.5, 3)),
                       (5, rng.uniform(0.2, 1.5)), (7, rng.uniform(0.1, 0.8))):
            r += amp * np.sin(k * t + rng.uniform(0, 2 * math.pi))
        pts = np.stack([r * np.cos(t) * rng.uniform(1.0, 1.6), r * np.sin(t)], axis=1)
        path = _resample(pts, 0.25, closed=True)
        d1 = np.gradient(path, axis=0)
        d2 = np.gradient(d1, axis=0)
        curv = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(*d1.T) ** 3
        if curv.max() > 1 / 4.5 or curv.max() < 1 / 15:  # hairpins down to 4.5 m radius
            continue
        break
    else:
        msg = f'random:{seed}: no valid track found'
        raise TrackError(msg)
    tangent = d1 / np.hypot(*d1.T)[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)   # to the left
    rows = []
    for side, cls in ((1.0, 'blue'), (-1.0, 'yellow')):
        edge = path + side * width / 2 * normal
        es = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(edge, axis=0).T))])
        total = es[-1] + float(np.hypot(*(edge[0] - edge[-1])))
        # tighter spacing where the edge curves
        pos = 0.0
        while pos < total - 1.0:
            i = int(np.searchsorted(es, pos))
            i = min(i, len(edge) - 1)
            rows.append((cls, *edge[i]))
            gap = spacing if curv[i] < 1 / 12 else max(2.5, spacing * 0.6)
            pos += min(gap, 5.0)
    start = (float(path[0, 0]), float(path[0, 1]), math.atan2(*tangent[0][::-1]))
    for side in (1.0, -1.0):
        p = path[0] + side * (width / 2 + 0.3) * normal[0] - 0.5 * tangent[0]
        rows.append(('large_orange', *p))
    cones = pd.DataFrame(rows, columns=['cls', 'x', 'y'])
    cones.insert(0, 'cone_id', np.arange(len(cones)))
    return Track(f'random_{seed}', cones, path, True, start, 'loop')
