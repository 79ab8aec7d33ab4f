"""``reference.md`` / ``reference.json`` and the bird's-eye figure of ``fsai reference``,
and the reference's own scores where the parent has a surveyed map or true poses."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.datasets.dataset import Dataset
from fsai_tools.geometry import box_iou, interpolate_poses, wrap_angle
from fsai_tools.metrics import mapping, trajectory

LABEL_RANGE_M = 20.0          # labels scored within this camera range
LABEL_MATCH_M = 0.5           # a reference label this close to a true one is that cone
FIGURE_SIGMA_SCALE = 20.0     # the figure's ellipses are this many sigmas (sigmas are cm)


def _num(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), 5)


def score(ds: Dataset, t_ns: np.ndarray, poses: np.ndarray, pose_cov: np.ndarray,
          cones: pd.DataFrame, labels: pd.DataFrame, sightings: list[np.ndarray] | None = None
          ) -> dict[str, Any] | None:
    """The reference against the parent's truth (map, poses, labels), or None without one."""
    odo = ds.odometry
    tr = odo[odo['source'] == 'truth'].sort_values('t_ns') if len(odo) else odo
    true_map = ds.map()
    if not len(tr) and true_map is None:
        return None
    out: dict[str, Any] = {'truth': 'the parent dataset (' + ', '.join(
        ds.meta.get('truth', []) or ['map and poses']) + ')'}
    g = None
    if len(tr):
        g = interpolate_poses(t_ns, tr['t_ns'].to_numpy(), *tr[['x', 'y', 'yaw']].to_numpy(float).T)
        ok = np.isfinite(g).all(axis=1)
        err = poses[ok] - g[ok]
        err[:, 2] = wrap_angle(err[:, 2])
        ok_n = ok.copy()
        ok_n[0] = False
        e_n = poses[ok_n] - g[ok_n]
        e_n[:, 2] = wrap_angle(e_n[:, 2])
        out['trajectory'] = {
            'ate_rmse_m': _num(trajectory.stats(trajectory.ape(g[ok, :2], poses[ok, :2]))['rmse']),
            'yaw_rmse_deg': _num(math.degrees(float(np.sqrt(np.mean(err[:, 2] ** 2))))),
            'nees_in_bounds_share': _num(trajectory.nees_in_bounds_share(e_n, pose_cov[ok_n]))
            if ok_n.any() else None,
            'poses_scored': int(ok.sum())}
    if true_map is not None and len(true_map):
        out['map'] = _score_map(true_map, cones, t_ns, g, sightings)
    if len(ds.labels) and len(labels) and ds.rig is not None and ds.rig.left is not None:
        out['labels'] = _score_labels(ds, labels)
    return out


def _score_map(true_map: pd.DataFrame, cones: pd.DataFrame, t_ns: np.ndarray,
               g: np.ndarray | None, sightings: list[np.ndarray] | None) -> dict[str, Any]:
    from fsai_tools.geometry import se2_apply

    true_xy = true_map[['x', 'y']].to_numpy(float)
    est = cones[['x', 'y']].to_numpy(float)
    a = mapping.assign(est, true_xy)
    # how often the LiDAR saw each true cone: sweeps with a sighting within 0.3 m of it,
    # placed with the true pose
    seen = np.zeros(len(true_xy), int)
    if g is not None and sightings is not None:
        from scipy.spatial import cKDTree

        tree = cKDTree(true_xy)
        for i, xy in enumerate(sightings):
            if len(xy) and np.isfinite(g[i]).all():
                d, j = tree.query(se2_apply(g[i], xy))
                seen[np.unique(j[d < 0.3])] += 1
    rel = seen >= 3 if g is not None and sightings is not None else np.ones(len(true_xy), bool)
    inv = {t: e for e, t in a.items()}
    err = np.array([np.linalg.norm(est[inv[t]] - true_xy[t]) for t in np.nonzero(rel)[0]
                    if t in inv])
    found = sum(1 for t in np.nonzero(rel)[0] if t in inv)
    cls = list(cones['class'])
    tcls = list(true_map['cls'])
    right = [cls[e] == tcls[t] for e, t in a.items()]
    return {'true_cones': len(true_xy), 'seen_3_times': int(rel.sum()),
            'found': found, 'found_share': _num(found / max(int(rel.sum()), 1)),
            'error_median_m': _num(float(np.median(err))) if len(err) else None,
            'error_p95_m': _num(float(np.percentile(err, 95))) if len(err) else None,
            'spurious': len(est) - len(a), 'spurious_share': _num((len(est) - len(a))
                                                                  / max(len(est), 1)),
            'colour_accuracy': _num(float(np.mean(right))) if right else None}


