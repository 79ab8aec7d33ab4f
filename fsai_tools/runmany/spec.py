"""SPEC.yaml: what to run on which recordings, parsed and validated before any job starts.

    inputs: [day*/run*.mcap, data/old_day]   # globs, relative to the SPEC's folder
    shared: /mnt/season                      # optional: the path every Ray node mounts
    steps:
      ingest: {options: {require: right,lidar}}
      eval-depth: {options: {tiers: [lidar, mono-bbox]}}
      eval-slam:
        options: {variants: ekf-jcbb}
        grid: {range-noise: [0.1, 0.3], latency-ms: [0, 60]}
      calib-check: {}

Option names are the CLI's (``range-noise`` for ``--range-noise``) and are checked against
the click command's own parameters; values are converted by the command's own types, so a
bad value fails here too. A string value ``{STEP}`` (e.g. ``boxes: '{detect}'``) is that
step's output for the same input, and makes this step wait for it. Every error is one line
naming the key, e.g. ``SPEC.yaml: steps.eval-slam.grid.rang-noise: ...``.
"""

from __future__ import annotations

import glob
import importlib
import itertools
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click
import yaml

from fsai_tools.runmany import RunManyError
from fsai_tools.runmany.steps import STEPS, Step

TOP_KEYS = ('inputs', 'steps', 'shared')
STEP_KEYS = ('options', 'grid', 'name')
SET_BY_RUN_MANY = ('out', 'force', 'quiet', 'help')
SIDE_OUTPUTS = ('json', 'plot', 'write-rig')   # files a job would write outside --out
DEFAULT_NAMES = {'ingest': 'dataset'}   # output names that differ from the step's
REF = re.compile(r'\{([A-Za-z][A-Za-z0-9 _-]*)\}')


@dataclass
class StepConfig:
    """One entry of ``steps``: a command, its options and its grid."""

    name: str                          # output name (the step name unless `name:` is given)
    step: str                          # key of STEPS
    options: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    refs: tuple[str, ...] = ()         # names of steps whose outputs the options use

    @property
    def spec(self) -> Step:
        """The step table's entry."""
        return STEPS[self.step]

    def points(self) -> list[dict[str, Any]]:
        """Every combination of the grid (one empty point without a grid)."""
        keys = list(self.grid)
        return [dict(zip(keys, vals)) for vals in itertools.product(*self.grid.values())]


@dataclass
class InputItem:
    """One recording or dataset a glob matched."""

    name: str
    path: Path
    is_dataset: bool


@dataclass
class Spec:
    """A validated SPEC."""

    path: Path
    inputs: list[InputItem]
    steps: list[StepConfig]
    shared: Path | None = None


def cli_group(entry: str = 'fsai_tools.cli') -> click.Group:
    """The fsai click group of the module named ``entry`` (given by the caller, not imported)."""
    return importlib.import_module(entry).cli


def command_of(group: click.Group, step: Step) -> click.Command:
    """The click command a step runs."""
    cmd: click.Command = group
    for part in step.command:
        cmd = cmd.commands[part]  # type: ignore[attr-defined]
    return cmd


def option_names(cmd: click.Command) -> dict[str, click.Option]:
    """The command's options by their CLI name without dashes (range-noise, force)."""
    out = {}
    for p in cmd.params:
        if isinstance(p, click.Option):
            for o in p.opts:
                if o.startswith('--'):
                    out[o[2:]] = p
    return out


def to_args(cmd: click.Command, options: dict[str, Any]) -> list[str]:
    """Options as CLI arguments: flags by truth, lists joined by commas."""
    names = option_names(cmd)
    args: list[str] = []
    for key, value in options.items():
        param = names[key]
        if param.is_flag:
            if value:
                args.append(f'--{key}')
            continue
        if isinstance(value, (list, tuple)):
            value = ','.join(str(v) for v in value)
        args += [f'--{key}', str(value)]
    return args


def _fail(spec: Path, key: str, msg: str) -> RunManyError:
    return RunManyError(f'{spec}: {key}: {msg}')


def _scalar_ok(v: Any) -> bool:
    return isinstance(v, (str, int, float, bool)) or (
        isinstance(v, list) and all(isinstance(x, (str, int, float)) for x in v))


