"""The replay API: recorded frames through the decode path, deterministic, no bus."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import can
import pytest

from gateway.cli import main as npc_main
from gateway.j1939.decode import FrameDecoder
from gateway.service.logs import read_log
from replay.mcap.convert import convert
from replay.mcap.replay import decode_recording, frame_tuples, replay_decode, replay_frames


@pytest.fixture
def normal_mcap(normal_log: Path, tmp_path: Path) -> Path:
    out = tmp_path / "normal.mcap"
    convert(normal_log, out)
    return out


def _dm_key(dm) -> tuple:
    return (
        dm.t,
        dm.arbitration_id,
        dm.name,
        dm.sa,
        dm.da,
        tuple(dm.signals.items()),
        dm.checksum_ok,
    )


def test_replay_matches_decoding_the_original_log(normal_log: Path, normal_mcap: Path) -> None:
    direct = FrameDecoder()
    expected = [_dm_key(d) for d in direct.decode_all(read_log(normal_log))]
    dec = FrameDecoder()
    got = [_dm_key(d) for d in decode_recording(normal_mcap, dec)]
    assert got == expected
    assert dec.counts.as_dict() == direct.counts.as_dict()
    assert dec.counts.frames == 19957 == dec.counts.accounted()
    assert dec.state == direct.state  # same VehicleState, on the recorded clock
    assert dec.state.reference_torque_nm.value == pytest.approx(1109, abs=1)


def test_replay_is_deterministic(normal_mcap: Path) -> None:
    runs = []
    for _ in range(2):
        seen: list[tuple] = []
        result = replay_decode(normal_mcap, on_message=lambda d, s=seen: s.append(_dm_key(d)))
        runs.append((result.frames, result.decoded, seen, result.decoder.state))
    assert runs[0] == runs[1]
    assert runs[0][0] == 19957


def test_replay_frames_any_format(normal_mcap: Path, tmp_path: Path) -> None:
    ref = [
        (m.arbitration_id, bytes(m.data), round(m.timestamp, 6)) for m in replay_frames(normal_mcap)
    ]
    for suffix in (".asc", ".blf", ".trc", ".csv", ".log"):
        out = tmp_path / f"n{suffix}"
        convert(normal_mcap, out)
        got = [(m.arbitration_id, bytes(m.data), round(m.timestamp, 6)) for m in replay_frames(out)]
        assert got == ref, suffix
        tuples = [(i, d, round(t, 6)) for t, i, d, _ext, _special in frame_tuples(out)]
        assert tuples == ref, suffix
    back = tmp_path / "back.mcap"
    convert(tmp_path / "n.blf", back)
    assert [
        (m.arbitration_id, bytes(m.data), round(m.timestamp, 6)) for m in replay_frames(back)
    ] == ref


def test_direction_filter(tmp_path: Path) -> None:
    path = tmp_path / "d.mcap"
    with can.Logger(path, decode=False) as w:
        for i in range(10):
            w(can.Message(timestamp=i, arbitration_id=i, data=b"\x01", is_rx=i % 2 == 0))
    assert [f[1] for f in frame_tuples(path, tx=False)] == [0, 2, 4, 6, 8]
    assert [f[1] for f in frame_tuples(path, rx=False)] == [1, 3, 5, 7, 9]


@pytest.mark.skipif(
    importlib.util.find_spec("gateway.service.decode_cli") is None, reason="npc decode not present"
)
def test_npc_decode_reads_mcap(normal_log: Path, normal_mcap: Path, capsys) -> None:
    assert npc_main(["decode", "--json", str(normal_mcap)]) == 0
    from_mcap = capsys.readouterr().out.splitlines()
    assert npc_main(["decode", "--json", str(normal_log)]) == 0
    from_log = capsys.readouterr().out.splitlines()
    assert from_mcap == from_log and len(from_mcap) > 5000
    assert json.loads(from_mcap[0])["t"] >= 0
