"""Stanley steering (Hoffmann et al., ACC 2007): delta = theta_e + atan(k e_fa / (k_s + v)),
e_fa the cross-track error of the front axle, k_s the low-speed softening term."""

from __future__ import annotations

import math
from dataclasses import dataclass

from fsai_tools.pipelines.control.reference import Reference


@dataclass(frozen=True)
class StanleyGains:
    """Cross-track gain k (1/s) and softening speed k_s (m/s); tuned by benchmarks/control.py."""

    k: float = 1.0
    k_soft: float = 0.5


def stanley_steer(ref: Reference, front: tuple[float, float], yaw: float, v: float,
                  gains: StanleyGains) -> tuple[float, int]:
    """Steering angle (rad, positive left) and the path index of the front axle."""
    i = ref.locate(*front)
    cte, head = ref.errors(front[0], front[1], yaw, i)
    return head - math.atan2(gains.k * cte, gains.k_soft + v), i
