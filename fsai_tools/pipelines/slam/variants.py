"""The SLAM variants by name: each one object whose ``run(inputs)`` gives a map-frame result.

eval-slam, the demo and the benchmarks loop over :data:`REGISTRY`; adding a variant is one
module with a class that has ``name``, ``description`` and ``run`` plus one entry here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsai_tools.geometry import interpolate_poses, se2_apply, se2_compose
from fsai_tools.pipelines.slam.base import SlamInputs, SlamResult, SlamVariant
from fsai_tools.pipelines.slam.ekf import EKFConfig
from fsai_tools.pipelines.slam.errors import MrptError, VariantUnavailable
from fsai_tools.pipelines.slam.mrpt import install_hint, kf_slam_path, run_kf_slam
from fsai_tools.pipelines.slam.recorded import RecordedVariant
from fsai_tools.pipelines.slam.runner import run_ekf


@dataclass(frozen=True)
class EkfVariant:
    """The toolkit's EKF SLAM with one association method."""

    name: str
    association: str          # nn | nn-maha | jcbb
    description: str

    def config(self, inputs: SlamInputs) -> EKFConfig:
        """The filter's configuration for these inputs."""
        return EKFConfig(association=self.association, std_range=inputs.std_range,
                         std_bearing_deg=inputs.std_bearing_deg, max_range=inputs.max_range)

    def run(self, inputs: SlamInputs) -> SlamResult:
        """Filter the odometry and frames from the true first pose (so already map frame)."""
        run = run_ekf(inputs.odo_t, inputs.odo, inputs.frames, inputs.pose0, self.config(inputs),
                      inputs.latency_ms, inputs.schedule, map_every=10)
        fields = {'skipped_frames': run.skipped_frames, 'jcbb_fallbacks': run.fallbacks,
                  'max_assoc_ms': round(max(run.assoc_ms, default=0.0), 2),
                  'mean_update_ms': round(float(np.mean(run.frame_ms)) if run.frame_ms else 0.0,
                                          3)}
        return SlamResult(inputs.odo_t, run.output, run.landmarks, run.landmark_classes,
                          run.associations, run.runtime_s, run.landmark_cov, run, fields)


@dataclass(frozen=True)
class MrptVariant:
    """MRPT's kf-slam (2D) with its assocNN or assocJCBB, moved into the map frame."""

    name: str
    method: str               # nn | jcbb
    description: str

    def run(self, inputs: SlamInputs) -> SlamResult:
        """Write the rawlog, run kf-slam, and put its poses and map in the map frame."""
        if kf_slam_path() is None:
            raise VariantUnavailable(install_hint())
        f_t = np.array([f.t_ns for f in inputs.frames])
        f_odo = interpolate_poses(f_t, inputs.odo_t, *inputs.odo.T)
        try:
            res = run_kf_slam(inputs.frames, f_odo, self.method, inputs.std_range,
                              inputs.std_bearing_deg, inputs.max_range,
                              timeout_s=inputs.mrpt_timeout_s)
        except MrptError as err:
            raise VariantUnavailable(str(err)) from None
        # kf-slam starts at its own origin: the true first pose puts it in the map frame
        poses = se2_compose(inputs.pose0, res.poses).reshape(-1, 3)
        lms = se2_apply(inputs.pose0, res.landmarks) if len(res.landmarks) else np.zeros((0, 2))
        return SlamResult(f_t[:len(poses)], poses, lms, res.landmark_classes, res.associations,
                          res.runtime_s, row_fields={'timed_out': res.timed_out})


REGISTRY: dict[str, SlamVariant] = {v.name: v for v in (
    EkfVariant('ekf-nn', 'nn', 'EKF SLAM, Euclidean nearest neighbour within 1 m (the paper)'),
    EkfVariant('ekf-nn-maha', 'nn-maha', 'EKF SLAM, chi-square gated greedy nearest neighbour'),
    EkfVariant('ekf-jcbb', 'jcbb', 'EKF SLAM, joint compatibility branch and bound'),
    MrptVariant('mrpt-nn', 'nn', "MRPT kf-slam 2D, its assocNN"),
    MrptVariant('mrpt-jcbb', 'jcbb', "MRPT kf-slam 2D, its assocJCBB"),
    RecordedVariant(),
)}