def _score_labels(ds: Dataset, labels: pd.DataFrame) -> dict[str, Any]:
    rig = ds.rig
    assert rig is not None and rig.left is not None
    cam = rig.left.T_base_cam[:2, 3]
    tl = ds.labels[ds.labels[['x1', 'pos_x']].notna().all(axis=1)]
    t_r = np.hypot(tl['pos_x'].to_numpy(float) - cam[0], tl['pos_y'].to_numpy(float) - cam[1])
    r_r = np.hypot(labels['pos_x'].to_numpy(float) - cam[0],
                   labels['pos_y'].to_numpy(float) - cam[1])
    want = (t_r <= LABEL_RANGE_M) & ~tl['knocked_over'].to_numpy(bool) & (
        tl['occluded'].fillna(0.0).to_numpy(float) < 0.5)
    box_cols = ['x1', 'y1', 'x2', 'y2']
    t_pos, t_box = tl[['pos_x', 'pos_y']].to_numpy(float), tl[box_cols].to_numpy(float)
    r_pos, r_box = labels[['pos_x', 'pos_y']].to_numpy(float), labels[box_cols].to_numpy(float)
    r_proj = (labels['box_source'] == 'projected').to_numpy() if 'box_source' in labels \
        else np.ones(len(labels), bool)
    t_rows = pd.Series(np.arange(len(tl))).groupby(tl['frame'].to_numpy()).apply(np.asarray)
    r_rows = pd.Series(np.arange(len(labels))).groupby(labels['frame'].to_numpy()).apply(
        np.asarray)
    present, false, ref_n = 0, 0, 0
    ious: list[float] = []
    iou_proj: list[float] = []
    for f, ti in t_rows.items():
        ri = r_rows.get(f)
        if ri is None:
            continue
        m = mapping.assign(t_pos[ti], r_pos[ri], LABEL_MATCH_M).items()
        wi = want[ti]
        for i, j in m:
            if not wi[i]:
                continue
            present += 1
            iou = float(box_iou(t_box[ti[i]], r_box[ri[j]])[0, 0])
            ious.append(iou)
            if r_proj[ri[j]]:
                iou_proj.append(iou)
        near = r_r[ri] <= LABEL_RANGE_M
        matched = {j for _, j in m}
        ref_n += int(near.sum())
        false += int(sum(1 for j in np.nonzero(near)[0] if j not in matched))
    for f, ri in r_rows.items():
        if f not in t_rows.index:
            near = int((r_r[ri] <= LABEL_RANGE_M).sum())
            ref_n += near
            false += near
    n_want = int(want.sum())
    return {'true_labels_scored': n_want, 'present': present,
            'present_share': _num(present / max(n_want, 1)),
            'box_iou_median': _num(float(np.median(ious))) if ious else None,
            'box_iou_median_projected': _num(float(np.median(iou_proj))) if iou_proj else None,
            'reference_labels_within_range': ref_n, 'false': false,
            'false_share': _num(false / max(ref_n, 1)),
            'range_m': LABEL_RANGE_M, 'rule': 'true labels upright, < 50 % occluded, within '
            f'{LABEL_RANGE_M:.0f} m; matched by vehicle-frame position within {LABEL_MATCH_M} m'}


