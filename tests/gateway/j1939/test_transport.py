"""TP receive: BAM and RTS/CTS reassembly, timeouts, aborts, hostile traffic, bounds."""

from __future__ import annotations

import random

import pytest

from gateway.j1939 import pgns
from gateway.j1939.ids import build_id
from gateway.j1939.transport import MAX_SIZE, TpMessage, TransportReceiver

EC1_34 = bytes.fromhex(
    "A816B13052C2E81CB96022C7C044CB8057FFFF5504385E1446FA7DC7805786 00F702".replace(" ", "")
)


def cm(sa: int, da: int, payload: list[int]) -> tuple[int, bytes]:
    return build_id(7, pgns.TP_CM, sa, da), bytes(payload)


def dt(sa: int, da: int, seq: int, chunk: bytes) -> tuple[int, bytes]:
    return build_id(7, pgns.TP_DT, sa, da), bytes([seq]) + chunk.ljust(7, b"\xff")


def pgn_bytes(pgn: int) -> list[int]:
    return [pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16]


def bam(sa: int, data: bytes, pgn: int = pgns.EC1) -> list[tuple[int, bytes]]:
    packets = (len(data) + 6) // 7
    frames = [cm(sa, 0xFF, [32, len(data) & 0xFF, len(data) >> 8, packets, 0xFF, *pgn_bytes(pgn)])]
    frames += [dt(sa, 0xFF, i + 1, data[i * 7 : i * 7 + 7]) for i in range(packets)]
    return frames


def feed_all(
    rx: TransportReceiver, frames: list[tuple[int, bytes]], t0: float = 0.0, step: float = 0.05
) -> list[TpMessage]:
    out = []
    for k, (arb, data) in enumerate(frames):
        m = rx.feed(t0 + k * step, arb, data)
        if m is not None:
            out.append(m)
    return out


def test_bam_reassembles_ec1() -> None:
    rx = TransportReceiver()
    out = feed_all(rx, bam(0x00, EC1_34))
    assert len(out) == 1
    m = out[0]
    assert (m.pgn, m.sa, m.da, m.bam, m.data) == (pgns.EC1, 0x00, 0xFF, True, EC1_34)
    assert m.data[19] | (m.data[20] << 8) == 1109  # EngineReferenceTorque, bytes 20-21
    assert rx.active_sessions == 0
    assert rx.counts.events["completed"] == 1 and rx.counts.rejected_total() == 0


def test_bam_per_source_interleaved() -> None:
    rx = TransportReceiver()
    a = bam(0x00, EC1_34)
    b = bam(0x29, bytes(range(19)), pgn=0xFEE1)
    frames = [f for pair in zip(a, b, strict=False) for f in pair] + a[len(b) :]
    out = feed_all(rx, frames, step=0.01)
    assert {(m.sa, m.pgn, m.data) for m in out} == {
        (0x00, pgns.EC1, EC1_34),
        (0x29, 0xFEE1, bytes(range(19))),
    }


def test_bam_duplicate_packet_ignored() -> None:
    rx = TransportReceiver()
    frames = bam(0x00, EC1_34)
    frames.insert(3, frames[2])
    out = feed_all(rx, frames)
    assert len(out) == 1 and out[0].data == EC1_34
    assert rx.counts.rejected["duplicate_dt"] == 1


@pytest.mark.parametrize("at", [1, 2, 4])
def test_bam_sequence_zero_is_a_gap_not_a_duplicate(at: int) -> None:
    """Sequence numbers start at 1 (J1939-21): a TP.DT with sequence 0 inside a BAM is a
    sequence gap (drop the session and count it), never a duplicate to skip."""
    rx = TransportReceiver()
    frames = bam(0x00, EC1_34)
    frames.insert(at + 1, dt(0x00, 0xFF, 0, b"\x00" * 7))
    assert feed_all(rx, frames) == []
    assert rx.counts.rejected["sequence_gap"] == 1
    assert rx.counts.rejected["duplicate_dt"] == 0
    assert rx.counts.events["dropped_gap"] == 1 and rx.active_sessions == 0


def test_bam_out_of_order_dropped() -> None:
    rx = TransportReceiver()
    frames = bam(0x00, EC1_34)
    frames[1], frames[2] = frames[2], frames[1]
    assert feed_all(rx, frames) == []
    assert rx.counts.rejected["sequence_gap"] == 1
    assert rx.counts.rejected["dt_no_session"] == 4  # the rest of the packets
    assert rx.active_sessions == 0


def test_bam_missing_packet_dropped() -> None:
    rx = TransportReceiver()
    frames = bam(0x00, EC1_34)
    del frames[3]
    assert feed_all(rx, frames) == []
    assert rx.counts.rejected["sequence_gap"] == 1 and rx.active_sessions == 0


