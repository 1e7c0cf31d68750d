"""Worker processes of the batch commands (``npc eval``, ``npc fleet``).

A pool's workers must stop with their parent: Ctrl-C on a terminal reaches the whole
process group, but a SIGTERM to the parent alone (a job scheduler, ``kill``, a CI
timeout) would otherwise end the parent without unwinding its ``with Pool`` block and
leave the workers running their simulations. :func:`pool_results` turns SIGTERM into
:class:`Terminated` (a ``KeyboardInterrupt``) while the pool runs, so the pool is
terminated and the command exits as if interrupted.
"""

from __future__ import annotations

import multiprocessing
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived while a worker pool was running."""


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


def pool_results(func: Callable[[T], R], items: Iterable[T], jobs: int,
                 start_method: str = "spawn", maxtasksperchild: int | None = None
                 ) -> Iterator[R]:
    """``func`` over ``items`` in ``jobs`` worker processes, results in completion order.

    The workers are terminated when the caller stops iterating, when anything raises
    (a worker's exception is re-raised here), and on SIGTERM to this process.
    """
    with sigterm_as_interrupt():
        ctx = multiprocessing.get_context(start_method)
        with ctx.Pool(jobs, maxtasksperchild=maxtasksperchild) as pool:
            yield from pool.imap_unordered(func, items)