def _check_options(path: Path, key: str, cmd: click.Command, step_name: str,
                   options: Any) -> dict[str, Any]:
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise _fail(path, key, f'must be a mapping of {step_name} options, not {options!r}')
    names = option_names(cmd)
    out = {}
    for k, v in options.items():
        name = str(k).lstrip('-')
        if name in SET_BY_RUN_MANY or (name == 'json' and STEPS[step_name].out_option == '--json'):
            raise _fail(path, f'{key}.{k}', f'--{name} is set by run-many; remove it')
        if name in SIDE_OUTPUTS and name in names:
            raise _fail(path, f'{key}.{k}', f'--{name} would write outside --out (and every job '
                        'of a grid the same file); each job\'s results are in its run folder '
                        'and season.json: remove it')
        if name not in names:
            known = ', '.join(sorted(n for n in names if n not in SET_BY_RUN_MANY))
            raise _fail(path, f'{key}.{k}', f'fsai {step_name} has no option --{name} '
                        f'(its options: {known})')
        out[name] = v
    return out


def _step_list(path: Path, raw: Any) -> list[tuple[str, Any, str]]:
    """(key for messages, step name, config) for a mapping or a list of one-key mappings."""
    if isinstance(raw, dict):
        return [(f'steps.{k}', str(k), v) for k, v in raw.items()]
    if isinstance(raw, list):
        out = []
        for i, item in enumerate(raw):
            if isinstance(item, str):
                out.append((f'steps[{i}]', item, {}))
            elif isinstance(item, dict) and len(item) == 1:
                k, v = next(iter(item.items()))
                out.append((f'steps[{i}].{k}', str(k), v))
            else:
                raise _fail(path, f'steps[{i}]', 'each step is one `name: {options, grid}` mapping')
        return out
    raise _fail(path, 'steps', 'must be a mapping (or list) of steps, e.g. {eval-slam: {}}')


def _parse_steps(path: Path, raw: Any, group: click.Group) -> list[StepConfig]:
    steps: list[StepConfig] = []
    for key, name, conf in _step_list(path, raw):
        if name not in STEPS:
            raise _fail(path, key, f'unknown step {name!r}; steps: {", ".join(STEPS)}')
        conf = {} if conf is None else conf
        if not isinstance(conf, dict):
            raise _fail(path, key, 'must be a mapping with options: and grid:')
        for k in conf:
            if k not in STEP_KEYS:
                raise _fail(path, f'{key}.{k}', f'unknown key; a step has {", ".join(STEP_KEYS)}')
        cmd = command_of(group, STEPS[name])
        options = _check_options(path, f'{key}.options', cmd, name, conf.get('options'))
        grid = _check_options(path, f'{key}.grid', cmd, name, conf.get('grid'))
        for k, vals in grid.items():
            if not isinstance(vals, list) or not vals:
                raise _fail(path, f'{key}.grid.{k}', 'a grid gives a non-empty list of values')
            if k in options:
                raise _fail(path, f'{key}.grid.{k}', 'is also in options; give it in one place')
        values = [('options', k, v) for k, v in options.items()]
        values += [('grid', k, x) for k, vs in grid.items() for x in vs]
        for where, k, v in values:
            if not _scalar_ok(v):
                raise _fail(path, f'{key}.{where}.{k}', f'{v!r}: give a number, a string, '
                            "true/false or a list of them (in YAML's {...} a comma separates "
                            "entries: write [a, b] or quote 'a,b')")
        out_name = str(conf.get('name', DEFAULT_NAMES.get(name, name))).replace(' ', '-')
        if not re.fullmatch(r'[A-Za-z0-9][A-Za-z0-9._-]*', out_name):
            raise _fail(path, f'{key}.name', f'{out_name!r}: use letters, digits, ., _ and -')
        if any(s.name == out_name for s in steps):
            raise _fail(path, key, f'a second step named {out_name!r}; give one a `name:`')
        refs = []
        for k, v in options.items():
            for ref in REF.findall(v) if isinstance(v, str) else ():
                ref = ref.replace(' ', '-')
                target = next((s for s in steps if s.name == ref), None)
                if target is None:
                    raise _fail(path, f'{key}.options.{k}', f'{{{ref}}} names no earlier step')
                if target.grid:
                    raise _fail(path, f'{key}.options.{k}', f'{{{ref}}} has a grid: which of its '
                                'outputs is meant? give that step one point')
                refs.append(ref)
        steps.append(StepConfig(out_name, name, options, grid, tuple(refs)))
    if not steps:
        raise _fail(path, 'steps', 'no step given')
    if sum(s.step == 'ingest' for s in steps) > 1:
        raise _fail(path, 'steps', 'one ingest step at most')
    return steps


