"""Closed-loop runs of one controller on one event: the missions (laps of a loop, the
acceleration straight, the skidpad) choose the path, the controller steers along it, PID
follows its speed profile, the vehicle moves. Everything is logged per step."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fsai_tools.pipelines.control import CONTROLLERS, ControlError
from fsai_tools.pipelines.control.pid import Pid, PidGains
from fsai_tools.pipelines.control.pure_pursuit import PurePursuitGains, pure_pursuit_steer
from fsai_tools.pipelines.control.reference import Reference
from fsai_tools.pipelines.control.skidpad import SkidpadMachine
from fsai_tools.pipelines.control.stanley import StanleyGains, stanley_steer
from fsai_tools.pipelines.control.vehicle import Vehicle, VehicleParams
from fsai_tools.pipelines.planning import PlanningError
from fsai_tools.pipelines.planning.local import LocalPlanner
from fsai_tools.pipelines.planning.path import PlannedPath, SpeedLimits, polyline_path
from fsai_tools.pipelines.planning.skidpad import SkidpadLayout

LOST_S = 3.0     # s without a local plan before the run is given up


@dataclass(frozen=True)
class ControlParams:
    """Controller, gains, vehicle and loop settings."""

    controller: str = 'pure-pursuit'
    stanley: StanleyGains = field(default_factory=StanleyGains)
    pure_pursuit: PurePursuitGains = field(default_factory=PurePursuitGains)
    pid: PidGains = field(default_factory=PidGains)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    limits: SpeedLimits = field(default_factory=SpeedLimits)
    dt: float = 0.01              # s, control and simulation step
    replan_dt: float = 0.2        # s between local plans


@dataclass
class DriveLog:
    """Per-step states and errors; lap times; what the local planner did."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    steer: np.ndarray
    cte: np.ndarray               # m, car centre to the path being followed, + left
    heading_err: np.ndarray       # rad
    local: np.ndarray             # bool, the step followed a local plan
    lap_times: list[float]
    completed: bool
    reason: str
    wall_s: float
    plans: list[PlannedPath] = field(default_factory=list)     # local plans, in order
    plan_poses: list[tuple[float, float, float]] = field(default_factory=list)
    plan_wall_s: list[float] = field(default_factory=list)
    plan_ok: list[bool] = field(default_factory=list)       # per local-plan call
    followed: list[PlannedPath] = field(default_factory=list)  # path followed after each call
    plan_failures: int = 0

    def plan_step_inside(self, on_track: object) -> np.ndarray:
        """Per local-plan call: whether the path followed after it (the new plan, the
        previous one kept, or the slow fallback) lies on the track."""
        seen: dict[int, bool] = {}
        out = []
        for p in self.followed:
            if id(p) not in seen:
                seen[id(p)] = bool(on_track(p.xy).all())  # type: ignore[operator]
            out.append(seen[id(p)])
        return np.array(out, dtype=bool)


class _Stepper:
    """The per-step work shared by every mission."""

    def __init__(self, prm: ControlParams, pose: tuple[float, float, float]) -> None:
        if prm.controller not in CONTROLLERS:
            msg = f'unknown controller {prm.controller!r}; choose from {", ".join(CONTROLLERS)}'
            raise ControlError(msg)
        self.prm = prm
        self.car = Vehicle(pose, prm.vehicle, prm.dt)
        self.pid = Pid(prm.pid, prm.dt)
        # per step: t, x, y, yaw, v, steer, cross-track error, heading error, local plan?
        self.rows: list[tuple[float, float, float, float, float, float, float, float, bool]] = []
        self.t = 0.0

    def step(self, ref: Reference, v_override: float | None = None, local: bool = False
             ) -> None:
        car, prm = self.car, self.prm
        if prm.controller == 'stanley':
            steer, _ = stanley_steer(ref, car.front, car.yaw, car.v, prm.stanley)
        else:
            steer, _ = pure_pursuit_steer(ref, (car.x, car.y), car.yaw, car.v,
                                          prm.vehicle.wheelbase, prm.pure_pursuit)
        half = prm.vehicle.wheelbase / 2
        cx, cy = car.x + half * math.cos(car.yaw), car.y + half * math.sin(car.yaw)
        i = ref.locate(cx, cy)
        cte, he = ref.errors(cx, cy, car.yaw, i)
        v_ref = float(ref.speed[ref.ahead(i, max(car.v, 1.0) * 0.3)]) \
            if v_override is None else v_override
        accel = self.pid(v_ref - car.v)
        self.rows.append((self.t, car.x, car.y, car.yaw, car.v, car.steer, cte, he, local))
        car.step(steer, accel)
        self.t += prm.dt

    def log(self, lap_times: list[float], completed: bool, reason: str, wall: float,
            **extra: object) -> DriveLog:
        a = np.array(self.rows, dtype=float).reshape(-1, 9)
        return DriveLog(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], a[:, 6],
                        a[:, 7], a[:, 8] > 0.5, lap_times, completed, reason, wall,
                        **extra)  # type: ignore[arg-type]


