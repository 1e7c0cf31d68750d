"""Worker pools of npc eval / npc fleet stop with their parent (replay.executors)."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from replay.executors import (
    RemoteTraceback,
    Terminated,
    WorkerDied,
    pool_results,
    sigterm_as_interrupt,
)

ROOT = Path(__file__).resolve().parents[2]


def _square(x: int) -> int:
    return x * x


def _fail(x: int) -> int:
    raise ValueError(f"bad item {x}")


def test_sigterm_raises_inside_and_old_handler_comes_back() -> None:
    seen: list[int] = []

    def outer(signum: int, frame: object) -> None:  # stands in for the default (exit)
        seen.append(signum)

    previous = signal.signal(signal.SIGTERM, outer)
    try:
        with pytest.raises(Terminated), sigterm_as_interrupt():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)  # the handler runs between bytecodes: never reached
        assert signal.getsignal(signal.SIGTERM) is outer and not seen
        os.kill(os.getpid(), signal.SIGTERM)  # outside: the old handler again
        time.sleep(0.01)
        assert seen == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, previous)


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_pool_results_returns_every_result(method: str) -> None:
    assert sorted(pool_results(_square, range(7), 2, start_method=method)) == [
        x * x for x in range(7)]


def _pool_workers() -> list[str]:
    """This process's live pool workers (other tests' children do not count)."""
    return [p.name for p in multiprocessing.active_children()
            if p.name.startswith("npc-worker")]


def _pid(x: int) -> int:
    return os.getpid()


def _exit_on_one(x: int) -> int:
    if x == 1:
        os._exit(3)
    return x


def _lock(x: int) -> object:
    return threading.Lock()


def _fail_with_a_lock(x: int) -> int:
    raise ValueError(threading.Lock())


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_a_worker_error_reaches_the_caller(method: str, capfd: pytest.CaptureFixture[str]
                                           ) -> None:
    with pytest.raises(ValueError, match="bad item") as err:
        list(pool_results(_fail, range(3), 2, start_method=method))
    assert isinstance(err.value.__cause__, RemoteTraceback)
    assert "in _fail" in str(err.value.__cause__)  # the worker's own traceback
    assert _pool_workers() == []  # the other worker was stopped
    assert "Traceback" not in capfd.readouterr().err  # and said nothing when stopped


def test_stopping_on_errors_never_hangs() -> None:
    # multiprocessing.Pool hung here about once in 300 runs under load (CI saw it): its
    # terminate() killed a worker holding a shared queue lock, then waited for the lock
    for _ in range(100):
        with pytest.raises(ValueError):
            list(pool_results(_fail, range(3), 2, start_method="fork"))
    assert _pool_workers() == []


def test_stopping_early_stops_the_workers() -> None:
    results = pool_results(_square, range(100), 2, start_method="fork")
    assert next(results) in {x * x for x in range(100)}
    assert len(_pool_workers()) == 2
    results.close()
    assert _pool_workers() == []


def test_a_worker_that_dies_is_an_error_not_a_hang() -> None:
    with pytest.raises(WorkerDied, match=r"exited with code 3 while working on item 1 \(1\)"):
        list(pool_results(_exit_on_one, range(4), 2, start_method="fork"))
    assert _pool_workers() == []


class _SubmitsLate(ProcessPoolExecutor):
    """Holds each submit after the first two until the pool is broken: the order a
    loaded machine can produce (item 0's result read after item 1's worker died)."""

    def submit(self, fn, /, *args, **kwargs):  # type: ignore[no-untyped-def,override]
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls > 2:
            deadline = time.monotonic() + 30.0
            while not self._broken and time.monotonic() < deadline:  # type: ignore[attr-defined]
                time.sleep(0.01)
        return super().submit(fn, *args, **kwargs)


def test_a_worker_that_dies_before_the_next_submit_is_named(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("replay.executors.ProcessPoolExecutor", _SubmitsLate)
    with pytest.raises(WorkerDied, match=r"exited with code 3 while working on item 1 \(1\)"):
        list(pool_results(_exit_on_one, range(4), 2, start_method="fork"))
    assert _pool_workers() == []


def test_workers_are_replaced_after_maxtasksperchild() -> None:
    pids = list(pool_results(_pid, range(7), 1, start_method="spawn", maxtasksperchild=2))
    assert sorted(pids.count(p) for p in set(pids)) == [1, 2, 2, 2]
    assert _pool_workers() == []


def test_what_cannot_be_pickled_is_a_clear_error() -> None:
    with pytest.raises(RuntimeError, match="the result of item 0 cannot be sent"):
        list(pool_results(_lock, range(1), 1, start_method="fork"))
    with pytest.raises(RuntimeError, match=r"ValueError: .*lock.* \(not picklable\)"):
        list(pool_results(_fail_with_a_lock, range(1), 1, start_method="fork"))


def test_no_items_and_bad_arguments() -> None:
    assert list(pool_results(_square, [], 2)) == []
    assert _pool_workers() == []
    with pytest.raises(ValueError, match="jobs must be at least 1, got 0"):
        list(pool_results(_square, range(3), 0))
    with pytest.raises(ValueError, match="maxtasksperchild must be at least 1, got 0"):
        list(pool_results(_square, range(3), 2, maxtasksperchild=0))
    with pytest.raises(ValueError, match="maxtasksperchild needs start_method='spawn'"):
        list(pool_results(_square, range(3), 2, start_method="fork", maxtasksperchild=2))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by init) counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_sigterm_to_the_parent_stops_the_workers(tmp_path: Path, method: str) -> None:
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import os, sys, time
        from replay.executors import Terminated, pool_results

        def work(i):
            # one write(2) of under PIPE_BUF bytes: the two workers' lines cannot
            # interleave (print makes one write per argument when unbuffered)
            os.write(1, f"worker {{os.getpid()}}\\n".encode())
            time.sleep(60)
            return i

        if __name__ == "__main__":
            try:
                for _ in pool_results(work, range(4), 2, start_method={method!r}):
                    pass
            except Terminated:
                print("terminated", flush=True)
                sys.exit(143)
    """))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                            text=True, env=env, cwd=tmp_path)
    assert proc.stdout is not None
    pids = []
    try:
        while len(pids) < 2:  # both workers have started a task
            line = proc.stdout.readline()
            assert line, "parent exited before its workers started"
            word, _, pid = line.partition(" ")
            assert word == "worker" and pid.strip().isdigit(), f"unexpected line {line!r}"
            pids.append(int(pid))
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143 and "terminated" in rest
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in pids), f"workers {pids} outlived their parent"
