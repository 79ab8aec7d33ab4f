"""Minimum-curvature racing line, TUMFTM's QP formulation (Heilmeier et al. 2019,
trajectory_planning_helpers ``opt_min_curv``), written anew.

Each reference point moves along its right-pointing normal: p_i = r_i + alpha_i n_i. With
the first derivatives frozen at the current line, the periodic cubic spline's second
derivatives are linear in alpha, so the curvature is k = k0 + Q alpha and minimising
sum k_i^2 is the QP  min 1/2 a^T H a + f^T a  with H = 2 Q^T Q, f = 2 Q^T k0, subject to
-(w_left - w_veh/2 - margin) <= alpha_i <= w_right - w_veh/2 - margin. Solved with
``quadprog.solve_qp`` and re-linearised a few times (TUMFTM's iterative variant).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsai_tools.pipelines.planning import PlanningError


@dataclass(frozen=True)
class MinCurvParams:
    """Car width, margin to the boundary (cone radius and safety) and QP iterations."""

    w_veh: float = 1.43      # m, ADS-DV width
    margin: float = 0.25     # m, cone base half-width plus safety
    step: float = 1.0        # m between reference points
    iterations: int = 3


def _periodic(n: int, diag: float, off: float) -> np.ndarray:
    m = np.eye(n) * diag
    i = np.arange(n)
    m[i, (i + 1) % n] = off
    m[i, (i - 1) % n] = off
    return m


def second_derivative_matrix(n: int, h: float) -> np.ndarray:
    """Periodic cubic spline: second derivatives at the knots = M @ values (uniform h)."""
    a = _periodic(n, 4.0, 1.0)
    d = _periodic(n, -2.0, 1.0)
    return 6.0 / h ** 2 * np.linalg.solve(a, d)


def curvature_terms(ref: np.ndarray, normals: np.ndarray, current: np.ndarray,
                    m2: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """k = k0 + Q alpha, linearised with the first derivatives of the current line."""
    d1 = (np.roll(current, -1, axis=0) - np.roll(current, 1, axis=0)) / (2 * h)
    den = np.hypot(d1[:, 0], d1[:, 1]) ** 3
    xp, yp = d1[:, 0] / den, d1[:, 1] / den
    xpp0, ypp0 = m2 @ ref[:, 0], m2 @ ref[:, 1]
    k0 = xp * ypp0 - yp * xpp0
    q = xp[:, None] * (m2 * normals[:, 1][None, :]) - yp[:, None] * (m2 * normals[:, 0][None, :])
    return k0, q


def min_curvature_alpha(ref: np.ndarray, normals: np.ndarray, w_left: np.ndarray,
                        w_right: np.ndarray, params: MinCurvParams | None = None) -> np.ndarray:
    """Lateral shift (m, positive to the right) of each closed-loop reference point."""
    import quadprog

    prm = params or MinCurvParams()
    n = len(ref)
    seg = np.hypot(*(np.roll(ref, -1, axis=0) - ref).T)
    h = float(seg.mean())
    ub = w_right - prm.w_veh / 2 - prm.margin
    lb = -(w_left - prm.w_veh / 2 - prm.margin)
    if np.any(ub < lb):
        bad = int(np.argmax(ub < lb))
        msg = (f'the track is narrower than the car plus margins at point {bad} '
               f'({w_left[bad] + w_right[bad]:.2f} m wide)')
        raise PlanningError(msg)
    mid = (ub + lb) / 2
    ub, lb = np.maximum(ub, mid), np.minimum(lb, mid)
    m2 = second_derivative_matrix(n, h)
    alpha = np.zeros(n)
    c = np.hstack([-np.eye(n), np.eye(n)])
    b = np.concatenate([-ub, lb])
    for _ in range(max(1, prm.iterations)):
        k0, q = curvature_terms(ref, normals, ref + alpha[:, None] * normals, m2, h)
        hess = 2 * q.T @ q
        hess += np.eye(n) * 1e-9 * max(np.trace(hess) / n, 1e-12)
        f = 2 * q.T @ k0
        try:
            alpha = quadprog.solve_qp(hess, -f, c, b, 0)[0]
        except ValueError as err:
            msg = f'minimum-curvature QP failed: {err}'
            raise PlanningError(msg) from None
    return alpha
