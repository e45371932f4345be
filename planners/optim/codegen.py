"""Compiled NLP functions, built once per problem structure and cached on disk.

CasADi evaluates the NLP's functions (objective, constraints, their Jacobian and the Hessian
of the Lagrangian) in its virtual machine unless they are compiled. Compiling the C code CasADi
generates for one OCP size takes tens of seconds with the system C compiler (the functions
are unrolled over every stage), so it is done at most once per machine and problem structure:
the shared library is kept in a cache folder and loaded by every later process.

Two kinds of cache key, each also hashing the NLP solver's name (fatrop and ipopt ask for
different derivative functions), the CasADi version and the compiler flags:

* a **structure key** (:func:`structure_key`, what :class:`~planners.optim.StageProblem` uses
  when its caller describes the problem's structure, as the tunnel OCP does): the structure
  tuple (sizes, rows, form) and a hash of the source files that build the NLP
  (:data:`KEY_SOURCES` and the file of the path-constraint builder). It needs no expression
  graph, so a process that finds the library never builds one. Editing any of those files
  changes every key, so an old library is never loaded for a changed formulation.
* an **oracle key** (otherwise): a hash of the serialised NLP oracle (variables -> objective,
  constraints); it needs the graph built and serialised (~10 ms at N_fe = 60).

The other solver settings (tolerances, iteration limits, the initial barrier parameter) are not
in the key: they are solver options passed at load time, and the generated code is the same
for all of them (checked: byte for byte, apart from the file's name prefix).

Where to: ``$TUNNELPARK_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/tunnelpark`` or
``~/.cache/tunnelpark``, in a sub-folder per CasADi version. Nothing here runs at import
time; a machine without a C compiler (or with an unwritable cache) simply keeps the virtual
machine (:func:`compiler_available` says which).
"""

from __future__ import annotations

import os
import threading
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
    "structure_key",
    "source_digest",
    "KEY_SOURCES",
    "has_libraries",
    "cached_library",
    "compile_library",
    "compile_note",
    "LibraryBuild",
    "remove_stale_builds",
    "no_compiler_message",
]

COMPILE_FLAGS = ("-O1",)  # -O2 compiles 2.5x longer for no measurable gain here

_HERE = Path(__file__).resolve().parent
#: the source files (besides the path builder's own) whose bytes enter every structure key:
#: the generic NLP (stage_problem), the dynamics (kinematics) and this module
KEY_SOURCES = (
    _HERE / "stage_problem.py",
    _HERE.parent / "kinematics.py",
    _HERE / "codegen.py",
)
_digests: dict[tuple[str, ...], str] = {}
_generate_lock = threading.Lock()  # generate_dependencies writes into the working directory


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


def source_digest(files=()) -> str:
    """A hash of the bytes of :data:`KEY_SOURCES` and ``files`` (read once per process)."""
    import hashlib

    names = tuple(sorted({str(Path(f).resolve()) for f in (*KEY_SOURCES, *files)}))
    digest = _digests.get(names)
    if digest is None:
        h = hashlib.sha256()
        for name in names:
            h.update(Path(name).name.encode() + b"\0" + Path(name).read_bytes() + b"\0")
        digest = _digests[names] = h.hexdigest()
    return digest


def structure_key(
    structure: tuple, solver: str, files=(), flags: tuple[str, ...] = COMPILE_FLAGS
) -> str:
    """A hash naming the library of one NLP from its structure (no expression graph needed):
    ``structure`` (a tuple of ints, bools and strings that, with the code of the hashed source
    files, determines the NLP), the solver's name, the CasADi version, the compiler flags and
    :func:`source_digest` of ``files``. Raises ``OSError`` when a source file cannot be read."""
    import hashlib

    for v in structure:
        if not isinstance(v, (int, str, bool, type(None))):
            raise TypeError(f"structure entries must be int, str, bool or None, got {v!r}")
    h = hashlib.sha256()
    h.update(f"structure|{structure!r}|{solver}|{ca.__version__}|{' '.join(flags)}|".encode())
    h.update(source_digest(files).encode())
    return "s" + h.hexdigest()[:24]


def library_key(
    oracle: ca.Function | tuple, solver: str, flags: tuple[str, ...] = COMPILE_FLAGS, files=()
) -> str:
    """A hash naming the library of one NLP: from its oracle's definition (a Function) or,
    given a structure tuple, :func:`structure_key`; with the solver, CasADi and the flags."""
    if isinstance(oracle, tuple):
        return structure_key(oracle, solver, files, flags)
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


def no_compiler_message() -> str:
    """The one-line reason :func:`compiler` found none."""
    cc = os.environ.get("CC")
    if cc:
        return f"no C compiler: $CC is {cc!r}, which is not an executable on the PATH"
    return "no C compiler: 'cc' is not on the PATH (install gcc or clang, or set $CC)"


