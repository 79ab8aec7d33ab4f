"""The skidpad's trigger state machine (the paper's "Path Planning for the Skidpad Event").

Paths: the entry straight, the right circle, the left circle and the exit straight. A
centre trigger sits at the crossing; each circle has two triggers (a third and two
thirds of the way round). Passing both of a circle's triggers sets their flags; when both
are set the circle's counter goes up and the flags are cleared. When the counter is 2 and
the car passes the centre trigger, it switches to the next path: entry -> right -> left
-> exit. The timed lap on each circle is the second: between its 2nd and 3rd centre pass.
"""

from __future__ import annotations

import math

import numpy as np

from fsai_tools.pipelines.planning.skidpad import SkidpadLayout

ORDER = ('entry', 'right', 'left', 'exit')


class SkidpadMachine:
    """Which path to follow, updated with the car's position once per step."""

    def __init__(self, layout: SkidpadLayout, trigger_radius: float = 2.0,
                 laps: int = 2) -> None:
        self.layout = layout
        self.radius = trigger_radius
        self.laps = laps
        self.state = 'entry'
        self.counter = 0
        self.flags = [False, False]
        self.inside: dict[str, bool] = {}
        self.centre_passes: dict[str, list[float]] = {'right': [], 'left': []}
        self.history: list[tuple[float, str]] = [(0.0, 'entry')]
        self.triggers = {side: self._circle_triggers(side) for side in ('right', 'left')}

    def _circle_triggers(self, side: str) -> np.ndarray:
        pts = self.layout.circle(side, step=0.25)
        n = len(pts)
        return pts[[n // 3, 2 * n // 3]]

    def _entered(self, name: str, xy: np.ndarray, x: float, y: float) -> bool:
        now = math.hypot(x - xy[0], y - xy[1]) < self.radius
        was = self.inside.get(name, False)
        self.inside[name] = now
        return now and not was

    def update(self, x: float, y: float, t: float) -> bool:
        """Advance the machine; True when the path to follow changed."""
        if self.state in ('right', 'left'):
            for k, trig in enumerate(self.triggers[self.state]):
                if self._entered(f'{self.state}{k}', trig, x, y):
                    self.flags[k] = True
            if all(self.flags):
                self.counter += 1
                self.flags = [False, False]
        if not self._entered('centre', self.layout.crossing, x, y):
            return False
        if self.state in self.centre_passes:
            self.centre_passes[self.state].append(t)
        if self.state == 'entry' or (self.state in ('right', 'left')
                                     and self.counter >= self.laps):
            self.state = ORDER[ORDER.index(self.state) + 1]
            self.counter = 0
            self.flags = [False, False]
            if self.state in self.centre_passes:
                self.centre_passes[self.state].append(t)
            self.history.append((t, self.state))
            return True
        return False

    def lap_times(self) -> dict[str, list[float]]:
        """Lap times on each circle, from consecutive centre passes."""
        return {side: [b - a for a, b in zip(p[:-1], p[1:])]
                for side, p in self.centre_passes.items()}

    def timed_laps(self) -> list[float]:
        """The second lap on each circle (right, left), as the event times them."""
        laps = self.lap_times()
        return [laps[s][1] for s in ('right', 'left') if len(laps[s]) >= 2]
