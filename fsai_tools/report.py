"""Tables (Markdown, LaTeX booktabs, CSV, JSON) and figures for the evaluations."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.metrics.depth import BINS

FLAT = ['tier', 'pipeline', 'method', 'variant', 'n', 'n_estimated', 'coverage', 'avg_error_pct',
        'avg_error_pct_excl_outliers', 'median_error_pct', 'pct_lt5', 'pct_lt10', 'pct_lt20',
        'pct_lt5_all', 'pct_lt10_all', 'pct_lt20_all']


def _f(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '–'
    return f'{v:.{nd}f}' if isinstance(v, float) else str(v)


def table1_markdown(result: dict[str, Any]) -> str:
    """Table 1 as Markdown, with the by-distance table, checks and notes."""
    rows = result['rows']
    lines = ['# Table 1: relative error in depth estimation', '',
             f'Dataset `{result["dataset"]}`, {result["n_cones"]} labelled cones in '
             f'{result["n_frames"]} frames; boxes: {result["boxes"]}'
             + (f' (box noise σ {result["box_noise_px"]} px, keypoint noise σ '
                f'{result["keypoint_noise_px"]} px)' if result['boxes'] == 'gt' else '') + '.',
             f'Curve: {result["curve"]}.', *_truth_lines(result), '',
             *(['Skipped (the data cannot run them): ' + '; '.join(
                 f'{t} ({w})' for t, w in result['skipped_tiers'].items()) + '.', '']
               if result.get('skipped_tiers') else []),
             '| Pipeline | Method | Variant | Avg. error (%) | excl. outliers | median | < 5 % | '
             '< 10 % | < 20 % | coverage | < 10 % of all |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    derived = _derived(result)
    for r in rows:
        mark = ' †' if r['tier'] in derived else ''
        lines.append(f'| {r["pipeline"]} | {r["method"]} | {r["variant"]}{mark} | '
                     f'{_f(r["avg_error_pct"])} | {_f(r["avg_error_pct_excl_outliers"])} | '
                     f'{_f(r["median_error_pct"])} | {_f(r["pct_lt5"], 1)} | {_f(r["pct_lt10"], 1)} | '
                     f'{_f(r["pct_lt20"], 1)} | {_f(100 * r["coverage"], 1)} % | '
                     f'{_f(r["pct_lt10_all"], 1)} |')
    lines += ['', 'Percentages of cones are of the cones with an estimate; "of all" counts a '
              'missing estimate as a failure. Average error includes outliers (> 20 %).', '',
              '## Average error (%) by true range (m)', '',
              '| tier | ' + ' | '.join(b[2] for b in BINS) + ' |',
              '|---|' + '---|' * len(BINS)]
    for r in rows:
        cells = []
        for _, _, name in BINS:
            b = r['by_distance'][name]
            cells.append(f'{_f(b["avg_error_pct"])} ({b["n_estimated"]}/{b["n"]})')
        lines.append(f'| {r["tier"]} | ' + ' | '.join(cells) + ' |')
    lines += ['', '## Good and bad cones (avg error %, coverage)', '',
              '| tier | good | bad | bearing error (deg, mean abs) | z error (m, mean ± std) | '
              'ms/frame |', '|---|---|---|---|---|---|']
    for r in rows:
        g, b = r['good_cones'], r['bad_cones']
        lines.append(f'| {r["tier"]} | {_f(g["avg_error_pct"])} ({_f(100 * g["coverage"], 0)} %) | '
                     f'{_f(b["avg_error_pct"])} ({_f(100 * b["coverage"], 0)} %) | '
                     f'{_f(r["bearing_error_deg_mean_abs"])} | {_f(r["z_error_m_mean"], 3)} ± '
                     f'{_f(r["z_error_m_std"], 3)} | {_f(r["ms_per_frame"], 1)} |')
    judge = next((r['bad_cone_judgement'] for r in rows if 'bad_cone_judgement' in r), None)
    if judge:
        lines += ['', f'mono-stereo\'s run-time bad-cone judgement against the true flags: '
                  f'precision {_f(judge["precision"], 3)}, recall {_f(judge["recall"], 3)} '
                  f'(tp {judge["tp"]}, fp {judge["fp"]}, fn {judge["fn"]}).']
    if result.get('detections'):
        d = result['detections']
        lines += ['', f'Detections: {d["detections"]}, matched to labels {d["matched"]}, false '
                  f'detections {d["false_detections"]}, missed cones {d["missed_cones"]}. '
                  'False detections given a position, per tier: ' + ', '.join(
                      f'{r["tier"]} {r.get("false_detections_estimated", 0)}' for r in rows) + '.']
    lines += ['', '## Coverage: why estimates are missing', '']
    for r in rows:
        if r['missing_reasons']:
            why = ', '.join(f'{k}: {v}' for k, v in sorted(r['missing_reasons'].items(),
                                                            key=lambda kv: -kv[1]))
            lines.append(f'- {r["tier"]}: {why}')
    lines += ['', '## Checks', '']
    for c in result['checks']:
        mark = 'yes' if c['ok'] else 'NO'
        lines.append(f'- {c["check"]} in {c["bin"]} m: {mark}')
    return '\n'.join(lines) + '\n'


def _truth_lines(result: dict[str, Any]) -> list[str]:
    from fsai_tools.evals.reference_report import truth_line

    if not result.get('truth'):
        return []
    return [truth_line(result['truth']),
            '† reference_derived: scored against a reference made from the same LiDAR, not an '
            'independent measurement.']


def table1_latex(result: dict[str, Any]) -> str:
    """Table 1 in booktabs, laid out like the paper's."""
    out = [r'\begin{table*}[t]', r'\centering', r'\begin{tabular}{lllrrrrr}', r'\toprule',
           r'Pipeline & Method & Variant & Avg.\ error (\%) & $<$5\% & $<$10\% & $<$20\% & '
           r'Coverage (\%) \\', r'\midrule']
    prev = None
    for r in result['rows']:
        pipe = r['pipeline'] if r['pipeline'] != prev else ''
        prev = r['pipeline']
        esc = [str(x).replace('%', r'\%').replace('_', r'\_').replace('^', r'\^{}')
               for x in (pipe, r['method'], r['variant'])]
        if r['tier'] in _derived(result):
            esc[2] += r'$^\dagger$'
        out.append(f'{esc[0]} & {esc[1]} & {esc[2]} & {_f(r["avg_error_pct"])} & '
                   f'{_f(r["pct_lt5"])} & {_f(r["pct_lt10"])} & {_f(r["pct_lt20"])} & '
                   f'{_f(100 * r["coverage"], 1)} \\\\')
    out += [r'\bottomrule', r'\end{tabular}',
            r'\caption{Relative error in depth estimation (' + str(result['n_cones'])
            + r' cones; average with outliers included' + (
                r'; truth: a LiDAR reference, $^\dagger$ reference\_derived: scored against a '
                r'reference made from the same LiDAR' if result.get('truth') else '') + ')}', r'\label{table:1}', r'\end{table*}']
    return '\n'.join(out) + '\n'


