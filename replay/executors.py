"""Where the batch commands run their tasks: ``npc eval``, ``npc fleet``, ``models.ship``.

Each task is a pure function of its item (a spec with its seed), so every executor gives
the same results; only their order (completion order) differs, and the callers sort.

- ``local`` with ``--jobs 1``: in this process, one after the other.
- ``local`` with ``--jobs N``: :func:`pool_results`, the standard library's
  :class:`concurrent.futures.ProcessPoolExecutor` with what a batch command needs on top:
  a worker that dies is a :class:`WorkerDied` naming its exit code and its item, Ctrl-C
  and SIGTERM stop every worker (SIGTERM becomes :class:`Terminated`, a
  ``KeyboardInterrupt``), a result that cannot be pickled is a clear error, and never a
  hang (no more than ``jobs`` tasks are in flight, so stopping has little to cancel).
- ``ray``: :func:`ray_results`, tasks on a Ray cluster (``--ray-address ADDR``) or on a
  local Ray started for the command (no address: ``ray.init(num_cpus=jobs)``). Ray is the
  optional extra ``[cluster]``; docs/EVALUATION.md says how to run Table II on a cluster.

:func:`add_executor_arguments` gives a command ``--executor local|ray`` and
``--ray-address``; :func:`run_tasks` runs a batch on the chosen one.
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from multiprocessing.context import ForkContext, ForkProcess, SpawnContext, SpawnProcess
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

STOP_TIMEOUT_S = 5.0  # a worker asked to stop gets this long before it is killed
EXECUTORS = ("local", "ray")


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived while a worker pool was running."""


class WorkerDied(RuntimeError):
    """A worker process ended without returning its item's result."""


class RemoteTraceback(Exception):
    """The traceback of an exception raised in a worker (the ``__cause__`` of the
    exception re-raised in the parent)."""

    def __str__(self) -> str:
        return f'\n"""\n{self.args[0]}"""'


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated(f"signal {signum}")


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Inside: SIGTERM raises :class:`Terminated` in the main thread; the previous
    handler is restored on exit. Outside the main thread (where Python cannot install
    handlers) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


# --- the choice of executor --------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ExecutorSpec:
    """Which executor a batch runs on: ``kind`` local or ray, ``jobs`` parallel tasks
    (local processes, or the CPUs of a local Ray), ``ray_address`` a cluster's."""

    kind: str = "local"
    jobs: int = 2
    ray_address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, "
                             f"got {self.kind!r}")
        if self.jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {self.jobs}")
        if self.ray_address is not None and self.kind != "ray":
            raise ValueError("--ray-address needs --executor ray")

    def describe(self) -> str:
        if self.kind == "ray":
            return f"ray ({self.ray_address or f'local, {self.jobs} CPUs'})"
        return "in process" if self.jobs == 1 else f"{self.jobs} local processes"


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """``--executor local|ray`` and ``--ray-address ADDR`` (the job count stays the
    command's own option: ``--jobs`` or ``--workers``)."""
    parser.add_argument("--executor", choices=EXECUTORS, default="local",
                        help="local = processes on this machine (default); ray = tasks on "
                             "a Ray cluster (needs the [cluster] extra)")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="Ray cluster to join, e.g. ray://head:10001 or auto (default: "
                             "a local Ray with --jobs CPUs); only with --executor ray")


def spec_from_args(args: argparse.Namespace, jobs: int) -> ExecutorSpec:
    """The :class:`ExecutorSpec` of a command line (``ValueError`` if inconsistent)."""
    return ExecutorSpec(args.executor, jobs, args.ray_address)


def run_tasks(func: Callable[[T], R], items: Iterable[T], spec: ExecutorSpec, *,
              start_method: str = "spawn", maxtasksperchild: int | None = None
              ) -> Iterator[R]:
    """``func`` over ``items`` on the executor ``spec`` names, results in completion
    order (``start_method`` and ``maxtasksperchild`` apply to local processes)."""
    if spec.kind == "ray":
        return ray_results(func, items, spec.jobs, spec.ray_address)
    if spec.jobs == 1:
        return map(func, items)
    return pool_results(func, items, spec.jobs, start_method, maxtasksperchild)