def compile_library(
    solver: ca.Function,
    key: str,
    directory: Path | None = None,
    flags: tuple[str, ...] = COMPILE_FLAGS,
    timeout: float = 900.0,
    replace_existing: bool = False,
) -> Path:
    """Generate the C code of ``solver``'s NLP functions, compile it and store it under ``key``.

    Safe against concurrent processes and threads and against interruption: each compiles in
    its own temporary folder inside the cache folder (removed on the way out), and the library
    appears under its name only by an atomic rename, complete. Returns the library's path; an
    existing one is kept unless ``replace_existing`` (e.g. a file that does not load). Raises
    ``RuntimeError`` when there is no compiler or compilation fails; the caller keeps the
    uncompiled solver then. (:class:`LibraryBuild` is the same in two steps.)
    """
    target = _library_path(key, directory)
    if target.is_file() and not replace_existing:
        return target
    job = LibraryBuild(key, directory, flags, timeout)
    try:
        job.generate(solver)
        return job.build()
    finally:
        job.cleanup()


class LibraryBuild:
    """One library in two steps, for compiling several at once: :meth:`generate` (CasADi's C
    code, in the calling thread) and :meth:`build` (the C compiler, a subprocess: may run in a
    worker thread), then :meth:`cleanup` (always; removes the temporary folder). :meth:`cancel`
    stops a running compiler (an interrupted prepare). Nothing appears under the library's
    name until it is complete (atomic rename)."""

    def __init__(
        self,
        key: str,
        directory: Path | None = None,
        flags: tuple[str, ...] = COMPILE_FLAGS,
        timeout: float = 900.0,
    ):
        self.cc = compiler()
        if self.cc is None:
            raise RuntimeError(no_compiler_message())
        self.key = key
        self.target = _library_path(key, directory)
        self.flags = tuple(flags)
        self.timeout = timeout
        self.seconds = float("nan")  # the compiler's wall time
        self._tmp: Path | None = None
        self._proc = None
        self._cancelled = False

    def generate(self, solver: ca.Function) -> None:
        import tempfile

        self.target.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix="tp_codegen_", dir=self.target.parent))
        with _generate_lock:  # the working directory is the process's, not the thread's
            cwd = os.getcwd()
            try:
                os.chdir(self._tmp)  # generate_dependencies writes into the working directory
                solver.generate_dependencies("nlp.c")
            finally:
                os.chdir(cwd)

    def build(self) -> Path:
        import subprocess

        if self._tmp is None:
            raise RuntimeError("LibraryBuild.build before generate")
        src, out = self._tmp / "nlp.c", self._tmp / "nlp.so"
        t0 = time.perf_counter()
        cmd = [self.cc, *self.flags, "-fPIC", "-shared", str(src), "-o", str(out)]
        # its own process group, so that stopping it stops the compiler proper (cc1) as well
        self._proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
        )
        if self._cancelled:  # cancelled between the check and the start
            self._kill()
        try:
            _, err = self._proc.communicate(timeout=self.timeout)
        except subprocess.TimeoutExpired:
            self._kill()
            self._proc.communicate()
            raise RuntimeError(
                f"compiling the NLP functions took over {self.timeout:.0f} s"
            ) from None
        except BaseException:  # e.g. a Ctrl-C in this thread: no compiler left running
            self._kill()
            raise
        code = self._proc.returncode
        if self._cancelled:
            raise RuntimeError("compilation cancelled")
        if code != 0 or not out.is_file():
            raise RuntimeError(f"compiling the NLP functions failed ({code}): {err[-500:]}")
        self.seconds = time.perf_counter() - t0
        note = self._tmp / "note.txt"
        note.write_text(
            f"compiled in {self.seconds:.1f} s with {self.cc} {' '.join(self.flags)}\n",
            encoding="utf-8",
        )
        os.replace(out, self.target)
        os.replace(note, self.target.with_suffix(".txt"))
        return self.target

    def cancel(self) -> None:
        self._cancelled = True
        self._kill()

    def _kill(self) -> None:
        import signal

        proc = self._proc
        if proc is None or proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the driver and the compiler it started
        except OSError:
            proc.kill()

    def cleanup(self) -> None:
        import shutil

        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


def remove_stale_builds(directory: Path | None = None, older_than: float = 7200.0) -> int:
    """Remove temporary build folders left by a killed process (older than ``older_than``
    seconds; a running build is younger). Returns how many were removed."""
    import shutil

    folder = cache_dir() if directory is None else Path(directory)
    removed = 0
    try:
        stale = [
            d
            for d in folder.glob("tp_codegen_*")
            if d.is_dir() and time.time() - d.stat().st_mtime > older_than
        ]
    except OSError:
        return 0
    for d in stale:
        shutil.rmtree(d, ignore_errors=True)
        removed += 1
    return removed


def compile_note(key: str, directory: Path | None = None) -> str:
    """What :func:`compile_library` noted next to the library ("" when nothing)."""
    try:
        return _library_path(key, directory).with_suffix(".txt").read_text("utf-8").strip()
    except OSError:
        return ""
