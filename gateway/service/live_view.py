"""``--foxglove [PORT]``: the recording's channels, live, over the Foxglove WebSocket
protocol (the ``foxglove-sdk`` package, the ``[live]`` extra; imported only here, only
when asked for).

:class:`LiveView` owns a Foxglove server on localhost (by default) and one channel per
topic, with the same names, JSON schemas and messages as the MCAP recording (the
gateway's ``/gateway/*`` topics and the decoded ``/j1939/<MESSAGE>`` channels), so the
layout ``deploy/foxglove/npc.json`` works on both. The server runs in a process of its
own: publishing pickles the message and hands it to a non-blocking socket (a full one
drops and counts), never blocks the caller and adds no thread to the gateway's process
(a busy thread there would hold the GIL when the 10 ms sender wakes, which
``npc bench tsc1 --foxglove`` showed); the 10 ms sender's thread only ever forwards raw
frames to the recorder. :class:`LiveRecorder` puts it in front of the recorder (or of none), which
is how ``npc run`` and ``npc sim`` hand it to their loops.

:func:`receive` is a minimal client of the protocol (``websockets``, in the test and
``[live]`` extras), for the tests and ``npc bench tsc1 --foxglove``.
"""

from __future__ import annotations

import json
import logging
import math
import pickle
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
SEND_BUFFER = 4 << 20  # bytes queued towards the live view's process before it drops
MAX_MESSAGE = 1 << 20  # the largest message handed over (a plan is a few kB)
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


