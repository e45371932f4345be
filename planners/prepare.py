"""One-time preparation of a machine for fast cold plans: ``python -m planners prepare``.

Two things a fresh ``python -m planners plan`` process would otherwise pay for every time:

* **Compiled OCP solvers.** The OCP's NLP functions run on CasADi's virtual machine unless a
  shared library compiled for the problem's structure is in the on-disk cache
  (:mod:`planners.optim.codegen`); every plan process loads what is there (the default
  ``SolverSettings.codegen = "cached"``), but compiling one takes tens of seconds to minutes,
  so it is done here, once. :data:`DEFAULT_SIZES` are the structures the public cases
  (tpcap, liom115) and the lot set actually solve: N_fe = 60 with 8 rows per node (every first
  solve and most refinement solves) and the same with 16 element-midpoint rows (the local
  repair); together 99.5 % of the 1528 solves of those 255 cases. Larger sizes (N_fe = 120,
  the "denser" recovery) are rare and can be asked for with ``--sizes``.
* **Bytecode.** Where ``PYTHONDONTWRITEBYTECODE`` is set (or the package folder was never
  byte-compiled), each process recompiles the package's sources (~0.1 s); this writes the
  ``.pyc`` files once (``compileall``), which Python then reads even with that variable set.

Idempotent: a size whose library is in the cache and loads is skipped (one that does not load
is compiled again). Interruptible: libraries appear only complete (atomic rename), a Ctrl-C
stops the compilers and removes their temporary folders. Without a C compiler it stops with a
one-line error (exit 1) before doing anything.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

__all__ = ["DEFAULT_SIZES", "Size", "parse_size", "prepare", "add_arguments", "run"]

#: N_fe:rows[:midpoint rows] of the libraries compiled by default (see the module docstring)
DEFAULT_SIZES = ("60:8", "60:8:16")


@dataclass(frozen=True)
class Size:
    """One OCP structure: ``n_fe`` elements, ``rows`` rows per node, ``mid`` rows per element
    midpoint (the local repair's), free ends (as every tunnel OCP of the stage)."""

    n_fe: int
    rows: int
    mid: int = 0

    def __str__(self) -> str:
        return f"{self.n_fe}:{self.rows}" + (f":{self.mid}" if self.mid else "")

    def describe(self) -> str:
        text = f"N_fe {self.n_fe}, {self.rows} rows per node"
        return text + (f" + {self.mid} midpoint rows" if self.mid else "")


def parse_size(text: str) -> Size:
    """``"60:8"`` or ``"60:8:16"`` (N_fe:rows per node[:midpoint rows]) as a :class:`Size`."""
    parts = text.strip().split(":")
    try:
        vals = [int(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) not in (2, 3) or vals[0] < 2 or vals[1] < 1 or (len(vals) == 3 and vals[2] < 0):
        raise ValueError(
            f"a size is N_FE:ROWS or N_FE:ROWS:MID with N_FE >= 2, ROWS >= 1, MID >= 0; "
            f"got {text!r}"
        )
    return Size(*vals)


def _byte_compile(echo) -> None:
    import compileall

    folder = Path(__file__).resolve().parent
    t0 = time.perf_counter()
    try:
        ok = compileall.compile_dir(str(folder), quiet=1, workers=1)
    except OSError as exc:  # an unwritable install: plans still run, only slower to start
        echo(f"bytecode: not written ({exc})")
        return
    n = sum(1 for _ in folder.rglob("*.py"))
    state = "" if ok else " (some files failed; see above)"
    echo(f"bytecode: {folder} ({n} modules) up to date in {time.perf_counter() - t0:.1f} s{state}")


def prepare(
    sizes=DEFAULT_SIZES,
    jobs: int = 1,
    solver: str | None = None,
    bytecode: bool = True,
    echo=print,
) -> int:
    """Compile the solver libraries of ``sizes`` (``Size`` or "N:R[:M]" strings) missing from
    the cache, ``jobs`` compilers at a time, for the stage's NLP solver (``solver``: default
    the configured one), and byte-compile the package. One line per size on ``echo``.
    Returns the exit status: 0 done, 1 no compiler or a compilation failed."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    from .optim import codegen
    from .optim.tunnel_ocp import row_problem
    from .tunnel_stage import OptimiserConfig
    from .tunnel_stage.attempts import attempt_settings

    sizes = [s if isinstance(s, Size) else parse_size(s) for s in sizes]
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs!r}")
    if codegen.compiler() is None:
        print(f"error: {codegen.no_compiler_message()}", file=sys.stderr)
        return 1
    if bytecode:
        _byte_compile(echo)
    folder = codegen.cache_dir()
    codegen.remove_stale_builds(folder)
    config = OptimiserConfig()
    name = config.solver.name if solver is None else solver
    total = len(sizes)
    todo = []  # (index, size, problem, key, replace_existing)
    for i, size in enumerate(sizes, 1):
        settings = replace(attempt_settings(config, size.n_fe, name), codegen="off")
        prob, _ = row_problem(size.n_fe, size.rows, settings, ends_free=True, n_mid=size.mid)
        key = prob.library_key()
        lib = codegen.cached_library(key, folder)
        head = f"[{i}/{total}] {size.describe()} ({name})"
        if lib is not None:
            check = prob.with_settings(replace(settings, codegen="cached"))
            if check.compiled:
                note = codegen.compile_note(key, folder)
                echo(f"{head}: already compiled, skipped ({lib.name}{'; ' + note if note else ''})")
                continue
            echo(f"{head}: {lib.name} does not load ({check.codegen_message}); compiling again")
        todo.append((i, size, prob, key, lib is not None))
    if not todo:
        echo(f"solvers: all {total} sizes compiled in {folder}")
        return 0
    echo(
        f"solvers: compiling {len(todo)} of {total} sizes into {folder} with {min(jobs, len(todo))} "
        "job(s); tens of seconds to minutes each"
    )
    failed = 0
    t_all = time.perf_counter()
    pool = ThreadPoolExecutor(max_workers=jobs)
    running: dict = {}
    builds: list = []
    try:
        for i, size, prob, key, again in todo:
            while len(running) >= jobs:  # generate the next one only when a compiler is free
                failed += _finish(wait(running, return_when=FIRST_COMPLETED).done, running, echo)
            build = codegen.LibraryBuild(key, folder)
            builds.append(build)
            if again:
                build.target.unlink(missing_ok=True)
            t0 = time.perf_counter()
            build.generate(prob._graph_solver())
            gen = time.perf_counter() - t0
            running[pool.submit(build.build)] = (
                f"[{i}/{total}] {size.describe()} ({name})",
                gen,
                build,
            )
        while running:
            failed += _finish(wait(running, return_when=FIRST_COMPLETED).done, running, echo)
    except BaseException:  # Ctrl-C: stop the compilers, leave nothing half-written
        for b in builds:
            b.cancel()
        pool.shutdown(wait=True, cancel_futures=True)
        for b in builds:
            b.cleanup()
        raise
    pool.shutdown(wait=True)
    echo(
        f"solvers: {len(todo) - failed}/{len(todo)} compiled in "
        f"{time.perf_counter() - t_all:.1f} s" + (f", {failed} failed" if failed else "")
    )
    return 1 if failed else 0


def _finish(done, running: dict, echo) -> int:  # (prepare's helper)
    failed = 0
    for fut in done:
        head, gen, build = running.pop(fut)
        try:
            lib = fut.result()
            echo(f"{head}: compiled in {build.seconds:.1f} s (C code {gen:.1f} s) -> {lib.name}")
        except Exception as exc:
            failed += 1
            msg = str(exc).strip().splitlines()
            echo(f"{head}: FAILED: {msg[0] if msg else type(exc).__name__}")
        finally:
            build.cleanup()
    return failed


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--sizes",
        nargs="+",
        default=list(DEFAULT_SIZES),
        metavar="N:R[:M]",
        help="OCP structures to compile: N_fe:rows per node[:midpoint rows] (default: "
        + " ".join(DEFAULT_SIZES)
        + ", what the shipped cases solve)",
    )
    p.add_argument(
        "--jobs", type=int, default=1, metavar="K", help="compilers run at once (default 1)"
    )
    p.add_argument(
        "--solver",
        choices=("fatrop", "ipopt"),
        default=None,
        help="NLP solver to compile for (default: the stage's, fatrop)",
    )
    p.add_argument(
        "--no-bytecode", action="store_true", help="do not byte-compile the package's sources"
    )


def run(args) -> int:
    """The ``prepare`` command (exit 0 done, 1 no compiler / a failure, 2 bad options,
    130 interrupted)."""
    try:
        sizes = [parse_size(s) for s in args.sizes]
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print(f"error: --jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    try:
        return prepare(sizes, args.jobs, args.solver, bytecode=not args.no_bytecode)
    except KeyboardInterrupt:
        print("interrupted: nothing half-written is left; run prepare again", file=sys.stderr)
        return 130
    except OSError as exc:  # e.g. an unwritable cache folder
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    ap = argparse.ArgumentParser(prog="python -m planners.prepare")
    add_arguments(ap)
    sys.exit(run(ap.parse_args()))
