"""Static checks of the code itself: mypy (strict on the typed packages) and ruff.

Both read their configuration from pyproject.toml (``[tool.mypy]``: which files, strict;
``[tool.ruff]``: the rule set), so running ``python -m mypy`` or ``python -m ruff check``
by hand gives the same answer as this test. A failure shows the tools' own report.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(tool: str, *args: str) -> subprocess.CompletedProcess[str]:
    """``python -m tool args`` in the repository root, or a skip when it is not installed."""
    if importlib.util.find_spec(tool) is None:
        pytest.skip(f'{tool} is not installed (pip install -e ".[test]")')
    return subprocess.run([sys.executable, '-m', tool, *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600, check=False)


def test_mypy_strict_packages_type_check() -> None:
    """mypy on the files [tool.mypy] names (strict), its cache in .mypy_cache."""
    res = _run('mypy')
    assert res.returncode == 0, f'mypy found problems:\n{res.stdout}{res.stderr}'


def test_ruff_lint_is_clean() -> None:
    """ruff's rule set of [tool.ruff.lint] on the package and the tests."""
    res = _run('ruff', 'check', '--no-fix', 'fsai_tools', 'tests')
    assert res.returncode == 0, f'ruff found problems:\n{res.stdout}{res.stderr}'
