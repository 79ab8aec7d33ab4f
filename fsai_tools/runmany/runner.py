"""Run one job in a worker: the fsai command in-process, its output put in place, its key
stored.

The command runs through the CLI's own entry point (``main(argv)`` of the module the caller
names), so a job does exactly what the command does alone and writes the same run folder.
Commands that write their output atomically get ``--out`` directly; for the others the
output is built in ``DIR/.runmany/tmp/`` and renamed into place, so a killed job never
leaves a half-written output.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import os
import shutil
import socket
import time
import uuid
from pathlib import Path
from typing import Any

from fsai_tools.runmany.jobs import STATE, key_path
from fsai_tools.runmany.steps import STEPS


def _write_json_atomic(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f'.{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}'
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True))
    os.replace(tmp, path)


def _error_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errs = [ln for ln in lines if ln.startswith(('error:', 'Error:'))]
    return (errs or lines or ['(no message)'])[-1]


def _swap_in(built: Path, out: Path) -> None:
    """Rename a built output into place, replacing an old one."""
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists() or out.is_symlink():
        trash = out.parent / f'.{out.name}.old-{os.getpid()}'
        out.rename(trash)
        built.rename(out)
        shutil.rmtree(trash, ignore_errors=True) if trash.is_dir() else trash.unlink()
    else:
        built.rename(out)


def _ray_node() -> str | None:
    """The Ray node this worker runs on (None outside Ray)."""
    import sys

    ray = sys.modules.get('ray')
    if ray is None or not ray.is_initialized():
        return None
    return ray.get_runtime_context().get_node_id()


def execute(job: dict[str, Any], out_dir: str, entry: str = 'fsai_tools.cli') -> dict[str, Any]:
    """Run one job (a dict from Job.to_json); returns its status, exit code and error line."""
    t0 = time.perf_counter()
    step = STEPS[job['step']]
    out = Path(job['out'])
    state = Path(out_dir) / STATE
    marker = state / 'running' / (job['id'].replace('/', '__') + '.json')
    _write_json_atomic(marker, {'pid': os.getpid(), 'host': socket.gethostname(), 'id': job['id']})
    tmp = None
    argv = list(job['argv'])
    if step.atomic:
        out.parent.mkdir(parents=True, exist_ok=True)
        argv += [step.out_option, str(out)] + (['--force'] if job['state'] == 'replace' else [])
        target = out
    else:
        tmp = state / 'tmp' / f'{job["id"].replace("/", "__")}-{os.getpid()}-{uuid.uuid4().hex[:8]}'
        tmp.mkdir(parents=True)
        target = tmp / out.name
        argv += [step.out_option, str(target)]
    buf_out, buf_err = io.StringIO(), io.StringIO()
    main = importlib.import_module(entry).main
    try:
        with contextlib.redirect_stdout(buf_out), contextlib.redirect_stderr(buf_err):
            code = main(argv)
    except BaseException as err:  # noqa: BLE001 - a job's crash is its result, not the run's
        code, buf_err = 1, io.StringIO(f'error: {type(err).__name__}: {err}')
    ok = code == 0 or code in step.result_codes
    if code == 0:
        error = ''
    elif code in step.result_codes:      # e.g. calib-check's 'overall: fail'
        error = _error_line(buf_out.getvalue())
    else:
        error = _error_line(buf_err.getvalue() + '\n' + buf_out.getvalue())
    try:
        if ok and tmp is not None:
            if not target.exists():
                ok, error = False, f'{job["step"]} wrote no {target.name}'
            else:
                _swap_in(target, out)
        if ok:
            _write_json_atomic(key_path(Path(out_dir), job['id']),
                               {'key': job['key'], 'id': job['id'], 'step': job['step'],
                                'exit_code': code, 'status': 'ok' if code == 0 else 'result'})
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        marker.unlink(missing_ok=True)
    log = state / 'logs' / (job['id'].replace('/', '__') + '.log')
    log.parent.mkdir(parents=True, exist_ok=True)
    log.write_text(f'$ fsai {" ".join(argv)}\n{buf_out.getvalue()}{buf_err.getvalue()}')
    return {'id': job['id'], 'status': ('ok' if code == 0 else 'result') if ok else 'failed',
            'exit_code': code, 'error': error, 'seconds': round(time.perf_counter() - t0, 3),
            'pid': os.getpid(), 'host': socket.gethostname(), 'node': _ray_node()}
