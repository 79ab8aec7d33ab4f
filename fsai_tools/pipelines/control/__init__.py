"""Closed-loop control on the simulator's vehicle: Stanley and Pure Pursuit steering, PID
speed control on the planned speed profile, the skidpad's trigger state machine.

Pure simulation: a path and a vehicle in, a log of states out; scoring against the true
cones is done by ``fsai_tools.evals.control``.
"""

from __future__ import annotations

from fsai_tools.errors import FsaiError


class ControlError(FsaiError):
    """A closed-loop run cannot be set up."""


CONTROLLERS = ('stanley', 'pure-pursuit')
EVENTS = ('trackdrive', 'autocross', 'skidpad', 'acceleration')
