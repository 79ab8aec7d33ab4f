"""Where jobs run: a local process pool (the default) or a Ray cluster.

Both run the same function (:func:`fsai_tools.runmany.runner.execute`) on the same job
dicts, so results do not depend on the executor. :func:`run_graph` submits each job once
the jobs it reads have finished, at most ``max_parallel`` at a time. :func:`frame_map`
serves eval-depth's per-frame parallelism on either executor.
"""

from __future__ import annotations

import multiprocessing as mp
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from fsai_tools.runmany import RunManyError
from fsai_tools.runmany.jobs import Job, sweep_job
from fsai_tools.runmany.runner import execute
from fsai_tools.runmany.steps import STEPS

EXECUTORS = ('local', 'ray')
RAY_HINT = "--executor ray needs Ray: pip install 'fsai-tools[ray]' (or pip install ray)"


def import_ray() -> Any:
    """The ray module, or one line saying how to install it."""
    try:
        import ray
    except ImportError:
        raise RunManyError(RAY_HINT) from None
    return ray


def ray_connect(address: str | None, num_cpus: int | None = None) -> bool:
    """ray.init(address) unless connected already; True if this call connected."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {'address': address, 'include_dashboard': False,
                          'log_to_driver': False, 'configure_logging': False}
    if address is None and num_cpus is not None:
        kw['num_cpus'] = num_cpus
    try:
        ray.init(**kw)
    except (ConnectionError, ValueError, RuntimeError) as err:
        where = address or 'a local Ray instance'
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise RunManyError(f'--address {where}: cannot connect to Ray ({msg}); start one with '
                           '`ray start --head`') from None
    return True


class LocalExecutor:
    """A pool of spawned worker processes on this machine."""

    name = 'local'

    def __init__(self, max_parallel: int) -> None:
        self.max_parallel = max_parallel
        self._pool: ProcessPoolExecutor | None = None

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.max_parallel, mp_context=mp.get_context('spawn'))
        return self._pool

    def submit(self, job: Job, out_dir: str, entry: str) -> Future:
        """Start a job."""
        try:
            return self._get_pool().submit(execute, job.to_json(), out_dir, entry)
        except BrokenProcessPool:
            self._pool = None
            return self._get_pool().submit(execute, job.to_json(), out_dir, entry)

    def wait(self, handles: list[Future]) -> list[Future]:
        """The handles that have finished (at least one)."""
        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Future) -> dict[str, Any]:
        """A finished job's result (raises if its worker died)."""
        try:
            return handle.result()
        except BrokenProcessPool as err:
            self._pool = None           # the next submit starts a fresh pool
            raise RuntimeError('its worker process died (killed, or out of memory)') from err

    def close(self) -> None:
        """Stop the workers."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Ray tasks on the cluster at ``address`` (or a local Ray started for this run)."""

    name = 'ray'

    def __init__(self, address: str | None, max_parallel: int | None) -> None:
        self.ray = import_ray()
        self.started = ray_connect(address, max_parallel)
        res = self.ray.cluster_resources()
        self.gpus = float(res.get('GPU', 0))
        self.max_parallel = max_parallel or max(1, int(res.get('CPU', 1)))
        self._remote = self.ray.remote(execute)

    def submit(self, job: Job, out_dir: str, entry: str) -> Any:
        """Start a job as a Ray task (a GPU one for detect and train yolo when there are GPUs)."""
        gpu = 1 if STEPS[job.step].gpu and self.gpus > 0 else 0
        return self._remote.options(num_cpus=1, num_gpus=gpu, max_retries=0,
                                    name=f'fsai {job.id}').remote(job.to_json(), out_dir, entry)

    def wait(self, handles: list[Any]) -> list[Any]:
        """The handles that have finished (at least one)."""
        done, _ = self.ray.wait(handles, num_returns=1)
        return done

    def result(self, handle: Any) -> dict[str, Any]:
        """A finished job's result (raises if its worker died)."""
        try:
            return self.ray.get(handle)
        except self.ray.exceptions.RayError as err:
            line = str(err).strip().splitlines()[0] if str(err).strip() else ''
            msg = f'its Ray worker died ({type(err).__name__}: {line[:160]})'
            raise RuntimeError(msg) from None

    def close(self) -> None:
        """Disconnect if this run connected."""
        if self.started:
            self.ray.shutdown()


def make_executor(name: str, address: str | None, max_parallel: int | None) -> Any:
    """The executor named on the command line."""
    import os

    if name == 'ray':
        return RayExecutor(address, max_parallel)
    if address is not None:
        raise RunManyError('--address is for --executor ray')
    return LocalExecutor(max_parallel or min(os.cpu_count() or 1, 8))