# --- local processes: the worker side ----------------------------------------------------

_started: Any = None  # in a worker: the queue it reports (item index, pid) on


def _worker_init(started: Any) -> None:
    """First thing in each worker: SIGTERM ends it at once (a forked worker inherited the
    parent's :class:`Terminated` handler), Ctrl-C is the parent's to handle (it stops the
    workers), then SIGTERM is unblocked (blocked from before the start: see _submit)."""
    global _started
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    _started = started


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling, else a RuntimeError that says what it was."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc} (not picklable)")
    return exc


def _call(func: Callable[[Any], Any], index: int, item: Any) -> tuple[bool, Any]:
    """Run one item in a worker: ``(True, result)`` or ``(False, (exception, traceback
    text))``; says first which item this worker took (for :class:`WorkerDied`)."""
    if _started is not None:
        _started.put((index, os.getpid()))
    try:
        return True, func(item)
    except Exception as exc:
        return False, (_portable(exc), traceback.format_exc())


# --- local processes: the parent side ----------------------------------------------------

_NAMES = iter(range(1 << 62))


class _NpcForkProcess(ForkProcess):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.name = f"npc-worker-{next(_NAMES)}"


class _NpcSpawnProcess(SpawnProcess):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.name = f"npc-worker-{next(_NAMES)}"


class _NpcForkContext(ForkContext):
    Process = _NpcForkProcess  # type: ignore[assignment]


class _NpcSpawnContext(SpawnContext):
    Process = _NpcSpawnProcess  # type: ignore[assignment]


_CONTEXTS = {"fork": _NpcForkContext, "spawn": _NpcSpawnContext}


class _Pool:
    """A ProcessPoolExecutor fed at most ``jobs`` items at a time, that knows which item
    each worker took and can stop every worker."""

    def __init__(self, func: Callable[[Any], Any], jobs: int, start_method: str,
                 maxtasksperchild: int | None) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs}")
        if maxtasksperchild is not None and maxtasksperchild < 1:
            raise ValueError(f"maxtasksperchild must be at least 1, got {maxtasksperchild}")
        if start_method not in _CONTEXTS:
            raise ValueError(f"start_method must be fork or spawn, got {start_method!r}")
        if maxtasksperchild is not None and start_method == "fork":
            raise ValueError("maxtasksperchild needs start_method='spawn' (Python's "
                             "ProcessPoolExecutor cannot replace forked workers)")
        ctx = _CONTEXTS[start_method]()
        self.func, self.jobs = func, jobs
        self.started = ctx.SimpleQueue()
        self.executor = ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init,
                                            initargs=(self.started,),
                                            max_tasks_per_child=maxtasksperchild)
        self.processes: dict[int, BaseProcess] = self.executor._processes  # type: ignore[attr-defined]
        self.pending: dict[Future[Any], tuple[int, Any]] = {}
        self.taken: dict[int, int] = {}  # pid -> index of the item it took last
        self.items: dict[int, Any] = {}  # index -> item, while in flight

    def _submit(self, index: int, item: Any) -> None:
        # SIGTERM stays blocked while workers may be started (here, in this thread) until
        # each has reset its handler: one sent in between waits, then ends that worker
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        try:
            fut = self.executor.submit(_call, self.func, index, item)
        except BrokenProcessPool:
            # a worker died after the last result came back and before this submit:
            # the error names the item that worker had, not the one not yet sent
            first = next(iter(self.pending.values()), (index, item))
            raise self._died(*first) from None
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        self.pending[fut] = (index, item)
        self.items[index] = item

    def results(self, items: Iterable[Any]) -> Iterator[Any]:
        todo = enumerate(items)
        for index, item in todo:
            self._submit(index, item)
            if len(self.pending) >= self.jobs:
                break
        while self.pending:
            done, _ = wait(self.pending, return_when=FIRST_COMPLETED)
            for fut in done:
                index, item = self.pending.pop(fut)
                value = self._value(fut, index, item)
                del self.items[index]
                if (nxt := next(todo, None)) is not None:
                    self._submit(*nxt)  # before yielding: it works while the caller does
                yield value

    def _value(self, fut: Future[Any], index: int, item: Any) -> Any:
        try:
            ok, value = fut.result()
        except BrokenProcessPool:
            raise self._died(index, item) from None
        except Exception as exc:  # the worker returned, but its result did not pickle
            raise RuntimeError(f"the result of item {index} cannot be sent: "
                               f"{type(exc).__name__}: {exc}") from None
        if not ok:
            exc, tb = value
            raise exc from RemoteTraceback(tb)
        return value

    def _died(self, index: int, item: Any) -> WorkerDied:
        """The error for a broken pool: the worker that died first, and its item."""
        with suppress(OSError, EOFError):
            while not self.started.empty():
                i, pid = self.started.get()
                self.taken[pid] = i
        procs = [(pid, p) for pid, p in list(self.processes.items())
                 if self.taken.get(pid, -1) in self.items]
        # the pool's own thread reaps workers too: a join that races it can see no exit
        # code for a worker already gone, so ask again until each has one (bounded)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for _, p in procs:
            p.join(max(0.0, deadline - time.monotonic()))
            while p.exitcode is None and time.monotonic() < deadline:
                p.join(0.02)
        lost = [(pid, p.exitcode) for pid, p in procs]
        # the pool terminates the other workers once one has died: the one whose exit
        # was not that SIGTERM is the one that died
        lost.sort(key=lambda pe: (pe[1] is None, pe[1] == -signal.SIGTERM))
        if lost:
            pid, code = lost[0]
            index = self.taken[pid]
            item = self.items[index]
        else:
            pid, code = -1, None
        return WorkerDied(f"worker pid {pid} exited with code {code} while working on "
                          f"item {index} ({item!r:.200})")

    def stop(self) -> None:
        """Stop every worker: SIGTERM, then SIGKILL after :data:`STOP_TIMEOUT_S`."""
        procs = list(self.processes.values())
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(STOP_TIMEOUT_S)
            if p.is_alive():
                p.kill()
                p.join()
        self.executor.shutdown(wait=True, cancel_futures=True)
        self.started.close()

    def close(self) -> None:
        """Every item done: let the workers exit on their own."""
        self.executor.shutdown(wait=True)
        self.started.close()


