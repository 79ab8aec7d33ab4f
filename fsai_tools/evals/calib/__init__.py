"""``fsai calib-check``: is the rig still calibrated after a sensor remount?

Checks, each with a measured value, a tolerance and a status (pass / fail / cannot-tell):

1. LiDAR to camera (:mod:`.extrinsic`): LiDAR cone clusters, segmented by the LiDAR tier's
   own code, against the image boxes; the extrinsic correction and the camera-LiDAR time
   offset by least squares over all frames.
2. Stereo (:mod:`.stereo`): vertical disparity of the stereo tier's SIFT matches on the
   cones, and stereo depth against the LiDAR's on the same cones.
3. Monocular curve (:mod:`.curve`): a stored curve's error on this data against a fresh fit.

:mod:`.check` runs them; :mod:`.report` holds the typed report.
"""

from fsai_tools.evals.calib.check import CalibOptions, run_calib_check
from fsai_tools.evals.calib.report import CalibReport, Check, Tolerances

__all__ = ['CalibOptions', 'CalibReport', 'Check', 'Tolerances', 'run_calib_check']