def test_bam_timeout_t1() -> None:
    rx = TransportReceiver()
    frames = bam(0x00, EC1_34)
    for k, (arb, data) in enumerate(frames[:3]):
        assert rx.feed(k * 0.1, arb, data) is None
    # 750 ms after the last packet is still in time; later is not
    arb, data = frames[3]
    assert rx.feed(0.2 + 0.75, arb, data) is None
    assert rx.active_sessions == 1
    arb, data = frames[4]
    assert rx.feed(0.95 + 0.7501, arb, data) is None
    assert rx.counts.events["timeout"] == 1
    assert rx.counts.rejected["dt_no_session"] == 1
    assert rx.active_sessions == 0


def test_new_bam_replaces_old_from_same_source() -> None:
    rx = TransportReceiver()
    frames = bam(0x00, EC1_34)
    feed_all(rx, frames[:3])
    out = feed_all(rx, bam(0x00, EC1_34), t0=1.0)
    assert len(out) == 1
    assert rx.counts.events["bam_replaced"] == 1


def test_max_size_1785() -> None:
    rx = TransportReceiver()
    data = bytes(random.Random(0).randrange(256) for _ in range(MAX_SIZE))
    out = feed_all(rx, bam(0x10, data, pgn=0xFECA), step=0.001)
    assert len(out) == 1 and out[0].data == data
    too_big = cm(0x10, 0xFF, [32, 0xFA, 0x06, 255, 0xFF, *pgn_bytes(0xFECA)])  # 1786
    assert rx.feed(5.0, *too_big) is None
    assert rx.counts.rejected["too_large"] == 1 and rx.active_sessions == 0


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        ([32, 0, 0, 0, 0xFF, 0xE3, 0xFE, 0], "bad_size"),
        ([32, 34, 0, 6, 0xFF, 0xE3, 0xFE, 0], "bad_packet_count"),
        ([32, 34, 0, 4, 0xFF, 0xE3, 0xFE, 0], "bad_packet_count"),
        ([32, 34, 0, 5, 0xFF, 0x00, 0xEB, 0], "bad_pgn"),
        ([32, 34, 0, 5, 0xFF, 0xFF, 0xFF, 0xFF], "bad_pgn"),
        ([99, 34, 0, 5, 0xFF, 0xE3, 0xFE, 0], "bad_control"),
    ],
)
def test_bad_announcements(payload: list[int], reason: str) -> None:
    rx = TransportReceiver()
    rx.feed(0.0, *cm(0x00, 0xFF, payload))
    assert rx.counts.rejected[reason] == 1 and rx.active_sessions == 0


def test_short_cm_and_dt_rejected() -> None:
    rx = TransportReceiver()
    rx.feed(0.0, build_id(7, pgns.TP_CM, 0, 0xFF), bytes([32, 34, 0]))
    assert rx.counts.rejected["bad_length"] == 1
    feed_all(rx, bam(0x00, EC1_34)[:1])
    rx.feed(0.1, build_id(7, pgns.TP_DT, 0, 0xFF), bytes([1, 2, 3]))
    assert rx.counts.rejected["bad_length"] == 2


def test_bam_must_be_global_and_rts_must_not() -> None:
    rx = TransportReceiver()
    rx.feed(0.0, *cm(0x00, 0x05, [32, 34, 0, 5, 0xFF, *pgn_bytes(pgns.EC1)]))
    rx.feed(0.0, *cm(0x00, 0xFF, [16, 34, 0, 5, 0xFF, *pgn_bytes(pgns.EC1)]))
    assert rx.counts.rejected["bam_not_global"] == 1
    assert rx.counts.rejected["rts_to_global"] == 1


def rts_session(
    sa: int, da: int, data: bytes, pgn: int, per_cts: int = 2
) -> list[tuple[int, bytes]]:
    """A complete RTS/CTS exchange as a bus monitor sees it."""
    packets = (len(data) + 6) // 7
    frames = [cm(sa, da, [16, len(data) & 0xFF, len(data) >> 8, packets, per_cts, *pgn_bytes(pgn)])]
    seq = 1
    while seq <= packets:
        n = min(per_cts, packets - seq + 1)
        frames.append(cm(da, sa, [17, n, seq, 0xFF, 0xFF, *pgn_bytes(pgn)]))
        for s in range(seq, seq + n):
            frames.append(dt(sa, da, s, data[(s - 1) * 7 : s * 7]))
        seq += n
    frames.append(
        cm(da, sa, [19, len(data) & 0xFF, len(data) >> 8, packets, 0xFF, *pgn_bytes(pgn)])
    )
    return frames