def table1_csv(result: dict[str, Any]) -> pd.DataFrame:
    """One row per tier: the flat fields and the average error per distance bin."""
    recs = []
    for r in result['rows']:
        rec = {k: r[k] for k in FLAT}
        lo, hi = r['avg_error_pct_ci95']
        rec['avg_error_pct_ci95_low'], rec['avg_error_pct_ci95_high'] = lo, hi
        for _, _, name in BINS:
            rec[f'avg_error_pct_{name}m'] = r['by_distance'][name]['avg_error_pct']
            rec[f'n_{name}m'] = r['by_distance'][name]['n']
        recs.append(rec)
    return pd.DataFrame(recs)


def depth_figures(out: Path, est: pd.DataFrame) -> None:
    """Relative error against distance per tier, and the error histogram."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    e = est[np.isfinite(est['rel_error'])].copy()
    if e.empty:
        return
    tiers = list(dict.fromkeys(e['tier']))
    fig, ax = plt.subplots(figsize=(9, 5))
    edges = np.arange(0, 42, 2.5)
    for t in tiers:
        s = e[e['tier'] == t]
        centres, med = [], []
        for lo, hi in zip(edges[:-1], edges[1:]):
            v = s[(s['true_range'] >= lo) & (s['true_range'] < hi)]['rel_error']
            if len(v) >= 3:
                centres.append((lo + hi) / 2)
                med.append(100 * v.median())
        ax.plot(centres, med, marker='o', ms=3, label=t)
    ax.set_yscale('log')
    ax.set_xlabel('true range (m)')
    ax.set_ylabel('median relative error (%)')
    ax.grid(alpha=0.3, which='both')
    ax.legend(fontsize=7, ncol=2)
    ax.set_title('depth error against distance')
    fig.tight_layout()
    fig.savefig(out / 'error_vs_distance.png', dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 5))
    bins = np.linspace(0, 40, 41)
    for t in tiers:
        v = 100 * e[e['tier'] == t]['rel_error'].clip(upper=0.399)
        ax.hist(v, bins=bins, histtype='step', label=t, density=True)
    ax.set_xlabel('relative error (%) (clipped at 40)')
    ax.set_ylabel('density')
    ax.legend(fontsize=7, ncol=2)
    ax.set_title('error histogram')
    fig.tight_layout()
    fig.savefig(out / 'error_hist.png', dpi=110)
    plt.close(fig)


def _derived(result: dict[str, Any]) -> set[str]:
    """Tiers scored against a reference made from their own sensor (fsai reference)."""
    return set((result.get('truth') or {}).get('reference_derived_tiers', []))


def write_table1(out: Path, result: dict[str, Any], est: pd.DataFrame) -> None:
    """table1.md/.tex/.csv/.json, summary.json and the figures into out."""
    derived = _derived(result)
    rows = [r.to_json() for r in result['rows']]
    if result.get('truth'):
        rows = [{**r, 'reference_derived': r['tier'] in derived} for r in rows]
    (out / 'table1.json').write_text(json.dumps(rows, indent=2, default=float))
    meta = {k: v for k, v in result.items() if k != 'rows'}
    (out / 'summary.json').write_text(json.dumps(meta, indent=2, default=float))
    (out / 'table1.md').write_text(table1_markdown(result))
    (out / 'table1.tex').write_text(table1_latex(result))
    table1_csv(result).to_csv(out / 'table1.csv', index=False)
    if 'true_range' not in est:
        return
    depth_figures(out, est)


# matplotlib colours of the cone classes in every map figure
CLASS_COLOURS = {'blue': 'tab:blue', 'yellow': 'gold', 'orange': 'tab:orange',
                 'large_orange': 'tab:red', 'unknown': 'grey'}

SLAM_COLUMNS = [('variant', 'variant'), ('ate_rmse_m', 'ATE (m)'), ('ate_rmse_aligned_m', 'ATE aligned'),
                ('rpe_rmse_m', 'RPE 1 m'), ('map_rmse_m', 'map RMSE'), ('n_landmarks', 'landmarks'),
                ('n_true_cones', 'true'), ('n_missed', 'missed'), ('n_duplicates', 'dup.'),
                ('colour_accuracy', 'colour'), ('assoc_precision', 'assoc. P'),
                ('assoc_recall', 'assoc. R'), ('landmarks_confirmed', 'confirmed'),
                ('duplicates_confirmed', 'dup. confirmed'), ('nees_in_bounds_share', 'NEES in 95 %'),
                ('runtime_s', 'runtime (s)'), ('realtime_factor', 'x real time')]


def slam_markdown(result: dict[str, Any]) -> str:
    """The SLAM table as Markdown."""
    lines = ['# SLAM', '', f'Dataset `{result["dataset"]}`, {result["duration_s"]} s; cones: '
             f'{result["cones"]}; measurement latency {result["latency_ms"]} ms, schedule '
             f'{result["schedule"]}.']
    if result.get('truth'):
        from fsai_tools.evals.reference_report import truth_line
        t = result['truth']
        lines.append(truth_line(t) + f' ATE differences smaller than the reference\'s pose σ '
                     f'({t["median_pose_sigma_m"]:.3g} m) cannot be told apart.')
    if result.get('noise'):
        n = result['noise']
        lines.append(f'Observations from the true labels with range σ {n["range_m"]} m, bearing σ '
                     f'{n["bearing_deg"]}°, {100 * n["miss_rate"]:.0f} % missed, '
                     f'{n["false_per_frame"]} false cones per frame, up to {n["max_range_m"]} m.')
    o = result['observations']
    lines += [f'{o["observations"]} observations ({o["false_positives"]} false, {o["missed"]} '
              f'missed, {o["nan_dropped"]} dropped as NaN).', '',
              '| ' + ' | '.join(h for _, h in SLAM_COLUMNS) + ' |',
              '|' + '---|' * len(SLAM_COLUMNS)]
    for r in result['rows']:
        cells = []
        for k, _ in SLAM_COLUMNS:
            v = r.get(k)
            cells.append(_f(v, 3) if isinstance(v, float) else str(v))
        lines.append('| ' + ' | '.join(cells) + ' |')
    for v, why in result.get('skipped_variants', {}).items():
        lines.append(f'\n{v} skipped: {why}')
    lines += ['', 'ATE: translation APE RMSE in the map frame, the filter started at the true first '
              'pose; aligned: after Umeyama SE(2) alignment; RPE over 1 m of the true path; map '
              'RMSE after one-to-one assignment within 1 m (the final map, raw; "confirmed": '
              'landmarks seen at least twice); NEES in 95 %: share of steps whose pose NEES lies '
              'in its two-sided 95 % chi-square(3) bounds.']
    lines += _slam_notes(result)
    return '\n'.join(lines) + '\n'


def _slam_notes(result: dict[str, Any]) -> list[str]:
    """Noise model, scoring window, evo commands and kf-slam's limitation."""
    out = ['', '## Notes', '']
    m = result.get('noise_model')
    if m:
        o, src = m['odometry'], m.get('source', {})
        where = src.get('loaded_from') or src.get('fitted_from', '?')
        out.append(f'- Noise model (noise.yaml) from {where}: odometry σ {o["xy_std_min_m"]:.2g} m '
                   f'+ {o["xy_std_per_m"]:.2g}/m, yaw {o["yaw_std_min_rad"]:.2g} rad per step at '
                   f'{o["rate_hz"]:g} Hz; bias allowance: scale {o["scale_error_std"]:.3g}, gyro '
                   f'{o["gyro_bias_std_rad_s"]:.3g} rad/s; EKF '
                   f'{"with" if result.get("bias_states", True) else "without"} bias states.')
    if result.get('scored_from_s'):
        out.append(f'- The first {result["scored_from_s"]} s (20 %) fitted the noise model and '
                   'are not scored (trajectory, association, NEES); the map is the final one.')
    v = next((r['variant'] for r in result['rows'] if r['variant'].startswith('ekf-jcbb')),
             result['rows'][0]['variant'] if result['rows'] else 'ekf-jcbb')
    out.append(f'- evo reproduces ATE and RPE from this folder\'s TUM files (they hold the scored '
               f'poses): `evo_ape tum truth.tum {v}.tum` (ATE), `evo_ape tum truth.tum {v}.tum -a` '
               f'(aligned), `evo_rpe tum truth.tum {v}.tum --delta 1 --delta_unit m '
               '--pairs_from_reference` (RPE).')
    if any(r['variant'].startswith('mrpt-') for r in result['rows']):
        out.append('- kf-slam (MRPT 2.5.8) limitation: its association candidates come from a '
                   'kd-tree over plain (range m, bearing rad) that stops at the first candidate '
                   'past 6·chi2inv in that space, so with a low chi-square threshold the true '
                   'match can go untested and a duplicate landmark appears; eval-slam sets '
                   'data_assoc_IC_chi2_thres 0.999999. kf-slam confirms nothing: every '
                   'unassociated observation becomes a landmark, hence the confirmed map.')
    return out


