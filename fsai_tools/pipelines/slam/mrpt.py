"""MRPT's ``kf-slam`` (Debian package mrpt-apps) run on the toolkit's observations.

The odometry and observations are written as an MRPT rawlog (actions and sensory frames
alternating, every landmark id -1 so kf-slam's own association runs), with an ini for
the 2D filter (assocNN or assocJCBB). Its odometry noise is the shared noise model's, in
kf-slam's per-action Gaussian form (``noise.mrpt_odometry``); sensor noise and the
association threshold come from the same model. kf-slam runs headless; the trajectory comes
from its per-step "Mean pose" lines, the association from ``data_association.log``, and
its own final map from the last ``kf_state_*.3Dscene`` it writes (one CEllipsoid2D per
landmark, named by its state index; see ../shared/reference/slam.md). kf-slam keeps every
unassociated observation as a landmark, so each landmark's sightings are counted too
(``seen``): the confirmed map is the landmarks seen at least twice. Colour is restored from
the classes of the observations associated to each landmark.

Kalman update: ``kfEKFAlaDavison`` (MRPT's EKF that fuses one scalar of an observation at a
time, relinearising after each: equal to ``kfEKFNaive``'s one batch update per frame to first
order) in about a third of the time (benchmarks/slam.py, both on one track, two runs: 2.7x and
3.0x with assocNN, 3.3x and 2.5x with assocJCBB). Results against the previous grid's
kfEKFNaive: at the default odometry bias per-run ATE differences of 1.7 cm (assocJCBB) and
2.7 cm (assocNN) in median, signed median under 3 mm, the same runs past 1 m with assocJCBB;
at doubled bias 4.9 cm in median, and runs that diverge land metres apart.

kf-slam dies with the Python process that started it (Linux: PR_SET_PDEATHSIG), so a killed
eval-slam leaves no kf-slam running.

Limitation (MRPT 2.5.8): its candidate search is a kd-tree over plain (range m, bearing rad)
that stops at the first candidate past 6 chi2inv in that space, so with a low chi-square
threshold the true match can go untested and a duplicate landmark appears; the threshold
0.999999 removes most of it.
"""

from __future__ import annotations

import ctypes
import gzip
import math
import re
import shutil
import signal
import struct
import subprocess
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fsai_tools.geometry import se2_between
from fsai_tools.pipelines.slam.errors import MrptError
from fsai_tools.pipelines.slam.noise import MrptOdometryModel, OdometryNoise, mrpt_odometry
from fsai_tools.pipelines.slam.runner import Frame

KF_SLAM = 'kf-slam'
EPOCH_1601 = 116444736000000000


def kf_slam_path() -> str | None:
    """The kf-slam executable, or None when MRPT is not installed."""
    return shutil.which(KF_SLAM)


def install_hint() -> str:
    """How to get kf-slam."""
    return 'kf-slam not found: install it with "sudo apt-get install mrpt-apps" (Debian/Ubuntu)'


# ---------------------------------------------------------------------- rawlog writer

def _obj(name: str, version: int, payload: bytes) -> bytes:
    raw = name.encode('ascii')
    return struct.pack('<B', 0x80 | len(raw)) + raw + struct.pack('<B', version) + payload + b'\x88'


