"""The Foxglove export of the demo's dataset with every run of the demo, against ``cp -r`` of
the dataset folder in the same run: wall time (median of the repeats, cp, the export and the
recording alone interleaved), the export's peak memory (max RSS of its process), what a
compressed file would cost, and the file read back with every channel decoded.

Both start warm and write fresh: the dataset is in the page cache, Python's bytecode is
cached (in a temporary PYTHONPYCACHEPREFIX, as an installed package has it, even where
PYTHONDONTWRITEBYTECODE is set), and the previous copy or MCAP is removed before each run.

Writes reports/foxglove.json and reports/foxglove.md. Make the demo first, then run:
    fsai demo --work /tmp/fox-demo-work --out /tmp/fox-demo-out
    ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 OMP_NUM_THREADS=1 \
        .venv/bin/python benchmarks/foxglove.py \
        --dataset /tmp/fox-demo-work/v0.1.0-small_track-seed0/dataset --runs /tmp/fox-demo-out
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# this file's folder first on the path would shadow the foxglove package with this file
sys.path[:] = [p for p in sys.path if Path(p or '.').resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))

from fsai_tools.datasets.dataset import Dataset  # noqa: E402
from fsai_tools.foxglove.decode import read_records  # noqa: E402
from fsai_tools.foxglove.layout import named_topics  # noqa: E402

LIMIT_RATIO = 3.0
LIMIT_RSS_MB = 1024.0


def _size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob('*') if f.is_file())


def _cp(src: Path, tmp: Path) -> float:
    dst = tmp / 'copy'
    t = time.perf_counter()
    subprocess.run(['cp', '-r', str(src), str(dst)], check=True)
    dt = time.perf_counter() - t
    shutil.rmtree(dst)
    return dt


def _env(pycache: Path) -> dict[str, str]:
    env = {**os.environ, 'PYTHONPATH': str(ROOT), 'OMP_NUM_THREADS': '1',
           'PYTHONPYCACHEPREFIX': str(pycache)}
    env.pop('PYTHONDONTWRITEBYTECODE', None)
    return env


# what the export imports: the CLI, the writer, pyarrow's parquet and CSV readers, the rig
IMPORTS = ('fsai_tools.cli, fsai_tools.foxglove.writer, pyarrow.parquet, pyarrow.csv, '
           'fsai_tools.rig')


def _startup(pycache: Path) -> tuple[float, float]:
    """Wall time and max RSS (MB) of a Python process that only imports what the export
    imports."""
    t = time.perf_counter()
    res = subprocess.run([sys.executable, '-c', f'import resource, {IMPORTS}; '
                          'print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)'],
                         env=_env(pycache), check=True, capture_output=True, text=True)
    return time.perf_counter() - t, int(res.stdout.split()[-1]) / 1024


def _export(dataset: Path, runs: Path | None, out: Path,
            pycache: Path) -> tuple[float, float, float]:
    """Wall time, time inside the export function and peak RSS (MB) of one ``fsai export``
    into a fresh file."""
    env = _env(pycache)
    for old in (out, out.with_suffix('.layout.json')):
        old.unlink(missing_ok=True)
    cmd = [sys.executable, '-c',
           'import resource, sys\n'
           'from fsai_tools.cli import main\n'
           'rc = main(sys.argv[1:])\n'
           'print("maxrss_kb", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n'
           'sys.exit(rc)',
           'export', str(dataset), '--format', 'foxglove', '--out', str(out), '--quiet',
           *(['--runs', str(runs)] if runs is not None else [])]
    t = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    dt = time.perf_counter() - t
    if res.returncode != 0:
        raise SystemExit(f'export failed: {res.stderr.strip()}')
    rss = [ln.split()[1] for ln in res.stdout.splitlines() if ln.startswith('maxrss_kb')]
    inner = [ln for ln in res.stdout.splitlines() if ln.startswith('wrote ')][0]
    return dt, float(inner.rsplit('(', 1)[1].split()[0]), int(rss[0]) / 1024


def _compression(mcap: Path) -> dict[str, dict[str, float]]:
    """What compressing the file's bytes in 4 MiB chunks would cost: seconds and size ratio
    for LZ4 (fastest level) and zstd level 1 (what an MCAP writer's chunk compression does)."""
    import lz4.frame

    try:
        from compression import zstd
    except ImportError:
        from backports import zstd
    data = mcap.read_bytes()
    chunks = [data[i:i + (4 << 20)] for i in range(0, len(data), 4 << 20)]
    out = {}
    for name, fn in (('lz4', lambda b: lz4.frame.compress(b, compression_level=0)),
                     ('zstd-1', lambda b: zstd.compress(b, level=1))):
        t = time.perf_counter()
        size = sum(len(fn(c)) for c in chunks)
        out[name] = {'seconds': round(time.perf_counter() - t, 3),
                     'size_ratio': round(size / len(data), 3)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--dataset', type=Path,
                    default=Path('/tmp/fox-demo-work/v0.1.0-small_track-seed0/dataset'))
    ap.add_argument('--runs', type=Path, default=Path('/tmp/fox-demo-out'))
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--out', type=Path, default=ROOT / 'reports')
    args = ap.parse_args()
    ds = Dataset(args.dataset)
    with tempfile.TemporaryDirectory(prefix='fox-bench-') as tmp_s:
        tmp = Path(tmp_s)
        mcap = tmp / 'demo.mcap'
        pyc = tmp / 'pycache'
        _cp(args.dataset, tmp)                       # warm the page cache for both
        _export(args.dataset, args.runs, mcap, pyc)  # and the bytecode cache
        cp_s, ex_s, in_s, st_s, rss, rec = [], [], [], [], [], []
        for _ in range(args.repeats):                # interleaved: the same load on all
            cp_s.append(_cp(args.dataset, tmp))
            t, inner, m = _export(args.dataset, args.runs, mcap, pyc)
            ex_s.append(t)
            in_s.append(inner)
            rss.append(m)
            st_s.append(_startup(pyc)[0])
            rec.append(_export(args.dataset, None, tmp / 'recording.mcap', pyc))
        rec_s = statistics.median(r[0] for r in rec)
        rec_in = statistics.median(r[1] for r in rec)
        rec_rss = max(r[2] for r in rec)
        start_rss = _startup(pyc)[1]
        counts: Counter[str] = Counter()
        for r in read_records(mcap):                 # every message decoded with its schema
            counts[r.topic] += 1
        layout = json.loads(mcap.with_name('demo.layout.json').read_text())
        layout_ok = named_topics(layout) <= set(counts)
        mcap_mb = mcap.stat().st_size / 2**20
        packed = _compression(mcap)
    cp_med, ex_med = statistics.median(cp_s), statistics.median(ex_s)
    res = {
        'dataset': str(args.dataset), 'runs': str(args.runs), 'frames': len(ds.frames),
        'dataset_mb': round(_size(args.dataset) / 2**20, 1), 'mcap_mb': round(mcap_mb, 1),
        'channels': len(counts), 'messages': int(sum(counts.values())),
        'cp_s': [round(x, 3) for x in cp_s], 'export_s': [round(x, 3) for x in ex_s],
        'cp_median_s': round(cp_med, 3), 'export_median_s': round(ex_med, 3),
        'ratio': round(ex_med / cp_med, 2), 'limit_ratio': LIMIT_RATIO,
        'startup_median_s': round(statistics.median(st_s), 3),
        'inside_export_median_s': round(statistics.median(in_s), 3),
        'startup_rss_mb': round(start_rss, 1),
        'recording_only': {'export_median_s': round(rec_s, 3),
                           'inside_export_median_s': round(rec_in, 3),
                           'ratio': round(rec_s / cp_med, 2), 'peak_rss_mb': round(rec_rss, 1),
                           'export_s': [round(r[0], 3) for r in rec]},
        'compression': packed,
        'env': {k: os.environ.get(k, '') for k in ('ATEN_CPU_CAPABILITY', 'ONEDNN_MAX_CPU_ISA',
                                                   'OMP_NUM_THREADS')},
        'peak_rss_mb': round(max(rss), 1), 'limit_rss_mb': LIMIT_RSS_MB,
        'layout_names_only_file_channels': layout_ok, 'cpu_count': os.cpu_count(),
        'load_avg_1min': round(os.getloadavg()[0], 2),
        'per_channel': dict(sorted(counts.items())),
    }
    res['holds'] = bool(res['ratio'] <= LIMIT_RATIO and res['peak_rss_mb'] <= LIMIT_RSS_MB
                        and layout_ok)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'foxglove.json').write_text(json.dumps(res, indent=2) + '\n')
    lines = ['# Foxglove export of the demo', '',
             f'Dataset `{res["dataset"]}` ({res["frames"]} frames, {res["dataset_mb"]} MB) with '
             f'every run of `{res["runs"]}`: {res["channels"]} channels, {res["messages"]} '
             f'messages, {res["mcap_mb"]} MB of MCAP. Regenerate: `ATEN_CPU_CAPABILITY=avx2 '
             'ONEDNN_MAX_CPU_ISA=AVX2 OMP_NUM_THREADS=1 .venv/bin/python benchmarks/foxglove.py '
             '--dataset DATASET --runs DEMO_OUT`.', '',
             '| measure | value | must hold |', '|---|---|---|',
             f'| `cp -r` of the dataset (median of {args.repeats}) | {cp_med:.2f} s | |',
             f'| export (median of {args.repeats}) | {ex_med:.2f} s | |',
             f'| of which Python start and imports (median) | {res["startup_median_s"]:.2f} s '
             '| |',
             f'| of which inside the export (median) | {res["inside_export_median_s"]:.2f} s | |',
             f'| export / cp | {res["ratio"]:.2f}x | at most {LIMIT_RATIO:g}x |',
             f'| peak memory of the export (max RSS) | {res["peak_rss_mb"]:.0f} MB | at most '
             f'{LIMIT_RSS_MB:.0f} MB |',
             f'| layout names only channels of the file | {layout_ok} | yes |',
             f'| the recording alone (no runs), median | {rec_s:.2f} s ({rec_s / cp_med:.2f}x '
             f'cp; {rec_in:.2f} s inside), peak {rec_rss:.0f} MB | |', '',
             'Memory: the imports alone take '
             f'{res["startup_rss_mb"]:.0f} MB; frames are streamed, not held: the runs add '
             'their tables and their encoded records.', '',
             'Compression (not used): the file\'s bytes in 4 MiB chunks would take '
             + ', '.join(f'{k} {v["seconds"]:.2f} s for {100 * v["size_ratio"]:.0f} % of '
                         'the size' for k, v in packed.items())
             + ' (JPEG images do not compress).', '',
             f'Timings on {res["cpu_count"]} cores with a 1-minute load average of '
             f'{res["load_avg_1min"]} (a shared machine: ratios, not absolute times, compare). '
             'Every message was read back with the `mcap` reader and decoded with the schema '
             'the file carries.', '', '| channel | messages |', '|---|---|']
    lines += [f'| `{k}` | {v} |' for k, v in res['per_channel'].items()]
    (args.out / 'foxglove.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines[:20]))


if __name__ == '__main__':
    main()
