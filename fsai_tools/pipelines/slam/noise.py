"""The SLAM noise model: one YAML file that the EKF and MRPT's kf-slam are both configured from.

Keys and units (``noise.yaml``, written into every eval-slam run folder)::

    odometry:
      rate_hz: 100.0            # the odometry rate the per-step terms below refer to
      xy_std_min_m: 1.4e-4      # per step: sigma_xy = xy_std_min_m + xy_std_per_m * |dxy|
      xy_std_per_m: 1.0e-3      #   (m per metre travelled in that step)
      yaw_std_min_rad: 1.4e-5   # per step: sigma_yaw = yaw_std_min_rad
      yaw_std_per_rad: 1.0e-3   #   + yaw_std_per_rad * |dyaw| + yaw_std_per_m * |dxy|
      yaw_std_per_m: 1.0e-4
      scale_error_std: 0.02     # how much speed-scale error the filter must allow for (1 = 100 %)
      gyro_bias_std_rad_s: 0.01 # how much gyro bias it must allow for (rad/s)
      scale_walk_per_sqrt_s: 1.0e-3      # random walk of the scale error (1/sqrt(s))
      gyro_bias_walk_rad_s_per_sqrt_s: 1.0e-3
      scale_error_abs: 0.005    # the bias magnitude a white-noise filter (kf-slam, the
      gyro_bias_abs_rad_s: 0.002  #   3-state EKF) turns into noise: see white_bias()
      bias_horizon_s: 30.0      #   over this horizon
    measurement:
      range_std_m: 0.15
      bearing_std_deg: 0.2
    association:
      ekf_ic_quantile: 0.99     # individual-compatibility chi-square quantile of the EKF
      mrpt_ic_quantile: 0.999999  # kf-slam's data_assoc_IC_chi2_thres (see mrpt_config)
    source: {...}               # what the model was fitted from (informational)

``fit_odometry`` estimates the white-noise magnitudes from true poses, with the bias removed
first, and the bias *allowance*: max(3 x the measured magnitude, a floor) as the prior of
the EKF's bias states, and the magnitude alone (no sign) for filters without such states.
The measured scale error and gyro bias themselves never reach a filter; a filter that
subtracted them would pass without estimating anything.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import yaml
from scipy.optimize import nnls

from fsai_tools.geometry import se2_between, wrap_angle
from fsai_tools.pipelines.slam.errors import SlamError

SCALE_FLOOR = 0.02          # the least scale-error allowance (2 %)
GYRO_BIAS_FLOOR = 0.01      # rad/s (0.57 deg/s), a consumer MEMS gyro's turn-on bias
ALLOWANCE_FACTOR = 3.0      # allowance = factor x the measured magnitude, at least the floor
FIT_SHARE = 0.2             # --noise auto fits on (and does not score) this share of the run


class NoiseModelError(SlamError):
    """A noise model file is missing, malformed or cannot be fitted."""


@dataclass
class OdometryNoise:
    """Odometry noise per step at ``rate_hz`` plus the bias the filter must allow for."""

    rate_hz: float = 100.0
    xy_std_min_m: float = 1e-4
    xy_std_per_m: float = 0.02
    yaw_std_min_rad: float = 1e-5
    yaw_std_per_rad: float = 0.02
    yaw_std_per_m: float = 0.002
    scale_error_std: float = SCALE_FLOOR
    gyro_bias_std_rad_s: float = GYRO_BIAS_FLOOR
    scale_walk_per_sqrt_s: float = 1e-3
    gyro_bias_walk_rad_s_per_sqrt_s: float = 1e-3
    scale_error_abs: float = 0.005
    gyro_bias_abs_rad_s: float = 0.002
    bias_horizon_s: float = 30.0


@dataclass
class MeasurementNoise:
    """Range-bearing cone observation noise."""

    range_std_m: float = 0.15
    bearing_std_deg: float = 0.2


@dataclass
class AssociationSettings:
    """Association gates shared by the model's consumers."""

    ekf_ic_quantile: float = 0.99
    mrpt_ic_quantile: float = 0.999999