FRAME = "\0frame"  # item markers: a raw frame to decode, a decoded message to flatten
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
    """A Foxglove WebSocket server in a process of its own, and the socket that feeds it.

    The server, its channels, JSON encoding and (``npc sim``) frame decoding all run in
    a spawned child process (:func:`_serve`), so the gateway's process gains no thread
    and holds the GIL only to pickle a message (about 10 us) and hand it to a
    non-blocking ``SOCK_SEQPACKET`` socket; a full socket drops the message and counts
    it. The gateway's own outputs (plan, status, events: a few a second) have a socket
    of their own, read first, so a flood of decoded frames the server cannot keep up
    with never crowds them out. Channels named at construction (``npc run``: the
    gateway's outputs, ``core.SCHEMAS``) exist before the server is reachable, so a
    client that connects early sees them advertised at once; any other output topic's
    channel appears at its first message (outputs carry their schema in every message,
    so a dropped first one never costs the channel); decoded messages carry none (the
    server knows their one schema).
    The child ends when :meth:`close` asks or the gateway's ends of the sockets go away."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 start_timeout_s: float = 30.0,
                 channels: Mapping[str, tuple[str, Any]] | None = None) -> None:
        """``channels``: topic -> (schema name, JSON schema) of channels to create before
        the server is reachable (the gateway's own outputs: a client that connects
        early sees them advertised at once, never created during its handshake)."""
        import importlib.util
        import multiprocessing as mp

        from gateway.errors import ConfigError

        if importlib.util.find_spec("foxglove") is None:
            raise ConfigError("--foxglove needs the Foxglove SDK: pip install "
                              "'npc-gateway[live]'")
        ctx = mp.get_context("spawn")
        self._tx, rx = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        self._tx_out, rx_out = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._tx_out.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        self._counts = ctx.RawArray("q", 2)  # published, dropped (in the child)
        ready_rx, ready_tx = ctx.Pipe(duplex=False)
        declared = tuple((topic, name, _schema_bytes(schema))
                         for topic, (name, schema) in (channels or {}).items())
        self._proc = ctx.Process(target=_serve, name="npc-foxglove", daemon=True,
                                 args=(rx, rx_out, host, port, ready_tx, self._counts,
                                       declared))
        self._proc.start()
        rx.close()
        rx_out.close()
        ready_tx.close()
        got = ready_rx.recv() if ready_rx.poll(start_timeout_s) else "no answer"
        ready_rx.close()
        if not isinstance(got, int):
            self._tx.close()
            self._tx_out.close()
            self._proc.join(5.0)
            raise ConfigError(f"--foxglove: the live view did not start on {host}:{port}: "
                              f"{got}")
        self._tx.setblocking(False)
        self._tx_out.setblocking(False)
        self.host, self._port = host, got
        self._schema_sent: set[str] = set()
        self._dropped = 0

    @property
    def port(self) -> int:
        return self._port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def published(self) -> int:
        """Messages the server logged (counted in its process)."""
        return int(self._counts[0])

    @property
    def dropped(self) -> int:
        """Messages lost: socket full or unpicklable here, unusable in the server."""
        return self._dropped + int(self._counts[1])

    def publish(self, topic: str, schema_name: str, schema: Any, obj: Any,
                log_time_ns: int) -> None:
        """Hand one message to the server's process (never blocks; drops and counts)."""
        # the gateway's own outputs (a few a second) carry their schema every time, so one
        # lost or refused first message never costs the channel; decoded frames once
        first = topic not in self._schema_sent or topic not in (FRAME, DECODED)
        try:
            data = pickle.dumps((topic, schema_name, schema if first else None, obj,
                                 log_time_ns), protocol=pickle.HIGHEST_PROTOCOL)
            (self._tx if topic in (FRAME, DECODED) else self._tx_out).send(data)
        except Exception:  # full (BlockingIOError), closed, too large or unpicklable
            self._dropped += 1
            return
        if first:
            self._schema_sent.add(topic)

    def close(self) -> None:
        try:
            self._tx.settimeout(5.0)
            self._tx.send(pickle.dumps(None))
        except OSError:
            pass
        self._proc.join(10.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
        self._tx.close()
        self._tx_out.close()


def _items(rx: socket.socket, rx_out: socket.socket) -> Any:
    """The messages of both sockets, the gateway's outputs (``rx_out``) first, until
    ``None`` arrives or both ends are gone."""
    socks = [rx_out, rx]
    while socks:
        ready, _, _ = select.select(socks, [], [], 1.0)
        for s in [x for x in socks if x in ready]:  # rx_out before rx
            data = s.recv(MAX_MESSAGE)
            if not data:
                socks.remove(s)
                continue
            item = pickle.loads(data)
            if item is None:
                return
            yield item


def _schema_bytes(schema: Any) -> bytes:
    return schema if isinstance(schema, bytes) else json.dumps(schema).encode()


def _serve(rx: socket.socket, rx_out: socket.socket, host: str, port: int, ready: Any,
           counts: Any, declared: tuple[tuple[str, str, bytes], ...] = ()) -> None:
    """The live view's process: the Foxglove server, fed by ``rx`` (decoded frames) and
    ``rx_out`` (the gateway's outputs) until ``None`` or EOF; the ``declared`` channels
    exist before the server's port is reported."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the gateway, which stops us
    try:
        import foxglove

        fox_ctx = foxglove.Context()
        server = foxglove.start_server(name="npc", host=host, port=port, context=fox_ctx)
        channels: dict[str, Any] = {
            topic: foxglove.Channel(topic, message_encoding="json", context=fox_ctx,
                                    schema=foxglove.Schema(name=name, encoding="jsonschema",
                                                           data=raw))
            for topic, name, raw in declared}
    except Exception as exc:
        ready.send(f"{type(exc).__name__}: {exc}")
        return
    ready.send(int(server.port))
    ready.close()
    decoder: Any = None
    try:
        for item in _items(rx, rx_out):
            topic, schema_name, schema, obj, t_ns = item
            try:
                if topic == FRAME:
                    if decoder is None:
                        from gateway.j1939.decode import FrameDecoder

                        decoder = FrameDecoder()
                    obj = decoder.decode_message(obj)
                    if obj is None:
                        continue
                if topic in (FRAME, DECODED):
                    topic, schema_name, schema, obj, t_ns = decoded_item(obj)
                ch = channels.get(topic)
                if ch is None:
                    if schema is None:  # its first message was dropped; decoded ones carry it
                        raise ValueError("no schema (its first message was dropped)")
                    raw = _schema_bytes(schema)
                    ch = channels[topic] = foxglove.Channel(
                        topic, message_encoding="json", context=fox_ctx,
                        schema=foxglove.Schema(name=schema_name, encoding="jsonschema",
                                               data=raw))
                ch.log(json.dumps(_clean(obj)).encode(), log_time=t_ns)
                counts[0] += 1
            except Exception as exc:  # a bad message costs that message, not the view
                counts[1] += 1
                log.warning("foxglove: %s dropped: %s", topic, exc)
    finally:
        server.stop()


class LiveRecorder:
    """The runtime's recorder: everything to ``recorder`` (if any) as before; the JSON and
    decoded channels also to ``live``. Raw frames (the sender's thread) only to the
    recorder. Other attributes (``path``, ``stats``, ``thread``) are the recorder's."""

    def __init__(self, recorder: Any, live: LiveView, decode_frames: bool = False) -> None:
        self.recorder, self.live = recorder, live
        # npc sim: its loop hands the recorder raw frames only (the recorder decodes them),
        # so the live view's process decodes them too; npc run hands decoded messages itself
        self._frames = decode_frames

    def __getattr__(self, name: str) -> Any:
        if self.recorder is None:
            raise AttributeError(name)
        return getattr(self.recorder, name)

    def write_frame(self, msg: Any, direction: str = "rx") -> None:
        if self.recorder is not None:
            self.recorder.write_frame(msg, direction)
        if self._frames:
            self.live.publish(FRAME, "", None, msg, 0)  # decoded in the live view's process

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
