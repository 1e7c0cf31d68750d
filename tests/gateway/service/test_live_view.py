"""The Foxglove live view: a real WebSocket client on 127.0.0.1 receives the plan and
status channels (gateway.service.live_view); the shipped layout reads recorded fields."""

from __future__ import annotations

import json
import threading
import time
from types import SimpleNamespace

import pytest

pytest.importorskip("foxglove", reason="the [live] extra (foxglove-sdk) is not installed")
pytest.importorskip("websockets", reason="the test extra (websockets) is not installed")

from gateway.service.core import SCHEMAS, TOPIC_PLAN, TOPIC_STATUS
from gateway.service.live_view import LiveRecorder, LiveView, receive


class _Rec:
    def __init__(self) -> None:
        self.json: list[str] = []
        self.frames = 0

    def write_frame(self, msg: object, direction: str = "rx") -> None:
        self.frames += 1

    def write_decoded(self, dm: object) -> None:
        pass

    def write_json(self, topic: str, *rest: object) -> None:
        self.json.append(topic)

    def close(self) -> str:
        return "closed"


def test_a_client_receives_plan_status_and_decoded_channels() -> None:
    view = LiveView(0)  # an ephemeral port on 127.0.0.1
    assert view.url.startswith("ws://127.0.0.1:")
    rec = _Rec()
    tee = LiveRecorder(rec, view)
    stop = threading.Event()
    dm = SimpleNamespace(t=1.5, arbitration_id=0x0CF00400, pgn=61444, sa=0, da=None,
                         name="EEC1", signals={"ActualEnginePercentTorque": 42.0},
                         checksum_ok=None)

    def publish() -> None:  # as the runtime does: plan, status (NaN included), decoded
        k = 0
        while not stop.is_set():
            name, schema = SCHEMAS[TOPIC_PLAN]
            tee.write_json(TOPIC_PLAN, name, schema, {"t": k, "s": [0.0, 50.0],
                                                      "v": [20.0, 21.0], "compute_s": 0.01},
                           k)
            name, schema = SCHEMAS[TOPIC_STATUS]
            tee.write_json(TOPIC_STATUS, name, schema, {"t": k, "state": "engaged",
                                                        "v_ref_mps": float("nan")}, k)
            tee.write_decoded(dm)
            tee.write_frame(object(), "tx")  # raw frames: only to the recorder
            k += 1
            time.sleep(0.02)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    try:
        got = receive(view.url, {TOPIC_PLAN, TOPIC_STATUS, "/j1939/EEC1"}, timeout_s=20.0)
    finally:
        stop.set()
        th.join(5.0)
        assert tee.close() == "closed"
    assert got[TOPIC_PLAN][0]["v"] == [20.0, 21.0]
    assert got[TOPIC_STATUS][0]["state"] == "engaged"
    assert got[TOPIC_STATUS][0]["v_ref_mps"] is None  # NaN is no JSON
    assert got["/j1939/EEC1"][0]["ActualEnginePercentTorque"] == 42.0  # flat, as recorded
    assert TOPIC_PLAN in rec.json and rec.frames > 0 and view.dropped == 0


def test_shipped_layout_is_the_generated_one_and_reads_recorded_fields() -> None:
    from gateway.j1939.pgn_table import DEFAULT_DBC
    from replay.mcap.foxglove_layout import LAYOUT_PATH, PATHS, layout_text

    assert LAYOUT_PATH.read_text() == layout_text()
    text = LAYOUT_PATH.read_text()
    json.loads(text)
    dbc = DEFAULT_DBC.read_text()
    for topic, fields in PATHS.items():
        for field in fields:
            assert f"{topic}.{field}" in text
            if topic.startswith("/j1939/"):  # a DBC message with that signal
                assert f" {topic.split('/')[-1]}:" in dbc
                assert f" SG_ {field} :" in dbc
            elif topic in SCHEMAS:
                props = SCHEMAS[topic][1]["properties"]
                # the status schema names its required fields; the rest are core.status keys
                assert field in props or topic == TOPIC_STATUS, (topic, field)


def test_declared_channels_are_advertised_before_their_first_message() -> None:
    """The gateway's own channels exist before the server is reachable: a client that
    connects before the first plan learns of the plan channel at once and then gets
    the plan on it (none is created while a client connects)."""
    from websockets.sync.client import connect

    from gateway.service.live_view import SUBPROTOCOL

    view = LiveView(0, channels=SCHEMAS)
    try:
        advertised: dict[str, int] = {}
        with connect(view.url, subprotocols=[SUBPROTOCOL], open_timeout=10.0) as ws:
            t_end = time.monotonic() + 10.0
            while set(SCHEMAS) - set(advertised) and time.monotonic() < t_end:
                msg = ws.recv(timeout=5.0)
                if isinstance(msg, str) and json.loads(msg).get("op") == "advertise":
                    advertised.update({c["topic"]: c["id"]
                                       for c in json.loads(msg)["channels"]})
        assert set(SCHEMAS) <= set(advertised)  # no message has been published yet
        stop = threading.Event()

        def publish() -> None:
            name, schema = SCHEMAS[TOPIC_PLAN]
            while not stop.is_set():
                view.publish(TOPIC_PLAN, name, schema, {"t": 1.0, "v": [21.0]}, 1)
                time.sleep(0.02)

        th = threading.Thread(target=publish, daemon=True)
        th.start()
        try:
            got = receive(view.url, {TOPIC_PLAN}, timeout_s=20.0)
        finally:
            stop.set()
            th.join(5.0)
        assert got[TOPIC_PLAN][0]["v"] == [21.0] and view.dropped == 0
    finally:
        view.close()
