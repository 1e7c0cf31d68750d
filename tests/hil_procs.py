"""Gateway and truck as separate processes over ``udp_multicast``: the helpers the HIL
tests (tests/replay/eval/test_hil.py) and the live-view end-to-end tests share."""

from __future__ import annotations

import os
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can

from gateway.plan.predict import default_model_dir

ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def bus_args() -> list[str]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    group = f"239.74.{random.randint(1, 250)}.{random.randint(1, 250)}"
    return ["-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={port}"]


def open_udp(bus_args: list[str]) -> can.BusABC:
    group, port = bus_args[3], int(bus_args[5].split("=")[1])
    return can.Bus(interface="udp_multicast", channel=group, port=port,
                   receive_own_messages=False)


class Proc:
    """A child process whose output is collected line by line (with arrival times)."""

    def __init__(self, argv: list[str]) -> None:
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, env=ENV)
        self.lines: list[tuple[float, str]] = []
        self._th = threading.Thread(target=self._read, daemon=True)
        self._th.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append((time.monotonic(), line.rstrip()))

    def wait_for(self, text: str, timeout: float, after: float = 0.0) -> float:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, line in list(self.lines):
                if t >= after and text in line:
                    return t
            if self.p.poll() is not None and not self._th.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"{text!r} not seen within {timeout} s; last lines:\n"
                             + "\n".join(x for _, x in self.lines[-15:]))

    def text(self) -> str:
        return "\n".join(x for _, x in self.lines)

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
        self.p.wait(10)


def npc(*args: str) -> list[str]:
    return [sys.executable, "-m", "gateway", *args]


def truck(bus: list[str], *extra: str) -> Proc:
    return Proc(npc("sim", "--realtime", "--road", "demo", "--distance", "9000",
                    "--set-speed", "79.2", *bus, *extra))


def predictor_args() -> list[str]:
    if (default_model_dir() / "step.onnx").is_file():
        return []
    return ["--set", 'planner.predictor="test-double"']


def demo_route_file(directory: Path) -> Path:
    """The demo route as an ``npc run --route`` file in ``directory``."""
    from replay.eval.closed_loop import write_route_csv_rows
    from replay.truck.scenarios import demo_route

    route = directory / "route.csv"
    route.write_text(write_route_csv_rows(demo_route()))
    return route


def recording_gateway(directory: Path, bus: list[str]) -> tuple[Proc, Path]:
    """``npc run`` on the demo route at 22 m/s on ``bus``, recording to
    ``directory/gateway.mcap``: (the process, the recording's path)."""
    rec = directory / "gateway.mcap"
    gw = Proc(npc("-v", "run", "--route", str(demo_route_file(directory)), "--record",
                  str(rec), "--target-speed", "22.0", *predictor_args(), *bus))
    return gw, rec
