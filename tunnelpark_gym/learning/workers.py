"""Run independent tasks (episodes) in worker processes or on a Ray cluster, losing at most the
task of a worker that dies.

:func:`run_tasks` is the one entry point: ``workers <= 1`` runs in this process, ``workers > 1``
in a small pool of its own (a process per worker; a worker that dies, even by a signal, loses
only the task it held, which is reported as an error, and is replaced), ``ray=ADDRESS`` on Ray
(``"local"`` starts a local instance; ``pip install 'tunnelpark[ray]'``). Results come back in
task order whatever the number of workers, so that a seeded run gives the same numbers.

The task function is called as ``fn(state, payload)`` where ``state`` is what ``init(*args)``
returned in that process (built once per worker: envs, policies, solvers).
"""

from __future__ import annotations

import multiprocessing as mp
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["TaskError", "run_tasks", "ray_available"]


class TaskError:
    """The outcome of a task that raised or whose worker died (``message`` says which)."""

    def __init__(self, message: str):
        self.message = message

    def __repr__(self) -> str:
        return f"TaskError({self.message!r})"


def ray_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def run_tasks(
    fn: Callable[[Any, Any], Any],
    payloads: Sequence[Any],
    init: Callable[..., Any],
    init_args: tuple = (),
    workers: int = 1,
    ray: str | None = None,
    progress=None,
) -> list[Any]:
    """``[fn(state, p) for p in payloads]`` with ``state = init(*init_args)`` per process.

    A task that raises gives a :class:`TaskError` in its place; so does one whose worker
    process dies. ``progress`` (e.g. a tqdm bar) gets ``update(1)`` per finished task.
    """
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    results: list[Any] = [None] * len(payloads)
    if ray is not None:
        it = _run_ray(fn, payloads, init, init_args, ray)
    elif workers == 1 or len(payloads) <= 1:
        it = _run_here(fn, payloads, init, init_args)
    else:
        it = _run_pool(fn, payloads, init, init_args, min(workers, len(payloads)))
    for idx, res in it:
        results[idx] = res
        if progress is not None:
            progress.update(1)
    return results


def _call(fn, state, payload):
    try:
        return fn(state, payload)
    except Exception as exc:  # reported per task; the run goes on
        return TaskError(f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=6)}")


def _run_here(fn, payloads, init, init_args) -> Iterator[tuple[int, Any]]:
    state = init(*init_args)
    for i, p in enumerate(payloads):
        yield i, _call(fn, state, p)


# ------------------------------------------------------------------------------ process pool
def _worker_main(fn, init, init_args, conn) -> None:
    state = init(*init_args)
    conn.send(("ready", None))
    while True:
        item = conn.recv()
        if item is None:
            return
        idx, payload = item
        conn.send((idx, _call(fn, state, payload)))


def _context():
    methods = mp.get_all_start_methods()
    # fork shares what the parent already built (imports, solvers); spawn elsewhere, and where
    # the parent has imported torch: a child forked after torch has run its thread pool can
    # deadlock in its first torch call (measured: evaluate of the shipped policies hung after
    # the planner's episodes)
    if "fork" in methods and "torch" not in sys.modules:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def _run_pool(fn, payloads, init, init_args, n_workers) -> Iterator[tuple[int, Any]]:
    """A pool that hands each worker one task at a time over its own pipe, so that the task of
    a worker that dies (by an exception in its set-up, a signal or os._exit) is known."""
    from multiprocessing.connection import wait

    ctx = _context()
    todo = list(range(len(payloads)))[::-1]  # pop() from the end gives task order
    workers: dict = {}  # process -> [connection, task held or None]
    respawns = 3 * n_workers

    def spawn():
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker_main, args=(fn, init, init_args, child), daemon=True)
        proc.start()
        child.close()
        workers[proc] = [parent, None]

    def assign(proc):
        conn, _ = workers[proc]
        if todo:
            idx = todo.pop()
            workers[proc][1] = idx
            conn.send((idx, payloads[idx]))
        else:
            workers[proc][1] = None
            conn.send(None)

    for _ in range(n_workers):
        spawn()
    pending = len(payloads)
    try:
        while pending:
            if not workers:
                if respawns <= 0 or not todo:
                    break
                respawns -= 1
                spawn()
            conns = {w[0]: proc for proc, w in workers.items()}
            sentinels = {proc.sentinel: proc for proc in workers}
            for obj in wait(list(conns) + list(sentinels)):
                proc = conns.get(obj) or sentinels.get(obj)
                if proc not in workers:
                    continue
                conn, held = workers[proc]
                msg = None
                if obj is conn:
                    try:
                        msg = conn.recv()
                    except (EOFError, OSError):
                        msg = None
                if msg is not None:
                    idx, res = msg
                    if idx != "ready":
                        pending -= 1
                        yield idx, res
                    assign(proc)
                    continue
                if proc.is_alive() and obj is not conn:
                    continue
                proc.join(timeout=1)
                if proc.exitcode == 0 and held is None:
                    del workers[proc]  # stopped after its stop sign
                    continue
                del workers[proc]
                if held is not None:
                    pending -= 1
                    yield (
                        held,
                        TaskError(
                            f"worker process {proc.pid} died (exit code {proc.exitcode}) while "
                            "running this task"
                        ),
                    )
                if todo and respawns > 0:
                    respawns -= 1
                    spawn()
        for idx in todo:  # workers kept dying before taking these
            yield idx, TaskError("no worker process could be started for this task")
    finally:
        for proc in workers:
            if proc.is_alive():
                proc.terminate()
            proc.join(timeout=5)


# ------------------------------------------------------------------------------ ray
_RAY_STATE: dict = {}


def _ray_task(fn, init, init_args, payload):
    key = (id(init), repr(init_args))
    if key not in _RAY_STATE:
        _RAY_STATE[key] = init(*init_args)
    return _call(fn, _RAY_STATE[key], payload)


def _run_ray(fn, payloads, init, init_args, address: str) -> Iterator[tuple[int, Any]]:
    try:
        import ray
    except ImportError:
        raise ValueError(
            "--ray needs Ray: pip install 'tunnelpark[ray]' (or pip install 'ray>=2.30')"
        ) from None
    started = False
    if not ray.is_initialized():
        kwargs = {"address": None if address in ("local", "") else address}
        ray.init(log_to_driver=False, include_dashboard=False, **kwargs)
        started = True
    try:
        remote = ray.remote(max_retries=0)(_ray_task)
        refs = {remote.remote(fn, init, init_args, p): i for i, p in enumerate(payloads)}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                try:
                    res = ray.get(ref)
                except Exception as exc:  # a worker that died, or a Ray error
                    res = TaskError(f"Ray task failed: {type(exc).__name__}: {exc}")
                yield refs[ref], res
    finally:
        if started:
            ray.shutdown()
