"""``fsai export DATASET --format foxglove``: one MCAP file that Foxglove opens, holding the
recording (images, calibration, LiDAR, frame tree, true map and trajectory, labels) and the
results of the run folders given (detections, depth estimates, SLAM trajectories and maps,
planned paths, driven laps, a reference map), on the dataset's own clock, plus a layout.

Modules: :mod:`~fsai_tools.foxglove.source` reads the dataset (numpy columns, byte ranges of
its images and sweeps), :mod:`~fsai_tools.foxglove.runs` finds and reads run folders (and
refuses one from another dataset), :mod:`~fsai_tools.foxglove.csvs` their CSVs,
:mod:`~fsai_tools.foxglove.messages` and :mod:`~fsai_tools.foxglove.wire` say what the
messages hold and encode them on the protobuf wire with the schemas of
:mod:`~fsai_tools.foxglove.schemas`, :mod:`~fsai_tools.foxglove.mcapfile` writes the MCAP,
:mod:`~fsai_tools.foxglove.layout` the layout JSON, :mod:`~fsai_tools.foxglove.writer`
streams frames into the file, and :mod:`~fsai_tools.foxglove.decode` reads an MCAP back with
the schemas it carries. The export imports neither pandas nor the Foxglove SDK.
"""

from __future__ import annotations

from fsai_tools.foxglove.runs import FoxgloveError
from fsai_tools.foxglove.writer import ExportSummary, export_foxglove, layout_path

__all__ = ['ExportSummary', 'FoxgloveError', 'export_foxglove', 'layout_path']
