"""``--foxglove [PORT]``: the recording's channels, live, over the Foxglove WebSocket
protocol (the ``foxglove-sdk`` package, the ``[live]`` extra; imported only here, only
when asked for).

:class:`LiveView` owns a Foxglove server on localhost (by default) and one channel per
topic, with the same names, JSON schemas and messages as the MCAP recording (the
gateway's ``/gateway/*`` topics and the decoded ``/j1939/<MESSAGE>`` channels), so the
layout ``deploy/foxglove/npc.json`` works on both. Publishing never blocks the caller:
messages go into a bounded queue (a full queue drops and counts) and one thread of its
own encodes and logs them, so the 10 ms sender's thread only ever forwards raw frames to
the recorder. :class:`LiveRecorder` puts it in front of the recorder (or of none), which
is how ``npc run`` and ``npc sim`` hand it to their loops.

:func:`receive` is a minimal client of the protocol (``websockets``, in the test and
``[live]`` extras), for the tests and ``npc bench tsc1 --foxglove``.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
QUEUE_SIZE = 4096
SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk 0.30 accepts


def _clean(obj: Any) -> Any:
    """JSON-safe: NaN/inf -> None, numpy arrays and scalars -> lists and numbers."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _clean(obj.tolist())
    if hasattr(obj, "value") and hasattr(obj, "name"):  # an Enum
        return obj.value
    return obj


FRAME = "\0frame"  # queue markers: a raw frame to decode, a decoded message to flatten
DECODED = "\0decoded"
_DECODED_SCHEMA = {"type": "object", "additionalProperties": {"type": ["number", "null"]},
                   "description": "J1939 message decoded by the NPC gateway (null = n/a)"}


def decoded_item(dm: Any) -> tuple[str, str, Any, dict[str, Any], int]:
    """A decoded message as the recording writes it: ``/j1939/<NAME>``, flat signals."""
    obj: dict[str, Any] = {"t": dm.t, "arbitration_id": dm.arbitration_id, "pgn": dm.pgn,
                           "sa": dm.sa, "da": dm.da}
    obj.update(dm.signals)
    if dm.checksum_ok is not None:
        obj["checksum_ok"] = dm.checksum_ok
    return (f"/j1939/{dm.name}", f"npc.j1939.{dm.name}", _DECODED_SCHEMA, obj,
            round(dm.t * 1e9))


