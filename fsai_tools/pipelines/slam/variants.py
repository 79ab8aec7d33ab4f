"""The SLAM variants by name: each one object whose ``run(inputs)`` gives a map-frame result.

eval-slam, the demo and the benchmarks loop over :data:`REGISTRY`; adding a variant is one
module with a class that has ``name``, ``description`` and ``run`` plus one entry here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsai_tools.geometry import interpolate_poses, se2_apply, se2_between, se2_compose
from fsai_tools.pipelines.slam.base import SlamInputs, SlamResult, SlamVariant
from fsai_tools.pipelines.slam.ekf import EKFConfig
from fsai_tools.pipelines.slam.errors import MrptError, VariantUnavailable
from fsai_tools.pipelines.slam.mrpt import install_hint, kf_slam_path, run_kf_slam
from fsai_tools.pipelines.slam.noise import MrptOdometryModel, at_rate, mrpt_odometry, white_bias
from fsai_tools.pipelines.slam.recorded import RecordedVariant
from fsai_tools.pipelines.slam.runner import run_ekf


@dataclass(frozen=True)
class EkfVariant:
    """The toolkit's EKF SLAM with one association method."""

    name: str
    association: str          # nn | nn-maha | jcbb
    description: str

    def config(self, inputs: SlamInputs) -> EKFConfig:
        """The filter's configuration: the noise model at the dataset's odometry rate.

        With bias states the allowances are the priors (and random walks) of k and b; the
        3-state filter (``bias_states=False``) has no such states, so, as for kf-slam, the
        bias magnitude enters its white noise (``noise.white_bias``).
        """
        hz = 1e9 / float(np.median(np.diff(inputs.odo_t))) if len(inputs.odo_t) > 1 else 100.0
        o, m = at_rate(inputs.noise.odometry, hz), inputs.noise.measurement
        xy_per_m, th_min = o.xy_std_per_m, o.yaw_std_min_rad
        if not inputs.bias_states:
            add_xy, add_yaw = white_bias(inputs.noise.odometry, hz)
            xy_per_m += add_xy
            th_min += add_yaw
        return EKFConfig(association=self.association, std_range=m.range_std_m,
                         std_bearing_deg=m.bearing_std_deg, max_range=inputs.max_range,
                         odo_xy_per_m=xy_per_m, odo_xy_min=o.xy_std_min_m,
                         odo_th_per_rad=o.yaw_std_per_rad, odo_th_per_m=o.yaw_std_per_m,
                         odo_th_min=th_min, bias_states=inputs.bias_states,
                         scale_std0=o.scale_error_std, gyro_bias_std0=o.gyro_bias_std_rad_s,
                         scale_walk=o.scale_walk_per_sqrt_s,
                         gyro_bias_walk=o.gyro_bias_walk_rad_s_per_sqrt_s)

    def run(self, inputs: SlamInputs) -> SlamResult:
        """Filter the odometry and frames from the true first pose (so already map frame)."""
        run = run_ekf(inputs.odo_t, inputs.odo, inputs.frames, inputs.pose0, self.config(inputs),
                      inputs.latency_ms, inputs.schedule, keep_cov=True, map_every=1)
        fields = {'skipped_frames': run.skipped_frames, 'jcbb_fallbacks': run.fallbacks,
                  'max_assoc_ms': round(max(run.assoc_ms, default=0.0), 2),
                  'mean_update_ms': round(float(np.mean(run.frame_ms)) if run.frame_ms else 0.0,
                                          3)}
        k, b = run.odometry_bias
        fields.update(odometry_scale_estimate=round(k, 6), gyro_bias_estimate_rad_s=round(b, 6))
        # the covariance belongs to the filter's own poses: with latency the output lags them
        cov = run.pose_cov if inputs.latency_ms <= 0 else None
        return SlamResult(inputs.odo_t, run.output, run.landmarks, run.landmark_classes,
                          run.associations, run.runtime_s, landmark_cov=run.landmark_cov,
                          run=run, row_fields=fields, pose_cov=cov)


@dataclass(frozen=True)
class MrptVariant:
    """MRPT's kf-slam (2D) with its assocNN or assocJCBB, moved into the map frame."""

    name: str
    method: str               # nn | jcbb
    description: str

    def run(self, inputs: SlamInputs) -> SlamResult:
        """Write the rawlog, run kf-slam, and put its poses and map in the map frame."""
        return self.run_with(inputs)

    def run_with(self, inputs: SlamInputs,
                 action_noise: list[MrptOdometryModel] | None = None) -> SlamResult:
        """``run``, optionally with one odometry model per cone frame (its action) instead of
        the noise model's one for all (benchmarks/slam_robustness.py's odometry study)."""
        if kf_slam_path() is None:
            raise VariantUnavailable(install_hint())
        f_t = np.array([f.t_ns for f in inputs.frames])
        if len(f_t) < 2:
            raise VariantUnavailable('kf-slam needs at least two cone frames')
        f_odo = interpolate_poses(f_t, inputs.odo_t, *inputs.odo.T)
        nm = inputs.noise
        hz = 1e9 / float(np.median(np.diff(f_t)))
        try:
            res = run_kf_slam(inputs.frames, f_odo, self.method, nm.measurement.range_std_m,
                              nm.measurement.bearing_std_deg, inputs.max_range,
                              noise=action_noise or mrpt_odometry(nm.odometry, hz),
                              timeout_s=inputs.mrpt_timeout_s,
                              ic_quantile=nm.association.mrpt_ic_quantile)
        except MrptError as err:
            raise VariantUnavailable(str(err)) from None
        # kf-slam's origin is the pose of its first action (the first frame): the true first
        # pose carried there by the odometry, as the EKF gets it
        origin = se2_compose(inputs.pose0, se2_between(inputs.odo[0], f_odo[0]))
        poses = se2_compose(origin, res.poses).reshape(-1, 3)
        lms = se2_apply(origin, res.landmarks) if len(res.landmarks) else np.zeros((0, 2))
        return SlamResult(f_t[:len(poses)], poses, lms, res.landmark_classes, res.associations,
                          res.runtime_s, row_fields={'timed_out': res.timed_out},
                          confirmed=res.seen >= 2)


REGISTRY: dict[str, SlamVariant] = {v.name: v for v in (
    EkfVariant('ekf-nn', 'nn', 'EKF SLAM, Euclidean nearest neighbour within 1 m (the paper)'),
    EkfVariant('ekf-nn-maha', 'nn-maha', 'EKF SLAM, chi-square gated greedy nearest neighbour'),
    EkfVariant('ekf-jcbb', 'jcbb', 'EKF SLAM, joint compatibility branch and bound'),
    MrptVariant('mrpt-nn', 'nn', "MRPT kf-slam 2D, its assocNN"),
    MrptVariant('mrpt-jcbb', 'jcbb', "MRPT kf-slam 2D, its assocJCBB"),
    RecordedVariant(),
)}
