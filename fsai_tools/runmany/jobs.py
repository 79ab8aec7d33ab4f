"""Inputs x steps x grid points as jobs, each with a key; which jobs are up to date.

A job's key hashes what its output depends on: the input's identity (a dataset's
``dataset.json``, or each file of a recording by size and mtime; a dataset this run ingests
is identified by its ingest job's key), the step's options as written in the SPEC (files
they name by size and mtime), the keys of the jobs it reads, and the toolkit's version.
The key is stored in ``DIR/.runmany/keys/`` once the job's output is in place; a job whose
output exists with the same key is skipped.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from fsai_tools import __version__
from fsai_tools.runmany import RunManyError
from fsai_tools.runmany.spec import (
    REF,
    Spec,
    StepConfig,
    cli_group,
    command_of,
    option_names,
    to_args,
)

STATE = '.runmany'


@dataclass
class Job:
    """One command on one input at one grid point."""

    id: str                            # input/name[/grid point]
    input: str
    name: str                          # the step's output name
    step: str                          # key of STEPS
    point: dict[str, Any]
    argv: list[str]                    # the fsai arguments, without the output option
    out: str                           # absolute path of the output
    key: str
    deps: list[str] = field(default_factory=list)
    dataset: str = ''                  # the dataset the job reads (or writes, for ingest)
    state: str = 'run'                 # run | replace | skip | blocked
    note: str = ''

    def to_json(self) -> dict[str, Any]:
        """A plain dict (for the worker and the key file)."""
        return asdict(self)


def point_label(point: dict[str, Any]) -> str:
    """'range-noise=0.1,latency-ms=0' (a folder name) for a grid point."""
    return ','.join(f'{k}={",".join(map(str, v)) if isinstance(v, list) else v}'
                    for k, v in point.items())


def _sha(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()


def file_identity(path: Path) -> list[list[Any]]:
    """(relative name, size, mtime_ns) of a file or of every file in a folder."""
    path = Path(path)
    files = [path] if path.is_file() else sorted(p for p in path.rglob('*') if p.is_file())
    out = []
    for f in files:
        st = f.stat()
        out.append([str(f.relative_to(path)) if f != path else f.name, st.st_size, st.st_mtime_ns])
    return out


def input_identity(path: Path, is_dataset: bool) -> str:
    """A dataset by the hash of its dataset.json; a recording by its files' sizes and mtimes."""
    if is_dataset:
        return 'dataset:' + hashlib.sha256((Path(path) / 'dataset.json').read_bytes()).hexdigest()
    return 'recording:' + _sha(file_identity(path))


def _option_files(options: dict[str, Any], base: Path) -> dict[str, Any]:
    """Identity of every option value that names an existing file or folder."""
    out = {}
    for k, v in options.items():
        if isinstance(v, str) and not REF.search(v):
            p = Path(v) if Path(v).is_absolute() else base / v
            if p.exists():
                out[k] = file_identity(p)
    return out


def key_path(out_dir: Path, job_id: str) -> Path:
    """Where a job's key is kept."""
    return Path(out_dir) / STATE / 'keys' / (job_id.replace('/', '__') + '.json')


def _resolve_value(v: Any, base: Path, outputs: dict[str, str]) -> Any:
    if not isinstance(v, str):
        return v
    if REF.search(v):
        return REF.sub(lambda m: outputs[m.group(1).replace(' ', '-')], v)
    p = Path(v)
    if not p.is_absolute() and (base / p).exists():
        return str((base / p).resolve())
    return v


