"""Run independent tasks (episodes) in this process, in local worker processes or on Ray actors,
behind one interface, losing at most the task of a worker that dies or hangs.

:class:`TaskPool` is the one task runner; :func:`run_tasks` is one :meth:`TaskPool.map` with a
pool made for it::

    run_tasks(fn, payloads, init, init_args, workers=N, backend="local" | "ray")

Every worker builds its state once, ``state = init(*init_args)`` (envs, experts and their
solvers, policies), and keeps it warm across tasks and across :meth:`TaskPool.map` calls; each
task is ``fn(state, payload)``. Backends:

* ``"local"``: ``workers <= 1`` runs in this process; more start that many processes (fork where
  the parent has not imported torch, else spawn), each handed one task at a time over its own
  pipe, so that the task of a worker that dies (an exception in its set-up, a signal,
  ``os._exit``) or that runs past ``task_timeout`` seconds (its worker is killed) is known,
  reported as a :class:`TaskError` and the worker replaced.
* ``"ray"`` (``pip install 'tunnelpark[ray]'``): one Ray actor per worker, each holding its
  state like a local worker; ``workers=None`` uses every CPU the Ray cluster has. ``address``
  ``"local"`` (or None) starts a Ray instance on this machine.

Results come back in payload order whatever the backend and number of workers, so a seeded run
gives the same numbers. SIGINT (Ctrl-C) and SIGTERM during :meth:`TaskPool.map` stop the
workers and raise :class:`Interrupted`, which carries the results of the tasks that finished
(worker processes ignore SIGINT: the parent decides).
"""

from __future__ import annotations

import collections
import contextlib
import multiprocessing as mp
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

from planners.interrupts import reraise_interrupt
from planners.validation import check_choice, check_int, check_number

__all__ = [
    "TaskError",
    "Interrupted",
    "TaskPool",
    "run_tasks",
    "ray_available",
    "BACKENDS",
    "interruptible",
    "reraise_interrupt",
]

BACKENDS = ("local", "ray")


class TaskError:
    """The outcome of a task that raised, timed out or whose worker died (``message`` says
    which)."""

    def __init__(self, message: str):
        self.message = message

    def __repr__(self) -> str:
        return f"TaskError({self.message!r})"


class Interrupted(KeyboardInterrupt):
    """A run stopped by SIGINT or SIGTERM: ``done`` maps the index of every finished task to
    its result, ``signum`` is the signal. A ``KeyboardInterrupt``, so uncaught it stops the
    program as Ctrl-C does."""

    def __init__(self, done: dict[int, Any], signum: int = signal.SIGINT):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.done = dict(done)
        self.signum = int(signum)