def _not_run(job: Job, why: str) -> dict[str, Any]:
    return {'id': job.id, 'status': 'not run', 'exit_code': None, 'error': why, 'seconds': 0.0}


def run_graph(jobs: list[Job], executor: Any, out_dir: Path, entry: str,
              on_result: Callable[[Job, dict[str, Any]], None] = lambda j, r: None
              ) -> dict[str, dict[str, Any]]:
    """Run the jobs to run, each after the jobs it reads; a failure stops only its dependants."""
    results: dict[str, dict[str, Any]] = {}
    for job in jobs:
        if job.state == 'skip':
            results[job.id] = {'id': job.id, 'status': 'skipped', 'exit_code': None,
                               'error': '', 'seconds': 0.0}
        elif job.state == 'blocked':
            results[job.id] = {'id': job.id, 'status': 'failed', 'exit_code': None,
                               'error': job.note, 'seconds': 0.0}
        if job.id in results:
            on_result(job, results[job.id])
    pending = [j for j in jobs if j.id not in results]
    running: dict[Any, Job] = {}
    while pending or running:
        progressed = False
        for job in list(pending):
            if len(running) >= executor.max_parallel:
                break
            deps = [results.get(d) for d in job.deps]
            if any(r is None for r in deps):
                continue
            bad = [d for d, r in zip(job.deps, deps) if r['status'] in ('failed', 'not run')]
            pending.remove(job)
            progressed = True
            if bad:
                results[job.id] = _not_run(job, f'{bad[0]} did not finish')
                on_result(job, results[job.id])
                continue
            running[executor.submit(job, str(out_dir), entry)] = job
        if not running:
            if not progressed:
                for job in pending:
                    results[job.id] = _not_run(job, 'waits for a job that never ran')
                    on_result(job, results[job.id])
                break
            continue
        for h in executor.wait(list(running)):
            job = running.pop(h)
            try:
                res = executor.result(h)
            except RuntimeError as err:
                sweep_job(job, out_dir)
                res = {'id': job.id, 'status': 'failed', 'exit_code': None,
                       'error': f'error: {err}', 'seconds': 0.0}
            results[job.id] = res
            on_result(job, res)
    return results


# ----------------------------------------------------------- eval-depth's per-frame map

_RAY_READY: set[str] = set()


def _ray_frame_task(token: str, init: Callable[[Any], None], init_arg: Any,
                    fn: Callable[[Any], Any], task: Any) -> Any:
    if token not in _RAY_READY:       # once per worker process and map call
        init(init_arg)
        _RAY_READY.add(token)
    return fn(task)


def _ray_get(ray: Any, ref: Any) -> Any:
    """ray.get, with a task's own error re-raised as itself (one line, no remote traceback)."""
    from fsai_tools.errors import FsaiError

    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as err:
        cause = getattr(err, 'cause', None)
        if isinstance(cause, FsaiError):
            raise cause from None
        raise RunManyError(f'a Ray task failed ({type(cause).__name__}: {cause})') from None
    except ray.exceptions.RayError as err:
        line = str(err).strip().splitlines()[0] if str(err).strip() else ''
        raise RunManyError(f'a Ray worker died ({type(err).__name__}: {line[:160]})') from None


def frame_map(fn: Callable[[Any], Any], tasks: Iterable[Any], init: Callable[[Any], None],
              init_arg: Any, workers: int, executor: str = 'local',
              address: str | None = None) -> Iterator[Any]:
    """fn over tasks in order, each worker set up once by init(init_arg): a spawned process
    pool of ``workers`` processes, or Ray tasks on the cluster at ``address``."""
    if executor == 'ray':
        ray = import_ray()
        started = ray_connect(address)
        try:
            arg = ray.put(init_arg)
            token = uuid.uuid4().hex
            remote = ray.remote(_ray_frame_task).options(num_cpus=1)
            refs = [remote.remote(token, init, arg, fn, t) for t in tasks]
            for r in refs:
                yield _ray_get(ray, r)
        finally:
            if started:
                ray.shutdown()
        return
    if executor != 'local':
        raise RunManyError(f'--executor {executor}: choose local or ray')
    before = set(mp.active_children())
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context('spawn'), initializer=init,
                               initargs=(init_arg,))
    try:
        yield from pool.map(fn, tasks)
    except BaseException:
        # Ctrl-C, SIGTERM or a failed chunk: stop now, not after every queued task
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in set(mp.active_children()) - before:
            proc.terminate()
        raise
    pool.shutdown(wait=True)
