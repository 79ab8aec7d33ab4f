"""EKF SLAM on (x, y, theta[, k, b], landmarks) with range-bearing cones (Thrun et al., Table 10.1).

Bias states (the default): odometry is biased, not white. k multiplies the odometry's
translation (speed-scale error) and b is the gyro bias (rad/s), subtracted from its heading
increment as b dt; both random walks with priors from the noise model's allowances, so the
filter learns them from the cones instead of following the drift. ``bias_states=False`` is
the earlier 3-state filter.

Motion: odometry increments (dx, dy, dtheta) in the robot frame, composed as MRPT's
CPose2D +. The landmark rows of P are brought up to date lazily: the product of the motion
Jacobians since the last update is applied once, before the next measurement update, which
is exact and keeps odometry-rate prediction O(1). New landmarks are confirmed before they
enter the state: an unassociated cone must be seen again near the same place before it is
added, so one noisy observation does not create a cone. Landmark colour is a per-landmark
class histogram.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from fsai_tools.cones import CLASSES
from fsai_tools.geometry import se2_apply, wrap_angle
from fsai_tools.pipelines.slam import association as assoc


@dataclass
class EKFConfig:
    """Noise models and association settings."""

    std_range: float = 0.15
    std_bearing_deg: float = 0.2
    odo_xy_per_m: float = 0.02       # odometry sigma grows with distance travelled
    odo_xy_min: float = 1e-4
    odo_th_per_rad: float = 0.02
    odo_th_per_m: float = 0.002
    odo_th_min: float = 1e-5
    association: str = 'jcbb'        # nn | nn-maha | jcbb
    nn_gate_m: float = 1.0
    confirm_hits: int = 2            # sightings before a cone enters the map
    confirm_window: int = 5          # frames a tentative cone may go unseen
    tentative_gate_m: float = 0.8
    max_range: float = 30.0
    jcbb_max_nodes: int = 20000
    initial_std: tuple[float, float, float] = (1e-3, 1e-3, 1e-4)
    bias_states: bool = True         # odometry scale k and gyro bias b in the state
    scale_std0: float = 0.02         # prior sigma of k - 1
    gyro_bias_std0: float = 0.01     # prior sigma of b, rad/s
    scale_walk: float = 1e-4         # random walk of k, 1/sqrt(s)
    gyro_bias_walk: float = 1e-4     # random walk of b, rad/s/sqrt(s)


@dataclass
class Tentative:
    """An unconfirmed cone."""

    xy: np.ndarray
    cls_hist: np.ndarray
    hits: int
    last_frame: int


@dataclass
class UpdateStats:
    """What one measurement update did."""

    assignment: np.ndarray        # per observation: landmark index, or -1 (new / tentative)
    new_landmarks: list[int]
    assoc_ms: float
    fell_back: bool


class EKFSlam:
    """The filter."""

    def __init__(self, pose0: tuple[float, float, float], cfg: EKFConfig | None = None) -> None:
        self.cfg = cfg or EKFConfig()
        c = self.cfg
        self.nr = 5 if c.bias_states else 3          # robot state: pose (+ k, b)
        std0 = [*c.initial_std, c.scale_std0, c.gyro_bias_std0][:self.nr]
        self.mu = np.array([*pose0, 1.0, 0.0][:self.nr], dtype=float)
        self.P = np.diag(np.square(std0)).astype(float)
        self.F_pending = np.eye(self.nr)
        self.cls_hist: list[np.ndarray] = []
        self.tentative: list[Tentative] = []
        self.frame = 0
        self.fallbacks = 0
        self.R = np.diag([self.cfg.std_range ** 2, math.radians(self.cfg.std_bearing_deg) ** 2])

    @property
    def n(self) -> int:
        """Number of landmarks."""
        return (len(self.mu) - self.nr) // 2

    @property
    def landmarks(self) -> np.ndarray:
        """(n, 2) landmark positions."""
        return self.mu[self.nr:].reshape(-1, 2)

    def landmark_classes(self) -> list[str]:
        """Most frequent class seen per landmark."""
        return [CLASSES[int(np.argmax(h))] for h in self.cls_hist]

    # ------------------------------------------------------------------ motion
    def odometry_cov(self, d: np.ndarray) -> np.ndarray:
        """Covariance of one odometry increment."""
        c = self.cfg
        dist = math.hypot(d[0], d[1])
        sxy = c.odo_xy_min + c.odo_xy_per_m * dist
        sth = c.odo_th_min + c.odo_th_per_rad * abs(d[2]) + c.odo_th_per_m * dist
        return np.diag([sxy * sxy, sxy * sxy, sth * sth])

    @property
    def odometry_bias(self) -> tuple[float, float]:
        """Estimated (scale k, gyro bias b rad/s); (1, 0) without bias states."""
        return (float(self.mu[3]), float(self.mu[4])) if self.nr == 5 else (1.0, 0.0)

    def predict(self, d: np.ndarray, Q: np.ndarray | None = None, dt: float = 0.01) -> None:
        """Apply one odometry increment (dx, dy, dtheta) in the robot frame, dt seconds long."""
        if self.nr == 5:
            self._predict_biased(np.asarray(d, float), Q, dt)
            return
        dx, dy, dth = d
        th = self.mu[2]
        c, s = math.cos(th), math.sin(th)
        F = np.array([[1.0, 0.0, -dx * s - dy * c], [0.0, 1.0, dx * c - dy * s], [0.0, 0.0, 1.0]])
        G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        Q = self.odometry_cov(d) if Q is None else Q
        # mu (+) d, the increment rotated into the map frame first and then added in one term
        self.mu[:2] += se2_apply(np.array([0.0, 0.0, th]), np.array([[dx, dy]]))[0]
        self.mu[2] = float(wrap_angle(th + dth))
        self.P[:3, :3] = F @ self.P[:3, :3] @ F.T + G @ Q @ G.T
        self.F_pending = F @ self.F_pending

    def _predict_biased(self, d: np.ndarray, Q: np.ndarray | None, dt: float) -> None:
        """x' = x (+) (k dx, k dy, dtheta - b dt); k and b random walks."""
        dx, dy, dth = d
        th, k, b = self.mu[2], self.mu[3], self.mu[4]
        c, s = math.cos(th), math.sin(th)
        F = np.eye(5)
        F[0, 2], F[1, 2] = -k * (dx * s + dy * c), k * (dx * c - dy * s)
        F[0, 3], F[1, 3] = dx * c - dy * s, dx * s + dy * c
        F[2, 4] = -dt
        G = np.zeros((5, 3))
        G[:2, :2] = k * np.array([[c, -s], [s, c]])
        G[2, 2] = 1.0
        Q = self.odometry_cov(d) if Q is None else Q
        self.mu[:2] += se2_apply(np.array([0.0, 0.0, th]), np.array([[k * dx, k * dy]]))[0]
        self.mu[2] = float(wrap_angle(th + dth - b * dt))
        P = F @ self.P[:5, :5] @ F.T + G @ Q @ G.T
        P[3, 3] += self.cfg.scale_walk ** 2 * dt
        P[4, 4] += self.cfg.gyro_bias_walk ** 2 * dt
        self.P[:5, :5] = P
        self.F_pending = F @ self.F_pending

    def _flush(self) -> None:
        nr = self.nr
        if self.n and not np.array_equal(self.F_pending, np.eye(nr)):
            self.P[:nr, nr:] = self.F_pending @ self.P[:nr, nr:]
            self.P[nr:, :nr] = self.P[:nr, nr:].T
        self.F_pending = np.eye(nr)

    # ------------------------------------------------------------------ measurement
    def _predict_obs(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Predicted (r, b), pose Jacobian (m,2,3) and landmark Jacobian (m,2,2).

        The observation does not depend on k or b: their Jacobian columns are zero, so
        every product below uses the pose block and the landmark block alone.
        """
        lm = self.landmarks[idx]
        d = lm - self.mu[:2]
        q = np.maximum(np.einsum('ij,ij->i', d, d), 1e-12)
        r = np.sqrt(q)
        z = np.stack([r, wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - self.mu[2])], axis=1)
        Hr = np.zeros((len(idx), 2, 3))
        Hr[:, 0, 0], Hr[:, 0, 1] = -d[:, 0] / r, -d[:, 1] / r
        Hr[:, 1, 0], Hr[:, 1, 1], Hr[:, 1, 2] = d[:, 1] / q, -d[:, 0] / q, -1.0
        Hl = np.zeros((len(idx), 2, 2))
        Hl[:, 0, 0], Hl[:, 0, 1] = d[:, 0] / r, d[:, 1] / r
        Hl[:, 1, 0], Hl[:, 1, 1] = -d[:, 1] / q, d[:, 0] / q
        return z, Hr, Hl

    def _candidates(self, z: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, assoc.JointS | None, np.ndarray]:
        """Innovations, individual distances and the joint covariance for association."""
        n = self.n
        k = len(z)
        if n == 0 or k == 0:
            return np.zeros((k, n, 2)), np.full((k, n), np.inf), None, np.arange(0)
        # only landmarks that could be in view
        dist = np.linalg.norm(self.landmarks - self.mu[:2], axis=1)
        near = np.nonzero(dist < self.cfg.max_range + 3.0)[0]
        if len(near) == 0:
            return np.zeros((k, 0, 2)), np.zeros((k, 0)), None, near
        zh, Hr, Hl = self._predict_obs(near)
        nu = z[:, None, :] - zh[None, :, :]
        nu[..., 1] = wrap_angle(nu[..., 1])
        P = self.P
        Prr = P[:3, :3]
        li = self.nr + 2 * near
        Prl = np.stack([P[:3, a:a + 2] for a in li])              # (m, 3, 2)
        Pll = np.stack([P[a:a + 2, a:a + 2] for a in li])         # (m, 2, 2)
        S = (Hr @ Prr @ Hr.transpose(0, 2, 1) + Hr @ Prl @ Hl.transpose(0, 2, 1)
             + Hl @ Prl.transpose(0, 2, 1) @ Hr.transpose(0, 2, 1) + Hl @ Pll @ Hl.transpose(0, 2, 1)
             + self.R)
        Sinv = np.linalg.inv(S)
        d2 = np.einsum('knj,njl,knl->kn', nu, Sinv, nu)

        R = self.R
        # H P H^T for every candidate landmark pair at once: block(a, b) is then a slice
        cand = np.nonzero(assoc.gate_ic(d2).any(axis=0))[0] if self.cfg.association == 'jcbb' \
            else np.zeros(0, int)
        pos = {int(a): t for t, a in enumerate(cand)}
        if len(cand):
            c = len(cand)
            cols = np.concatenate([[0, 1, 2], np.stack([li[cand], li[cand] + 1], 1).ravel()])
            H = np.zeros((2 * c, 3 + 2 * c))
            for t, a in enumerate(cand):
                H[2 * t:2 * t + 2, :3] = Hr[a]
                H[2 * t:2 * t + 2, 3 + 2 * t:5 + 2 * t] = Hl[a]
            S_all: np.ndarray = H @ P[np.ix_(cols, cols)] @ H.T
        else:
            S_all = np.zeros((0, 0))

        def block(a: int, b: int) -> np.ndarray:
            """H_a P H_b^T of two candidate landmarks."""
            ta, tb = 2 * pos[a], 2 * pos[b]
            return S_all[ta:ta + 2, tb:tb + 2]

        def joint_S(hyp: list[tuple[int, int]]) -> np.ndarray:
            m = len(hyp)
            out = np.empty((2 * m, 2 * m))
            for t, (_, a) in enumerate(hyp):
                for u, (_, b) in enumerate(hyp):
                    out[2 * t:2 * t + 2, 2 * u:2 * u + 2] = block(a, b)
                out[2 * t:2 * t + 2, 2 * t:2 * t + 2] += R
            return out

        self._block = block
        return nu, d2, joint_S, near

    def update(self, z: np.ndarray, cls: np.ndarray) -> UpdateStats:
        """Associate and fuse one frame of (range, bearing) observations with classes."""
        self.frame += 1
        self._flush()
        z = np.asarray(z, float).reshape(-1, 2)
        cls = np.asarray(cls)
        keep = np.isfinite(z).all(axis=1) & (z[:, 0] > 0) & (z[:, 0] <= self.cfg.max_range)
        assignment = np.full(len(z), -1)
        t0 = time.perf_counter()
        nu, d2, joint_S, near = self._candidates(z[keep])
        fell_back = False
        method = self.cfg.association
        # joint_S is None exactly when no observation is kept or no landmark is near
        if joint_S is not None and len(near) and keep.any():
            if method == 'nn':
                xy = self.world_xy(z[keep])
                a = assoc.nn_euclidean(xy, self.landmarks[near], self.cfg.nn_gate_m)
            elif method == 'nn-maha':
                a = assoc.nn_mahalanobis(d2)
            else:
                res = assoc.jcbb(nu, d2, joint_S, self.cfg.jcbb_max_nodes, block=self._block,
                                 R=self.R)
                a, fell_back = res.assignment, res.fell_back
                self.fallbacks += int(fell_back)
            a = np.where(a >= 0, near[np.maximum(a, 0)], -1)
            assignment[np.nonzero(keep)[0]] = a
        assoc_ms = 1000 * (time.perf_counter() - t0)
        matched = np.nonzero(assignment >= 0)[0]
        if len(matched):
            self._fuse(z[matched], assignment[matched])
            for i in matched:
                self.cls_hist[assignment[i]][_cls_index(cls[i])] += 1
        new = self._tentatives(z, cls, keep & (assignment < 0), assignment)
        return UpdateStats(assignment, new, assoc_ms, fell_back)

    def world_xy(self, z: np.ndarray) -> np.ndarray:
        """Map-frame positions of (range, bearing) observations from the current pose."""
        a = self.mu[2] + z[:, 1]
        xy: np.ndarray = self.mu[:2] + z[:, :1] * np.stack([np.cos(a), np.sin(a)], axis=1)
        return xy

    def _fuse(self, z: np.ndarray, lms: np.ndarray) -> None:
        zh, Hr, Hl = self._predict_obs(lms)
        m = len(lms)
        nu = (z - zh)
        nu[:, 1] = wrap_angle(nu[:, 1])
        N = len(self.mu)
        # P H^T built from column slices: H touches the robot and one landmark per row pair
        PHt = np.zeros((N, 2 * m))
        for t in range(m):
            a = self.nr + 2 * lms[t]
            PHt[:, 2 * t:2 * t + 2] = self.P[:, :3] @ Hr[t].T + self.P[:, a:a + 2] @ Hl[t].T
        HPHt = np.zeros((2 * m, 2 * m))
        for t in range(m):
            a = self.nr + 2 * lms[t]
            HPHt[2 * t:2 * t + 2] = Hr[t] @ PHt[:3] + Hl[t] @ PHt[a:a + 2]
        S = HPHt + np.kron(np.eye(m), self.R)
        K = np.linalg.solve(S, PHt.T).T
        self.mu += K @ nu.reshape(-1)
        self.mu[2] = float(wrap_angle(self.mu[2]))
        self.P -= K @ PHt.T
        self.P = 0.5 * (self.P + self.P.T)

    def _add_landmark(self, z: np.ndarray, cls_hist: np.ndarray) -> int:
        r, b = z
        th = self.mu[2]
        a = th + b
        lm = self.mu[:2] + r * np.array([math.cos(a), math.sin(a)])
        Gx = np.array([[1.0, 0.0, -r * math.sin(a)], [0.0, 1.0, r * math.cos(a)]])
        Gz = np.array([[math.cos(a), -r * math.sin(a)], [math.sin(a), r * math.cos(a)]])
        N = len(self.mu)
        P = np.zeros((N + 2, N + 2))
        P[:N, :N] = self.P
        cross = Gx @ self.P[:3, :N]
        P[N:, :N] = cross
        P[:N, N:] = cross.T
        P[N:, N:] = Gx @ self.P[:3, :3] @ Gx.T + Gz @ self.R @ Gz.T
        self.P = P
        self.mu = np.concatenate([self.mu, lm])
        self.cls_hist.append(cls_hist.astype(float))
        return self.n - 1

    def _tentatives(self, z: np.ndarray, cls: np.ndarray, free: np.ndarray,
                    assignment: np.ndarray) -> list[int]:
        new = []
        idx = np.nonzero(free)[0]
        xy = self.world_xy(z[idx]) if len(idx) else np.zeros((0, 2))
        taken: set[int] = set()
        for o, p in zip(idx, xy):
            best, best_d = None, self.cfg.tentative_gate_m
            for t_i, t in enumerate(self.tentative):
                d = float(np.linalg.norm(t.xy - p))
                if d < best_d and t_i not in taken:
                    best, best_d = t_i, d
            hist = np.zeros(len(CLASSES))
            hist[_cls_index(cls[o])] = 1
            if best is None:
                self.tentative.append(Tentative(p, hist, 1, self.frame))
                taken.add(len(self.tentative) - 1)
                continue
            t = self.tentative[best]
            taken.add(best)
            t.hits += 1
            t.xy = (t.xy * (t.hits - 1) + p) / t.hits
            t.cls_hist += hist
            t.last_frame = self.frame
            if t.hits >= self.cfg.confirm_hits:
                j = self._add_landmark(z[o], t.cls_hist)
                assignment[o] = j
                new.append(j)
                t.hits = -1   # consumed
        self.tentative = [t for t in self.tentative
                          if t.hits > 0 and self.frame - t.last_frame <= self.cfg.confirm_window]
        return new


def _cls_index(c: object) -> int:
    try:
        return CLASSES.index(str(c))
    except ValueError:
        return CLASSES.index('unknown')