def slam_figures(out: Path, runs: dict[str, Any], truth_t: np.ndarray, truth: np.ndarray,
                 cone_map: pd.DataFrame) -> None:
    """Trajectories over the true map with landmark ellipses, error over time, map error
    against cones observed (``runs``: variant name -> its SlamResult)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    from fsai_tools.geometry import interpolate_poses
    from fsai_tools.metrics.mapping import map_scores

    fig, ax = plt.subplots(figsize=(8, 8))
    colours = CLASS_COLOURS
    for c, g in cone_map.groupby('cls'):
        ax.scatter(g['x'], g['y'], s=25, c=colours.get(c, 'grey'), edgecolors='k', lw=0.3,
                   zorder=2)
    ax.plot(truth[:, 0], truth[:, 1], 'k-', lw=1.2, label='truth')
    for name, r in runs.items():
        ax.plot(r.poses[:, 0], r.poses[:, 1], lw=0.9, label=name)
        if r.landmark_cov is not None and name == 'ekf-jcbb':
            for (x, y), cov in zip(r.landmarks, r.landmark_cov):
                w, v = np.linalg.eigh(cov)
                ang = np.degrees(np.arctan2(v[1, 1], v[0, 1]))
                ax.add_patch(Ellipse((x, y), 2 * 2.45 * np.sqrt(max(w[1], 0)),
                                     2 * 2.45 * np.sqrt(max(w[0], 0)), angle=ang, fill=False,
                                     color='tab:purple', lw=0.6))
            ax.scatter(r.landmarks[:, 0], r.landmarks[:, 1], marker='+', c='tab:purple', s=18,
                       label='ekf-jcbb map (95 % ellipses)')
    ax.set_aspect('equal')
    ax.legend(fontsize=7)
    ax.set_title('trajectories over the true map')
    fig.tight_layout()
    fig.savefig(out / 'trajectories.png', dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(9, 4))
    for name, r in runs.items():
        ref = interpolate_poses(r.t_ns, truth_t, *truth.T)
        err = np.hypot(*(r.poses[:, :2] - ref[:, :2]).T)
        ax.plot((r.t_ns - truth_t[0]) / 1e9, err, lw=0.8, label=name)
    ax.set_xlabel('time (s)')
    ax.set_ylabel('position error (m)')
    ax.legend(fontsize=7)
    ax.set_title('error over time')
    fig.tight_layout()
    fig.savefig(out / 'error_over_time.png', dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 4))
    true_xy = cone_map[['x', 'y']].to_numpy(float)
    for name, r in runs.items():
        run = r.run
        if run is None or not run.map_over_time:
            continue
        steps = run.map_over_time[9::10]   # every 10th measurement update
        n_obs = [len(m) for _, m in steps]
        err = [map_scores(m, ['unknown'] * len(m), true_xy, ['unknown'] * len(true_xy))['map_rmse_m']
               for _, m in steps]
        ax.plot(n_obs, err, marker='.', lw=0.8, label=name)
    ax.set_xlabel('landmarks in the map')
    ax.set_ylabel('map RMSE (m)')
    ax.legend(fontsize=7)
    ax.set_title('map error against cones observed')
    fig.tight_layout()
    fig.savefig(out / 'map_error_vs_cones.png', dpi=110)
    plt.close(fig)


def side_by_side_markdown(gt: dict[str, Any], learned: dict[str, Any]) -> str:
    """Table 1 for ground-truth boxes and keypoints next to the learned pipeline's."""
    by = {r['tier']: r for r in learned['rows']}
    d = learned.get('detections') or {}
    lines = ['# Table 1: ground truth against the learned pipeline', '',
             f'Ground truth: labelled boxes and keypoints with {gt.get("box_noise_px")} px noise. '
             f'Learned: YOLOv5 boxes ({d.get("detections", "?")} detections, '
             f'{d.get("false_detections", "?")} false, {d.get("missed_cones", "?")} cones missed) '
             f'and RekTNet keypoints. Same {gt["n_cones"]} cones; a missed cone counts against '
             'coverage.', '',
             '| tier | GT avg err % | GT < 10 % (all cones) | GT coverage | learned avg err % | '
             'learned < 10 % (all cones) | learned coverage |', '|---|---|---|---|---|---|---|']
    for r in gt['rows']:
        q = by.get(r['tier'])
        if q is None:
            continue
        lines.append(f'| {r["tier"]} | {_f(r["avg_error_pct"])} | {_f(r["pct_lt10_all"], 1)} | '
                     f'{_f(100 * r["coverage"], 1)} % | {_f(q["avg_error_pct"])} | '
                     f'{_f(q["pct_lt10_all"], 1)} | {_f(100 * q["coverage"], 1)} % |')
    return '\n'.join(lines) + '\n'