def _local_step(planner: LocalPlanner, car: Vehicle, state: dict[str, Any], prm: ControlParams,
                t: float, extra: dict[str, Any]) -> Reference | None:
    """Replan every replan_dt; keep the last good plan when a call fails (it ends at
    standstill, so the car stops at its end if no new plan comes)."""
    if state.get('ref') is None or t - state['t'] >= prm.replan_dt - 1e-9:
        pose = (car.x, car.y, car.yaw)
        t0 = time.perf_counter()
        try:
            path = planner.plan(pose)
            state['ref'] = Reference(path)
        except PlanningError:
            extra['plan_failures'] += 1
            path = None
            if state.get('ref') is None:      # nothing planned yet: creep straight on
                state['ref'] = Reference(planner.fallback(pose))
        extra['plan_wall_s'].append(time.perf_counter() - t0)
        extra['plan_ok'].append(path is not None)
        extra['followed'].append(state['ref'].path)
        if path is not None:
            extra['plans'].append(path)
            extra['plan_poses'].append(pose)
        state['t'] = t
    return state.get('ref')


def _crossed(prev: tuple[float, float], now: tuple[float, float],
             start: tuple[float, float, float], half_width: float = 6.0) -> bool:
    fx, fy = math.cos(start[2]), math.sin(start[2])
    f0 = (prev[0] - start[0]) * fx + (prev[1] - start[1]) * fy
    f1 = (now[0] - start[0]) * fx + (now[1] - start[1]) * fy
    lat = -(now[0] - start[0]) * fy + (now[1] - start[1]) * fx
    return f0 < 0 <= f1 and abs(lat) < half_width


def drive_loop(path: PlannedPath | None, start: tuple[float, float, float], laps: int,
               prm: ControlParams, local: LocalPlanner | None = None, local_laps: int = 1,
               t_max: float | None = None) -> DriveLog:
    """Laps of a closed track from a standing start at the start line; the first
    ``local_laps`` laps on the local planner (all of them without a global path)."""
    if path is None and local is None:
        msg = 'a loop needs a global path or a local planner'
        raise ControlError(msg)
    wall = time.perf_counter()
    st = _Stepper(prm, start)
    car = st.car
    glob = Reference(path) if path is not None else None
    if glob is not None:
        glob.locate(car.x, car.y, search_all=True)
    lap_len = path.length if path is not None else 300.0
    limit = t_max or laps * (3 * lap_len / 3.0 + 20.0)
    extra: dict[str, Any] = {'plans': [], 'plan_poses': [], 'plan_wall_s': [],
                             'plan_ok': [], 'followed': [], 'plan_failures': 0}
    state: dict[str, Any] = {}   # the current plan ('ref') and the mission's timers and flags
    lap_times: list[float] = []
    last_cross, travelled = 0.0, 0.0
    prev = (car.x, car.y)
    reason = 'time limit'
    completed = False
    while st.t < limit:
        on_local = local is not None and (len(lap_times) < local_laps or glob is None)
        ref: Reference | None
        if on_local:
            assert local is not None
            ref = _local_step(local, car, state, prm, st.t, extra)
            if extra['plan_ok'][-1]:
                state['last_ok'] = st.t
            elif st.t - state.get('last_ok', 0.0) > LOST_S:
                reason = f'no local plan for {LOST_S:.0f} s: lost the track'
                break
        else:
            if state.get('switched') is None and glob is not None:
                glob.locate(car.x, car.y, search_all=True)
                state['switched'] = True
            ref = glob
        assert ref is not None
        st.step(ref, local=on_local)
        now = (car.x, car.y)
        travelled += math.hypot(now[0] - prev[0], now[1] - prev[1])
        if travelled > 20.0 and _crossed(prev, now, start):
            lap_times.append(st.t - last_cross)
            last_cross, travelled = st.t, 0.0
            if len(lap_times) >= laps:
                completed, reason = True, 'finished'
                break
        prev = now
        if car.v >= 0.05:
            state['moving'] = st.t
        elif st.t - state.get('moving', 0.0) > LOST_S:
            reason = f'stood still for {LOST_S:.0f} s'
            break
    return st.log(lap_times, completed, reason, time.perf_counter() - wall, **extra)


