"""The docs cannot go stale: README.md and docs/ are checked against the code and the files.

- every relative link (and image) resolves to a file or folder of the repository, and a
  ``#anchor`` to a heading of the page it names;
- every ``fsai ...`` line in a ```bash or ```console block, and each example of the README's
  command list, parses against the real click commands: the command exists, every option name
  exists, required arguments and options are given, and every value converts with the
  option's own type (choices, name lists, ranges); nothing is run;
- every ``reports/...`` path a page cites exists;
- every option of every command (from click) is mentioned in docs/ as ``--name``.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import click
import pytest

from fsai_tools.cli import cli

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / 'README.md', *(ROOT / 'docs').glob('*.md')])
DOCS = sorted((ROOT / 'docs').glob('*.md'))

_FENCE = re.compile(r'^```(\w*)\s*$')
_LINK = re.compile(r'!?\[[^\]]*\]\(([^)\s]+)(?:\s+"[^"]*")?\)')
_REPORT = re.compile(r'(?<![\w/.-])(reports/[\w./-]*[\w/])')
_UNSET = getattr(click.core, 'UNSET', None)  # click 8.2+: a parameter the line did not give
_FSAI = re.compile(r'^(?:\S*/)?fsai$')


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


def _prose(text: str) -> str:
    """The page without its fenced code blocks (links there are not links)."""
    out, in_code = [], False
    for line in text.splitlines():
        if _FENCE.match(line.strip()):
            in_code = not in_code
            continue
        if not in_code:
            out.append(line)
    return '\n'.join(out)


def _shell_blocks(text: str) -> list[tuple[int, str]]:
    """(line number, logical line) of every ```bash / ```console block, continuations joined."""
    lines, out, lang, start, buf = text.splitlines(), [], None, 0, ''
    for i, line in enumerate(lines, 1):
        m = _FENCE.match(line.strip())
        if m:
            lang = None if lang is not None else m.group(1)
            continue
        if lang not in ('bash', 'console', 'sh', 'shell'):
            continue
        if not buf:
            start = i
        stripped = line.rstrip()
        if stripped.endswith('\\'):
            buf += stripped[:-1] + ' '
            continue
        out.append((start, buf + stripped))
        buf = ''
    return out


def _fsai_commands(line: str) -> list[list[str]]:
    """Argument lists after ``fsai`` of each command of one shell line."""
    line = line.strip()
    if line.startswith('$ '):
        line = line[2:]
    try:
        words = shlex.split(line, comments=True)
    except ValueError as exc:
        raise AssertionError(f'{line!r}: not a shell line ({exc})') from exc
    commands, cur = [], []
    for w in [*words, '&&']:
        if w in ('&&', '||', ';', '|'):
            if cur:
                commands.append(cur)
            cur = []
        else:
            cur.append(w)
    found = []
    for cmd in commands:
        while cmd and re.match(r'^\w+=', cmd[0]):  # VAR=value fsai ...
            cmd = cmd[1:]
        if cmd and _FSAI.match(cmd[0]):
            found.append(cmd[1:])
    return found


def _check_fsai(args: list[str]) -> None:
    """Parse ``fsai ARGS`` with click's own parser and types; raise with the reason."""
    cmd: click.Command = cli
    path = ['fsai']
    while isinstance(cmd, click.Group):
        if args and args[0] in ('--help', '-h', '--version'):
            return
        if not args or args[0].startswith('-'):
            raise AssertionError(f'{" ".join(path)}: no command given')
        sub = cmd.get_command(click.Context(cmd), args[0])
        if sub is None:
            raise AssertionError(f'{" ".join(path)} has no command {args[0]!r}')
        path.append(args[0])
        cmd, args = sub, args[1:]
    name = ' '.join(path)
    if '--help' in args or '-h' in args:
        return
    # click's own parser (option names, arities, arguments) without make_context, which would
    # read every default (some from dataclasses whose modules import torch) and run callbacks;
    # a resilient context would hide unknown options, so the context is a plain one
    ctx = click.Context(cmd, info_name=name)
    try:
        opts, extra, _ = cmd.make_parser(ctx).parse_args(list(args))
    except click.UsageError as exc:
        raise AssertionError(f'{name}: {exc.format_message()}') from exc
    if extra:
        raise AssertionError(f'{name}: unexpected arguments {extra}')
    for param in cmd.params:
        raw = opts.get(param.name) if param.name else None
        if raw is None or raw == () or raw is _UNSET:
            if param.required:
                what = param.opts[0] if isinstance(param, click.Option) else param.name.upper()
                raise AssertionError(f'{name}: missing {what}')
            continue
        if isinstance(param.type, click.Path) and param.type.exists:
            continue  # a real file is not needed to show a command
        try:
            param.type_cast_value(ctx, raw)
        except click.BadParameter as exc:
            raise AssertionError(f'{name}: {param.opts[0] if param.opts else param.name}: '
                                 f'{exc.format_message()}') from exc


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a page (lower case, punctuation dropped, spaces to -)."""
    seen: dict[str, int] = {}
    out = set()
    for line in _prose(page.read_text()).splitlines():
        m = re.match(r'^#{1,6}\s+(.*?)\s*#*\s*$', line)
        if not m:
            continue
        slug = re.sub(r'[^\w\- ]', '', m.group(1).lower()).replace(' ', '-')
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f'{slug}-{n}')
    return out


def _walk(cmd: click.Command, path: list[str]) -> list[tuple[str, click.Command]]:
    if isinstance(cmd, click.Group):
        ctx = click.Context(cmd)
        out = []
        for n in cmd.list_commands(ctx):
            sub = cmd.get_command(ctx, n)
            assert sub is not None
            out += _walk(sub, [*path, n])
        return out
    return [(' '.join(path), cmd)]


def test_pages_exist() -> None:
    assert (ROOT / 'README.md').is_file() and DOCS


def test_readme_is_short_with_the_two_commands_first() -> None:
    lines = (ROOT / 'README.md').read_text().splitlines()
    assert len(lines) <= 250, f'README.md has {len(lines)} lines (at most 250)'
    first = '\n'.join(lines[:30])
    for command in ('bash scripts/setup.sh && .venv/bin/fsai demo',
                    'bash scripts/setup.sh && .venv/bin/python -m pytest'):
        assert command in first, f'README.md: {command!r} not in its first screen (30 lines)'
    # and they stay true: the script exists and installs the `fsai` entry point of cli.main
    assert (ROOT / 'scripts' / 'setup.sh').is_file()
    assert '.[test]' in (ROOT / 'scripts' / 'setup.sh').read_text()
    pyproject = (ROOT / 'pyproject.toml').read_text()
    assert re.search(r'^fsai = "fsai_tools\.cli:main"$', pyproject, re.M)


@pytest.mark.parametrize('page', PAGES, ids=_rel)
def test_relative_links_resolve(page: Path) -> None:
    bad = []
    for target in _LINK.findall(_prose(page.read_text())):
        if re.match(r'^[a-z][a-z0-9+.-]*:', target):
            continue  # http(s), mailto: not relative
        path, _, anchor = target.partition('#')
        dest = (page.parent / path) if path else page
        if not dest.exists():
            bad.append(target)
        elif anchor and dest.suffix == '.md' and anchor not in _anchors(dest):
            bad.append(f'{target} (no such heading)')
    assert not bad, f'{_rel(page)}: links that resolve to nothing: {bad}'


@pytest.mark.parametrize('page', PAGES, ids=_rel)
def test_command_lines_parse(page: Path) -> None:
    bad = []
    for lineno, line in _shell_blocks(page.read_text()):
        for args in _fsai_commands(line):
            try:
                _check_fsai(args)
            except AssertionError as exc:
                bad.append(f'{_rel(page)}:{lineno}: {exc}')
    assert not bad, '\n'.join(bad)


def test_readme_command_table_examples_parse() -> None:
    """The one-example column of the README's command list parses like a code block."""
    bad, n = [], 0
    for lineno, line in enumerate((ROOT / 'README.md').read_text().splitlines(), 1):
        cells = [c.strip() for c in line.split('|')]
        if not line.startswith('| `fsai') or len(cells) < 4:
            continue
        for example in re.findall(r'`(fsai [^`]+)`', cells[2]):
            n += 1
            try:
                _check_fsai(shlex.split(example)[1:])
            except AssertionError as exc:
                bad.append(f'README.md:{lineno}: {exc}')
    assert n >= 15 and not bad, '\n'.join(bad) or f'only {n} examples found'


