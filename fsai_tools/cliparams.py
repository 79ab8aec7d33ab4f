"""Option types and defaults of the command line (no toolkit logic; click only).

- :class:`FiniteFloat`: a float in a range that refuses NaN and infinities.
- :func:`count`: an int in a range (``click.IntRange`` with the toolkit's wording).
- :class:`NameList`: a comma-separated list of known names that names the bad entry.
- :class:`default_of`: an option default read from an options dataclass when it is needed,
  so each default lives in one place and ``fsai --help`` stays fast (the module holding
  the dataclass is imported only to run the command or to print its help).
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Iterable
from typing import Any

import click


class FiniteFloat(click.FloatRange):
    """A finite float with optional bounds (``min_open``/``max_open``: bound excluded).

    ``click.FloatRange`` alone lets NaN through (every comparison with NaN is false);
    NaN and infinities are refused here first. ``--help`` shows the range.
    """

    name = 'float'

    def __init__(self, min: float | None = None, max: float | None = None,
                 min_open: bool = False, max_open: bool = False) -> None:
        super().__init__(min, max, min_open, max_open)

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> float:
        """The float, or a one-line refusal naming the value (and the range)."""
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f'{value!r} is not a number', param, ctx)
        if not math.isfinite(x):
            self.fail(f'{value!r} is not a finite number', param, ctx)
        return float(super().convert(x, param, ctx))


def count(min: int = 0, max: int | None = None) -> click.IntRange:
    """An int option from ``min`` to ``max`` (both included)."""
    return click.IntRange(min, max)


SEED = click.IntRange(0, 2**32 - 1)


class NameList(click.ParamType):
    """Comma-separated names from a fixed set (``names`` may be a callable, read lazily)."""

    name = 'names'

    def __init__(self, names: Iterable[str] | Callable[[], Iterable[str]]) -> None:
        self._names = names

    def names(self) -> list[str]:
        """The accepted names."""
        src = self._names() if callable(self._names) else self._names
        return list(src)

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        """A,B,... in the help."""
        return 'A,B,...'

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> tuple[str, ...]:
        """The names as a tuple (duplicates dropped), or a refusal naming the bad one."""
        if isinstance(value, tuple):
            return value
        parts = [p.strip() for p in str(value).split(',')]
        parts = [p for p in parts if p]
        known = self.names()
        for p in parts:
            if p not in known:
                self.fail(f'unknown {p!r}; choose from {", ".join(known)}', param, ctx)
        return tuple(dict.fromkeys(parts))


class default_of:
    """The default of ``field`` of dataclass ``cls`` in ``module``, read when first needed.

    click calls it for the option's value and prints ``str()`` of it in ``--help``.
    """

    def __init__(self, module: str, cls: str, field: str) -> None:
        self.module, self.cls, self.field = module, cls, field

    def __call__(self) -> Any:
        """The value (imports the module holding the dataclass)."""
        import dataclasses

        klass = getattr(importlib.import_module(self.module), self.cls)
        f = {x.name: x for x in dataclasses.fields(klass)}[self.field]
        if f.default is not dataclasses.MISSING:
            return f.default
        return f.default_factory()  # type: ignore[misc]

    def __str__(self) -> str:
        return str(self())