class LiveView:
    """A Foxglove WebSocket server and the thread that publishes to it."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 queue_size: int = QUEUE_SIZE) -> None:
        try:
            import foxglove
        except ImportError as exc:
            from gateway.errors import ConfigError

            raise ConfigError("--foxglove needs the Foxglove SDK: pip install "
                              "'npc-gateway[live]'") from exc
        self._fox = foxglove
        self._ctx = foxglove.Context()
        self.server = foxglove.start_server(name="npc", host=host, port=port,
                                            context=self._ctx)
        self.host = host
        self._queue: queue.Queue[tuple[str, str, Any, Any, int] | None] = queue.Queue(
            queue_size)
        self._channels: dict[str, Any] = {}
        self.decoder: Any = None  # set by LiveRecorder(decode_frames=True)
        self.published = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._loop, name="npc-foxglove", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def publish(self, topic: str, schema_name: str, schema: Any, obj: Any,
                log_time_ns: int) -> None:
        """Queue one message (never blocks; a full queue drops it and counts)."""
        try:
            self._queue.put_nowait((topic, schema_name, schema, obj, log_time_ns))
        except queue.Full:
            self.dropped += 1

    def _channel(self, topic: str, schema_name: str, schema: Any) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            data = schema if isinstance(schema, bytes) else json.dumps(schema).encode()
            ch = self._fox.Channel(topic, message_encoding="json", context=self._ctx,
                                   schema=self._fox.Schema(name=schema_name,
                                                           encoding="jsonschema", data=data))
            self._channels[topic] = ch
        return ch

    def _loop(self) -> None:
        while (item := self._queue.get()) is not None:
            topic, schema_name, schema, obj, t_ns = item
            try:
                if topic is FRAME:
                    dm = self.decoder.decode_message(obj) if self.decoder else None
                    if dm is None:
                        continue
                    topic, schema_name, schema, obj, t_ns = decoded_item(dm)
                elif topic is DECODED:
                    topic, schema_name, schema, obj, t_ns = decoded_item(obj)
                self._channel(topic, schema_name, schema).log(
                    json.dumps(_clean(obj)).encode(), log_time=t_ns)
                self.published += 1
            except Exception as exc:  # a bad message costs that message, not the view
                self.dropped += 1
                log.warning("foxglove: %s dropped: %s", topic, exc)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(5.0)
        self.server.stop()


class LiveRecorder:
    """The runtime's recorder: everything to ``recorder`` (if any) as before; the JSON and
    decoded channels also to ``live``. Raw frames (the sender's thread) only to the
    recorder. Other attributes (``path``, ``stats``, ``thread``) are the recorder's."""

    def __init__(self, recorder: Any, live: LiveView, decode_frames: bool = False) -> None:
        self.recorder, self.live = recorder, live
        # npc sim: its loop hands the recorder raw frames only (the recorder decodes them),
        # so the live thread decodes them too; npc run hands decoded messages itself
        self._decoder: Any = None
        if decode_frames:
            from gateway.j1939.decode import FrameDecoder

            live.decoder = FrameDecoder()
        self._decoder = live.decoder

    def __getattr__(self, name: str) -> Any:
        if self.recorder is None:
            raise AttributeError(name)
        return getattr(self.recorder, name)

    def write_frame(self, msg: Any, direction: str = "rx") -> None:
        if self.recorder is not None:
            self.recorder.write_frame(msg, direction)
        if self._decoder is not None:
            self.live.publish(FRAME, "", None, msg, 0)  # decoded on the live thread

    def write_decoded(self, dm: Any) -> None:
        if self.recorder is not None:
            self.recorder.write_decoded(dm)
        self.live.publish(DECODED, "", None, dm, 0)

    def write_json(self, topic: str, schema_name: str, schema: Any, obj: Any,
                   log_time_ns: int) -> None:
        if self.recorder is not None:
            self.recorder.write_json(topic, schema_name, schema, obj, log_time_ns)
        self.live.publish(topic, schema_name, schema, obj, log_time_ns)

    def close(self) -> Any:
        try:
            return None if self.recorder is None else self.recorder.close()
        finally:
            self.live.close()


def receive(url: str, topics: set[str], timeout_s: float = 10.0,
            stop: threading.Event | None = None,
            on_first: Callable[[], None] | None = None) -> dict[str, list[dict[str, Any]]]:
    """Connect to a Foxglove server, subscribe to every advertised channel and collect
    messages until each of ``topics`` has one (or ``timeout_s``, or ``stop``; an empty
    ``topics`` collects until then). ``on_first`` is called once, at the first message."""
    from websockets.sync.client import connect

    got: dict[str, list[dict[str, Any]]] = {}
    by_sub: dict[int, str] = {}
    t_end = time.monotonic() + timeout_s
    with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=timeout_s) as ws:
        while time.monotonic() < t_end and not (stop is not None and stop.is_set()):
            if topics and topics <= {t for t, v in got.items() if v}:
                break
            try:
                raw = ws.recv(timeout=max(0.01, min(0.5, t_end - time.monotonic())))
            except TimeoutError:
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "advertise":
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]
                    by_sub.update({c["id"]: c["topic"] for c in msg["channels"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif raw[:1] == b"\x01":  # message data: sub id, log time, payload
                sub, _t = struct.unpack_from("<IQ", raw, 1)
                got.setdefault(by_sub.get(sub, str(sub)), []).append(json.loads(raw[13:]))
                if on_first is not None:
                    on_first()
                    on_first = None
    return got


def main(argv: list[str] | None = None) -> int:
    """``python -m gateway.service.live_view URL``: a client in a process of its own (as
    the Foxglove app is), for ``npc bench tsc1 --foxglove``. Prints ``receiving`` at the
    first message, collects until stdin closes (or ``--seconds``), then prints one JSON
    line: messages received per topic."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m gateway.service.live_view")
    p.add_argument("url")
    p.add_argument("--seconds", type=float, default=60.0)
    args = p.parse_args(argv)
    stop = threading.Event()

    def wait_eof() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=wait_eof, daemon=True).start()
    got = receive(args.url, set(), args.seconds, stop,
                  on_first=lambda: print("receiving", flush=True))
    print(json.dumps({topic: len(msgs) for topic, msgs in sorted(got.items())}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