@dataclass
class NoiseModel:
    """Odometry, measurement and association settings for every SLAM variant."""

    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    measurement: MeasurementNoise = field(default_factory=MeasurementNoise)
    association: AssociationSettings = field(default_factory=AssociationSettings)
    source: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Plain dict of Python numbers (the YAML's content)."""
        # json.loads is typed Any; the round trip of asdict's dict is a dict again
        return cast(dict[str, Any], json.loads(json.dumps(asdict(self), default=float)))

    def save(self, path: Path) -> None:
        """Write the model as YAML."""
        head = '# fsai SLAM noise model (keys and units: fsai_tools/pipelines/slam/noise.py)\n'
        path.write_text(head + yaml.safe_dump(self.to_json(), sort_keys=False))

    @classmethod
    def load(cls, path: Path) -> NoiseModel:
        """Read a model written by ``save`` (unknown keys and bad values are refused)."""
        try:
            raw = yaml.safe_load(Path(path).read_text())
        except FileNotFoundError:
            raise NoiseModelError(f'{path}: no such noise model file') from None
        except yaml.YAMLError as err:
            raise NoiseModelError(f'{path}: not YAML ({str(err).splitlines()[0]})') from None
        if not isinstance(raw, dict):
            raise NoiseModelError(f'{path}: a noise model is a mapping with odometry, '
                                  'measurement and association sections')
        parts: dict[str, Any] = {}
        for name, typ in (('odometry', OdometryNoise), ('measurement', MeasurementNoise),
                          ('association', AssociationSettings)):
            sec = raw.get(name, {}) or {}
            known = {f.name for f in fields(typ)}
            if not isinstance(sec, dict) or set(sec) - known:
                bad = sorted(set(sec) - known) if isinstance(sec, dict) else [name]
                raise NoiseModelError(f'{path}: unknown key {name}.{bad[0]}; keys: '
                                      f'{", ".join(sorted(known))}')
            parts[name] = typ(**{k: _number(path, f'{name}.{k}', v) for k, v in sec.items()})
        q = parts['association']
        for k in ('ekf_ic_quantile', 'mrpt_ic_quantile'):
            if not 0 < getattr(q, k) < 1:
                raise NoiseModelError(f'{path}: association.{k} must lie between 0 and 1')
        if parts['odometry'].rate_hz <= 0:
            raise NoiseModelError(f'{path}: odometry.rate_hz must be above 0')
        return cls(**parts, source=dict(raw.get('source') or {}, loaded_from=str(path)))


def _number(path: Path, key: str, v: object) -> float:
    """A finite number >= 0. YAML 1.1 reads ``1e-4`` (no dot) as a string: that is taken too."""
    if isinstance(v, str):
        try:
            v = float(v)
        except ValueError:
            pass
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
        raise NoiseModelError(f'{path}: {key} = {v!r}: must be a finite number >= 0')
    return float(v)


@dataclass
class OdometryFit:
    """What the fit measured (the bias values stay here, for the report only)."""

    noise: OdometryNoise
    measured_scale_error: float
    measured_gyro_bias_rad_s: float
    steps: int
    seconds: float


def fit_odometry(odo_t: np.ndarray, odo: np.ndarray, true_at_odo: np.ndarray,
                 base: OdometryNoise | None = None) -> OdometryFit:
    """Noise magnitudes of odometry against true poses sampled at the odometry stamps.

    Scale error from travelled distance, gyro bias from the heading drift rate; then, with
    both removed, per-step residuals regressed (non-negative least squares on E|r| =
    sqrt(2/pi) sigma) on [1, |dxy|] for each robot axis (the larger taken) and on
    [1, |dyaw|, |dxy|] for yaw.
    """
    base = base or OdometryNoise()
    ok = np.isfinite(true_at_odo).all(axis=1)
    t, o, g = np.asarray(odo_t)[ok], np.asarray(odo)[ok], np.asarray(true_at_odo)[ok]
    if len(t) < 20:
        raise NoiseModelError(f'only {len(t)} odometry samples with a true pose: too few to fit '
                              'the noise model (at least 20)')
    do, dg = se2_between(o[:-1], o[1:]), se2_between(g[:-1], g[1:])
    dt = np.diff(t) / 1e9
    dist_o = np.hypot(do[:, 0], do[:, 1])
    dist_g = np.hypot(dg[:, 0], dg[:, 1])
    travelled = float(dist_g.sum())
    scale = float(dist_o.sum() / travelled - 1.0) if travelled > 1.0 else 0.0
    bias = float(np.sum(wrap_angle(do[:, 2] - dg[:, 2])) / max(float(dt.sum()), 1e-9))
    r_xy = do[:, :2] / (1.0 + scale) - dg[:, :2]
    r_yaw = wrap_angle(do[:, 2] - bias * dt - dg[:, 2])
    k = math.sqrt(math.pi / 2)
    a_xy = np.stack([np.ones(len(dist_g)), dist_g], axis=1)
    # the model is isotropic: the noisier axis (along the track, for wheel odometry) sets it
    c_fwd, _ = nnls(a_xy, np.abs(r_xy[:, 0]) * k)
    c_lat, _ = nnls(a_xy, np.abs(r_xy[:, 1]) * k)
    c_xy = np.maximum(c_fwd, c_lat)
    a_yaw = np.stack([np.ones(len(dist_g)), np.abs(dg[:, 2]), dist_g], axis=1)
    c_yaw, _ = nnls(a_yaw, np.abs(r_yaw) * k)
    rate = float(1.0 / np.median(dt)) if len(dt) else base.rate_hz
    noise = OdometryNoise(
        rate_hz=round(rate, 3), xy_std_min_m=float(c_xy[0]), xy_std_per_m=float(c_xy[1]),
        yaw_std_min_rad=float(c_yaw[0]), yaw_std_per_rad=float(c_yaw[1]),
        yaw_std_per_m=float(c_yaw[2]),
        scale_error_std=max(ALLOWANCE_FACTOR * abs(scale), SCALE_FLOOR),
        gyro_bias_std_rad_s=max(ALLOWANCE_FACTOR * abs(bias), GYRO_BIAS_FLOOR),
        scale_walk_per_sqrt_s=base.scale_walk_per_sqrt_s,
        gyro_bias_walk_rad_s_per_sqrt_s=base.gyro_bias_walk_rad_s_per_sqrt_s,
        scale_error_abs=abs(scale), gyro_bias_abs_rad_s=abs(bias),
        bias_horizon_s=base.bias_horizon_s)
    return OdometryFit(noise, scale, bias, len(dt), float(dt.sum()))


def fit_measurement(z: np.ndarray, z_true: np.ndarray) -> MeasurementNoise:
    """Range and bearing sigmas of observations against their true values.

    Robust (1.4826 x the median absolute error) and about zero, not about the median: a
    tier's constant offset (a centroid short of the cone's centre) is error the filter
    must allow for. Floors 3 cm and 0.1 deg.
    """
    ok = np.isfinite(z).all(axis=1) & np.isfinite(z_true).all(axis=1)
    if ok.sum() < 20:
        raise NoiseModelError(f'only {int(ok.sum())} observations of known cones: too few to '
                              'fit the measurement noise (at least 20)')
    dr = z[ok, 0] - z_true[ok, 0]
    db = wrap_angle(z[ok, 1] - z_true[ok, 1])
    mad = 1.4826
    sr = mad * float(np.median(np.abs(dr)))
    sb = mad * float(np.median(np.abs(db)))
    return MeasurementNoise(range_std_m=max(sr, 0.03), bearing_std_deg=max(math.degrees(sb), 0.1))


def at_rate(noise: OdometryNoise, hz: float) -> OdometryNoise:
    """The same noise as per-step terms at another odometry rate (white noise in quadrature)."""
    n = noise.rate_hz / hz            # model steps per step at hz
    rn = math.sqrt(n)
    return replace(noise, rate_hz=hz, xy_std_min_m=noise.xy_std_min_m * rn,
                   xy_std_per_m=noise.xy_std_per_m / rn, yaw_std_min_rad=noise.yaw_std_min_rad * rn,
                   yaw_std_per_rad=noise.yaw_std_per_rad / rn,
                   yaw_std_per_m=noise.yaw_std_per_m / rn)


@dataclass
class MrptOdometryModel:
    """kf-slam's Gaussian odometry model (CActionRobotMovement2D), per action."""

    a1: float          # sigma_xy per metre
    a2: float          # sigma_xy per radian
    a3: float          # sigma_phi per metre (rad)
    a4: float          # sigma_phi per radian
    min_std_xy: float  # m
    min_std_phi: float  # rad


def white_bias(noise: OdometryNoise, hz: float) -> tuple[float, float]:
    """What a filter without bias states adds per step at ``hz``: (xy per metre, yaw min rad).

    A bias is an error that does not average out: over the horizon H it grows as
    |s| x distance and |b| x H, while white noise grows as sqrt(steps). The white noise with
    the same growth over H = ``bias_horizon_s`` is |s| sqrt(H hz) per metre and
    |b| sqrt(H / hz) per step. H = 30 s was chosen by measurement at the default cone noise
    (range 0.15 m, bearing 0.2 deg), 60 s runs, default odometry: mrpt-jcbb's ATE for
    H = 10, 30, 100 s was 0.126, 0.117, 0.215 m on small_track seed 1, 0.580, 0.310,
    0.260 m on random:202 seed 1 and 0.564, 0.308, 0.217 m on FSDS_Training seed 1 (with
    kf-slam's kfEKFNaive update; the benchmark's horizon study repeats the first and third
    with the current one: 0.123, 0.116, 0.215 and 0.543, 0.266, 0.169 m). (At the earlier
    1 deg bearing noise 10 s was best: the noisier the cones, the more the odometry must be
    trusted.)
    """
    h = noise.bias_horizon_s
    return noise.scale_error_abs * math.sqrt(h * hz), noise.gyro_bias_abs_rad_s * math.sqrt(h / hz)


def mrpt_odometry(noise: OdometryNoise, action_hz: float) -> MrptOdometryModel:
    """The model's odometry noise as kf-slam's per-action Gaussian model.

    n = rate_hz / action_hz odometry steps make one action. White noise adds in quadrature:
    the per-metre terms become term / sqrt(n) (the n steps share the action's distance) and
    the minimums min * sqrt(n) (for the EKF's 100 Hz defaults and 10 Hz frames:
    a1 = a4 = 0.02/sqrt(10), a3 = 0.002/sqrt(10), minimums x sqrt(10)). kf-slam has no
    bias states, so the bias magnitude enters as noise (``white_bias``): added to a1 and
    to min_std_phi.
    """
    w = at_rate(noise, action_hz)
    xy, yaw = white_bias(noise, action_hz)
    return MrptOdometryModel(a1=w.xy_std_per_m + xy, a2=0.0, a3=w.yaw_std_per_m,
                             a4=w.yaw_std_per_rad, min_std_xy=w.xy_std_min_m,
                             min_std_phi=w.yaw_std_min_rad + yaw)
