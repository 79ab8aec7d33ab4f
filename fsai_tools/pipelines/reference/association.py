"""Which sightings are the same cone: a scan-to-map tracker for the first guess, then
association redone on the solved poses (this is where loops close).

Pure numpy. An association is one integer array per sweep: the landmark of each sighting,
-1 for none. Landmarks are numbered in the order they are first seen, so two associations
of the same partition compare equal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsai_tools.geometry import FloatArray, IntArray, se2_apply, se2_compose, wrap_angle
from fsai_tools.metrics.trajectory import umeyama_2d

TRACK_GATES = (1.0, 0.5, 0.3)   # m: the tracker's scan-to-map alignment, coarse to fine
ASSOC_GATE = 0.5                # m: a sighting this close to a landmark is that landmark
MERGE_DIST = 0.3                # m: two landmarks closer than this are one cone
MAX_CORRECTION = (1.0, 0.2)     # m, rad: a larger scan-to-map correction is refused


@dataclass
class Association:
    """Landmark per sighting per sweep, and the landmarks' positions (map frame)."""

    assign: list[IntArray]
    landmarks: FloatArray       # (m, 2)

    def counts(self) -> IntArray:
        """Sightings per landmark."""
        flat = np.concatenate([a[a >= 0] for a in self.assign]) if self.assign else np.zeros(0)
        out: IntArray = np.bincount(flat.astype(int), minlength=len(self.landmarks))
        return out


def greedy_match(obs: FloatArray, lms: FloatArray, gate: float) -> IntArray:
    """One-to-one nearest pairs within ``gate`` (closest first); -1 = unmatched."""
    out = np.full(len(obs), -1)
    if not len(obs) or not len(lms):
        return out
    d = np.linalg.norm(obs[:, None, :] - lms[None, :, :], axis=2)
    oi, li = np.nonzero(d <= gate)
    used_l: set[int] = set()
    for k in np.argsort(d[oi, li], kind='stable'):
        o, j = int(oi[k]), int(li[k])
        if out[o] < 0 and j not in used_l:
            out[o] = j
            used_l.add(j)
    return out


def align_2d(src: FloatArray, dst: FloatArray) -> FloatArray:
    """The SE(2) pose (x, y, yaw) that maps points ``src`` onto ``dst`` best (least squares:
    :func:`~fsai_tools.metrics.trajectory.umeyama_2d` as a pose)."""
    r, t = umeyama_2d(src, dst)
    return np.array([t[0], t[1], float(np.arctan2(r[1, 0], r[0, 0]))])


def track(pose0: FloatArray, steps: FloatArray, sightings: list[FloatArray]
          ) -> tuple[FloatArray, Association]:
    """Dead reckoning corrected sweep by sweep against the map built so far.

    ``steps`` (n - 1, 3) are the odometry increments between sweeps, ``sightings`` the
    sweeps' cone positions in base_link. Returns the poses (n, 3) and the association.
    """
    n = len(sightings)
    poses = np.zeros((n, 3))
    pose = np.asarray(pose0, float)
    sums: list[FloatArray] = []
    cnt: list[int] = []
    assign: list[IntArray] = []
    for i in range(n):
        if i > 0:
            pose = se2_compose(pose, steps[i - 1])
        xy = sightings[i]
        lms = np.array([s / c for s, c in zip(sums, cnt)]).reshape(-1, 2)
        if len(lms) and len(xy) >= 2:
            pose = _correct(pose, xy, lms)
        world = se2_apply(pose, xy) if len(xy) else np.zeros((0, 2))
        a = greedy_match(world, lms, ASSOC_GATE)
        _add_sightings(a, world, sums, cnt)
        poses[i] = pose
        assign.append(a)
    lms = np.array([s / c for s, c in zip(sums, cnt)]).reshape(-1, 2)
    return poses, Association(assign, lms)


