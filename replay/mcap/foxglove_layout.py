"""The Foxglove layout shipped as ``deploy/foxglove/npc.json`` (``python -m
replay.mcap.foxglove_layout`` writes it; a test keeps the file equal to this).

Panels, from the channels an npc recording has (``gateway.service.core`` topics and the
decoded ``/j1939/<MESSAGE>`` channels of ``replay.mcap.schema``), and the live view serves
the same: the current plan's speed over distance; actual against reference speed; requested
against actual engine torque; fuel rate; gear; supervisor state, its transitions with their
reasons and why it is not engaged; planning time. Built with ``foxglove.layouts`` (the
``[live]`` extra) so that it is a layout Foxglove imports.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from gateway.service.core import TOPIC_PLAN, TOPIC_STATUS, TOPIC_SUPERVISOR

LAYOUT_PATH = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "npc.json"
EEC1, LFE1, ETC2 = "/j1939/EEC1", "/j1939/LFE1", "/j1939/ETC2"

# every (topic, field) the layout reads: the test checks each against what is recorded
PATHS: dict[str, tuple[str, ...]] = {
    TOPIC_PLAN: ("s", "v", "compute_s"),
    TOPIC_STATUS: ("v_mps", "v_ref_mps", "request_torque_pct",
                   "fuel_rate_lph", "state", "why_not", "plan_max_ms"),
    TOPIC_SUPERVISOR: ("to",),  # and the whole message (reason, detail) in a panel
    EEC1: ("ActualEnginePercentTorque",),
    LFE1: ("EngineFuelRate",),
    ETC2: ("TransmissionCurrentGear",),
}


def _plot(fl: Any, title: str, series: list[tuple[str, str]], **kw: Any) -> Any:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=v, label=label) for v, label in series],
        show_legend=True, **kw))


def _split(fl: Any, direction: str, items: list[Any]) -> Any:
    return fl.SplitContainer(direction=direction,
                             items=[fl.SplitItem(content=c, proportion=1) for c in items])


def build_layout() -> str:
    """The layout as Foxglove's JSON (deterministic)."""
    import foxglove.layouts as fl

    speed_plan = _plot(fl, "Current plan: speed over distance [m/s]",
                       [(f"{TOPIC_PLAN}.v[:]", "plan v")], x_axis_val="currentCustom",
                       x_axis_path=fl.PlotXAxisPath(value=f"{TOPIC_PLAN}.s[:]"),
                       x_axis_label="route distance s [m]")
    speed_drive = _plot(fl, "Speed: actual, reference [m/s]",
                        [(f"{TOPIC_STATUS}.v_mps", "actual"),
                         (f"{TOPIC_STATUS}.v_ref_mps", "plan reference")])
    torque = _plot(fl, "Engine torque: requested vs actual [%]",
                   [(f"{TOPIC_STATUS}.request_torque_pct", "requested (TSC1)"),
                    (f"{EEC1}.ActualEnginePercentTorque", "actual (EEC1)")])
    fuel = _plot(fl, "Fuel rate [L/h]", [(f"{LFE1}.EngineFuelRate", "LFE1"),
                                        (f"{TOPIC_STATUS}.fuel_rate_lph", "status")])
    gear = _plot(fl, "Gear", [(f"{ETC2}.TransmissionCurrentGear", "current gear (ETC2)")])
    planning = _plot(fl, "Planning time", [(f"{TOPIC_PLAN}.compute_s", "plan compute [s]"),
                                           (f"{TOPIC_STATUS}.plan_max_ms", "max [ms]")])
    states = fl.StateTransitionsPanel(title="Supervisor state", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=f"{TOPIC_STATUS}.state", label="state"),
               fl.StateTransitionsSeries(value=f"{TOPIC_SUPERVISOR}.to", label="transitions")]))
    reasons = fl.RawMessagesPanel(title="Supervisor transitions and reasons",
                                  config=fl.RawMessagesConfig(topic_path=TOPIC_SUPERVISOR))
    why = fl.RawMessagesPanel(title="Why not engaged",
                              config=fl.RawMessagesConfig(topic_path=f"{TOPIC_STATUS}.why_not"))
    layout = fl.Layout(content=_split(fl, "row", [
        _split(fl, "column", [speed_plan, speed_drive, torque]),
        _split(fl, "column", [fuel, gear, planning]),
        _split(fl, "column", [states, reasons, why]),
    ]))
    return layout.to_json()


def layout_text() -> str:
    """What ``deploy/foxglove/npc.json`` holds: the layout, indented (reviewable diffs)."""
    import json

    return json.dumps(json.loads(build_layout()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    out = Path(argv[0]) if argv else LAYOUT_PATH
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(layout_text())
    sys.stdout.write(f"wrote {out}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
