"""npc bench tsc1 --foxglove: one run measures the sender without and with a Foxglove
client connected (a real WebSocket client process on 127.0.0.1)."""

from __future__ import annotations

import argparse

import pytest

pytest.importorskip("foxglove", reason="the [live] extra (foxglove-sdk) is not installed")
pytest.importorskip("websockets", reason="the [live] extra (websockets) is not installed")

from gateway.bench import tsc1


def test_foxglove_run_reports_both_figure_sets_and_the_client_receives() -> None:
    parser = argparse.ArgumentParser()
    tsc1.add_arguments(parser)
    args = parser.parse_args(["--seconds", "0.5", "--no-load", "--no-rt", "--foxglove"])
    out = tsc1.run(args)
    for prefix in ("", "foxglove_"):
        # every slot sent (frames counted from the send times, not from wall-clock luck)
        assert out[f"{prefix}frames"] == out[f"{prefix}rx_frames"] > 0
        assert out[f"{prefix}rx_checksum_faults"] == out[f"{prefix}rx_counter_faults"] == 0
        assert isinstance(out[f"{prefix}period_p99_err_ms"], float)
    # the client was subscribed before the measurement and received decoded TSC1 and status
    assert out["foxglove_client_messages"] > 0 and out["foxglove_client_topics"] >= 1
    assert out["foxglove_published"] >= out["foxglove_client_messages"]


def test_without_foxglove_only_one_figure_set() -> None:
    parser = argparse.ArgumentParser()
    tsc1.add_arguments(parser)
    out = tsc1.run(parser.parse_args(["--seconds", "0.2", "--no-load", "--no-rt"]))
    assert not any(k.startswith("foxglove_") for k in out) and out["frames"] > 0