def test_rts_cts_monitor() -> None:
    rx = TransportReceiver()
    data = bytes(range(40))
    out = feed_all(rx, rts_session(0x03, 0x00, data, 0xFECA), step=0.02)
    assert len(out) == 1
    assert (out[0].sa, out[0].da, out[0].bam, out[0].data) == (0x03, 0x00, False, data)
    assert rx.counts.rejected_total() == 0 and rx.active_sessions == 0
    assert rx.counts.events["eoma"] == 1


def test_rts_cts_per_destination() -> None:
    rx = TransportReceiver()
    a = rts_session(0x03, 0x00, bytes(range(20)), 0xFECA)
    b = rts_session(0x03, 0x21, bytes(range(100, 130)), 0xFECA)
    frames = [f for pair in zip(a, b, strict=False) for f in pair] + a[len(b) :] + b[len(a) :]
    out = feed_all(rx, frames, step=0.01)
    assert sorted((m.da, m.data) for m in out) == [
        (0x00, bytes(range(20))),
        (0x21, bytes(range(100, 130))),
    ]


def test_rts_retransmission_request() -> None:
    """The responder may ask again for packets it already has (CTS next <= received + 1)."""
    rx = TransportReceiver()
    data = bytes(range(21))  # 3 packets
    p = pgn_bytes(0xFECA)
    frames = [
        cm(0x03, 0x00, [16, 21, 0, 3, 3, *p]),
        cm(0x00, 0x03, [17, 2, 1, 0xFF, 0xFF, *p]),
        dt(0x03, 0x00, 1, data[0:7]),
        dt(0x03, 0x00, 2, data[7:14]),
        cm(0x00, 0x03, [17, 2, 2, 0xFF, 0xFF, *p]),  # resend 2, then 3
        dt(0x03, 0x00, 2, data[7:14]),
        dt(0x03, 0x00, 3, data[14:21]),
    ]
    out = feed_all(rx, frames)
    assert len(out) == 1 and out[0].data == data


def test_rts_abort() -> None:
    rx = TransportReceiver()
    frames = rts_session(0x03, 0x00, bytes(range(40)), 0xFECA)
    frames.insert(3, cm(0x00, 0x03, [255, 3, 0xFF, 0xFF, 0xFF, *pgn_bytes(0xFECA)]))
    out = feed_all(rx, frames)
    assert out == []
    assert rx.counts.events["aborted"] == 1
    assert rx.active_sessions == 0
    assert rx.counts.rejected["dt_no_session"] >= 1


def test_rts_timeouts() -> None:
    rx = TransportReceiver()
    p = pgn_bytes(0xFECA)
    rx.feed(0.0, *cm(0x03, 0x00, [16, 40, 0, 6, 2, *p]))  # RTS, no CTS ever comes
    assert rx.expire(1.0) == 0 and rx.active_sessions == 1
    assert rx.expire(1.26) == 1 and rx.active_sessions == 0  # T3 1250 ms
    rx.feed(2.0, *cm(0x03, 0x00, [16, 40, 0, 6, 2, *p]))
    rx.feed(2.1, *cm(0x00, 0x03, [17, 2, 1, 0xFF, 0xFF, *p]))
    assert rx.expire(2.1 + 1.2) == 0
    assert rx.expire(2.1 + 1.26) == 1  # T2 1250 ms after CTS without data
    rx.feed(4.0, *cm(0x03, 0x00, [16, 40, 0, 6, 2, *p]))
    rx.feed(4.1, *cm(0x00, 0x03, [17, 0, 0xFF, 0xFF, 0xFF, *p]))  # hold
    assert rx.expire(4.1 + 1.0) == 0
    assert rx.expire(4.1 + 1.06) == 1  # T4 1050 ms
    assert rx.counts.events["timeout"] == 3


def test_own_address_answers_with_cts_eoma_and_abort() -> None:
    rx = TransportReceiver(own_address=0x80, cts_window=2)
    data = bytes(range(30))  # 5 packets
    p = pgn_bytes(0xFECA)
    assert rx.feed(0.0, *cm(0x03, 0x80, [16, 30, 0, 5, 0xFF, *p])) is None
    assert rx.pending_tx.popleft() == (
        build_id(7, pgns.TP_CM, 0x80, 0x03),
        bytes([17, 2, 1, 0xFF, 0xFF, *p]),
    )
    t = 0.0
    out = None
    for seq in range(1, 6):
        t += 0.01
        out = rx.feed(t, *dt(0x03, 0x80, seq, data[(seq - 1) * 7 : seq * 7]))
        if seq in (2, 4):
            _, cts = rx.pending_tx.popleft()
            assert cts[:3] == bytes([17, min(2, 5 - seq), seq + 1])
    assert out is not None and out.data == data
    _, eoma = rx.pending_tx.popleft()
    assert eoma == bytes([19, 30, 0, 5, 0xFF, *p])
    # a session of ours that times out is aborted with reason 3
    rx.feed(10.0, *cm(0x03, 0x80, [16, 30, 0, 5, 0xFF, *p]))
    rx.pending_tx.clear()
    rx.expire(12.0)
    assert rx.pending_tx.popleft()[1] == bytes([255, 3, 0xFF, 0xFF, 0xFF, *p])


