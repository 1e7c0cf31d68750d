"""``npc sim``: JSON summary, recording, determinism, speed, real-time pacing, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gateway.cli import main
from gateway.j1939.decode import FrameDecoder
from gateway.service.bus import open_bus
from replay.mcap.replay import replay_frames
from replay.truck.cruise import CruiseController
from replay.truck.params import TruckParams
from replay.truck.rig import RigConfig, TruckRig
from replay.truck.roads import RoadProfile
from replay.truck.runners import run_realtime

KEYS = (
    "fuel_l_per_100km",
    "fuel_l",
    "distance_m",
    "duration_s",
    "mean_speed_mps",
    "realtime_factor",
)


def sim_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["sim", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_json_summary_and_frames_on_the_bus(capsys, monkeypatch) -> None:
    import time

    def no_pacing(seconds: float) -> None:
        raise AssertionError(f"--fast slept {seconds} s: simulated time is never paced")

    monkeypatch.setattr(time, "sleep", no_pacing)
    monkeypatch.setattr("replay.truck.runners.run_realtime", no_pacing)  # the paced runner
    out = sim_json(capsys, "--road", "flat", "--distance", "3000", "--set-speed", "80")
    for k in KEYS:
        assert k in out
    assert out["distance_m"] == pytest.approx(3000, abs=25)
    assert out["mean_speed_mps"] == pytest.approx(80 / 3.6, abs=0.5)
    assert 20 < out["fuel_l_per_100km"] < 40
    assert out["frames_on_bus"] == out["frames_sent"] > 100 * out["duration_s"]
    # --fast runs on simulated time, as fast as the CPU allows: it never sleeps (above),
    # and the factor it reports is simulated over wall time (how large depends on the
    # machine: the acceptance run measures it, this test does not)
    assert out["realtime_factor"] == pytest.approx(out["duration_s"] / out["wall_s"])
    assert out["duration_s"] == pytest.approx(3000 / (80 / 3.6), rel=0.05)


def test_deterministic_and_mass_matters(capsys) -> None:
    a = sim_json(capsys, "--road", "crest", "--distance", "2000")
    b = sim_json(capsys, "--road", "crest", "--distance", "2000")
    light = sim_json(capsys, "--road", "crest", "--distance", "2000", "--mass", "20000")
    assert a["fuel_l"] == b["fuel_l"] and a["frames_sent"] == b["frames_sent"]
    assert light["fuel_l"] < 0.8 * a["fuel_l"]


def test_record_to_mcap(capsys, tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    out = sim_json(capsys, "--road", "demo", "--distance", "500", "--record", str(path))
    frames = list(replay_frames(path))
    assert len(frames) == out["frames_sent"]
    dec = FrameDecoder()
    for m in frames:
        dec.decode(m.timestamp, m.arbitration_id, bytes(m.data))
    assert dec.counts.unknown_pgn == 0 and dec.counts.rejected_total() == 0
    assert dec.state.reference_torque_nm.value == TruckParams.default().engine.reference_torque_nm


def test_road_files_and_errors(capsys, tmp_path: Path) -> None:
    csv = tmp_path / "r.csv"
    RoadProfile.from_altitude([0, 1000, 2000], [0, 10, 0]).to_csv(csv)
    out = sim_json(capsys, "--road", str(csv))
    assert out["distance_m"] == pytest.approx(2000, abs=25)
    assert main(["sim", "--road", "no_such_scenario"]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    assert main(["sim", "--truck", str(tmp_path / "missing")]) == 2


def test_realtime_runner_paces_with_the_wall_clock() -> None:
    params = TruckParams.default(40000)
    rig = TruckRig(params, RoadProfile.flat(5000), CruiseController(22.0), RigConfig(), v0=22.0)
    bus = open_bus("virtual", "test-sim-rt", preserve_timestamps=True)
    try:
        res = run_realtime(rig, bus, distance_m=1e9, max_time_s=0.6, tick_s=0.01)
    finally:
        bus.shutdown()
    assert res.stop_reason == "time"
    assert res.wall_s >= 0.55  # paced: cannot run ahead of the clock
    assert res.sim_s == pytest.approx(0.6, abs=0.011)
    # 4 claims + EEC1 every 20 ms after the 250 ms claim wait, plus the rest (since issue
    # 20 also ETC1 every 20 ms, EBC1/ERC1 every 100 ms and the slower engine messages)
    assert 4 + 17 <= res.frames_sent <= 90


def test_realtime_process_answers_tsc1_over_udp_multicast() -> None:
    """HIL-style: the truck as its own process, a TSC1 sender in this one."""
    import subprocess
    import sys
    import time

    import can

    from gateway.errors import BusError
    from gateway.j1939.tsc1 import encode_tsc1
    from gateway.j1939.tsc1_types import OverrideMode, Tsc1Command

    group = "239.74.163.91"
    try:
        bus = open_bus("udp_multicast", group)
    except BusError as exc:
        pytest.skip(f"udp_multicast not available here: {exc}")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gateway.cli",
            "sim",
            "--realtime",
            "-i",
            "udp_multicast",
            "-c",
            group,
            "--road",
            "flat",
            "--distance",
            "90",
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    controlled: list[int] = []
    try:
        cmd = Tsc1Command(OverrideMode.TORQUE_CONTROL, torque_pct=10.0, priority=1)
        counter = 0
        t_end = time.monotonic() + 30.0
        dec = FrameDecoder()
        while time.monotonic() < t_end and proc.poll() is None:
            aid, data = encode_tsc1(cmd, counter, 0x27)
            counter = (counter + 1) % 8
            bus.send(can.Message(arbitration_id=aid, data=data, is_extended_id=True))
            deadline = time.monotonic() + 0.01
            while (rem := deadline - time.monotonic()) > 0:
                m = bus.recv(timeout=rem)
                if m is None:
                    break
                d = dec.decode(time.monotonic(), m.arbitration_id, bytes(m.data))
                if d is not None and d.name == "EEC1":
                    controlled.append(int(d.signals["SourceAddressOfControllingDevice"] or 0))
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        bus.shutdown()
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["mode"] == "realtime" and summary["frames_received"] > 50
    assert controlled and controlled.count(0x27) > 0.5 * len(controlled)


def test_world_conditions_in_the_json(capsys) -> None:
    args = ("--road", "crest", "--distance", "2000", "--seed", "3")
    k0 = sim_json(capsys, *args, "--world", "0")
    k1 = sim_json(capsys, *args)  # K = 1 is the default
    k1b = sim_json(capsys, *args, "--world", "1")
    assert k0["world"]["k"] == 0.0 and k0["world"]["c_rr_factor"] == pytest.approx(1.0)
    assert k0["world"]["wind_mean_mps"] == 0.0
    assert k1["world"] == k1b["world"] and k1["fuel_l"] == k1b["fuel_l"]
    assert k1["world"]["tyre_class"] in "BCDE" and k1["world"]["ecu_mass_kg"] > 0
    assert k1["fuel_l"] != k0["fuel_l"]
    assert main(["sim", "--road", "flat", "--world", "-1"]) == 2


def test_no_world_is_the_demos_simulated_truck(capsys) -> None:
    """``--no-world`` (what ``npc demo --realtime`` runs the truck with): no trip
    conditions, the same truck as the demo's simulated cruise control and PCC."""
    from replay.eval.demo import cc_drive

    bare = sim_json(capsys, "--road", "demo", "--distance", "2000", "--set-speed", "79.2",
                    "--no-world")
    k0 = sim_json(capsys, "--road", "demo", "--distance", "2000", "--set-speed", "79.2",
                  "--world", "0")
    assert bare["world"] is None and k0["world"]["k"] == 0.0
    demo, _ = cc_drive(2000.0, 79.2 / 3.6)
    assert bare["fuel_l"] == pytest.approx(demo["fuel_l"], rel=0.01)
    assert bare["mean_speed_mps"] == pytest.approx(demo["mean_speed_mps"], abs=0.1)
