"""Worker processes of the batch commands (``npc eval``, ``npc fleet``).

A pool's workers must stop with their parent: Ctrl-C on a terminal reaches the whole
process group, but a SIGTERM to the parent alone (a job scheduler, ``kill``, a CI
timeout) would otherwise end the parent without unwinding and leave the workers running
their simulations. :func:`pool_results` turns SIGTERM into :class:`Terminated` (a
``KeyboardInterrupt``) while the pool runs, so the workers are stopped and the command
exits as if interrupted.

Why not ``multiprocessing.Pool``: its workers share one task queue and one result queue,
each guarded by a lock shared between processes. ``Pool.terminate`` kills workers that
may hold one of those locks, and then joins its handler threads, which wait for that lock
forever (a hang seen in CI, reproduced here under load in fewer than 300 runs). A worker
that dies (out of memory, a segfault) also hangs ``Pool``. Here every worker has its own
pipe to the parent and nothing is shared, so stopping or losing a worker cannot block
anyone: a lost worker is a :class:`WorkerDied` error naming its exit code and its item.
"""

from __future__ import annotations

import multiprocessing
import pickle
import signal
import threading
import traceback
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.context import BaseContext
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import Any, Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")

STOP_TIMEOUT_S = 5.0  # a worker asked to stop gets this long before it is killed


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


# --- the worker side -------------------------------------------------------------------


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling, else a RuntimeError that says what it was."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc} (not picklable)")
    return exc


def _worker_main(conn: Connection, func: Callable[[Any], Any]) -> None:
    """Run ``func`` on each ``(index, item)`` received until ``None`` or the parent's end
    closes. Replies ``(True, result)`` or ``(False, (exception, traceback text))``."""
    # a forked worker inherits the parent's handlers: SIGTERM must end it at once (not
    # raise Terminated here), and Ctrl-C is the parent's to handle (it stops the workers)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})  # blocked by _start
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if task is None:
            return
        index, item = task
        try:
            reply: tuple[bool, Any] = (True, func(item))
        except Exception as exc:
            reply = (False, (_portable(exc), traceback.format_exc()))
        try:
            conn.send(reply)  # pickles first: a failure here has sent nothing
        except (BrokenPipeError, EOFError):
            return
        except Exception as exc:  # the result does not pickle
            err = RuntimeError(f"the result of item {index} cannot be sent: {exc}")
            try:
                conn.send((False, (err, traceback.format_exc())))
            except OSError:
                return


# --- the parent side -------------------------------------------------------------------


@dataclass
class _Worker:
    process: BaseProcess
    conn: Connection
    index: int = -1  # the item it is working on; -1 when idle
    item: object = None  # that item (for the error if the worker dies)
    done: int = 0  # items finished


def _end(process: BaseProcess) -> None:
    """Wait :data:`STOP_TIMEOUT_S` for ``process`` to exit, then kill it."""
    process.join(STOP_TIMEOUT_S)
    if process.is_alive():
        process.kill()
        process.join()


class _Pool(Generic[T, R]):
    """Up to ``jobs`` workers, started as items need them, each fed one item at a time."""

    def __init__(self, ctx: BaseContext, func: Callable[[T], R], jobs: int,
                 maxtasksperchild: int | None) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs}")
        if maxtasksperchild is not None and maxtasksperchild < 1:
            raise ValueError(f"maxtasksperchild must be at least 1, got {maxtasksperchild}")
        self.ctx, self.func, self.jobs, self.max_tasks = ctx, func, jobs, maxtasksperchild
        self.workers: list[_Worker] = []

    def _start(self) -> _Worker:
        parent, child = self.ctx.Pipe(duplex=True)
        process = self.ctx.Process(target=_worker_main, args=(child, self.func),
                                   daemon=True, name=f"npc-worker-{len(self.workers)}")
        # SIGTERM stays blocked from before the fork until the worker has reset its
        # handler: one sent in between waits, then ends the worker (not as Terminated)
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        try:
            process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        child.close()  # the worker holds its end; EOF here when it exits
        worker = _Worker(process, parent)
        self.workers.append(worker)
        return worker

    def _retire(self, worker: _Worker) -> None:
        """Ask an idle worker to exit, and forget it."""
        with suppress(OSError):
            worker.conn.send(None)
        worker.conn.close()
        _end(worker.process)
        self.workers.remove(worker)

    def _feed(self, worker: _Worker | None, todo: Iterator[tuple[int, T]]) -> None:
        """Hand the next item to ``worker`` (None or spent: a new one); retire it when
        there is none left or it has done ``maxtasksperchild`` items."""
        if worker is not None and self.max_tasks is not None and worker.done >= self.max_tasks:
            self._retire(worker)
            worker = None
        nxt = next(todo, None)
        if nxt is None:
            if worker is not None:
                self._retire(worker)
            return
        worker = self._start() if worker is None else worker
        worker.index, worker.item = nxt
        try:
            worker.conn.send(nxt)
        except (BrokenPipeError, ConnectionResetError):
            raise self._died(worker) from None

    @staticmethod
    def _died(worker: _Worker) -> WorkerDied:
        worker.process.join(STOP_TIMEOUT_S)
        return WorkerDied(f"worker pid {worker.process.pid} exited with code "
                          f"{worker.process.exitcode} while working on item "
                          f"{worker.index} ({worker.item!r:.200})")

    def imap_unordered(self, items: Iterable[T]) -> Iterator[R]:
        todo = enumerate(items)
        for _ in range(self.jobs):
            self._feed(None, todo)
        while busy := [w for w in self.workers if w.index >= 0]:
            ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
            for worker in busy:
                if worker.conn not in ready and worker.process.sentinel not in ready:
                    continue
                try:  # a dead worker's end reads as EOF, unless a child of its holds it
                    if not worker.conn.poll(0):
                        raise EOFError
                    ok, value = worker.conn.recv()
                except (EOFError, OSError):
                    raise self._died(worker) from None
                worker.index, worker.item, worker.done = -1, None, worker.done + 1
                self._feed(worker, todo)  # before yielding: it works while the caller does
                if not ok:
                    exc, tb = value
                    raise exc from RemoteTraceback(tb)
                yield value

    def stop(self) -> None:
        """Stop every worker: SIGTERM, then SIGKILL after :data:`STOP_TIMEOUT_S`."""
        for worker in self.workers:
            if worker.process.is_alive():
                worker.process.terminate()
        for worker in self.workers:
            _end(worker.process)
            worker.conn.close()
        self.workers.clear()


def pool_results(func: Callable[[T], R], items: Iterable[T], jobs: int,
                 start_method: str = "spawn", maxtasksperchild: int | None = None
                 ) -> Iterator[R]:
    """``func`` over ``items`` in up to ``jobs`` worker processes, results in completion
    order. A worker is replaced after ``maxtasksperchild`` items (to return its memory).

    The workers are stopped when the caller stops iterating, when anything raises (a
    worker's exception is re-raised here, with its traceback as ``__cause__``), and on
    SIGTERM to this process. A worker that dies raises :class:`WorkerDied`.
    """
    pool: _Pool[T, R] = _Pool(multiprocessing.get_context(start_method), func, jobs,
                              maxtasksperchild)
    with sigterm_as_interrupt():
        try:
            yield from pool.imap_unordered(items)
        finally:
            pool.stop()
