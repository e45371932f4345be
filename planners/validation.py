"""The one validation helper for settings: numbers, integers and choices, checked by name.

Every config dataclass of the project (planner, expert, env, learning) checks its fields in
``__post_init__`` with these functions, so a bad value always fails the same way: a
``ValueError`` that names the owner, the field and the offending value, e.g.
``PlannerConfig.time_budget must be a finite positive number, got -1``.

Booleans are refused where a number is asked for (``True`` is an ``int`` in Python).
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import Any

import numpy as np

__all__ = ["check_number", "check_int", "check_choice", "check_type"]

_REALS = (int, float, np.integer, np.floating)


def _bounds(lo, hi, lo_open: bool, hi_open: bool) -> str:
    if lo == 0 and lo_open and hi is None:
        return " positive"
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi}")
    return (" " + " and ".join(parts)) if parts else ""


def check_number(
    owner: str,
    name: str,
    value: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """``value`` as a float if it is a finite real within [lo, hi] (open ends as asked).

    >>> check_number("Cfg", "dt", 0.1, lo=0, lo_open=True)
    0.1
    """
    ok = isinstance(value, _REALS) and not isinstance(value, bool)
    if ok:
        x = float(value)
        ok = math.isfinite(x)
        if ok and lo is not None:
            ok = x > lo if lo_open else x >= lo
        if ok and hi is not None:
            ok = x < hi if hi_open else x <= hi
    if not ok:
        rng = _bounds(lo, hi, lo_open, hi_open)
        if rng == " positive":
            what = "a finite positive number"
        else:
            what = f"a finite number{rng}"
        raise ValueError(f"{owner}.{name} must be {what}, got {value!r}")
    return x


def check_int(
    owner: str, name: str, value: Any, lo: int | None = None, hi: int | None = None
) -> int:
    """``value`` as an int if it is an integer (not a bool) within [lo, hi]."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if ok and lo is not None:
        ok = value >= lo
    if ok and hi is not None:
        ok = value <= hi
    if not ok:
        raise ValueError(
            f"{owner}.{name} must be an integer{_bounds(lo, hi, False, False)}, got {value!r}"
        )
    return int(value)


def check_choice(owner: str, name: str, value: Any, choices: Collection) -> Any:
    """``value`` if it is one of ``choices``."""
    try:
        ok = value in choices
    except TypeError:  # unhashable value against a set
        ok = False
    if not ok:
        opts = ", ".join(repr(c) for c in choices)
        raise ValueError(f"{owner}.{name} must be one of {opts}, got {value!r}")
    return value


def check_type(owner: str, name: str, value: Any, kind: type | tuple[type, ...]) -> Any:
    """``value`` if it is an instance of ``kind``."""
    if not isinstance(value, kind):
        names = " or ".join(k.__name__ for k in kind) if isinstance(kind, tuple) else kind.__name__
        raise ValueError(f"{owner}.{name} must be a {names}, got {value!r}")
    return value