class _Stop(KeyboardInterrupt):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def interruptible():
    """Meanwhile SIGINT and SIGTERM raise ``KeyboardInterrupt`` (with ``.signum``) in the main
    thread (elsewhere: nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise _Stop(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def ray_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def _call(fn, state, payload):
    try:
        return fn(state, payload)
    except Exception as exc:  # reported per task; the run goes on
        reraise_interrupt(exc)
        return TaskError(f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=6)}")


# ------------------------------------------------------------------------------ local processes
def _worker_main(init, init_args, conn) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: parent decides
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        state = init(*init_args)
    except BaseException as exc:  # set-up failed: tell the parent and stop
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            item = conn.recv()
        except (EOFError, OSError):
            return
        if item is None:
            return
        idx, fn, payload = item
        conn.send((idx, _call(fn, state, payload)))


def _context():
    # fork shares what the parent already built (imports, solvers); spawn elsewhere, and where
    # the parent has imported torch: a child forked after torch has run its thread pool can
    # deadlock in its first torch call
    if "fork" in mp.get_all_start_methods() and "torch" not in sys.modules:
        return mp.get_context("fork")
    return mp.get_context("spawn")


class _Proc:
    def __init__(self, ctx, init, init_args):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(init, init_args, child), daemon=True)
        self.proc.start()
        child.close()
        self.ready = False
        self.task: int | None = None
        self.since = 0.0

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.proc.kill()
        else:
            with contextlib.suppress(OSError, BrokenPipeError):
                self.conn.send(None)
        self.proc.join(timeout=10)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=5)
        self.conn.close()


# ------------------------------------------------------------------------------ the pool
class TaskPool:
    """Workers that each build ``init(*init_args)`` once and then run tasks (module doc).

    ``TaskPool(init, init_args=(), workers=1, backend="local", address=None,
    task_timeout=None)``; use as a context manager or call :meth:`close`. ``workers=None``:
    1 for ``"local"``, every CPU of the cluster for ``"ray"``. ``task_timeout`` (s, local
    processes and Ray): a task running longer has its worker killed and replaced and is
    reported as a :class:`TaskError`.
    """

    def __init__(
        self,
        init: Callable[..., Any],
        init_args: tuple = (),
        workers: int | None = 1,
        backend: str = "local",
        address: str | None = None,
        task_timeout: float | None = None,
    ):
        self.backend = check_choice("TaskPool", "backend", backend, BACKENDS)
        if workers is not None:
            check_int("TaskPool", "workers", workers, lo=1)
        if task_timeout is not None:
            check_number("TaskPool", "task_timeout", task_timeout, lo=0, lo_open=True)
        self.init, self.init_args = init, tuple(init_args)
        self.address = address
        self.task_timeout = task_timeout
        self._workers = workers
        self._state: Any = None
        self._has_state = False
        self._procs: list[_Proc] = []
        self._ctx = None
        self._actors: list = []
        self._ray_started = False

    @property
    def workers(self) -> int:
        """The number of workers (for Ray: the actors, once started)."""
        if self.backend == "ray":
            return len(self._actors) or (self._workers or 0)
        return self._workers or 1

    def __enter__(self) -> TaskPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self, kill: bool = False) -> None:
        """Stop the workers (``kill``: at once) and a Ray instance this pool started."""
        for p in self._procs:
            p.stop(kill=kill)
        self._procs = []
        if self._actors or self._ray_started:
            import ray

            for a in self._actors:
                with contextlib.suppress(Exception):
                    ray.kill(a)
            self._actors = []
            if self._ray_started:
                ray.shutdown()
                self._ray_started = False
        self._state, self._has_state = None, False

    def map(self, fn: Callable[[Any, Any], Any], payloads: Sequence[Any], progress=None) -> list:
        """``[fn(state, p) for p in payloads]`` on the workers, in payload order; a task that
        raised, timed out or whose worker died gives a :class:`TaskError`. ``progress`` (e.g.
        a tqdm bar) gets ``update(1)`` per finished task. SIGINT / SIGTERM stop the workers and
        raise :class:`Interrupted` with the finished results."""
        done: dict[int, Any] = {}
        if not payloads:
            return []
        try:
            with interruptible():
                if self.backend == "ray":
                    self._map_ray(fn, payloads, done, progress)
                elif self.workers <= 1 or (len(payloads) <= 1 and not self._procs):
                    self._map_here(fn, payloads, done, progress)
                else:
                    self._map_pool(fn, payloads, done, progress)
        except KeyboardInterrupt as exc:
            self.close(kill=True)
            raise Interrupted(done, getattr(exc, "signum", signal.SIGINT)) from None
        return [done[i] for i in range(len(payloads))]

    # ------------------------------------------------------------------ in this process
    def _map_here(self, fn, payloads, done, progress) -> None:
        if not self._has_state:
            self._state, self._has_state = self.init(*self.init_args), True
        for i, p in enumerate(payloads):
            done[i] = _call(fn, self._state, p)
            if progress is not None:
                progress.update(1)

    # ------------------------------------------------------------------ local processes
    def _map_pool(self, fn, payloads, done, progress) -> None:
        from multiprocessing.connection import wait

        if self._ctx is None:
            self._ctx = _context()
        n_workers = min(self.workers, len(payloads)) if not self._procs else self.workers
        todo = collections.deque(range(len(payloads)))
        pending = len(payloads)
        respawns = 3 * self.workers + len(payloads) // 10

        def spawn() -> None:
            self._procs.append(_Proc(self._ctx, self.init, self.init_args))

        def finish(idx: int, res) -> None:
            nonlocal pending
            done[idx] = res
            pending -= 1
            if progress is not None:
                progress.update(1)

        def lose(p: _Proc, why: str) -> None:
            nonlocal respawns
            if p.task is not None:
                finish(p.task, TaskError(why))
            p.stop(kill=True)
            self._procs.remove(p)
            if respawns > 0 and todo:
                respawns -= 1
                spawn()

        def assign(p: _Proc) -> None:
            p.task = None
            if todo:
                p.task = todo.popleft()
                p.since = time.perf_counter()
                p.conn.send((p.task, fn, payloads[p.task]))

        while len(self._procs) < n_workers:
            spawn()
        for p in self._procs:  # workers kept from an earlier map are ready and idle
            if p.ready and p.task is None:
                assign(p)
        timeout = None if self.task_timeout is None else 1.0
        while pending > 0:
            if not self._procs:
                for idx in list(todo):
                    finish(idx, TaskError("no worker process could be started for this task"))
                todo.clear()
                break
            conns = {p.conn: p for p in self._procs}
            sentinels = {p.proc.sentinel: p for p in self._procs}
            for obj in wait(list(conns) + list(sentinels), timeout=timeout):
                p = conns.get(obj) or sentinels.get(obj)
                if p not in self._procs:
                    continue
                if obj is p.conn:
                    try:
                        idx, res = p.conn.recv()
                    except (EOFError, OSError):
                        lose(p, self._death(p))
                        continue
                    if idx == "ready":
                        p.ready = True
                    elif idx == "failed":
                        lose(p, f"worker set-up failed: {res}")
                        continue
                    else:
                        p.task = None
                        finish(idx, res)
                    assign(p)
                elif not p.proc.is_alive():
                    lose(p, self._death(p))
            if self.task_timeout is not None:
                now = time.perf_counter()
                for p in list(self._procs):
                    if p.task is not None and now - p.since > self.task_timeout:
                        lose(p, f"timed out after {self.task_timeout:.0f} s (worker killed)")

    @staticmethod
    def _death(p: _Proc) -> str:
        p.proc.join(timeout=1)
        return (
            f"worker process {p.proc.pid} died (exit code {p.proc.exitcode}) while running "
            "this task"
        )

    # ------------------------------------------------------------------ ray
    def _start_ray(self):
        try:
            import ray
        except ImportError:
            raise ValueError(
                "the Ray backend needs Ray: pip install 'tunnelpark[ray]' (or 'ray>=2.30')"
            ) from None
        if not ray.is_initialized():
            address = None if self.address in (None, "", "local") else self.address
            ray.init(address=address, log_to_driver=False, include_dashboard=False)
            self._ray_started = True
        if self._workers is None:
            self._workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        return ray

    def _new_actor(self, ray):
        cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(_RayWorker)
        return cls.remote(self.init, self.init_args)

    def _map_ray(self, fn, payloads, done, progress) -> None:
        ray = self._start_ray()
        want = min(self._workers, len(payloads)) if not self._actors else len(self._actors)
        while len(self._actors) < want:
            self._actors.append(self._new_actor(ray))
        todo = collections.deque(range(len(payloads)))
        free = list(self._actors)
        running: dict = {}  # ref -> (actor, index, start)
        respawns = 3 * len(self._actors) + len(payloads) // 10

        def replace(actor) -> None:
            nonlocal respawns
            with contextlib.suppress(Exception):
                ray.kill(actor)
            self._actors.remove(actor)
            if respawns > 0 and (todo or running):
                respawns -= 1
                new = self._new_actor(ray)
                self._actors.append(new)
                free.append(new)

        while todo or running:
            if not self._actors:
                for idx in list(todo):
                    done[idx] = TaskError("no Ray worker could be started for this task")
                return
            while free and todo:
                actor, idx = free.pop(), todo.popleft()
                running[actor.run.remote(fn, payloads[idx])] = (actor, idx, time.perf_counter())
            timeout = None if self.task_timeout is None else 1.0
            ready, _ = ray.wait(list(running), num_returns=1, timeout=timeout)
            for ref in ready:
                actor, idx, _ = running.pop(ref)
                try:
                    done[idx] = ray.get(ref)
                    free.append(actor)
                except Exception as exc:  # the actor died (or its set-up failed)
                    done[idx] = TaskError(f"Ray worker died: {type(exc).__name__}: {exc}")
                    replace(actor)
                if progress is not None:
                    progress.update(1)
            if self.task_timeout is not None:
                now = time.perf_counter()
                for ref, (actor, idx, t0) in list(running.items()):
                    if now - t0 > self.task_timeout:
                        del running[ref]
                        done[idx] = TaskError(
                            f"timed out after {self.task_timeout:.0f} s (worker killed)"
                        )
                        replace(actor)
                        if progress is not None:
                            progress.update(1)


class _RayWorker:
    """A Ray actor's state, built once (the Ray twin of a local worker process)."""

    def __init__(self, init, init_args):
        self.state = init(*init_args)

    def run(self, fn, payload):
        return _call(fn, self.state, payload)


def run_tasks(
    fn: Callable[[Any, Any], Any],
    payloads: Sequence[Any],
    init: Callable[..., Any],
    init_args: tuple = (),
    workers: int | None = 1,
    ray: str | None = None,
    progress=None,
    backend: str | None = None,
    task_timeout: float | None = None,
) -> list[Any]:
    """One :meth:`TaskPool.map` with a pool made for it: ``[fn(state, p) for p in payloads]``
    with ``state = init(*init_args)`` per worker. ``ray`` (an address, ``"local"`` to start
    one here) picks the Ray backend; ``backend`` names it outright."""
    backend = backend or ("ray" if ray is not None else "local")
    with TaskPool(init, init_args, workers, backend, ray, task_timeout) as pool:
        return pool.map(fn, payloads, progress)
