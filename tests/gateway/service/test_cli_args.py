"""Command lines that behave like python-can's: --bus-kwargs takes key=value tokens only,
npc record -f/--file, npc --version (gateway.service.bus, gateway.service.about)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from gateway.cli import build_parser, main
from gateway.service.about import dbc_digest, shipped_model_id, version_text
from gateway.service.bus import ArgumentParser, add_bus_arguments, split_bus_kwargs


def test_split_keeps_key_value_tokens_with_their_flag() -> None:
    assert split_bus_kwargs(["--bus-kwargs", "port=43113", "a=b", "out.mcap"]) == [
        "--bus-kwargs=port=43113", "--bus-kwargs=a=b", "out.mcap"]
    assert split_bus_kwargs(["--x-bus-kwargs", "k=1", "-c", "c"]) == [
        "--x-bus-kwargs=k=1", "-c", "c"]
    # nothing of its own, or after --: untouched (argparse says what is wrong)
    assert split_bus_kwargs(["--bus-kwargs", "out.mcap"]) == ["--bus-kwargs", "out.mcap"]
    assert split_bus_kwargs(["--", "--bus-kwargs", "a=1"]) == ["--", "--bus-kwargs", "a=1"]
    assert split_bus_kwargs(["--bus-kwargs=a=1", "b=2"]) == ["--bus-kwargs=a=1", "b=2"]


@pytest.mark.parametrize("command", ["record", "play", "run", "sim"])
def test_every_command_with_bus_options_takes_positionals_after_bus_kwargs(
        command: str) -> None:
    tail = {"record": ["out.mcap"], "play": ["in.mcap"], "run": [], "sim": []}[command]
    args = build_parser().parse_args(
        [command, "-i", "udp_multicast", "--bus-kwargs", "port=43113",
         "receive_own_messages=True", *tail])
    assert args.bus_kwargs == {"port": 43113, "receive_own_messages": True}
    if command == "record":
        assert args.out == Path("out.mcap")


def test_repeated_bus_kwargs_merge_and_a_bad_token_names_itself(
        capsys: pytest.CaptureFixture[str]) -> None:
    p = ArgumentParser()
    add_bus_arguments(p)
    p.add_argument("out")
    a = p.parse_args(["--bus-kwargs", "a=1", "out.mcap", "--bus-kwargs", "b=x"])
    assert a.bus_kwargs == {"a": 1, "b": "x"} and a.out == "out.mcap"
    with pytest.raises(SystemExit):
        p.parse_args(["--bus-kwargs", "out.mcap"])
    assert "Unable to parse bus keyword argument 'out.mcap'" in capsys.readouterr().err


def test_npc_record_takes_dash_f_like_can_logger(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "f.mcap"
    assert main(["record", "-i", "virtual", "-c", "t21", "--bus-kwargs",
                 "receive_own_messages=True", "-f", str(out), "--duration", "0.2"]) == 0
    assert out.stat().st_size > 0 and f"to {out}" in capsys.readouterr().out
    assert main(["record", "-i", "virtual", "--duration", "0.1"]) == 2  # a ConfigError
    assert "name the output once" in capsys.readouterr().err
    assert main(["record", "-i", "virtual", "-f", str(out), str(out)]) == 2
    assert "got both" in capsys.readouterr().err


def test_version_names_package_dbc_hash_and_model(capsys: pytest.CaptureFixture[str]) -> None:
    from gateway import __version__
    from gateway.j1939.pgn_table import DEFAULT_DBC
    from gateway.plan.predict import default_model_dir

    with pytest.raises(SystemExit) as done:
        build_parser().parse_args(["--version"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out == version_text() + "\n"
    lines = out.splitlines()
    assert lines[0] == f"npc {__version__}"
    assert re.fullmatch(r"dbc \S+\.dbc sha256 [0-9a-f]{12}", lines[1])
    assert dbc_digest(DEFAULT_DBC) in lines[1]
    summary = json.loads((default_model_dir() / "summary.json").read_text())
    assert lines[2] == f"model {summary['model_version']} (id {summary['model_id']})"


def test_a_missing_model_is_said_not_raised(tmp_path: Path) -> None:
    assert shipped_model_id(tmp_path).startswith("none (")
    (tmp_path / "summary.json").write_text("{}")
    assert "KeyError" in shipped_model_id(tmp_path)


def test_start_screen_names_bus_model_route_and_mode() -> None:
    from gateway.service.about import claim_line, start_lines
    from gateway.service.config import load_config
    from gateway.service.startup import build_core

    route = Path(__file__).resolve().parents[3] / "replay/truck/scenarios/crest.csv"
    cfg = load_config(None, {"bus.interface": "virtual", "bus.channel": "c21",
                             "planner.route": str(route), "planner.predictor": "test-double"})
    core, reasons = build_core(cfg)
    lines = start_lines(cfg, core, reasons, recording="x.mcap")
    text = "\n".join(lines)
    assert len(lines) <= 24  # one screen
    assert "bus        virtual:c21" in text and "TEST DOUBLE" in text
    assert "crest.csv: 10.0 km" in text and "recording  x.mcap" in text
    assert lines[-1].startswith("npc run: ACTIVE with the TEST DOUBLE predictor on virtual:c21")
    assert claim_line(core) == "npc run: address claim idle"  # not started yet
    core.start(0.0)
    assert claim_line(core) == "npc run: address claim claiming"
    core.claimer.poll(0.3)  # J1939-81: no contest within 250 ms
    assert claim_line(core) == f"npc run: address 0x{cfg.identity.source_address:02X} claimed"
    cfg2 = load_config(None, {"planner.route": "/nonexistent.csv"})
    core2, reasons2 = build_core(cfg2)
    last = start_lines(cfg2, core2, reasons2)[-1]
    assert last.startswith("npc run: PASSIVE on") and "route unusable" in last