@pytest.mark.parametrize('page', PAGES, ids=_rel)
def test_cited_reports_exist(page: Path) -> None:
    missing = sorted({p for p in _REPORT.findall(page.read_text())
                      if '*' not in p and not (ROOT / p.rstrip('/')).exists()})
    assert not missing, f'{_rel(page)} cites reports that do not exist: {missing}'


def test_every_option_is_documented() -> None:
    text = '\n'.join(p.read_text() for p in DOCS)
    missing = []
    for name, cmd in _walk(cli, ['fsai']):
        for param in cmd.params:
            if not isinstance(param, click.Option):
                continue
            for opt in [*param.opts, *param.secondary_opts]:
                if opt.startswith('--') and not re.search(re.escape(opt) + r'(?![\w-])', text):
                    missing.append(f'{name} {opt}')
    assert not missing, 'options not mentioned in docs/: ' + ', '.join(missing)


def test_checker_refuses_what_click_refuses() -> None:
    """The command-line check can fail: unknown commands, options and choices are caught."""
    _check_fsai(['eval-slam', 'data/sim0', '--out', 'runs/s', '--schedule', 'serial'])
    cases = {"has no command 'eval-slm'": ['eval-slm', 'data/sim0', '--out', 'r'],
             'No such option': ['eval-slam', 'data/sim0', '--out', 'r', '--rang-noise', '1'],
             'not one of': ['eval-slam', 'data/sim0', '--out', 'r', '--schedule', 'never'],
             "unknown 'nope'": ['eval-depth', 'data/sim0', '--out', 'r', '--tiers', 'lidar,nope'],
             'not in the range': ['eval-slam', 'data/sim0', '--out', 'r', '--miss-rate', '2'],
             'missing --out': ['eval-slam', 'data/sim0'],
             'missing DATASET': ['eval-slam', '--out', 'r'],
             'unexpected arguments': ['compare', 'a', 'b', 'c'],
             'requires an argument': ['eval-slam', 'data/sim0', '--out'],
             'no command given': ['train'],
             "'x' is not one of": ['train', 'yolo', 'data/sim0', '--out', 'r', '--model', 'x']}
    for why, args in cases.items():
        with pytest.raises(AssertionError, match=why):
            _check_fsai(args)
    assert _fsai_commands('bash scripts/setup.sh && .venv/bin/fsai demo  # the demo') == [['demo']]