def expand(spec: Spec, out_dir: Path, entry: str = 'fsai_tools.cli') -> list[Job]:
    """Every job of the SPEC, in dependency order, with its key."""
    out_dir = Path(out_dir).resolve()
    group = cli_group(entry)
    base = spec.path.parent
    jobs: list[Job] = []
    for it in spec.inputs:
        ident = input_identity(it.path, it.is_dataset)
        dataset, ds_job = str(it.path), None
        outputs: dict[str, str] = {}
        out_keys: dict[str, tuple[str, str]] = {}
        for s in spec.steps:
            if s.step == 'ingest' and it.is_dataset:
                continue
            cmd = command_of(group, s.spec)
            has_quiet = 'quiet' in option_names(cmd)
            for point in s.points():
                label = point_label(point)
                rel = f'{it.name}/{s.name}' + (f'/{label}' if label else '')
                out = out_dir / (rel + ('.json' if s.spec.kind == 'file' else ''))
                opts = {k: _resolve_value(v, base, outputs)
                        for k, v in {**s.options, **point}.items()}
                src = str(it.path) if s.step == 'ingest' else dataset
                argv = ([*s.spec.command, src, *to_args(cmd, opts)]
                        + (['--quiet'] if has_quiet else []))
                deps = {r: out_keys[r] for r in s.refs}
                if s.step != 'ingest' and ds_job is not None:
                    deps['dataset'] = ds_job
                key = _sha({'fsai': __version__, 'step': s.step, 'input': ident,
                            'options': to_args(cmd, {**s.options, **point}),
                            'files': _option_files({**s.options, **point}, base),
                            'deps': {k: v[1] for k, v in deps.items()}})
                job = Job(rel, it.name, s.name, s.step, point, argv, str(out), key,
                          sorted({v[0] for v in deps.values()}), dataset=src if s.step != 'ingest'
                          else str(out))
                jobs.append(job)
                if not label:
                    outputs[s.name] = str(out)
                    out_keys[s.name] = (job.id, key)
                if s.step == 'ingest':
                    dataset, ds_job = str(out), (job.id, key)
    return jobs


def plan(jobs: list[Job], out_dir: Path, force: bool) -> list[Job]:
    """Mark each job: run, replace (with --force), skip (up to date) or blocked."""
    for job in jobs:
        out = Path(job.out)
        kp = key_path(out_dir, job.id)
        stored = None
        if kp.is_file():
            with contextlib.suppress(ValueError, OSError):
                stored = json.loads(kp.read_text())
        if not out.exists():
            job.state = 'run'
        elif stored is not None and stored.get('key') == job.key:
            job.state = 'skip'
        elif force:
            job.state = 'replace'
        else:
            why = ('other options or inputs' if stored is not None
                   else 'no key (an interrupted run?)')
            job.state = 'blocked'
            job.note = f'{out}: exists with {why}; pass --force to replace it'
    return jobs


def stored_result(out_dir: Path, job_id: str) -> dict[str, Any] | None:
    """The key file of a finished job (its exit code and status), if any."""
    kp = key_path(out_dir, job_id)
    try:
        return json.loads(kp.read_text())
    except (OSError, ValueError):
        return None


@contextlib.contextmanager
def run_lock(out_dir: Path) -> Iterator[None]:
    """Hold DIR/.runmany/lock (flock: released by the kernel if this process dies)."""
    state = Path(out_dir) / STATE
    state.mkdir(parents=True, exist_ok=True)
    fd = os.open(state / 'lock', os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunManyError(f'{out_dir}: another run-many is writing here; wait for it to '
                               'finish') from None
        yield
    finally:
        os.close(fd)


def sweep(out_dir: Path, jobs: list[Job]) -> int:
    """Remove temporary folders of runs that died (run-many's and the commands' own)."""
    n = 0
    tmp = Path(out_dir) / STATE / 'tmp'
    if tmp.is_dir():
        for p in tmp.iterdir():
            shutil.rmtree(p, ignore_errors=True)
            n += 1
    for job in jobs:
        n += sweep_job(job, out_dir)
    running = Path(out_dir) / STATE / 'running'
    if running.is_dir():
        for p in running.iterdir():
            p.unlink(missing_ok=True)
    return n


def sweep_job(job: Job, out_dir: Path) -> int:
    """Remove what a killed job left: run-many's temp folder for it, the command's temporary
    siblings beside its output, its running marker."""
    out = Path(job.out)
    safe = job.id.replace('/', '__')
    n = 0
    for p in (Path(out_dir) / STATE / 'tmp').glob(f'{safe}-*'):
        shutil.rmtree(p, ignore_errors=True)
        n += 1
    (Path(out_dir) / STATE / 'running' / f'{safe}.json').unlink(missing_ok=True)
    if out.parent.is_dir():
        for p in out.parent.glob(f'.{out.name}.tmp*'):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
            n += 1
        for p in out.parent.glob(f'.{out.name}.old-*'):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
    return n


def step_of(spec: Spec, name: str) -> StepConfig:
    """The SPEC's step with this output name."""
    return next(s for s in spec.steps if s.name == name)