def _ts(t_ns: int) -> int:
    return int(t_ns // 100) + EPOCH_1601


def _pose2d(x: float, y: float, phi: float) -> bytes:
    return _obj('CPose2D', 1, struct.pack('<3d', x, y, phi))


def _pose3d_identity() -> bytes:
    return _obj('CPose3D', 3, struct.pack('<3d', 0, 0, 0) + struct.pack('<9d', *np.eye(3).ravel()))


OdoNoise = MrptOdometryModel
MRPT_IC_QUANTILE = 0.999999     # data_assoc_IC_chi2_thres (see the module's limitation note)
KF_METHODS = ('kfEKFNaive', 'kfEKFAlaDavison', 'kfIKFFull')   # kfIKF: not implemented in 2.5.8
KF_METHOD = 'kfEKFAlaDavison'   # see the module docstring


def action(delta: np.ndarray, t_ns: int, noise: OdoNoise) -> bytes:
    """A CActionCollection holding one CActionRobotMovement2D (odometry increment)."""
    payload = struct.pack('<I', 0) + _pose2d(*delta) + struct.pack('<I', 0)
    payload += struct.pack('<6f', noise.a1, noise.a2, noise.a3, noise.a4, noise.min_std_xy,
                           noise.min_std_phi)
    payload += struct.pack('<I', 100) + struct.pack('<6f', 0.05, 0.05, 0.05, 0.05, 0.0, 0.0)
    payload += struct.pack('<??Q', False, False, _ts(t_ns))
    mov = _obj('CActionRobotMovement2D', 7, payload)
    return _obj('CActionCollection', 0, struct.pack('<I', 1) + mov)


def sensory_frame(z: np.ndarray, t_ns: int, std_range: float, std_yaw: float,
                  max_range: float) -> bytes:
    """A CSensoryFrame holding one CObservationBearingRange (ids -1)."""
    payload = struct.pack('<4f', 0.0, max_range, math.pi, 0.0) + _pose3d_identity()
    payload += struct.pack('<Q?', _ts(t_ns), False) + struct.pack('<3f', std_range, std_yaw, 0.0)
    payload += struct.pack('<I', len(z))
    for r, b in z:
        payload += struct.pack('<3fi', r, b, 0.0, -1)
    label = b'CONES'
    payload += struct.pack('<I', len(label)) + label
    obs = _obj('CObservationBearingRange', 3, payload)
    return _obj('CSensoryFrame', 2, struct.pack('<I', 1) + obs)


def write_rawlog(path: Path, frames: list[Frame], frame_poses: np.ndarray,
                 noise: OdoNoise | Sequence[OdoNoise], std_range: float, std_yaw: float,
                 max_range: float) -> None:
    """Actions and sensory frames alternating; the action before frame k is the odometry
    increment from frame k-1 (zero before the first). Each action carries its own motion
    model (kf-slam builds the action's covariance from it): one for all, or one per frame."""
    per = [noise] * len(frames) if isinstance(noise, MrptOdometryModel) else list(noise)
    if len(per) != len(frames):
        raise MrptError(f'{len(per)} odometry noise models for {len(frames)} frames')
    with open(path, 'wb') as fh:
        if not len(frames):
            return
        prev = frame_poses[0]
        for f, pose, nz in zip(frames, frame_poses, per):
            fh.write(action(se2_between(prev, pose), f.t_ns, nz))
            fh.write(sensory_frame(f.z, f.t_ns, std_range, std_yaw, max_range))
            prev = pose


def write_ini(path: Path, rawlog: Path, out_dir: Path, method: str, std_range: float,
              std_yaw_deg: float, ic_quantile: float = MRPT_IC_QUANTILE,
              save_every: int = 100000000, kf_method: str = KF_METHOD) -> None:
    """The kf-slam configuration (2D filter; per-step files and scenes every ``save_every``)."""
    if kf_method not in KF_METHODS:
        raise MrptError(f'unknown kf-slam Kalman method {kf_method!r}; one of '
                        f'{", ".join(KF_METHODS)}')
    path.write_text(f"""[MappingApplication]
kf_implementation = CRangeBearingKFSLAM2D
rawlog_file = {rawlog}
rawlog_offset = 0
logOutput_dir = {out_dir}
SAVE_LOG_FREQUENCY = {save_every}
SAVE_DA_LOG = true
SAVE_3D_SCENES = true
SAVE_MAP_REPRESENTATIONS = false
SHOW_3D_LIVE = false
CAMERA_3DSCENE_FOLLOWS_ROBOT = false

[RangeBearingKFSLAM]
std_sensor_range = {std_range}
std_sensor_yaw_deg = {std_yaw_deg}
stds_Q_no_odo = [0.10 0.10 4.0]
quantiles_3D_representation = 3
create_simplemap = false
data_assoc_method = {'assocJCBB' if method == 'jcbb' else 'assocNN'}
data_assoc_metric = metricMaha
data_assoc_IC_metric = metricMaha
data_assoc_IC_chi2_thres = {ic_quantile}
data_assoc_IC_ml_threshold = 0

[RangeBearingKFSLAM_KalmanFilter]
method = {kf_method}
verbosity_level = 1
use_analytic_transition_jacobian = true
use_analytic_observation_jacobian = true
""")


# ---------------------------------------------------------------------- run and parse

N_LANDMARKS = re.compile(r'# of landmarks in the map:\s*(\d+)')
MEAN_POSE = re.compile(r'Mean pose:\s*\(\s*([-\d.eE+]+)\s*,\s*([-\d.eE+]+)\s*,\s*([-\d.eE+]+)\s*deg')


@dataclass
class MrptResult:
    """What kf-slam gave back (poses and map in kf-slam's frame: the first action's pose)."""

    poses: np.ndarray            # (steps, 3) per frame
    landmarks: np.ndarray        # (n, 2) kf-slam's own final map
    landmark_classes: list[str]
    seen: np.ndarray             # (n,) observations associated to each landmark, its first included
    associations: list[dict[str, Any]]
    runtime_s: float
    timed_out: bool
    stdout_tail: str
    map_step: int = -1           # the step of the scene the map was read from


def run_kf_slam(frames: list[Frame], frame_poses: np.ndarray, method: str, std_range: float,
                std_bearing_deg: float, max_range: float,
                noise: OdoNoise | Sequence[OdoNoise] | None = None,
                timeout_s: float = 300.0, workdir: Path | None = None,
                ic_quantile: float = MRPT_IC_QUANTILE, kf_method: str = KF_METHOD) -> MrptResult:
    """Write the rawlog and ini, run kf-slam, read and check its output."""
    exe = kf_slam_path()
    if exe is None:
        raise MrptError(install_hint())
    if noise is None:
        hz = 1e9 / float(np.median(np.diff([f.t_ns for f in frames]))) if len(frames) > 1 else 10.0
        noise = mrpt_odometry(OdometryNoise(), hz)
    tmp_ctx: tempfile.TemporaryDirectory[str] | None = None
    if workdir is None:
        tmp_ctx = tempfile.TemporaryDirectory(prefix='fsai-mrpt-')
        work = Path(tmp_ctx.name)
    else:
        work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    try:
        rawlog, ini, out = work / 'cones.rawlog', work / 'kf-slam.ini', work / 'OUT'
        write_rawlog(rawlog, frames, frame_poses, noise, std_range, math.radians(std_bearing_deg),
                     max_range)
        # scenes at step 0 and at the last step (n - 1) only: the last one holds the final map
        write_ini(ini, rawlog, out, method, std_range, std_bearing_deg, ic_quantile,
                  save_every=max(len(frames) - 1, 1), kf_method=kf_method)
        t0 = time.perf_counter()
        timed_out = False
        try:
            proc = subprocess.run([exe, str(ini), str(rawlog)], cwd=work, capture_output=True,
                                  text=True, stdin=subprocess.DEVNULL, timeout=timeout_s,
                                  env={'PATH': '/usr/bin:/bin', 'HOME': str(work)},
                                  preexec_fn=_die_with_parent)
            stdout, rc = proc.stdout, proc.returncode
        except subprocess.TimeoutExpired as err:
            stdout = err.stdout.decode() if isinstance(err.stdout, bytes) else (err.stdout or '')
            rc, timed_out = 0, True
        runtime = time.perf_counter() - t0
        if rc != 0:
            tail = (stdout + (proc.stderr or ''))[-800:]
            raise MrptError(f'kf-slam exited with {rc}: {tail.strip().splitlines()[-1] if tail.strip() else "no output"}')
        poses = np.array([[float(a), float(b), math.radians(float(c))]
                          for a, b, c in MEAN_POSE.findall(stdout)])
        if len(poses) == 0 and timed_out:
            raise MrptError(f'kf-slam did not finish within {timeout_s:g} s (raise '
                            '--mrpt-timeout; its JCBB is slow on large maps)')
        if len(poses) == 0:
            raise MrptError('kf-slam ran but reported no pose (its output was checked, not '
                            'trusted): the rawlog may hold no action/observation pairs')
        if not timed_out and len(poses) < len(frames) - 1:
            raise MrptError(f'kf-slam processed {len(poses)} of {len(frames)} frames')
        assocs, seen_by_id, cls_by_id = _associations(out / 'data_association.log', frames)
        step, scene = _last_scene(out)
        counts = N_LANDMARKS.findall(stdout)
        if not timed_out and step >= len(poses) - 1 and counts and int(counts[-1]) != len(scene):
            raise MrptError(f'kf-slam reported {counts[-1]} landmarks but its last scene '
                            f'({out.name}/kf_state_{step:05d}.3Dscene) holds {len(scene)}: the '
                            'scene could not be read')
        ids = sorted(scene)
        lms = np.array([scene[i] for i in ids], float).reshape(-1, 2)
        classes = [Counter(cls_by_id[i]).most_common(1)[0][0] if cls_by_id.get(i) else 'unknown'
                   for i in ids]
        seen = np.array([seen_by_id.get(i, 0) for i in ids], int)
        remap = {lid: n for n, lid in enumerate(ids)}
        for a in assocs:
            a['landmark'] = remap.get(a['landmark'], -1)
        return MrptResult(poses, lms, classes, seen, assocs, runtime, timed_out, stdout[-2000:],
                          step)
    finally:
        if tmp_ctx:
            tmp_ctx.cleanup()


def _die_with_parent() -> None:
    """In the child before exec: SIGKILL it when its parent dies (Linux; elsewhere nothing)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)      # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def read_scene_landmarks(path: Path) -> dict[int, tuple[float, float]]:
    """Landmark means of one ``kf_state_*.3Dscene``: {state index: (x, y)} in kf-slam's frame.

    Each landmark is a CEllipsoid2D named by its index; after the class name come a version
    byte, 0xFF, one byte, a uint16 name length, the name, 4 bytes, then x, y as float32. The
    robot's own ellipse has an empty name and is skipped.
    """
    try:
        raw = gzip.decompress(path.read_bytes())
    except (OSError, EOFError) as err:
        raise MrptError(f'{path}: not a gzip-compressed 3Dscene ({err})') from None
    key = b'CEllipsoid2D'
    out: dict[int, tuple[float, float]] = {}
    at = raw.find(key)
    while at >= 0:
        j = at + len(key)
        if j + 5 <= len(raw) and raw[j + 1] == 0xFF:
            (n,) = struct.unpack_from('<H', raw, j + 3)
            name = raw[j + 5:j + 5 + n]
            if name.isdigit() and j + 5 + n + 12 <= len(raw):
                x, y = struct.unpack_from('<2f', raw, j + 5 + n + 4)
                out[int(name)] = (float(x), float(y))
        at = raw.find(key, j)
    return out


def _last_scene(out: Path) -> tuple[int, dict[int, tuple[float, float]]]:
    """The latest scene kf-slam wrote (its step) and its landmarks."""
    scenes = sorted(out.glob('kf_state_*.3Dscene'))
    if not scenes:
        raise MrptError(f'kf-slam wrote no kf_state_*.3Dscene in {out}; cannot read its map')
    last = scenes[-1]
    return int(last.stem.split('_')[-1]), read_scene_landmarks(last)


def _associations(log: Path, frames: list[Frame]
                  ) -> tuple[list[dict[str, Any]], dict[int, int], dict[int, list[str]]]:
    """Per-observation associations, sightings per landmark id and their classes."""
    if not log.is_file():
        raise MrptError(f'kf-slam wrote no {log.name}; cannot score its association')
    by_ts = {f.t_ns / 1e9: k for k, f in enumerate(frames)}   # the log prints unix seconds
    stamps = np.array(sorted(by_ts))
    assocs: list[dict[str, Any]] = []
    seen: dict[int, int] = {}
    cls: dict[int, list[str]] = {}
    for line in log.read_text().splitlines():
        if not line.strip() or line.lstrip().startswith('%'):
            continue
        parts = line.split()
        ts, idx, lid = float(parts[0]), int(parts[1]), int(parts[2])
        f = frames[by_ts[stamps[int(np.argmin(np.abs(stamps - ts)))]]]
        created = lid >= 0 and lid not in seen
        c = str(f.cls[idx]) if idx < len(f.cls) else 'unknown'
        assocs.append({'t_ns': f.t_ns, 'obs': idx, 'landmark': lid, 'created': created,
                       'true_id': int(f.true_id[idx]) if idx < len(f.true_id) else -1, 'cls': c})
        if lid >= 0:
            seen[lid] = seen.get(lid, 0) + 1
            cls.setdefault(lid, []).append(c)
    return assocs, seen, cls
