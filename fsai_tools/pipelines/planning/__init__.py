"""Path planning on a cone map: Delaunay midpoints, cone-pair midpoints, minimum curvature.

Pure maths: arrays in, arrays out. Cones are ``xy`` (N, 2) in metres with a class name
per cone (``blue`` on the left of the driving direction, ``yellow`` on the right, as the
FS rules place them; ``unknown`` when perception gave no colour).
"""

from __future__ import annotations

from fsai_tools.errors import FsaiError


class PlanningError(FsaiError):
    """No path can be planned on the cones given."""


METHODS = ('delaunay', 'pairs', 'min-curvature')
