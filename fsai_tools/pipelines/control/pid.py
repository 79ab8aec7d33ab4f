"""PID speed control: a = K_p e + K_i integral(e) + K_d de/dt, with the integral clamped."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PidGains:
    """Speed-loop gains (per second) and the integral clamp (m/s * s)."""

    kp: float = 2.0
    ki: float = 0.3
    kd: float = 0.05
    i_max: float = 3.0


class Pid:
    """One PID loop stepped at a fixed dt."""

    def __init__(self, gains: PidGains, dt: float) -> None:
        self.g = gains
        self.dt = dt
        self.i = 0.0
        self.prev: float | None = None

    def __call__(self, error: float) -> float:
        """Command for this step's error."""
        g = self.g
        self.i = min(max(self.i + error * self.dt, -g.i_max), g.i_max)
        d = 0.0 if self.prev is None else (error - self.prev) / self.dt
        self.prev = error
        return g.kp * error + g.ki * self.i + g.kd * d