def _input_names(paths: list[Path]) -> list[str]:
    """Each input's output name: its name (a file's stem), with as many parent folders as
    make it distinct (day1/run1.mcap and day2/run1.mcap: day1-run1, day2-run1)."""
    parts = [[*p.parent.parts[1:], p.stem if p.is_file() else p.name] for p in paths]
    depth = [1] * len(paths)
    while True:
        names = ['-'.join(pp[-d:]) for pp, d in zip(parts, depth)]
        dup = {n for n in names if names.count(n) > 1}
        grow = [i for i, n in enumerate(names) if n in dup and depth[i] < len(parts[i])]
        if not grow:
            return names
        for i in grow:
            depth[i] += 1


def _parse_inputs(path: Path, raw: Any) -> list[InputItem]:
    if isinstance(raw, str):
        raw = [raw]
    if not isinstance(raw, list) or not raw or not all(isinstance(g, str) for g in raw):
        raise _fail(path, 'inputs', 'give a list of globs of bags or datasets')
    found: list[Path] = []
    for i, pattern in enumerate(raw):
        full = pattern if Path(pattern).is_absolute() else str(path.parent / pattern)
        matches = sorted(Path(m).resolve() for m in glob.glob(full, recursive=True))
        if not matches:
            raise _fail(path, f'inputs[{i}]', f'{pattern!r} matches nothing (globs are relative '
                        f'to {path.parent})')
        found += [m for m in matches if m not in found]
    names = _input_names(found)
    for n in names:
        if names.count(n) > 1:
            raise _fail(path, 'inputs', f'two inputs are named {n!r}; outputs are named after '
                        'inputs: rename one')
    return [InputItem(n, m, (m / 'dataset.json').is_file()) for n, m in zip(names, found)]


def _validate_args(path: Path, group: click.Group, spec: Spec) -> None:
    """Let each command's own click types convert every option value (no command runs)."""
    for s in spec.steps:
        cmd = command_of(group, s.spec)
        for point in s.points():
            opts = {**s.options, **point}
            args = ['x', *to_args(cmd, opts), s.spec.out_option, 'x']
            try:
                ctx = cmd.make_context(s.step, args, resilient_parsing=False)
                ctx.close()
            except click.ClickException as err:
                where = ', '.join(f'{k}={v}' for k, v in point.items())
                raise _fail(path, f'steps.{s.name}' + (f' ({where})' if where else ''),
                            err.format_message().replace('\n', ' ')) from None


def load_spec(path: Path, executor: str = 'local', entry: str = 'fsai_tools.cli') -> Spec:
    """Read and validate a SPEC; raises RunManyError (one line naming the key)."""
    path = Path(path)
    if not path.is_file():
        raise RunManyError(f'{path}: no such SPEC file')
    try:
        raw = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        where = getattr(err, 'problem_mark', None)
        at = f' at line {where.line + 1}' if where is not None else ''
        raise RunManyError(f'{path}: not valid YAML{at}; check the SPEC') from None
    if not isinstance(raw, dict):
        raise RunManyError(f'{path}: a SPEC is a mapping with inputs: and steps:')
    for k in raw:
        if k not in TOP_KEYS:
            raise _fail(path, str(k), f'unknown key; a SPEC has {", ".join(TOP_KEYS)}')
    for k in ('inputs', 'steps'):
        if k not in raw:
            raise _fail(path, k, 'missing')
    group = cli_group(entry)
    steps = _parse_steps(path, raw['steps'], group)
    inputs = _parse_inputs(path, raw['inputs'])
    has_ingest = any(s.step == 'ingest' for s in steps)
    for it in inputs:
        if not it.is_dataset and not has_ingest:
            raise _fail(path, 'inputs', f'{it.path} is a recording, not a dataset: add an ingest '
                        'step')
    shared = None
    if raw.get('shared') is not None:
        shared = Path(str(raw['shared']))
        shared = (shared if shared.is_absolute() else path.parent / shared).resolve()
        if not shared.is_dir():
            raise _fail(path, 'shared', f'{shared} is not a folder')
        if executor == 'ray':
            for it in inputs:
                if not it.path.is_relative_to(shared):
                    raise _fail(path, 'shared', f'input {it.path} is not under {shared}, which '
                                'every Ray node reads; copy it there')
    spec = Spec(path, inputs, steps, shared)
    _validate_args(path, group, spec)
    return spec
