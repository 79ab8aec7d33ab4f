"""``eval-depth`` on a LiDAR-only dataset: the LiDAR's own cone detection, scored against truth.

No camera, so no boxes: every sweep is deskewed to its frame time, the ground removed and
the rest clustered exactly as the ``lidar`` tier does (:func:`pipelines.depth.lidar.segment`);
each cluster is a detected cone, placed by the mean of its points (``lidar``) or by its axis
fitted with the cone model's radius (``lidar-centroid``; the large cone model when the
cluster stands taller than a small cone). Truth cones (simulator, surveyed map and true
pose, ``--static``) in the sensor's field of view are matched one to one to clusters within
``MATCH_M``. In view means: all around, from ``MIN_VIEW_M`` to the tier's maximum range,
and at a range where some laser passes through the cone's body (above the ground, below
its top, by ``VIEW_MARGIN_M``), from the lasers' elevations as measured in the sweeps and
the sensor's height on the rig (its tilt neglected). Ranges are
measured from the LiDAR's origin in the ground plane (``range_origin: lidar``).
"""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from fsai_tools.cones import SMALL_SIZE
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.evals.common import EvalError, odometry_interpolator, write_atomic
from fsai_tools.evals.depth_rows import DepthRow
from fsai_tools.geometry import transform_points
from fsai_tools.metrics.depth import BINS, by_distance, relative_errors, summarize
from fsai_tools.pipelines.depth.lidar import LidarConfig, deskew, fit_axis, segment
from fsai_tools.pipelines.depth.registry import spec
from fsai_tools.progress import progress_bar

LIDAR_TIERS = ('lidar', 'lidar-centroid')
MATCH_M = 0.75            # a cluster this close to a true cone detects it
MIN_VIEW_M = 1.0          # nearer cones sit under the lowest laser
LARGE_HEIGHT_M = SMALL_SIZE[1] + 0.08
VIEW_MARGIN_M = 0.03
RANGE_ORIGIN = 'lidar'
LIDAR_NAMES = {'lidar': ('LiDAR only', 'LiDAR clusters (no camera)', 'Mean of cluster points'),
               'lidar-centroid': ('LiDAR only', 'LiDAR clusters (no camera)',
                                  'Cluster centre, radius-corrected')}


def frame_clusters(ds: Dataset, frame: int, t_ns: int, pose_at: Any,
                   cfg: LidarConfig | None = None) -> pd.DataFrame:
    """A frame's cone clusters in base_link at the frame time: id, points, height, mean and axis."""
    cfg = cfg or LidarConfig()
    cols = ['cluster', 'n_points', 'height', 'x', 'y', 'cx', 'cy']
    rig = ds.rig
    cloud = ds.load_cloud(frame)
    if rig is None or rig.lidar is None or cloud is None or len(cloud) < 10:
        return pd.DataFrame(columns=cols)
    t_bl = rig.lidar.T_base_lidar
    raw = transform_points(t_bl, np.stack([cloud['x'], cloud['y'], cloud['z']], axis=1)
                           .astype(float))

    def motion(idx: np.ndarray) -> np.ndarray:
        return deskew(cloud[idx], t_bl, t_ns, t_ns, pose_at, base=raw[idx])

    seg = segment(raw, cfg, motion if cfg.deskew and pose_at is not None else None)
    pts, lab = seg.points, seg.labels
    rows = []
    for k in np.unique(lab):
        p = pts[lab == k]
        height = float(p[:, 2].max())
        cls = 'large_orange' if height > LARGE_HEIGHT_M else 'blue'
        mean = p[:, :2].mean(axis=0)
        axis = fit_axis(p, cls, t_bl[:2, 3])
        rows.append({'cluster': int(k), 'n_points': len(p), 'height': height, 'x': mean[0],
                     'y': mean[1], 'cx': axis[0], 'cy': axis[1]})
    return pd.DataFrame(rows, columns=cols)