# ------------------------------------------------- detection and keypoint figures

def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def yolo_training_figure(df: pd.DataFrame, path: Path) -> None:
    """YOLOv5 training: loss terms and held-out COCO mAP per epoch (results.csv rows)."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for k in ('loss', 'box', 'obj', 'cls'):
        a1.plot(df['epoch'], df[k], label=k)
    a1.set_xlabel('epoch')
    a1.set_yscale('log')
    a1.legend()
    a1.set_title('training loss')
    ok = df['map50'].notna()
    a2.plot(df['epoch'][ok], df['map50'][ok], 'o-', label='mAP@0.5')
    a2.plot(df['epoch'][ok], df['map50_95'][ok], 'o-', label='mAP@0.5:0.95')
    a2.set_xlabel('epoch')
    a2.legend()
    a2.set_title('held-out mAP (COCO)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def rektnet_training_figure(df: pd.DataFrame, path: Path) -> None:
    """RekTNet training: loss and held-out error against the mean layout, per epoch."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(df['epoch'], df['loss'])
    a1.set_yscale('log')
    a1.set_xlabel('epoch')
    a1.set_title('training loss (L1 soft-argmax)')
    a2.plot(df['epoch'], df['val_err_80px'], label='RekTNet')
    a2.plot(df['epoch'], df['mean_layout_err_80px'], '--', label='mean layout')
    a2.set_xlabel('epoch')
    a2.set_ylabel('px (80x80)')
    a2.legend()
    a2.set_title('held-out keypoint error')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def pr_figure(path: Path, curves: dict[str, dict[str, list]], title: str) -> None:
    """Precision against recall per class (eval-detect's pr_curve.png)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 5))
    for c, pr in curves.items():
        ax.plot(pr['recall'], pr['precision'], label=c)
    ax.set_xlabel('recall')
    ax.set_ylabel('precision')
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    if curves:
        ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def keypoint_crops_figure(path: Path, crops, pred: np.ndarray, true: np.ndarray,
                          rows: pd.DataFrame, n: int = 24) -> None:
    """A grid of crops, true keypoints green, predicted red, picked across sizes."""
    from fsai_tools.cones import KEYPOINT_NAMES as KPT_NAMES
    from fsai_tools.pipelines.keypoints.rektnet import INPUT_SIZE

    plt = _plt()
    order = np.argsort(rows['height'].to_numpy(), kind='stable')
    pick = order[np.linspace(0, len(order) - 1, min(n, len(order))).astype(int)]
    cols = 8
    nr = int(np.ceil(len(pick) / cols))
    fig, axes = plt.subplots(nr, cols, figsize=(cols * 1.6, nr * 1.8), squeeze=False)
    ims, _ = crops.batch(pick)
    for ax in axes.ravel():
        ax.axis('off')
    for ax, im, i in zip(axes.ravel(), ims, pick):
        ax.imshow(im[..., ::-1], extent=(0, 1, 1, 0))
        c = 0.5 / INPUT_SIZE
        ax.plot(true[i, :, 0] + c, true[i, :, 1] + c, 'o', ms=3, color='lime')
        ax.plot(pred[i, :, 0] + c, pred[i, :, 1] + c, 'x', ms=4, color='red')
        e = rows[[f'err80_{k}' for k in KPT_NAMES]].iloc[i].mean()
        ax.set_title(f'{rows["height"].iloc[i]:.0f} px, {e:.1f}', fontsize=7)
    fig.suptitle('RekTNet: true (green) and predicted (red) keypoints; box height, mean error '
                 '(80x80 px)', fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def keypoint_error_by_height_figure(path: Path, rows: pd.DataFrame) -> None:
    """Mean error per cone against its box height, in both units."""
    from fsai_tools.cones import KEYPOINT_NAMES as KPT_NAMES

    plt = _plt()
    e80 = rows[[f'err80_{k}' for k in KPT_NAMES]].mean(axis=1)
    epx = rows[[f'errpx_{k}' for k in KPT_NAMES]].mean(axis=1)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    good = ~rows['bad'].to_numpy()
    for ax, e, unit in ((a1, e80, '80x80 input px'), (a2, epx, 'image px')):
        ax.scatter(rows['height'][good], e[good], s=4, alpha=0.4, label='good cones')
        ax.scatter(rows['height'][~good], e[~good], s=4, alpha=0.6, c='r', label='bad cones')
        ax.set_xscale('log')
        ax.set_xlabel('box height (px)')
        ax.set_ylabel(f'mean keypoint error ({unit})')
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
