"""J1939-81 address claim: NAME encoding and the contest between two nodes on a virtual bus."""

from __future__ import annotations

import itertools

import can
import pytest

from gateway.errors import EncodeError, InputFormatError
from gateway.j1939 import pgns
from gateway.j1939.address_claim import (
    AddressClaimer,
    ClaimState,
    Name,
    request_for_address_claim,
)
from gateway.j1939.ids import build_id, parse_id
from gateway.j1939.pgn_table import PgnTable
from gateway.service.bus import open_bus

_channels = itertools.count()


def test_name_fields_round_trip_and_match_dbc() -> None:
    name = Name(
        identity_number=0x1ABCDE,
        manufacturer_code=0x5A5,
        ecu_instance=5,
        function_instance=19,
        function=0x81,
        vehicle_system=0x55,
        vehicle_system_instance=9,
        industry_group=2,
        arbitrary_address_capable=True,
    )
    raw = name.to_bytes()
    assert Name.from_bytes(raw) == name
    assert Name.from_int(name.to_int()) == name
    value = int.from_bytes(raw, "little")
    assert value & 0x1FFFFF == 0x1ABCDE
    assert (value >> 21) & 0x7FF == 0x5A5
    assert (value >> 32) & 7 == 5 and (value >> 35) & 31 == 19
    assert (value >> 40) & 0xFF == 0x81 and (value >> 49) & 0x7F == 0x55
    assert (value >> 56) & 0xF == 9 and (value >> 60) & 7 == 2 and value >> 63 == 1
    sig = PgnTable.load().by_name("AddressClaimed").decode(raw)
    assert sig == {
        "IdentityNumber": 0x1ABCDE,
        "ManufacturerCode": 0x5A5,
        "ECUInstance": 5,
        "FunctionInstance": 19,
        "Function": 0x81,
        "VehicleSystem": 0x55,
        "VehicleSystemInstance": 9,
        "IndustryGroup": 2,
        "ArbitraryAddressCapable": 1,
    }


def test_name_validation() -> None:
    with pytest.raises(EncodeError):
        Name(identity_number=1 << 21)
    with pytest.raises(EncodeError):
        Name(industry_group=8)
    with pytest.raises(InputFormatError):
        Name.from_bytes(b"\x00" * 7)


def _name(identity: int, capable: bool = True) -> Name:
    return Name(
        identity_number=identity,
        manufacturer_code=0x123,
        function=0x81,
        industry_group=2,
        arbitrary_address_capable=capable,
    )


class Node:
    """An AddressClaimer wired to a python-can virtual bus."""

    def __init__(self, channel: str, claimer: AddressClaimer) -> None:
        self.bus = open_bus("virtual", channel)
        self.claimer = claimer
        self.sent: list[tuple[int, bytes]] = []

    def send(self, frames: list[tuple[int, bytes]]) -> None:
        for arb, data in frames:
            self.sent.append((arb, data))
            self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=True))

    def pump(self, t: float) -> int:
        """Handle every frame waiting on the bus at bus time t."""
        n = 0
        while (msg := self.bus.recv(timeout=0)) is not None:
            self.send(self.claimer.on_frame(t, msg.arbitration_id, bytes(msg.data)))
            n += 1
        self.send(self.claimer.poll(t))
        return n

    def close(self) -> None:
        self.bus.shutdown()


def run_until_quiet(nodes: list[Node], t: float, end: float, step: float = 0.01) -> float:
    while t < end:
        t += step
        for node in nodes:
            node.pump(t)
    return t


@pytest.fixture
def channel() -> str:
    return f"npc-ac-{next(_channels)}"


def test_uncontested_claim_waits_250ms(channel: str) -> None:
    a = Node(channel, AddressClaimer(_name(10), 0x80))
    try:
        a.send(a.claimer.start(0.0))
        assert a.sent == [(build_id(6, pgns.ADDRESS_CLAIMED, 0x80, 0xFF), _name(10).to_bytes())]
        assert not a.claimer.can_send(0.249)
        assert a.claimer.can_send(0.250)
        assert a.claimer.state is ClaimState.CLAIMED and a.claimer.address == 0x80
    finally:
        a.close()


def test_contest_lower_name_wins_loser_moves(channel: str) -> None:
    low = Node(channel, AddressClaimer(_name(5), 0x80))
    high = Node(channel, AddressClaimer(_name(900), 0x80))
    try:
        high.send(high.claimer.start(0.0))
        t = run_until_quiet([low, high], 0.0, 0.1)
        assert high.claimer.address == 0x80
        low.send(low.claimer.start(t))  # arrives later but has the lower NAME
        t = run_until_quiet([low, high], t, t + 0.5)
        assert low.claimer.address == 0x80 and low.claimer.can_send(t)
        assert high.claimer.address == 0x81 and high.claimer.can_send(t)
        assert high.claimer.contests_lost == 1
        assert high.claimer.known_addresses()[0x80] == _name(5)
        assert low.claimer.known_addresses()[0x81] == _name(900)
        # the loser's second claim came from the new address
        claims = [parse_id(arb).sa for arb, _ in high.sent]
        assert claims == [0x80, 0x81]
    finally:
        low.close()
        high.close()


