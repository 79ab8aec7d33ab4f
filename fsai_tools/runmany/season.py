"""The season report: ``DIR/season.md``, ``season.json`` and figures over the season.

Read from the run folders the jobs wrote (whether this run or an earlier one wrote them):
Table 1 per dataset (each eval-depth run's ``table1.json``) and pooled over datasets
(recomputed from every run's ``estimates.parquet`` with the depth metrics of
:mod:`fsai_tools.metrics.depth`, bootstrap intervals included), SLAM per dataset and grid
point (``slam.json``), calib-check status per day (its JSON), each against the recording's
start time (``dataset.json``'s ``start_time``, else its first frame's stamp).
"""

from __future__ import annotations

import json
import math
import os
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fsai_tools.metrics.depth import by_distance, summarize
from fsai_tools.runmany.jobs import Job, point_label

DEPTH_KEYS = ('n', 'n_estimated', 'coverage', 'avg_error_pct', 'avg_error_pct_ci95',
              'median_error_pct', 'pct_lt5', 'pct_lt10', 'pct_lt20', 'pct_lt10_all')
SLAM_KEYS = ('ate_rmse_m', 'ate_rmse_aligned_m', 'rpe_rmse_m', 'map_rmse_m', 'n_landmarks',
             'n_true_cones', 'assoc_precision', 'assoc_recall', 'colour_accuracy')


def _clean(v: Any) -> Any:
    """JSON-safe: NaN and inf become None."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return None if not math.isfinite(float(v)) else float(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def start_time(dataset: Path) -> tuple[str | None, str]:
    """The recording's start (ISO 8601 UTC) and where it came from."""
    from fsai_tools.datasets.dataset import utc_iso

    meta = _read_json(Path(dataset) / 'dataset.json') or {}
    if meta.get('start_time'):
        return str(meta['start_time']), 'dataset.json'
    try:
        t = pd.read_parquet(Path(dataset) / 'frames.parquet', columns=['t_ns'])['t_ns']
    except (OSError, ValueError, KeyError):
        return None, 'unknown'
    return (utc_iso(int(t.min())), 'first frame') if len(t) else (None, 'unknown')


def pooled_table1(runs: list[Path], tiers: list[str], seed: int = 0) -> list[dict[str, Any]]:
    """Table 1 over several eval-depth runs' cones, by the same metrics as one run."""
    per_tier: dict[str, list[np.ndarray]] = {t: [] for t in tiers}
    ranges: dict[str, list[np.ndarray]] = {t: [] for t in tiers}
    for run in runs:
        est = pd.read_parquet(run / 'estimates.parquet')
        rows = {r['tier']: r for r in (_read_json(run / 'table1.json') or [])}
        for t in tiers:
            m = est[(est['tier'] == t) & (est['label'] >= 0)]
            first = m.groupby('label')[['rel_error', 'true_range']].first()
            err = first['rel_error'].to_numpy(float)
            tr = first['true_range'].to_numpy(float)
            missed = int(rows.get(t, {}).get('n', len(err))) - len(err)
            if missed > 0:            # labels no detection matched: failures, range unknown
                err = np.concatenate([err, np.full(missed, np.nan)])
                tr = np.concatenate([tr, np.full(missed, np.nan)])
            per_tier[t].append(err)
            ranges[t].append(tr)
    out = []
    for t in tiers:
        err = np.concatenate(per_tier[t]) if per_tier[t] else np.zeros(0)
        tr = np.concatenate(ranges[t]) if ranges[t] else np.zeros(0)
        out.append({'tier': t, **summarize(err, seed), 'by_distance': by_distance(err, tr, seed)})
    return out


