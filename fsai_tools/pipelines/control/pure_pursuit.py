"""Pure Pursuit (Coulter 1992): delta = atan(2 L sin(alpha) / L_d), the look-ahead
L_d = k v + L_fc proportional to speed, alpha the angle from the rear axle to the
look-ahead point on the path (beyond an open path's end, on along its last heading)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from fsai_tools.pipelines.control.reference import Reference


@dataclass(frozen=True)
class PurePursuitGains:
    """Look-ahead time k (s) and minimum look-ahead L_fc (m); tuned by benchmarks/control.py."""

    k: float = 0.15
    l_fc: float = 1.5


def pure_pursuit_steer(ref: Reference, rear: tuple[float, float], yaw: float, v: float,
                       wheelbase: float, gains: PurePursuitGains) -> tuple[float, int]:
    """Steering angle (rad, positive left) and the path index of the rear axle."""
    i = ref.locate(*rear)
    ld = gains.k * v + gains.l_fc
    j = ref.ahead(i, ld)
    tx, ty = ref.xy[j]
    if not ref.closed and j == ref.n - 1:       # past the end: on along its last heading
        extra = ld - float(ref.s[j] - ref.s[i])
        if extra > 0:
            tx += extra * math.cos(ref.heading[j])
            ty += extra * math.sin(ref.heading[j])
    alpha = math.atan2(ty - rear[1], tx - rear[0]) - yaw
    dist = max(math.hypot(tx - rear[0], ty - rear[1]), 0.5)
    return math.atan2(2.0 * wheelbase * math.sin(alpha), dist), i
