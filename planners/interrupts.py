"""Keeping a Ctrl-C a stop when it lands inside compiled code.

A signal that arrives while compiled code runs (numba's scene draws, a CasADi solve, a Python
callback inside either) raises its ``KeyboardInterrupt`` from the handler inside that call; the
call then returns with the exception set and Python reports a ``SystemError`` caused by it.
Code that turns a task's or a solver's exceptions into results calls :func:`reraise_interrupt`
first, so that it never turns a stop into a failed result.
"""

from __future__ import annotations

__all__ = ["reraise_interrupt"]


def reraise_interrupt(exc: BaseException) -> None:
    """Raise the ``KeyboardInterrupt`` (Ctrl-C, or SIGTERM where a handler raises one) that
    ``exc`` wraps, if any; else return.

    A signal that lands while compiled code runs (numba's scene draws, CasADi's solvers) raises
    from its handler inside that call; the call then returns with the exception set and Python
    reports a ``SystemError`` caused by the ``KeyboardInterrupt``. A handler that turns a task's
    exceptions into results calls this first, so that it never swallows a stop."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            raise e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
