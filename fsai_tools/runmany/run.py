"""``fsai run-many``: validate the SPEC, plan the jobs, run them, write the season report."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fsai_tools.progress import progress_bar
from fsai_tools.runmany import RunManyError
from fsai_tools.runmany.executors import EXECUTORS, import_ray, make_executor, run_graph
from fsai_tools.runmany.jobs import Job, expand, plan, run_lock, stored_result, sweep
from fsai_tools.runmany.season import collect, write_season
from fsai_tools.runmany.spec import load_spec


@dataclass
class RunManyReport:
    """What a run-many did."""

    out: Path
    jobs: list[Job]
    results: dict[str, dict[str, Any]]
    written: list[Path] = field(default_factory=list)
    swept: int = 0

    @property
    def failed(self) -> list[dict[str, Any]]:
        """Jobs that failed or could not run."""
        return [r for r in self.results.values() if r['status'] in ('failed', 'not run')]

    def lines(self) -> list[str]:
        """The summary printed by the CLI."""
        n = {s: sum(r['status'] == s for r in self.results.values())
             for s in ('ok', 'result', 'skipped', 'failed', 'not run')}
        out = [(f'{len(self.jobs)} jobs: {n["ok"] + n["result"]} ran ({n["result"]} with a '
               f'failing verdict, e.g. calib-check), {n["skipped"]} up to date, {n["failed"]} '
               f'failed, {n["not run"]} not run')]
        for r in self.results.values():
            if r['status'] == 'result':
                out.append(f'  result {r["id"]}: exit {r["exit_code"]}: {r["error"]}')
        for r in self.failed:
            out.append(f'  {r["status"].upper()} {r["id"]}: {r["error"]}')
        if self.swept:
            out.append(f'removed {self.swept} temporary folders of interrupted runs')
        out.append(f'season report: {self.out / "season.md"}')
        return out


def run_many(spec_path: Path, out: Path, executor: str = 'local', address: str | None = None,
             max_parallel: int | None = None, force: bool = False, progress: bool | None = None,
             entry: str = 'fsai_tools.cli') -> RunManyReport:
    """Run a SPEC into ``out``; ``entry`` names the module whose ``cli``/``main`` run the steps."""
    if executor not in EXECUTORS:
        raise RunManyError(f'--executor {executor}: choose {" or ".join(EXECUTORS)}')
    if max_parallel is not None and max_parallel < 1:
        raise RunManyError(f'--max-parallel {max_parallel}: must be 1 or more')
    if address is not None and executor != 'ray':
        raise RunManyError('--address is for --executor ray')
    if executor == 'ray':
        import_ray()                  # says how to install it, before anything is created
    spec = load_spec(Path(spec_path), executor, entry)
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise RunManyError(f'--out {out}: exists and is not a folder')
    for it in spec.inputs:
        if out == it.path or out.is_relative_to(it.path) or it.path.is_relative_to(out):
            raise RunManyError(f'--out {out}: overlaps input {it.path}; choose another folder')
    if executor == 'ray' and spec.shared is not None and not out.is_relative_to(spec.shared):
        raise RunManyError(f'--out {out}: not under shared {spec.shared}, which every Ray node '
                           'writes to')
    out.mkdir(parents=True, exist_ok=True)
    jobs = expand(spec, out, entry)
    with run_lock(out):
        swept = sweep(out, jobs)
        plan(jobs, out, force)
        ex = make_executor(executor, address, max_parallel)
        bar = progress_bar(total=len(jobs), unit='job', desc='run-many',
                           enabled=progress is not False)

        def done(job: Job, res: dict[str, Any]) -> None:
            if res['status'] == 'skipped':
                old = stored_result(out, job.id) or {}
                res.update(exit_code=old.get('exit_code'), was=old.get('status'))
            bar.update(1)

        try:
            results = run_graph(jobs, ex, out, entry, done)
        finally:
            ex.close()
            bar.close()
        report = RunManyReport(out, jobs, results, swept=swept)
        report.written = write_season(out, collect(jobs, results))
    return report
