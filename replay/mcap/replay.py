"""The replay API: recorded frames back through the gateway's decode path, no bus.

``replay_frames(path)`` yields the recorded frames of any log the gateway reads (.mcap
through our reader, everything else through ``gateway.service.logs.read_log``).
``decode_recording(path, decoder)`` drives them through a ``FrameDecoder`` with the
recorded clock (each frame's own timestamp is the decoder's time), single-threaded and
deterministic, as fast as the CPU allows: later used for data sets and regression
replays. ``replay_decode`` is the same with counts instead of an iterator.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import can

from replay.mcap import schema as ms
from replay.mcap.reader import McapRecording

if TYPE_CHECKING:
    from gateway.j1939.decode import DecodedMessage, FrameDecoder

# (t seconds, arbitration id, data, is_extended_id, special: 0 data, 1 error, 2 remote): the
# decoder needs; the rare error/remote frames go through ``decode_message`` so that the
# decoder's counts cover every frame read
FrameTuple = tuple[float, int, bytes, bool, int]


def is_mcap(path: Path | str) -> bool:
    return Path(path).suffix.lower() == ".mcap"


def replay_frames(path: Path | str, *, strict: bool = True) -> Iterator[can.Message]:
    """Every recorded frame of ``path`` as a ``can.Message``, in recorded order."""
    if is_mcap(path):
        from replay.mcap.can_plugin import McapReader

        reader = McapReader(path, strict=strict)
        try:
            yield from reader
        finally:
            reader.stop()
        return
    from gateway.service.logs import read_log

    yield from read_log(path)


def frame_tuples(
    path: Path | str, *, strict: bool = True, rx: bool = True, tx: bool = True
) -> Iterator[FrameTuple]:
    """The decoder's view of every frame, in recorded order.

    For .mcap this skips building ``can.Message`` objects (the fast path)."""
    if is_mcap(path):
        from_ns = ms.from_ns
        with McapRecording(path) as rec:
            for f in rec.frames(strict=strict):
                if not (rx if f.is_rx else tx):
                    continue
                obj = f.fields
                special = 1 if obj["is_error_frame"] else (2 if obj["is_remote_frame"] else 0)
                yield from_ns(f.log_time), f.arbitration_id, f.data, f.is_extended_id, special
        return
    for msg in replay_frames(path, strict=strict):
        if not (rx if msg.is_rx else tx):
            continue
        special = 1 if msg.is_error_frame else (2 if msg.is_remote_frame else 0)
        yield msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id, special


def _decode_special(decoder: FrameDecoder, frame: FrameTuple) -> DecodedMessage | None:
    t, arbitration_id, data, is_ext, special = frame
    # only error and remote frames come here: the decoder counts and rejects them
    msg = can.Message(
        timestamp=t,
        arbitration_id=arbitration_id,
        data=data,
        is_extended_id=is_ext,
        is_error_frame=special == 1,
        is_remote_frame=special == 2,
        check=False,
    )
    return decoder.decode_message(msg)


def decode_recording(
    path: Path | str,
    decoder: FrameDecoder | None = None,
    *,
    strict: bool = True,
    rx: bool = True,
    tx: bool = True,
) -> Iterator[DecodedMessage]:
    """Decoded messages of a recording, in order, on the recorded clock."""
    if decoder is None:
        from gateway.j1939.decode import FrameDecoder

        decoder = FrameDecoder()
    decode = decoder.decode
    for frame in frame_tuples(path, strict=strict, rx=rx, tx=tx):
        if frame[4]:
            dm = _decode_special(decoder, frame)
        else:
            dm = decode(frame[0], frame[1], frame[2], frame[3])
        if dm is not None:
            yield dm


@dataclass(slots=True)
class ReplayResult:
    frames: int
    decoded: int
    decoder: FrameDecoder


def replay_decode(
    path: Path | str,
    decoder: FrameDecoder | None = None,
    *,
    on_message: Callable[[DecodedMessage], None] | None = None,
    strict: bool = True,
    rx: bool = True,
    tx: bool = True,
) -> ReplayResult:
    """Drive every frame through ``decoder`` (state updated in place); returns counts."""
    if decoder is None:
        from gateway.j1939.decode import FrameDecoder

        decoder = FrameDecoder()
    decode = decoder.decode
    frames = decoded = 0
    for frame in frame_tuples(path, strict=strict, rx=rx, tx=tx):
        frames += 1
        if frame[4]:
            dm = _decode_special(decoder, frame)
        else:
            dm = decode(frame[0], frame[1], frame[2], frame[3])
        if dm is not None:
            decoded += 1
            if on_message is not None:
                on_message(dm)
    return ReplayResult(frames, decoded, decoder)