def collect(jobs: list[Job], results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Everything the report shows, from the jobs' outputs on disk."""
    datasets: dict[str, dict[str, Any]] = {}
    for job in jobs:
        if job.input not in datasets and Path(job.dataset, 'dataset.json').is_file():
            iso, src = start_time(Path(job.dataset))
            datasets[job.input] = {'input': job.input, 'dataset': job.dataset, 'start_time': iso,
                                   'start_time_from': src}
    order = sorted(datasets, key=lambda k: (datasets[k]['start_time'] or '~', k))
    depth: dict[str, Any] = {}
    slam: dict[str, Any] = {}
    calib: list[dict[str, Any]] = []
    for job in jobs:
        if results.get(job.id, {}).get('status') not in ('ok', 'result', 'skipped'):
            continue                  # failed, not run, or an output of other options (blocked)
        out = Path(job.out)
        label = point_label(job.point) or 'default'
        if job.step == 'eval-depth' and (out / 'table1.json').is_file():
            group = depth.setdefault(job.name, {}).setdefault(label, {'per_dataset': {},
                                                                       'runs': []})
            rows = _read_json(out / 'table1.json') or []
            group['per_dataset'][job.input] = [{k: r.get(k) for k in ('tier', *DEPTH_KEYS)}
                                               for r in rows]
            group['runs'].append(str(out))
        elif job.step == 'eval-slam' and (out / 'slam.json').is_file():
            rows = _read_json(out / 'slam.json') or []
            slam.setdefault(job.name, {}).setdefault(label, {})[job.input] = [
                {k: r.get(k) for k in ('variant', *SLAM_KEYS)} for r in rows]
        elif job.step == 'calib-check' and out.is_file():
            res = _read_json(out) or {}
            st = datasets.get(job.input, {}).get('start_time')
            calib.append({'input': job.input, 'day': st[:10] if st else None, 'start_time': st,
                          'overall': res.get('overall'),
                          'checks': {c['name']: {'status': c['status'], 'value': c['value']}
                                     for c in res.get('checks', [])}})
    for groups in depth.values():
        for group in groups.values():
            runs = [Path(r) for r in group.pop('runs')]
            tiers = [r['tier'] for r in next(iter(group['per_dataset'].values()))]
            group['pooled'] = [{k: r.get(k) for k in ('tier', *DEPTH_KEYS)}
                               for r in pooled_table1(runs, tiers)]
            group['n_datasets'] = len(runs)
    calib.sort(key=lambda c: (c['start_time'] or '~', c['input']))
    worst = {'pass': 0, 'cannot-tell': 1, 'fail': 2}
    days: dict[str, str] = {}
    for c in calib:
        if c['day'] and c['overall'] in worst:
            have = days.get(c['day'])
            if have is None or worst[c['overall']] > worst[have]:
                days[c['day']] = c['overall']
    counts: dict[str, int] = {}
    for r in results.values():
        counts[r['status']] = counts.get(r['status'], 0) + 1
    failures = [{'id': r['id'], 'status': r['status'], 'error': r['error']}
                for r in results.values() if r['status'] in ('failed', 'not run')]
    return _clean({'datasets': [datasets[k] for k in order], 'depth': depth, 'slam': slam,
                   'calib': calib, 'calib_days': days,
                   'jobs': {'counts': counts, 'failures': failures}})


def _f(v: Any, nd: int = 2) -> str:
    return '–' if v is None else f'{v:.{nd}f}'


def _ci(r: dict[str, Any]) -> str:
    ci = r.get('avg_error_pct_ci95') or [None, None]
    if ci[0] is None:
        return _f(r.get('avg_error_pct'))
    return f'{_f(r.get("avg_error_pct"))} [{_f(ci[0])}, {_f(ci[1])}]'


def season_markdown(season: dict[str, Any]) -> str:
    """season.md: datasets, Table 1 per dataset and pooled, SLAM, calib-check per day."""
    lines = ['# Season report', '']
    ds = season['datasets']
    lines += ['| input | start (UTC) | from |', '|---|---|---|']
    lines += [f'| {d["input"]} | {d["start_time"] or "–"} | {d["start_time_from"]} |' for d in ds]
    names = [d['input'] for d in ds]
    for step, groups in season['depth'].items():
        for label, g in groups.items():
            head = f'## Table 1: {step}' + ('' if label == 'default' else f' ({label})')
            cols = [n for n in names if n in g['per_dataset']]
            lines += ['', head, '', ('Average relative error % [bootstrap 95 % interval] per '
                      'dataset, and pooled over every cone of the season.'), '',
                      '| tier | ' + ' | '.join(cols) + ' | pooled | pooled <10 % of all |',
                      '|---|' + '---|' * (len(cols) + 2)]
            for i, p in enumerate(g['pooled']):
                cells = [_ci(g['per_dataset'][c][i]) for c in cols]
                lines.append(f'| {p["tier"]} | ' + ' | '.join(cells)
                             + f' | {_ci(p)} (n={p["n"]}) | {_f(p["pct_lt10_all"], 1)} |')
    for step, groups in season['slam'].items():
        lines += ['', f'## SLAM: {step}', '', ('ATE RMSE (m) per dataset and grid point; mean '
                  'over datasets last.'), '']
        for label, per in groups.items():
            cols = [n for n in names if n in per]
            variants = [r['variant'] for r in per[cols[0]]] if cols else []
            lines += [f'### {label}', '', '| variant | ' + ' | '.join(cols) + ' | mean |',
                      '|---|' + '---|' * (len(cols) + 1)]
            for i, v in enumerate(variants):
                vals = [per[c][i].get('ate_rmse_m') for c in cols]
                fin = [x for x in vals if x is not None]
                mean = sum(fin) / len(fin) if fin else None
                lines.append(f'| {v} | ' + ' | '.join(_f(x, 3) for x in vals)
                             + f' | {_f(mean, 3)} |')
            lines.append('')
    if season['calib']:
        checks = sorted({k for c in season['calib'] for k in c['checks']})
        lines += ['', '## calib-check per day', '', '| day | input | overall | '
                  + ' | '.join(checks) + ' |', '|---|---|---|' + '---|' * len(checks)]
        for c in season['calib']:
            lines.append(f'| {c["day"] or "–"} | {c["input"]} | {c["overall"]} | '
                         + ' | '.join(c['checks'].get(k, {}).get('status', '–') for k in checks)
                         + ' |')
    if season.get('calib_days'):
        lines += ['', 'Per day (the worst of its recordings): ' + ', '.join(
            f'{d} {v}' for d, v in sorted(season['calib_days'].items()))]
    j = season['jobs']
    lines += ['', '## Jobs', '', ', '.join(f'{v} {k}' for k, v in sorted(j['counts'].items()))]
    lines += [f'- {f["status"]} {f["id"]}: {f["error"]}' for f in j['failures']]
    return '\n'.join(lines) + '\n'


def season_figure(season: dict[str, Any], path: Path) -> bool:
    """Each metric over the season against the recording's start time; False if no data."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.dates as mdates
    import matplotlib.pyplot as plt

    when = {d['input']: pd.Timestamp(d['start_time']).tz_localize(None)
            for d in season['datasets'] if d['start_time']}
    panels = []
    for step, groups in season['depth'].items():
        for label, g in groups.items():
            tag = step + ('' if label == 'default' else f' {label}')
            for metric, name in (('avg_error_pct', 'avg depth error %'),
                                 ('pct_lt10_all', 'cones < 10 % error (of all)')):
                series = {}
                for inp, rows in g['per_dataset'].items():
                    for r in rows:
                        if inp in when and r.get(metric) is not None:
                            series.setdefault(r['tier'], []).append((when[inp], r[metric]))
                panels.append((f'{tag}: {name}', series))
    for step, groups in season['slam'].items():
        for metric, name in (('ate_rmse_m', 'ATE RMSE (m)'), ('map_rmse_m', 'map RMSE (m)')):
            series = {}
            for label, per in groups.items():
                for inp, rows in per.items():
                    for r in rows:
                        if inp in when and r.get(metric) is not None:
                            key = r['variant'] + ('' if label == 'default' else f' {label}')
                            series.setdefault(key, []).append((when[inp], r[metric]))
            panels.append((f'{step}: {name}', series))
    if season['calib']:
        code = {'pass': 0, 'fail': 2, 'cannot-tell': 1, 'cannot tell': 1}
        series = {}
        for c in season['calib']:
            if c['input'] in when:
                for k, v in c['checks'].items():
                    series.setdefault(k, []).append((when[c['input']], code.get(v['status'], 1)))
        panels.append(('calib-check status per check', series))
    panels = [p for p in panels if p[1]]
    if not panels:
        return False
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.4 * len(panels)), squeeze=False,
                             sharex=True)
    for ax, (title, series) in zip(axes[:, 0], panels):
        for name, pts in sorted(series.items()):
            pts.sort(key=lambda p: p[0])
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker='o', label=name)
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=7, ncol=3)
        ax.grid(alpha=0.3)
        if title.startswith('calib-check'):
            ax.set_yticks([0, 1, 2], ['pass', 'cannot tell', 'fail'])
            ax.set_ylim(-0.4, 2.4)
    loc = mdates.AutoDateLocator()
    axes[-1, 0].xaxis.set_major_locator(loc)
    axes[-1, 0].xaxis.set_major_formatter(mdates.ConciseDateFormatter(loc))
    axes[-1, 0].set_xlabel('recording start (UTC)')
    fig.tight_layout()
    fig.savefig(path, dpi=90, format='png', metadata={'Software': None})
    plt.close(fig)
    return True


def write_season(out_dir: Path, season: dict[str, Any]) -> list[Path]:
    """season.json, season.md and season.png, each written to a temp name and renamed."""
    out_dir = Path(out_dir)
    written = []

    def put(name: str, write: Any) -> None:
        tmp = out_dir / f'.{name}.{os.getpid()}.{uuid.uuid4().hex[:8]}'
        try:
            if write(tmp) is not False:
                os.replace(tmp, out_dir / name)
                written.append(out_dir / name)
        finally:
            tmp.unlink(missing_ok=True)

    put('season.json', lambda p: p.write_text(json.dumps(season, indent=2, sort_keys=True)))
    put('season.md', lambda p: p.write_text(season_markdown(season)))
    put('season.png', lambda p: season_figure(season, p))
    return written