def laser_elevations(ds: Dataset, frames: list[int]) -> np.ndarray:
    """Each ring's elevation (rad, sensor frame), the median over a few sweeps' points."""
    el: dict[int, list[np.ndarray]] = {}
    for f in frames[:: max(1, len(frames) // 5)][:5]:
        c = ds.load_cloud(int(f))
        r = np.sqrt(c['x'].astype(float) ** 2 + c['y'] ** 2 + c['z'] ** 2)
        ok = r > 1.0
        for ring in np.unique(c['ring'][ok]):
            sel = ok & (c['ring'] == ring)
            el.setdefault(int(ring), []).append(np.arcsin(c['z'][sel] / r[sel]))
    return np.array([float(np.median(np.concatenate(v))) for v in el.values()])


def in_view(true_range: np.ndarray, cls: np.ndarray, elevations: np.ndarray, height: float,
            max_range: float) -> np.ndarray:
    """Whether a laser passes through each cone's body at its horizontal range."""
    from fsai_tools.cones import model_for

    r = np.asarray(true_range, float)
    top = np.array([model_for(c).height for c in cls]) if len(cls) else np.zeros(0)
    z = height + r[:, None] * np.tan(elevations)[None, :]
    hit = ((z > VIEW_MARGIN_M) & (z < top[:, None] - VIEW_MARGIN_M)).any(axis=1)
    return hit & (r >= MIN_VIEW_M) & (r <= max_range)


def match(truth_xy: np.ndarray, cluster_xy: np.ndarray, gate: float = MATCH_M
          ) -> list[tuple[int, int]]:
    """One-to-one (truth, cluster) pairs by least total distance, each within ``gate``."""
    if not len(truth_xy) or not len(cluster_xy):
        return []
    d = np.linalg.norm(truth_xy[:, None, :] - cluster_xy[None, :, :], axis=2)
    ti, ci = linear_sum_assignment(np.where(d <= gate, d, 1e6))
    return [(int(t), int(c)) for t, c in zip(ti, ci) if d[t, c] <= gate]


def _ranges(xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    return np.hypot(xy[:, 0] - origin[0], xy[:, 1] - origin[1])


def run_lidar_eval(opts: Any, ds: Dataset) -> dict[str, Any]:
    """eval-depth on a LiDAR-only dataset (``opts``: :class:`evals.depth.DepthOptions`)."""
    from fsai_tools.evals.depth import DEFAULT_TIERS

    t_start = time.perf_counter()
    tiers = LIDAR_TIERS if tuple(opts.tiers) == tuple(DEFAULT_TIERS) else tuple(opts.tiers)
    other = [t for t in tiers if t not in LIDAR_TIERS]
    if other:
        ds.require_camera(f'tier {other[0]}')
    if ds.rig is None or ds.rig.lidar is None:
        raise EvalError(f'{ds.root}: the rig has no LiDAR (rig.yaml)')
    cfg = LidarConfig()
    lab = ds.labels[ds.labels[['pos_x', 'pos_y']].notna().all(axis=1)].copy()
    if lab.empty:
        raise EvalError(f'{ds.root}: no true cone positions to score the LiDAR against (this '
                        'recording has no truth: ingest it with --map and a true pose, or '
                        '--static); fsai show draws its sweeps')
    origin = ds.rig.lidar.T_base_lidar[:2, 3]
    lab['true_range'] = _ranges(lab[['pos_x', 'pos_y']].to_numpy(float), origin)
    frames = ds.frames[ds.frames['cloud'].fillna('') != ''].set_index('frame')
    elev = laser_elevations(ds, sorted(frames.index))
    height = float(ds.rig.lidar.T_base_lidar[2, 3])
    n_truth = len(lab)
    lab = lab[in_view(lab['true_range'].to_numpy(), lab['cls'].to_numpy(), elev, height,
                      cfg.max_range)]
    frame_ids = sorted(set(lab['frame']) & set(frames.index))
    if opts.max_frames is not None:
        frame_ids = frame_ids[:opts.max_frames]
    lab = lab[lab['frame'].isin(frame_ids)]
    pose_at = odometry_interpolator(ds.odometry)
    rows, false_rows = [], []
    t_clusters = 0.0
    for f in progress_bar(frame_ids, desc='eval-depth', unit='frame', enabled=opts.progress):
        t0 = time.perf_counter()
        cl = frame_clusters(ds, int(f), int(frames.loc[f, 't_ns']), pose_at, cfg)
        t_clusters += time.perf_counter() - t0
        fl = lab[lab['frame'] == f]
        pairs = dict(match(fl[['pos_x', 'pos_y']].to_numpy(float), cl[['x', 'y']].to_numpy(float)))
        for i, r in enumerate(fl.itertuples()):
            c = cl.iloc[pairs[i]] if i in pairs else None
            for tier in tiers:
                kx, ky = ('x', 'y') if tier == 'lidar' else ('cx', 'cy')
                rows.append({'frame': int(f), 'box_id': int(c['cluster']) if c is not None else -1,
                             'label': int(r.label), 'tier': tier,
                             'x': float(c[kx]) if c is not None else np.nan,
                             'y': float(c[ky]) if c is not None else np.nan, 'z': np.nan,
                             'reason': '' if c is not None else
                             f'no LiDAR cluster within {MATCH_M} m', 'via': '',
                             'judged_bad': np.nan, 'lidar_points': int(c['n_points'])
                             if c is not None else 0})
        used = set(pairs.values())
        for j, c in cl.iterrows():
            if j not in used:
                false_rows.append({'frame': int(f), 'range': float(_ranges(
                    np.array([[c['x'], c['y']]]), origin)[0])})
    est = pd.DataFrame(rows)
    result = _score(est, lab, ds, opts, tiers, pd.DataFrame(false_rows, columns=['frame', 'range']),
                    len(frame_ids), t_clusters, origin, elev, height, n_truth)
    result['wall_s'] = round(time.perf_counter() - t_start, 2)
    detection = detection_table(est[est['tier'] == 'lidar'], lab, result.pop('_false'), origin)
    result['lidar_detection'] = detection.to_dict(orient='records')

    def build(tmp: Path) -> None:
        from fsai_tools.report import write_table1

        est.to_parquet(tmp / 'estimates.parquet', index=False)
        write_table1(tmp, result, est)
        detection.to_csv(tmp / 'lidar_detection.csv', index=False)
        plot_detection(est[est['tier'] == 'lidar'], lab, result['false_clusters_per_frame'],
                       tmp / 'lidar_detection.png')

    write_atomic(opts.out, opts.force, build)
    return result


def _score(est: pd.DataFrame, lab: pd.DataFrame, ds: Dataset, opts: Any, tiers: tuple[str, ...],
           false: pd.DataFrame, n_frames: int, t_clusters: float, origin: np.ndarray,
           elev: np.ndarray, height: float, n_truth: int) -> dict[str, Any]:
    truth = lab.set_index('label')
    est['range'] = _ranges(est[['x', 'y']].to_numpy(float), origin)
    est['true_range'] = truth['true_range'].reindex(est['label']).to_numpy()
    est['rel_error'] = relative_errors(est['range'], est['true_range'])
    tx = truth['pos_x'].reindex(est['label']).to_numpy()
    ty = truth['pos_y'].reindex(est['label']).to_numpy()
    b_est = np.degrees(np.arctan2(est['y'] - origin[1], est['x'] - origin[0]))
    b_true = np.degrees(np.arctan2(ty - origin[1], tx - origin[0]))
    est['bearing_error_deg'] = (b_est - b_true + 180) % 360 - 180
    bad = (lab['knocked_over'].to_numpy() | lab['truncated'].to_numpy())
    rows = []
    for name in tiers:
        m = est[est['tier'] == name].set_index('label')['rel_error']
        err = m.reindex(lab['label']).to_numpy(float)
        tr = lab['true_range'].to_numpy()
        paper = LIDAR_NAMES.get(name, spec(name).paper_names)
        fin = est[(est['tier'] == name) & np.isfinite(est['rel_error'])]
        reasons = est[(est['tier'] == name) & (est['reason'] != '')]['reason']
        rows.append(DepthRow(
            name, *paper, summarize(err, opts.seed), by_distance(err, tr, opts.seed),
            summarize(err[~bad], opts.seed), summarize(err[bad], opts.seed),
            reasons.value_counts().to_dict(),
            float(fin['bearing_error_deg'].abs().mean()) if len(fin) else float('nan'),
            float('nan'), float('nan'), round(1000 * t_clusters / max(n_frames, 1), 2),
            range_origin=RANGE_ORIGIN))
    return {'dataset': str(opts.dataset), 'boxes': 'none (LiDAR-only: clusters are the '
            'detections)', 'keypoints': 'none', 'box_noise_px': None, 'keypoint_noise_px': None,
            'curve': 'none needed', 'n_frames': n_frames, 'n_cones': len(lab),
            'detections': {}, 'rows': rows, 'checks': [], 'range_origin': RANGE_ORIGIN,
            'field_of_view': {'min_range_m': MIN_VIEW_M, 'max_range_m': LidarConfig().max_range,
                              'lidar_height_m': round(height, 3), 'laser_elevations_deg':
                              [round(math.degrees(e), 2) for e in sorted(elev)],
                              'truth_cones_out_of_view': n_truth - len(lab)},
            'match_m': MATCH_M,
            'false_clusters': len(false),
            'false_clusters_per_frame': round(len(false) / max(n_frames, 1), 3),
            '_false': false}


def detection_table(est: pd.DataFrame, lab: pd.DataFrame, false: pd.DataFrame,
                    origin: np.ndarray) -> pd.DataFrame:
    """Per range bin: cones in view, detected, false clusters, mean range and bearing error."""
    truth = lab.set_index('label')
    e = est.set_index('label').reindex(lab['label'])
    det = np.isfinite(e['x'].to_numpy())
    rng_true = truth['true_range'].reindex(lab['label']).to_numpy()
    rng_err = np.abs(e['range'].to_numpy() - rng_true)
    brg_err = np.abs(e['bearing_error_deg'].to_numpy())
    out = []
    for lo, hi, name in BINS:
        sel = (rng_true >= lo) & (rng_true < hi)
        fsel = (false['range'] >= lo) & (false['range'] < hi)
        hit = sel & det
        out.append({'range_bin_m': name, 'cones_in_view': int(sel.sum()),
                    'detected': int(hit.sum()),
                    'detection_rate': float(hit.sum() / sel.sum()) if sel.sum() else math.nan,
                    'false_clusters': int(fsel.sum()),
                    'mean_range_error_m': float(rng_err[hit].mean()) if hit.any() else math.nan,
                    'mean_bearing_error_deg': (float(brg_err[hit].mean()) if hit.any()
                                               else math.nan)})
    return pd.DataFrame(out)


def plot_detection(est: pd.DataFrame, lab: pd.DataFrame, false_per_frame: float, path: Path
                   ) -> None:
    """Detection rate against true range (2.5 m bins), with the number of cones per bin."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    e = est.set_index('label').reindex(lab['label'])
    det = np.isfinite(e['x'].to_numpy())
    r = lab['true_range'].to_numpy()
    edges = np.arange(0, LidarConfig().max_range + 2.5, 2.5)
    centres, rate, n = [], [], []
    for lo, hi in itertools.pairwise(edges):
        sel = (r >= lo) & (r < hi)
        if sel.sum():
            centres.append((lo + hi) / 2)
            rate.append(100 * det[sel].mean())
            n.append(int(sel.sum()))
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(centres, rate, marker='o')
    for c, v, k in zip(centres, rate, n):
        ax.annotate(str(k), (c, v), textcoords='offset points', xytext=(0, 6), fontsize=7,
                    ha='center')
    ax.set_ylim(0, 105)
    ax.set_xlabel('true range from the LiDAR (m)')
    ax.set_ylabel('cones detected (%)')
    ax.set_title(f'LiDAR cone detection (numbers: cones in view; {false_per_frame:.2f} false '
                 'clusters a frame)', fontsize=10)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