def pool_results(func: Callable[[T], R], items: Iterable[T], jobs: int,
                 start_method: str = "spawn", maxtasksperchild: int | None = None
                 ) -> Iterator[R]:
    """``func`` over ``items`` in up to ``jobs`` worker processes, results in completion
    order. A worker is replaced after ``maxtasksperchild`` items (to return its memory;
    spawn only).

    The workers are stopped when the caller stops iterating, when anything raises (a
    worker's exception is re-raised here, with its traceback as ``__cause__``), and on
    SIGTERM to this process. A worker that dies raises :class:`WorkerDied`.
    """
    pool = _Pool(func, jobs, start_method, maxtasksperchild)
    finished = False
    with sigterm_as_interrupt():
        try:
            yield from pool.results(items)  # type: ignore[misc]
            finished = True
        finally:
            if finished:
                pool.close()
            else:
                pool.stop()


# --- Ray -----------------------------------------------------------------------------------


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("--executor ray needs Ray: pip install 'npc-gateway[cluster]'"
                           ) from exc
    return ray


def ray_results(func: Callable[[T], R], items: Iterable[T], jobs: int,
                address: str | None = None) -> Iterator[R]:
    """``func`` over ``items`` as Ray tasks, results in completion order. Joins the
    cluster at ``address`` (or ``auto``), or starts a local Ray with ``jobs`` CPUs for
    the batch and stops it after. A task's exception is re-raised here; when the caller
    stops iterating (Ctrl-C, SIGTERM) the tasks still running are cancelled."""
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"address": address} if address else {
            "num_cpus": jobs, "include_dashboard": False}
        ray.init(**kwargs, log_to_driver=False, configure_logging=False)
    remote = ray.remote(num_cpus=1, max_retries=0)(func)
    refs = [remote.remote(item) for item in items]
    with sigterm_as_interrupt():
        try:
            while refs:
                done, refs = ray.wait(refs, num_returns=1)
                yield ray.get(done[0])
        finally:
            for ref in refs:
                with suppress(Exception):
                    ray.cancel(ref, force=True)
            if started:
                ray.shutdown()