def test_winner_defends_its_address(channel: str) -> None:
    low = Node(channel, AddressClaimer(_name(5), 0x80))
    high = Node(channel, AddressClaimer(_name(900), 0x80))
    try:
        low.send(low.claimer.start(0.0))
        t = run_until_quiet([low, high], 0.0, 0.3)
        assert low.claimer.can_send(t)
        high.send(high.claimer.start(t))
        t = run_until_quiet([low, high], t, t + 0.5)
        assert low.claimer.contests_won == 1
        assert [parse_id(a).sa for a, _ in low.sent] == [0x80, 0x80]  # re-claimed
        assert low.claimer.address == 0x80 and high.claimer.address == 0x81
    finally:
        low.close()
        high.close()


def test_not_arbitrary_capable_sends_cannot_claim(channel: str) -> None:
    # bit 63 (arbitrary address capable) is the NAME's most significant bit: the
    # winner here must be a fixed-address node too to have the lower NAME
    low = Node(channel, AddressClaimer(_name(5, capable=False), 0x80))
    fixed = Node(channel, AddressClaimer(_name(0x100, capable=False), 0x80))  # delay 0
    try:
        low.send(low.claimer.start(0.0))
        t = run_until_quiet([low, fixed], 0.0, 0.3)
        fixed.send(fixed.claimer.start(t))
        t = run_until_quiet([low, fixed], t, t + 0.5)
        assert fixed.claimer.state is ClaimState.CANNOT_CLAIM
        assert fixed.claimer.address is None and not fixed.claimer.can_send(t)
        last = fixed.sent[-1]
        assert last == (
            build_id(6, pgns.ADDRESS_CLAIMED, 254, 0xFF),
            _name(0x100, False).to_bytes(),
        )
        assert low.claimer.address == 0x80
        # a request for address claim gets the cannot-claim answer again
        assert fixed.claimer.on_frame(t, *request_for_address_claim()) == [last]
    finally:
        low.close()
        fixed.close()


def test_cannot_claim_delay_is_pseudo_random_0_to_153ms() -> None:
    c = AddressClaimer(_name(0xFF, capable=False), 0x80)
    c.start(0.0)
    other = _name(1, capable=False)
    assert c.on_frame(0.1, build_id(6, pgns.ADDRESS_CLAIMED, 0x80, 0xFF), other.to_bytes()) == []
    assert c.poll(0.1 + 0.152) == []
    assert len(c.poll(0.1 + 0.153)) == 1


def test_answers_requests_for_address_claim(channel: str) -> None:
    a = Node(channel, AddressClaimer(_name(10), 0x80))
    asker = open_bus("virtual", channel)
    try:
        assert a.claimer.on_frame(0.0, *request_for_address_claim()) == []  # not started
        a.send(a.claimer.start(0.0))
        run_until_quiet([a], 0.0, 0.3)
        before = len(a.sent)
        arb, data = request_for_address_claim(sa=0x31)
        assert data == bytes([0x00, 0xEE, 0x00])
        asker.send(can.Message(arbitration_id=arb, data=data, is_extended_id=True))
        a.pump(0.4)
        assert a.sent[before:] == [
            (build_id(6, pgns.ADDRESS_CLAIMED, 0x80, 0xFF), _name(10).to_bytes())
        ]
        # a request to another destination is not ours to answer, one to us is
        assert a.claimer.on_frame(0.5, *request_for_address_claim(sa=0x31, da=0x17)) == []
        assert len(a.claimer.on_frame(0.5, *request_for_address_claim(sa=0x31, da=0x80))) == 1
        # requests for other PGNs are ignored
        assert a.claimer.on_frame(0.5, build_id(6, pgns.REQUEST, 0x31, 0xFF), b"\xe3\xfe\x00") == []
    finally:
        a.close()
        asker.shutdown()


def test_address_range_exhausted_gives_cannot_claim() -> None:
    c = AddressClaimer(_name(900), 0x80, address_range=[0x80, 0x81])
    c.start(0.0)
    for sa in (0x81,):
        c.on_frame(0.01, build_id(6, pgns.ADDRESS_CLAIMED, sa, 0xFF), _name(2).to_bytes())
    out = c.on_frame(0.02, build_id(6, pgns.ADDRESS_CLAIMED, 0x80, 0xFF), _name(3).to_bytes())
    assert c.state is ClaimState.CANNOT_CLAIM and c.address is None
    out += c.poll(1.0)
    assert [parse_id(a).sa for a, _ in out] == [254]
