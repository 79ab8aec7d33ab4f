"""The import layering contract: layers import one way (read from the source, imports inside
functions included)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'fsai_tools'

# (importer prefix, forbidden prefixes, allowed exceptions), module names relative to fsai_tools
RULES = [
    ('metrics', ('',), ('metrics', 'geometry', 'errors')),
    ('geometry', ('',), ('errors',)),
    ('pipelines', ('evals', 'cli', 'demo'), ()),
    ('datasets', ('pipelines', 'evals', 'cli', 'demo'), ()),
    ('', ('cli',), ()),
]


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE).with_suffix('')
    parts = rel.parts[:-1] if rel.name == '__init__' else rel.parts
    return '.'.join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module relative to fsai_tools) of every fsai_tools import in the file."""
    tree = ast.parse(path.read_text(), str(path))
    package = _module_name(path).split('.')
    if path.name != '__init__.py':
        package = package[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                names = ['fsai_tools.' + '.'.join([*base, node.module or ''] if base else
                                                  [node.module or ''])]
            else:
                names = [node.module or '']
                # `from fsai_tools import cli` imports a module too
                if node.module == 'fsai_tools':
                    names = [f'fsai_tools.{a.name}' for a in node.names]
        else:
            continue
        for n in names:
            if n == 'fsai_tools' or n.startswith('fsai_tools.'):
                out.append((node.lineno, n.removeprefix('fsai_tools').lstrip('.')))
    return out


def _inside(name: str, prefix: str) -> bool:
    return prefix == '' or name == prefix or name.startswith(prefix + '.')


def violations() -> list[str]:
    """Every import that breaks a rule, as 'file:line imports module (rule)'."""
    out = []
    for path in sorted(PACKAGE.rglob('*.py')):
        me = _module_name(path)
        for line, target in _imports(path):
            if target in ('', '__init__'):
                continue
            for importer, forbidden, allowed in RULES:
                if not _inside(me, importer) or _inside(target, me):
                    continue
                if any(_inside(target, a) for a in allowed):
                    continue
                if any(_inside(target, f) for f in forbidden):
                    out.append(f'{path.relative_to(PACKAGE.parent)}:{line} imports '
                               f'fsai_tools.{target} ({importer or "everything"} must not)')
    return out


def test_layers_import_one_way() -> None:
    bad = violations()
    assert not bad, '\n'.join(bad)


@pytest.mark.parametrize(('source', 'expected'), [
    ('from fsai_tools.evals.common import time_blocks\n', True),
    ('def f():\n    from fsai_tools import cli\n', True),
    ('from ...evals import depth\n', True),
    ('from fsai_tools.geometry import project\n', False),
])
def test_the_check_sees_a_bad_import(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     source: str, expected: bool) -> None:
    """A planted import in a pipelines module is reported (the contract can fail)."""
    root = tmp_path / 'fsai_tools'
    (root / 'pipelines' / 'depth').mkdir(parents=True)
    (root / 'pipelines' / 'depth' / 'planted.py').write_text(source)
    monkeypatch.setattr(__name__ + '.PACKAGE', root)
    assert bool(violations()) is expected