def drive_acceleration(local: LocalPlanner, start: tuple[float, float, float],
                       prm: ControlParams, length: float = 75.0) -> DriveLog:
    """The acceleration event from the perceived cones alone: full speed to the line at
    ``length`` m, then brake to a stop."""
    wall = time.perf_counter()
    st = _Stepper(prm, start)
    car = st.car
    extra: dict[str, Any] = {'plans': [], 'plan_poses': [], 'plan_wall_s': [],
                             'plan_ok': [], 'followed': [], 'plan_failures': 0}
    state: dict[str, Any] = {}   # the current plan ('ref') and the mission's timers and flags
    fx, fy = math.cos(start[2]), math.sin(start[2])
    finish: float | None = None
    reason, completed = 'time limit', False
    while st.t < 60.0:
        ref = _local_step(local, car, state, prm, st.t, extra)
        if extra['plan_ok'][-1]:
            state['last_ok'] = st.t
        elif finish is None and st.t - state.get('last_ok', 0.0) > LOST_S:
            reason = f'no local plan for {LOST_S:.0f} s: lost the track'
            break
        f = (car.x - start[0]) * fx + (car.y - start[1]) * fy
        if finish is None and f >= length:
            finish = st.t
        assert ref is not None
        st.step(ref, v_override=0.0 if finish is not None else prm.limits.v_max, local=True)
        if finish is not None and car.v < 0.05:
            completed, reason = True, 'finished'
            break
    laps = [finish] if finish is not None else []
    return st.log(laps, completed, reason, time.perf_counter() - wall, **extra)


def skidpad_paths(layout: SkidpadLayout, limits: SpeedLimits) -> dict[str, PlannedPath]:
    """The four paths of the event with their speed profiles."""
    v_c = min(limits.v_max, math.sqrt(limits.a_lat * layout.radius))
    exit_pts = np.vstack([layout.crossing - layout.forward * 3.0, layout.exit(15.0)])
    return {
        'entry': polyline_path(np.vstack([layout.entry(), layout.crossing]), False, limits,
                               v_start=0.0, v_end=v_c),
        'right': polyline_path(layout.circle('right'), True, limits),
        'left': polyline_path(layout.circle('left'), True, limits),
        'exit': polyline_path(exit_pts, False, limits, v_start=v_c, v_end=0.0),
    }


def drive_skidpad(layout: SkidpadLayout, prm: ControlParams, laps: int = 2) -> tuple[
        DriveLog, SkidpadMachine]:
    """The skidpad as the paper drives it: the state machine switches the path."""
    wall = time.perf_counter()
    paths = {k: Reference(p) for k, p in skidpad_paths(layout, prm.limits).items()}
    machine = SkidpadMachine(layout, laps=laps)
    st = _Stepper(prm, layout.start)
    car = st.car
    reason, completed = 'time limit', False
    ref = paths['entry']
    stop_at = float(layout.crossing @ layout.forward) + 15.0
    while st.t < 200.0:
        if machine.update(car.x, car.y, st.t):
            ref = paths[machine.state]
            ref.locate(car.x, car.y, search_all=True)
        st.step(ref)
        if machine.state == 'exit' and (car.v < 0.05 or
                                        car.x * layout.forward[0] + car.y * layout.forward[1]
                                        > stop_at):
            completed, reason = True, 'finished'
            break
    log = st.log(machine.timed_laps(), completed and len(machine.timed_laps()) == 2, reason,
                 time.perf_counter() - wall)
    return log, machine