def _add_sightings(a: IntArray, world: FloatArray, sums: list[FloatArray],
                   cnt: list[int]) -> None:
    """Each sighting into its landmark's running sum (a landmark not yet seen restarts at
    it); an unmatched one (``a < 0``) starts a new landmark and gets its id in ``a``."""
    for o in range(len(world)):
        if a[o] < 0:
            a[o] = len(sums)
            sums.append(world[o].copy())
            cnt.append(1)
        elif cnt[a[o]] == 0:
            sums[a[o]] = world[o].copy()
            cnt[a[o]] = 1
        else:
            sums[a[o]] = sums[a[o]] + world[o]
            cnt[a[o]] += 1


def _correct(pose: FloatArray, xy: FloatArray, lms: FloatArray) -> FloatArray:
    """The pose moved so the sweep's sightings fit the landmarks (coarse to fine gates)."""
    out = pose
    for gate in TRACK_GATES:
        world = se2_apply(out, xy)
        a = greedy_match(world, lms, gate)
        ok = a >= 0
        if ok.sum() < 2:
            break
        corr = align_2d(world[ok], lms[a[ok]])
        if np.hypot(corr[0], corr[1]) > MAX_CORRECTION[0] or abs(corr[2]) > MAX_CORRECTION[1]:
            break
        out = se2_compose(corr, out)
        out[2] = float(wrap_angle(out[2]))
    return out


def reassociate(poses: FloatArray, sightings: list[FloatArray], landmarks: FloatArray
                ) -> Association:
    """Association on solved poses and landmarks.

    Landmarks closer than :data:`MERGE_DIST` are merged first; each sweep's sightings are
    matched one-to-one to the nearest landmark within :data:`ASSOC_GATE`; the rest start
    new landmarks (matched among themselves the same way). Landmarks no sighting keeps are
    dropped, and all are renumbered in order of first sighting.
    """
    lms = _merge(landmarks)
    sums = [p.copy() for p in lms]
    cnt = [0] * len(lms)
    assign: list[IntArray] = []
    for i, xy in enumerate(sightings):
        world = se2_apply(poses[i], xy) if len(xy) else np.zeros((0, 2))
        cur = np.array([s / max(c, 1) for s, c in zip(sums, cnt)]).reshape(-1, 2)
        a = greedy_match(world, cur, ASSOC_GATE)
        _add_sightings(a, world, sums, cnt)
        assign.append(a)
    # initial values of the kept landmarks: the solved position, else the sightings' mean
    pos = [lms[j] if j < len(lms) else sums[j] / cnt[j] for j in range(len(sums))]
    return renumber(Association(assign, np.array(pos, float).reshape(-1, 2)))


def _merge(lms: FloatArray) -> FloatArray:
    """Landmarks with pairs closer than MERGE_DIST replaced by their mean (greedy)."""
    if len(lms) < 2:
        return lms
    d = np.linalg.norm(lms[:, None] - lms[None], axis=2)
    np.fill_diagonal(d, np.inf)
    gone = np.zeros(len(lms), bool)
    out = lms.copy()
    for i, j in sorted(zip(*np.nonzero(np.triu(d < MERGE_DIST))), key=lambda p: d[p]):
        if gone[i] or gone[j]:
            continue
        out[i] = (out[i] + out[j]) / 2
        gone[j] = True
    kept: FloatArray = out[~gone]
    return kept


def renumber(assoc: Association, keep: np.ndarray | None = None) -> Association:
    """Landmarks without sightings (or not in ``keep``) dropped; ids in order of first sighting."""
    new = np.full(len(assoc.landmarks), -1)
    order: list[int] = []
    ok = np.ones(len(assoc.landmarks), bool) if keep is None else np.asarray(keep, bool)
    for a in assoc.assign:
        for j in a:
            if j >= 0 and ok[j] and new[j] < 0:
                new[j] = len(order)
                order.append(int(j))
    assign = [np.where(a >= 0, new[np.maximum(a, 0)], -1) for a in assoc.assign]
    return Association(assign, assoc.landmarks[order].reshape(-1, 2))


def changed(a: Association, b: Association) -> int:
    """Sightings whose landmark differs between two (renumbered) associations."""
    return int(sum(int(np.sum(x != y)) for x, y in zip(a.assign, b.assign)))