def test_bogus_cts() -> None:
    rx = TransportReceiver()
    p = pgn_bytes(0xFECA)
    rx.feed(0.0, *cm(0x00, 0x03, [17, 2, 1, 0xFF, 0xFF, *p]))  # no session
    assert rx.counts.rejected["cts_no_session"] == 1
    rx.feed(0.0, *cm(0x03, 0x00, [16, 40, 0, 6, 2, *p]))
    rx.feed(0.01, *cm(0x00, 0x03, [17, 2, 6, 0xFF, 0xFF, *p]))  # beyond the last packet
    rx.feed(0.02, *cm(0x00, 0x03, [17, 2, 3, 0xFF, 0xFF, *p]))  # skips packets never sent
    rx.feed(0.03, *cm(0x00, 0x03, [17, 2, 1, 0xFF, 0xFF, *pgn_bytes(0xFECB)]))
    assert rx.counts.rejected["bogus_cts"] == 2
    assert rx.counts.rejected["cts_wrong_pgn"] == 1
    rx.feed(0.04, *cm(0x00, 0x03, [17, 2, 1, 0xFF, 0xFF, *p]))
    rx.feed(0.05, *dt(0x03, 0x00, 1, b"1234567"))
    rx.feed(0.06, *cm(0x00, 0x03, [17, 2, 1, 0xFF, 0xFF, *p]))  # during transfer
    assert rx.counts.rejected["cts_during_transfer"] == 1
    rx.feed(0.07, *dt(0x03, 0x00, 3, b"1234567"))  # outside the window
    assert rx.counts.rejected["dt_outside_window"] == 1
    assert rx.active_sessions == 1  # the genuine session survived


def test_connection_exhaustion_is_bounded() -> None:
    rx = TransportReceiver(max_sessions=16, max_per_source=4)
    p = pgn_bytes(0xFECA)
    t = 0.0
    for sa in range(0, 250):
        for da in range(0, 10):
            t += 0.0001
            rx.feed(t, *cm(sa, da, [16, 0xF9, 0x06, 255, 0xFF, *p]))  # 1785 bytes each
    assert rx.active_sessions == 16
    assert rx.buffered_bytes() <= 16 * MAX_SIZE
    assert rx.counts.rejected["source_session_limit"] > 0
    assert rx.counts.rejected["session_limit"] > 0
    # once the flood's sessions time out a genuine BAM gets through again
    out = feed_all(rx, bam(0x00, EC1_34), t0=t + 2.0)
    assert len(out) == 1


def test_bam_flood_is_bounded_and_genuine_traffic_survives() -> None:
    rng = random.Random(5)
    rx = TransportReceiver(max_sessions=32)
    t = 0.0
    peak = 0
    delivered = []
    for k in range(20_000):
        t += 0.001
        r = rng.random()
        sa = rng.randrange(256)
        if r < 0.4:
            size = rng.randrange(0, 2000)
            arb, data = cm(
                sa,
                0xFF,
                [
                    32,
                    size & 0xFF,
                    size >> 8,
                    rng.randrange(256),
                    0xFF,
                    *pgn_bytes(rng.randrange(0x40000)),
                ],
            )
        elif r < 0.8:
            arb, data = dt(
                sa,
                rng.choice((0xFF, rng.randrange(256))),
                rng.randrange(256),
                bytes(rng.randrange(256) for _ in range(7)),
            )
        else:
            arb = build_id(7, rng.choice((pgns.TP_CM, pgns.TP_DT)), sa, rng.randrange(256))
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 9)))
        rx.feed(t, arb, data)
        peak = max(peak, rx.active_sessions)
        if k % 5000 == 0:
            delivered += feed_all(rx, bam(0x00, EC1_34), t0=t, step=0.0001)
            t += 0.001
    assert peak <= 32
    assert rx.buffered_bytes() <= 32 * MAX_SIZE
    assert len(rx.pending_tx) == 0  # a pure monitor never transmits
    assert any(m.sa == 0 and m.data == EC1_34 for m in delivered)
    c = rx.counts
    assert c.frames == 20_000 + sum(len(bam(0, EC1_34)) for _ in range(4))
