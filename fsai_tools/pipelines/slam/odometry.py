"""Odometry re-integrated with a scale and gyro-bias estimate (the EKF's bias-state model)."""

from __future__ import annotations

import numpy as np

from fsai_tools.geometry import se2_between, wrap_angle


def corrected_odometry(odo_t: np.ndarray, odo: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """Dead reckoning again, each increment corrected by the estimate made before it.

    The step from pose i to i + 1 becomes (k dx, k dy, dtheta - b dt) with (k, b) =
    ``bias[i, :2]``, composed as the EKF's motion model (``EKFSlam._predict_biased``) does;
    ``bias`` is (N, >= 2), e.g. ``SlamRun.bias_track``. Returns (N, 3) poses from ``odo[0]``.
    """
    odo = np.asarray(odo, float)
    d = se2_between(odo[:-1], odo[1:])
    dt = np.diff(np.asarray(odo_t, float)) / 1e9
    k, b = bias[:-1, 0], bias[:-1, 1]
    th = odo[0, 2] + np.concatenate([[0.0], np.cumsum(d[:, 2] - b * dt)])
    c, s = np.cos(th[:-1]), np.sin(th[:-1])
    x = odo[0, 0] + np.concatenate([[0.0], np.cumsum(k * (c * d[:, 0] - s * d[:, 1]))])
    y = odo[0, 1] + np.concatenate([[0.0], np.cumsum(k * (s * d[:, 0] + c * d[:, 1]))])
    out: np.ndarray = np.stack([x, y, wrap_angle(th)], axis=1)
    return out
