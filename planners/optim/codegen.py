"""Compiled NLP functions, built once per problem structure and cached on disk.

CasADi evaluates the NLP's functions (objective, constraints, their Jacobian and the Hessian
of the Lagrangian) in its virtual machine unless they are compiled. Compiling the C code CasADi
generates for one OCP size takes tens of seconds with the system C compiler (the functions
are unrolled over every stage), so it is done at most once per machine and problem structure:
the shared library is kept in a cache folder and loaded by every later process.

The cache key is a hash of the serialised NLP oracle (variables -> objective, constraints),
the NLP solver's name (fatrop and ipopt ask for different derivative functions), the CasADi
version and the compiler flags. A different formulation therefore never meets an old library.

Where to: ``$TUNNELPARK_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/tunnelpark`` or
``~/.cache/tunnelpark``, in a sub-folder per CasADi version. Nothing here runs at import
time; a machine without a C compiler (or with an unwritable cache) simply keeps the virtual
machine (:func:`compiler_available` says which).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import casadi as ca

from .settings import CODEGEN_MODES

__all__ = [
    "CODEGEN_MODES",
    "COMPILE_FLAGS",
    "cache_dir",
    "compiler",
    "compiler_available",
    "library_key",
    "has_libraries",
    "cached_library",
    "compile_library",
]

COMPILE_FLAGS = ("-O1",)  # -O2 compiles 2.5x longer for no measurable gain here


def cache_dir() -> Path:
    """The folder of compiled libraries (read from the environment at each call)."""
    root = os.environ.get("TUNNELPARK_CACHE_DIR")
    if root:
        base = Path(root)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = (Path(xdg) if xdg else Path.home() / ".cache") / "tunnelpark"
    return base / f"casadi-{ca.__version__}"


def compiler() -> str | None:
    """The C compiler used (``$CC`` or ``cc``), or None when there is none on the PATH."""
    import shutil  # (here: a plan that loads no library imports none of these)

    return shutil.which(os.environ.get("CC", "cc"))


def compiler_available() -> bool:
    return compiler() is not None


def library_key(oracle: ca.Function, solver: str, flags: tuple[str, ...] = COMPILE_FLAGS) -> str:
    """A hash naming the library of one NLP: the oracle's definition, solver, CasADi, flags."""
    import hashlib

    h = hashlib.sha256()
    h.update(oracle.serialize().encode())
    h.update(f"|{solver}|{ca.__version__}|{' '.join(flags)}".encode())
    return h.hexdigest()[:24]


def _library_path(key: str, directory: Path | None = None) -> Path:
    return (cache_dir() if directory is None else Path(directory)) / f"nlp_{key}.so"


def has_libraries(directory: Path | None = None) -> bool:
    """Whether the cache folder holds any compiled library at all. Cheap (one folder listing),
    unlike :func:`library_key` (which serialises the whole NLP: ~10 ms at N_fe = 60), so a
    machine that never compiled skips the key."""
    folder = cache_dir() if directory is None else Path(directory)
    try:
        return any(folder.glob("nlp_*.so"))
    except OSError:
        return False


def cached_library(key: str, directory: Path | None = None) -> Path | None:
    """The compiled library of ``key`` if it is in the cache, else None."""
    path = _library_path(key, directory)
    return path if path.is_file() else None


def compile_library(
    solver: ca.Function,
    key: str,
    directory: Path | None = None,
    flags: tuple[str, ...] = COMPILE_FLAGS,
    timeout: float = 900.0,
) -> Path:
    """Generate the C code of ``solver``'s NLP functions, compile it and store it under ``key``.

    Safe against concurrent processes (each compiles into its own temporary file, then an
    atomic rename). Returns the library's path. Raises ``RuntimeError`` when there is no
    compiler or compilation fails; the caller keeps the uncompiled solver then.
    """
    import subprocess
    import tempfile

    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set $CC or install cc)")
    target = _library_path(key, directory)
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="tp_codegen_", dir=target.parent) as tmp:
        src = Path(tmp) / "nlp.c"
        out = Path(tmp) / "nlp.so"
        cwd = os.getcwd()
        try:
            os.chdir(tmp)  # generate_dependencies writes into the working directory
            solver.generate_dependencies("nlp.c")
        finally:
            os.chdir(cwd)
        t0 = time.perf_counter()
        proc = subprocess.run(
            [cc, *flags, "-fPIC", "-shared", str(src), "-o", str(out)],
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        if proc.returncode != 0 or not out.is_file():
            raise RuntimeError(
                f"compiling the NLP functions failed ({proc.returncode}): {proc.stderr[-500:]}"
            )
        os.replace(out, target)
        (target.parent / f"{target.stem}.txt").write_text(
            f"compiled in {time.perf_counter() - t0:.1f} s with {cc} {' '.join(flags)}\n",
            encoding="utf-8",
        )
    return target
