"""The car under control: the simulator's kinematic bicycle (ADS-DV wheelbase 1.53 m,
steering +-21 deg) with a steering-rate limit and an actuator delay, or a dynamic bicycle
with linear tyres.

Dynamic-model constants are assumptions, not ADS-DV measurements: mass 320 kg, yaw inertia
250 kg m^2, CoG 0.85 m ahead of the rear axle, cornering stiffness 30 kN/rad per axle.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from fsai_tools.datasets.sim.vehicle import MAX_STEER, WHEELBASE, kinematic_step
from fsai_tools.geometry import wrap_angle

WIDTH = 1.43            # m, ADS-DV
LENGTH = 2.815          # m
TRACK = 1.2             # m between the wheels of an axle
OVERHANG = (LENGTH - WHEELBASE) / 2   # m, behind the rear axle and ahead of the front one


@dataclass(frozen=True)
class VehicleParams:
    """Geometry, actuator limits and the model (kinematic or dynamic)."""

    wheelbase: float = WHEELBASE
    max_steer: float = MAX_STEER
    steer_rate: float = math.radians(60.0)   # rad/s
    delay: float = 0.05                      # s, steering and drive command delay
    a_max: float = 4.0                       # m/s^2, drive
    b_max: float = 8.0                       # m/s^2, brakes
    model: str = 'kinematic'
    mass: float = 320.0
    iz: float = 250.0
    lr: float = 0.85                         # m, CoG ahead of the rear axle
    c_front: float = 30000.0                 # N/rad
    c_rear: float = 30000.0


class Vehicle:
    """State (x, y, yaw at the rear axle, speed v, road-wheel angle) stepped by commands."""

    def __init__(self, pose: tuple[float, float, float], params: VehicleParams, dt: float,
                 v0: float = 0.0) -> None:
        self.p = params
        self.dt = dt
        self.x, self.y, self.yaw = (float(c) for c in pose)
        self.v = float(v0)
        self.steer = 0.0
        self.vy = 0.0
        self.r = 0.0
        n = max(int(round(params.delay / dt)), 0)
        self._queue: deque[tuple[float, float]] = deque([(0.0, 0.0)] * n)

    @property
    def front(self) -> tuple[float, float]:
        """Front-axle position."""
        return (self.x + self.p.wheelbase * math.cos(self.yaw),
                self.y + self.p.wheelbase * math.sin(self.yaw))

    def step(self, steer_cmd: float, accel_cmd: float) -> None:
        """Apply (delayed) commands for one dt."""
        self._queue.append((steer_cmd, accel_cmd))
        steer_cmd, accel_cmd = self._queue.popleft()
        p, dt = self.p, self.dt
        target = min(max(steer_cmd, -p.max_steer), p.max_steer)
        dmax = p.steer_rate * dt
        self.steer += min(max(target - self.steer, -dmax), dmax)
        acc = min(max(accel_cmd, -p.b_max), p.a_max)
        if p.model == 'dynamic' and self.v > 3.0:
            self._dynamic(acc)
        else:
            wz = self.v * math.tan(self.steer) / p.wheelbase
            self.x, self.y, self.yaw = kinematic_step(self.x, self.y, self.yaw, self.v, wz, dt)
            self.vy, self.r = 0.0, wz
            self.v = max(self.v + acc * dt, 0.0)

    def _dynamic(self, acc: float) -> None:
        """Dynamic bicycle, linear tyres, explicit Euler in sub-steps of at most 5 ms."""
        p = self.p
        lf, lr = p.wheelbase - p.lr, p.lr
        n = max(1, int(math.ceil(self.dt / 0.005)))
        h = self.dt / n
        vx, vy, r = self.v, self.vy, self.r
        # state at the CoG; the pose is kept at the rear axle
        cx = self.x + lr * math.cos(self.yaw)
        cy = self.y + lr * math.sin(self.yaw)
        yaw = self.yaw
        for _ in range(n):
            a_f = math.atan2(vy + lf * r, vx) - self.steer
            a_r = math.atan2(vy - lr * r, vx)
            fy_f, fy_r = -p.c_front * a_f, -p.c_rear * a_r
            dvx = acc + r * vy - fy_f * math.sin(self.steer) / p.mass
            dvy = (fy_f * math.cos(self.steer) + fy_r) / p.mass - vx * r
            dr = (lf * fy_f * math.cos(self.steer) - lr * fy_r) / p.iz
            cx += (vx * math.cos(yaw) - vy * math.sin(yaw)) * h
            cy += (vx * math.sin(yaw) + vy * math.cos(yaw)) * h
            yaw += r * h
            vx, vy, r = max(vx + dvx * h, 0.0), vy + dvy * h, r + dr * h
        self.yaw = float(wrap_angle(yaw))
        self.x = cx - lr * math.cos(self.yaw)
        self.y = cy - lr * math.sin(self.yaw)
        self.v, self.vy, self.r = vx, vy, r
