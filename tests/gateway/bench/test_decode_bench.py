"""npc bench decode: the benchmark runs on both frame sources and reports its figures."""

from __future__ import annotations

import argparse
import json

import pytest

from gateway.bench import decode as bench_decode
from gateway.cli import main
from gateway.j1939.decode import FrameDecoder
from gateway.j1939.pgn_table import PgnTable


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    bench_decode.add_arguments(p)
    return p.parse_args(list(argv))


def test_generated_frames_decode_like_real_traffic() -> None:
    frames = bench_decode.generated_frames(6000)
    d = FrameDecoder(table=PgnTable.load())
    for t, arb, data in frames:
        d.decode(t, arb, data)
    c = d.counts
    assert c.accounted() == c.frames == len(frames)
    assert c.decoded > 0.25 * len(frames) and c.unknown_pgn > 0.5 * len(frames)
    assert c.reassembled_decoded == 2  # EC1 by BAM
    assert d.state.reference_torque_nm.value == 1109.0
    assert bench_decode.generated_frames(500) == bench_decode.generated_frames(500)


def test_run_generated_reports_figures() -> None:
    figures = bench_decode.run(_args("--generated", "--frames", "5000", "--repeats", "1"))
    assert figures["source"] == "generated"
    assert figures["frames"] >= 5000
    assert figures["frames_per_s"] > 0 and figures["known_pgn_frames_per_s"] > 0
    assert figures["messages_decoded"] > 0


def test_cli_json_last_line(normal_log, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    assert (
        main(
            [
                "bench",
                "decode",
                "--json",
                "--frames",
                "20000",
                "--repeats",
                "1",
                "--log",
                str(normal_log),
            ]
        )
        == 0
    )
    last = capsys.readouterr().out.strip().splitlines()[-1]
    figures = json.loads(last)
    assert figures["source"] == "normal.log" and figures["frames"] >= 19957
    assert {"frames_per_s", "us_per_frame", "target_frames_per_s"} <= set(figures)