def _fmt(v: Any, unit: str = '', pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return 'n/a'
    if pct:
        return f'{100 * v:.1f} %'
    return f'{v:.4g}{unit}'


def markdown(s: dict[str, Any]) -> str:
    """reference.md."""
    a, m, t, r = s['association'], s['map'], s['trajectory'], s['residuals_m']
    c = s['colour']
    lines = ['# Reference from the car\'s own sensors', '',
             f'Dataset `{s["dataset"]}`: {s["sweeps"]} sweeps over {s["duration_s"]:.1f} s, '
             f'{s["sightings"]} LiDAR cone sightings ({s["sightings_in_map"]} in the map).', '',
             '| | value |', '|---|---|',
             f'| cones in the map | {m["cones"]} |',
             f'| sightings per cone (median, p95) | {_fmt(m["sightings_per_cone"]["median"])}, '
             f'{_fmt(m["sightings_per_cone"]["p95"])} |',
             f'| dropped (seen < {s["options"]["min_sightings"]} times) | '
             f'{a["dropped_landmarks_below_min_sightings"]} |',
             f'| loop closures (cones seen again after 10 s unseen) | {a["loop_closures"]} |',
             f'| association rounds, sightings changed per round | {a["rounds"]}, '
             f'{a["changed_per_round"]} (converged: {a["converged"]}) |',
             f'| residual position (median, p95) | {_fmt(r["position"]["median"], " m")}, '
             f'{_fmt(r["position"]["p95"], " m")} |',
             f'| residual range / tangential (median) | {_fmt(r["range"]["median"], " m")} / '
             f'{_fmt(r["tangential"]["median"], " m")} |',
             f'| map sigma (median, p95) | {_fmt(m["sigma_median_m"], " m")}, '
             f'{_fmt(m["sigma_p95_m"], " m")} |',
             f'| pose sigma (median, p95) | {_fmt(t["sigma_median_m"], " m")}, '
             f'{_fmt(t["sigma_p95_m"], " m")} |',
             f'| colour: cones voted, unknown, with disagreeing votes | '
             f'{c.get("cones_voted", 0)}, {c.get("cones_unknown", m["cones"])}, '
             f'{c.get("cones_with_disagreeing_votes", 0)} |',
             f'| labels (detector box / projected model) | {s["labels"]["rows"]} '
             f'({c.get("labels_detector_box", 0)} / {c.get("labels_projected_box", 0)}) |',
             '', 'Time (s): ' + ', '.join(f'{k} {v:.2f}' for k, v in s['timing_s'].items()), '']
    sc = s.get('scores')
    if sc:
        lines += ['## Against the parent\'s truth', '', f'Truth: {sc["truth"]}.', '']
        if 'map' in sc:
            mm = sc['map']
            lines += [f'- map: {mm["found"]} of {mm["seen_3_times"]} cones the LiDAR saw at least '
                      f'3 times found ({_fmt(mm["found_share"], pct=True)}); error median '
                      f'{_fmt(mm["error_median_m"], " m")}, p95 {_fmt(mm["error_p95_m"], " m")}; '
                      f'spurious {mm["spurious"]} ({_fmt(mm["spurious_share"], pct=True)}); '
                      f'colour accuracy {_fmt(mm["colour_accuracy"])}']
        if 'trajectory' in sc:
            tt = sc['trajectory']
            lines += [f'- trajectory: ATE {_fmt(tt["ate_rmse_m"], " m")}, yaw RMSE '
                      f'{_fmt(tt["yaw_rmse_deg"], " deg")}, pose NEES in its 95 % bounds on '
                      f'{_fmt(tt["nees_in_bounds_share"], pct=True)} of {tt["poses_scored"]} poses']
        if 'labels' in sc:
            ll = sc['labels']
            lines += [f'- labels: {_fmt(ll["present_share"], pct=True)} of '
                      f'{ll["true_labels_scored"]} true labels present, median box IoU '
                      f'{_fmt(ll["box_iou_median"])}; '
                      f'false {_fmt(ll["false_share"], pct=True)} ({ll["rule"]})']
        lines += ['']
    lines += ['![map and trajectory](reference.png)', '',
              f'Ellipses: {FIGURE_SIGMA_SCALE:.0f} sigma (the sigmas are centimetres).', '']
    return '\n'.join(lines)


def write_report(tmp: Path, summary: dict[str, Any], t_ns: np.ndarray, poses: np.ndarray,
                 pose_cov: np.ndarray, cones: pd.DataFrame, ds: Dataset) -> None:
    """reference.json, reference.md and reference.png into the dataset being written."""
    (tmp / 'reference.json').write_text(json.dumps(summary, indent=2, default=_default))
    (tmp / 'reference.md').write_text(markdown(summary))
    figure(tmp / 'reference.png', poses, pose_cov, cones, ds.map())


def _default(v: object) -> object:
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def figure(path: Path, poses: np.ndarray, pose_cov: np.ndarray, cones: pd.DataFrame,
           true_map: pd.DataFrame | None) -> None:
    """Bird's-eye view: the map with sigma ellipses, the trajectory with pose ellipses."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    from fsai_tools.report import CLASS_COLOURS as colours

    fig, ax = plt.subplots(figsize=(8, 8))
    if true_map is not None and len(true_map):
        ax.scatter(true_map['x'], true_map['y'], s=30, facecolors='none', edgecolors='k',
                   linewidths=0.5, label='parent map.csv')
    ax.plot(poses[:, 0], poses[:, 1], 'k-', lw=0.8, label='reference trajectory')
    for row in cones.itertuples():
        cov = np.array([[row.cov_xx, row.cov_xy], [row.cov_xy, row.cov_yy]])
        _ellipse(ax, Ellipse, (row.x, row.y), cov, colours.get(row._2, 'grey'))
    for i in range(0, len(poses), max(1, len(poses) // 60)):
        _ellipse(ax, Ellipse, poses[i, :2], pose_cov[i, :2, :2], 'purple')
    ax.scatter(cones['x'], cones['y'], s=8, c=[colours.get(c, 'grey') for c in cones['class']],
               label='reference cones')
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.set_title(f'reference map and trajectory ({FIGURE_SIGMA_SCALE:.0f} sigma ellipses)')
    ax.legend(loc='best', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ellipse(ax: Any, cls: Any, xy: Any, cov: np.ndarray, colour: str) -> None:
    if not np.isfinite(cov).all():
        return
    vals, vecs = np.linalg.eigh(cov)
    vals = np.maximum(vals, 0.0)
    ang = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
    w, h = 2 * FIGURE_SIGMA_SCALE * np.sqrt(vals[::-1])
    ax.add_patch(cls(xy, w, h, angle=ang, fill=False, color=colour, lw=0.6))


def reference_truth(meta: dict[str, Any]) -> dict[str, Any] | None:
    """What an evaluation's report says about a derived dataset's truth (None: not one)."""
    ref = meta.get('reference')
    if not isinstance(ref, dict):
        return None
    return {'kind': 'lidar-reference', 'derived_from': meta.get('derived_from'),
            'median_map_sigma_m': ref.get('median_map_sigma_m'),
            'median_pose_sigma_m': ref.get('median_pose_sigma_m'),
            'note': 'the truth is a LiDAR reference (fsai reference), not a survey'}


def truth_line(truth: dict[str, Any] | None) -> str:
    """One Markdown line naming the reference and its median sigmas, or ''."""
    if not truth:
        return ''
    return (f'Truth: a LiDAR reference (fsai reference of `{truth["derived_from"]}`), median map '
            f'σ {_fmt(truth["median_map_sigma_m"], " m")}, median pose σ '
            f'{_fmt(truth["median_pose_sigma_m"], " m")}.')
