"""``fsai export DATASET --format foxglove``: one MCAP file that Foxglove opens, holding the
recording (images, calibration, LiDAR, frame tree, true map and trajectory, labels) and the
results of the run folders given (detections, depth estimates, SLAM trajectories and maps,
planned paths, driven laps, a reference map), on the dataset's own clock, plus a layout.

Modules: :mod:`~fsai_tools.foxglove.messages` builds Foxglove messages from the toolkit's
tables, :mod:`~fsai_tools.foxglove.runs` finds and reads run folders (and refuses one from
another dataset), :mod:`~fsai_tools.foxglove.layout` writes the layout JSON,
:mod:`~fsai_tools.foxglove.writer` streams frames into the file, and
:mod:`~fsai_tools.foxglove.decode` reads an MCAP back with the schemas it carries.
"""

from __future__ import annotations

from fsai_tools.foxglove.runs import FoxgloveError
from fsai_tools.foxglove.writer import ExportSummary, export_foxglove, layout_path

__all__ = ['ExportSummary', 'FoxgloveError', 'export_foxglove', 'layout_path']
