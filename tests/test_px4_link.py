"""MAVLink codec and transports: round trips, garbage tolerance, connection strings."""

from __future__ import annotations

import asyncio
import os
import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.errors import ConfigError
from doa_daemon.px4 import messages
from doa_daemon.px4.link import MavlinkCodec, MavlinkEndpoint, parse_connection


def test_connection_strings() -> None:
    s = parse_connection("serial:/dev/ttyAMA0:921600")
    assert (s.kind, s.where, s.number) == ("serial", "/dev/ttyAMA0", 921600)
    u = parse_connection("udpin:0.0.0.0:14540")
    assert (u.kind, u.where, u.number) == ("udpin", "0.0.0.0", 14540)
    for bad in ("/dev/ttyAMA0", "tcp:1.2.3.4:5", "udpin:host:99999", "udpout:host:0", "serial:/dev/x:fast",
                "udpout::14540"):
        with pytest.raises(ConfigError, match="px4.connection"):
            parse_connection(bad)


def test_encode_decode_round_trip() -> None:
    ours, theirs = MavlinkCodec(1, 191), MavlinkCodec(1, 1)
    buf = ours.encode(messages.acceleration_setpoint(1234, 1, 1, (0.5, -2.0, 0.25)))
    (msg,) = theirs.decode(buf)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert msg.type_mask == messages.TYPE_MASK_ACCELERATION == 3135
    assert (msg.afx, msg.afy, msg.afz) == (0.5, -2.0, 0.25)
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191)
    assert len(buf) == 65  # MAVLink 2, unsigned (px4-offboard.md)
    pos = theirs.decode(ours.encode(messages.position_setpoint(5, 1, 1, (1, 2, -3), 0.5)))[0]
    assert pos.type_mask == messages.TYPE_MASK_POSITION == 2552
    assert (pos.x, pos.y, pos.z, pos.yaw) == (1.0, 2.0, -3.0, 0.5)


@settings(max_examples=300, deadline=None)
@given(garbage=st.binary(max_size=300), split=st.integers(0, 400))
def test_garbage_never_costs_the_valid_messages_after_it(garbage, split) -> None:
    """Property: arbitrary bytes before valid messages are counted, never fatal, and
    never swallow the messages (resynchronisation one byte at a time)."""
    ours = MavlinkCodec(1, 191)
    good = ours.encode(messages.heartbeat()) + ours.encode(messages.heartbeat())
    stream = garbage + good
    cut = min(split, len(stream))
    serial_side = MavlinkCodec(1, 1)
    out = serial_side.decode(stream[:cut]) + serial_side.decode(stream[cut:])
    out += serial_side.decode(bytes(300))  # a false start claims at most 280 bytes
    assert [m.get_type() for m in out].count("HEARTBEAT") == 2
    udp_side = MavlinkCodec(1, 1)
    got = udp_side.decode(garbage + good, datagram=True)
    assert [m.get_type() for m in got].count("HEARTBEAT") == 2
    got = udp_side.decode(garbage, datagram=True) + udp_side.decode(good, datagram=True)
    assert [m.get_type() for m in got].count("HEARTBEAT") == 2
    assert udp_side.counters.bad_bytes == 2 * len(garbage)


def test_udp_endpoint_talks_to_a_peer() -> None:
    async def scenario() -> tuple[list, bytes]:
        received = []
        codec = MavlinkCodec(1, 191)
        ep = MavlinkEndpoint(parse_connection("udpin:127.0.0.1:0"), codec,
                             lambda m, t: received.append(m), lambda r: None, time.monotonic_ns)
        await ep.open()
        port = ep.local_address[1]
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        peer.setblocking(False)
        vehicle = MavlinkCodec(1, 1)
        assert not ep.send(messages.heartbeat())  # nobody spoke yet: counted drop
        peer.sendto(os.urandom(40), ("127.0.0.1", port))  # garbage first
        peer.sendto(vehicle.encode(messages.heartbeat()), ("127.0.0.1", port))
        for _ in range(100):
            await asyncio.sleep(0.005)
            if received:
                break
        assert ep.send(messages.heartbeat())
        await asyncio.sleep(0.02)
        data = peer.recv(1000)
        ep.close()
        peer.close()
        return received, data

    received, data = asyncio.run(scenario())
    assert [m.get_type() for m in received] == ["HEARTBEAT"]
    assert MavlinkCodec(1, 1).decode(data)[0].get_type() == "HEARTBEAT"


def test_serial_endpoint_reports_a_vanished_device() -> None:
    async def scenario() -> list[str]:
        master, slave = os.openpty()
        errors: list[str] = []
        ep = MavlinkEndpoint(parse_connection(f"serial:{os.ttyname(slave)}:921600"),
                             MavlinkCodec(1, 191), lambda m, t: None, errors.append,
                             time.monotonic_ns)
        await ep.open()
        os.write(master, MavlinkCodec(1, 1).encode(messages.heartbeat()))
        await asyncio.sleep(0.02)
        os.close(master)
        os.close(slave)
        for _ in range(50):
            await asyncio.sleep(0.01)
            if errors:
                break
        assert not ep.is_open
        return errors

    assert asyncio.run(scenario())


def test_loop_serial_reports_a_full_buffer_and_a_vanished_device() -> None:
    from doa_daemon.serial_port import LoopSerial

    async def scenario():
        master, slave = os.openpty()
        got, failed = [], []
        port = LoopSerial(os.ttyname(slave), 921600, lambda d, t: got.append((d, t)),
                          failed.append, time.monotonic_ns)
        port.open(asyncio.get_running_loop())
        os.write(master, b"abc")
        await asyncio.sleep(0.02)
        written = sum(port.write(b"x" * 4096) for _ in range(64))  # nobody reads master
        os.close(master)
        os.close(slave)
        for _ in range(50):
            await asyncio.sleep(0.01)
            if failed:
                break
        return got, failed, written, port.is_open

    got, failed, written, is_open = asyncio.run(scenario())
    assert got and got[0][0] == b"abc"
    assert written < 64 * 4096            # the buffer filled; write returned short, no block
    assert failed and not is_open
    with pytest.raises(OSError, match="/dev/absent"):
        LoopSerial("/dev/absent", 9600, print, print, time.monotonic_ns).open(None)


# -- issue 10 item 5: a damaged signed frame must not swallow the next one ----------------
ISSUE_10_ITEM_5 = bytes.fromhex(
    "fd09010000010100000000000600020c810403356900010000000000dbfd1000000001012000000a"
    "0000000000803f000000400000c0bf7b12")


def test_a_signed_frame_missing_signature_bytes_does_not_swallow_the_next_frame() -> None:
    """The issue's reproducer: a signed HEARTBEAT with 5 signature bytes lost, then
    an intact LOCAL_POSITION_NED (which the old framing took as its signature)."""
    for datagram in (True, False):
        codec = MavlinkCodec(1, 191)
        got = codec.decode(ISSUE_10_ITEM_5, datagram=datagram)
        assert [m.get_type() for m in got] == ["HEARTBEAT", "LOCAL_POSITION_NED"]
        assert (got[1].x, got[1].y, got[1].z) == (1.0, 2.0, -1.5)
        assert codec.counters.signature_damaged == 1 and codec.counters.bad_bytes == 0


@settings(max_examples=300, deadline=None)
@given(lost=st.integers(1, 13), where=st.integers(0, 12), garbage=st.binary(max_size=20))
def test_signed_frames_losing_signature_bytes_never_cost_the_frames_after_them(
        lost, where, garbage) -> None:
    from pymavlink.dialects.v20 import common as mav

    signer = MavlinkCodec(1, 1)
    signer.mav.signing.secret_key = bytes(range(32))
    signer.mav.signing.sign_outgoing = True
    signed = signer.encode(messages.heartbeat())
    cut = len(signed) - 13 + min(where, 13 - lost)
    damaged = signed[:cut] + signed[cut + lost:]
    plain = MavlinkCodec(1, 1)
    intact = [plain.encode(mav.MAVLink_local_position_ned_message(i, i, 0, 0, 0, 0, 0))
              for i in range(3)]
    stream = damaged + b"".join(intact) + garbage
    for datagram in (True, False):
        got = MavlinkCodec(1, 191).decode(stream, datagram=datagram)
        assert [m.time_boot_ms for m in got if m.get_type() == "LOCAL_POSITION_NED"] == [
            0, 1, 2]


# -- issue 10 item 7: valid messages of ids the dialect lacks are not corruption ----------
def _frame(msg_id: int, payload: bytes, crc_extra: int, seq: int = 0) -> bytes:
    from pymavlink.dialects.v20 import common as mav

    header = bytes([0xFD, len(payload), 0, 0, seq, 1, 1,
                    msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16])
    crc = mav.x25crc(header[1:] + payload + bytes([crc_extra])).crc
    return header + payload + crc.to_bytes(2, "little")


def test_px4_messages_the_dialect_lacks_are_counted_apart_not_as_bad_bytes() -> None:
    """ids 8 LINK_NODE_STATUS, 436 CURRENT_MODE, 380 TIME_ESTIMATE_TO_TARGET, 411
    CURRENT_EVENT_SEQUENCE: 52,172 'bad bytes' in 13 minutes against real PX4."""
    from doa_daemon.px4.link import EXTRA_CRC

    hb = MavlinkCodec(1, 1).encode(messages.heartbeat())
    frames = [_frame(i, bytes(range(n)), EXTRA_CRC[i]) for i, n in
              ((8, 36), (436, 9), (380, 8), (411, 3))]
    for datagram in (True, False):
        codec = MavlinkCodec(1, 191)
        got = codec.decode(b"".join(f + hb for f in frames), datagram=datagram)
        assert [m.get_type() for m in got] == ["HEARTBEAT"] * 4
        assert codec.counters.bad_bytes == 0
        assert codec.counters.unknown_messages == {8: 1, 436: 1, 380: 1, 411: 1}
    # an id without a known CRC_EXTRA: accepted as unknown where it ends exactly at a
    # checked frame or at the datagram's end
    other = _frame(12345, bytes(7), 0)
    codec = MavlinkCodec(1, 191)
    assert [m.get_type() for m in codec.decode(other + hb, datagram=True)] == ["HEARTBEAT"]
    assert codec.decode(other, datagram=True) == []
    assert codec.counters.unknown_messages == {12345: 2} and codec.counters.bad_bytes == 0
    # a corrupted one is line noise, and costs nothing after it
    bad = bytearray(frames[0])
    bad[20] ^= 0xFF
    codec = MavlinkCodec(1, 191)
    assert [m.get_type() for m in codec.decode(bytes(bad) + hb, datagram=True)] == ["HEARTBEAT"]
    assert codec.counters.unknown_messages == {} and codec.counters.bad_bytes == len(bad)


# -- issue 10 item 6: the UDP peer is pinned ----------------------------------------------
def _udp_scenario(script, **endpoint_kw):
    async def scenario():
        received = []
        ep = MavlinkEndpoint(parse_connection("udpin:127.0.0.1:0"), MavlinkCodec(1, 191),
                             lambda m, t: received.append(m), lambda r: None,
                             time.monotonic_ns, **endpoint_kw)
        await ep.open()
        port = ep.local_address[1]
        socks = []

        def sock():
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            socks.append(s)
            return s

        async def settle():
            await asyncio.sleep(0.03)

        try:
            await script(ep, port, sock, settle, received)
        finally:
            ep.close()
            for s in socks:
                s.close()
        return received

    return asyncio.run(scenario())


def test_udpin_pins_the_first_vehicle_and_ignores_every_other_source() -> None:
    from pymavlink.dialects.v20 import common as mav

    async def script(ep, port, sock, settle, received):
        px4, intruder = sock(), sock()
        vehicle, forger = MavlinkCodec(1, 1), MavlinkCodec(1, 1)
        intruder.sendto(b"\x00", ("127.0.0.1", port))     # garbage first: not a vehicle
        await settle()
        assert ep.peer is None
        px4.sendto(vehicle.encode(messages.heartbeat()), ("127.0.0.1", port))
        await settle()
        assert ep.peer == px4.getsockname()
        for _ in range(20):                                # one byte per ms, and forgeries
            intruder.sendto(b"\x01", ("127.0.0.1", port))
            intruder.sendto(forger.encode(mav.MAVLink_local_position_ned_message(
                0, 99.0, 0, 0, 0, 0, 0)), ("127.0.0.1", port))
        await settle()
        assert ep.peer == px4.getsockname()
        assert ep.send(messages.heartbeat())
        await settle()
        assert px4.recv(1000)                               # the stream still goes to PX4
        assert ep.codec.counters.foreign_datagrams == 41

    received = _udp_scenario(script)
    assert [m.get_type() for m in received] == ["HEARTBEAT"]


def test_a_configured_peer_is_the_only_source_and_may_be_talked_to_first() -> None:
    async def script(ep, port, sock, settle, received):
        other = sock()
        assert ep.send(messages.heartbeat())   # a fixed peer needs no hello
        other.sendto(MavlinkCodec(1, 1).encode(messages.heartbeat()), ("127.0.0.1", port))
        await settle()
        assert ep.peer == ("127.0.0.1", 9)

    assert _udp_scenario(script, peer=("127.0.0.1", 9)) == []


def test_a_pinned_vehicle_stays_pinned_whatever_its_silences() -> None:
    """Issue 19 item 1: once pinned, the vehicle is the peer for good. Another source
    sending valid HEARTBEATs of the target system, before, during and after a silence
    of the vehicle, is never heard and never sent to; it is reported once, with its
    address; the vehicle is heard again when it comes back from its address."""
    from doa_daemon.px4.link import FOREIGN_SOURCES_NAMED

    async def script(ep, port, sock, settle, received):
        px4, other = sock(), sock()
        hb = MavlinkCodec(1, 1)
        px4.sendto(hb.encode(messages.heartbeat()), ("127.0.0.1", port))
        await settle()
        assert ep.peer == px4.getsockname()
        for _ in range(3):                      # the vehicle falls silent; the other talks
            other.sendto(hb.encode(messages.heartbeat()), ("127.0.0.1", port))
            await settle()
            assert ep.peer == px4.getsockname()
            assert ep.send(messages.heartbeat())
            await settle()
            with pytest.raises(BlockingIOError):
                other.recv(1000)                # never a byte to the other source
            assert px4.recv(1000)
        px4.sendto(hb.encode(messages.heartbeat()), ("127.0.0.1", port))   # back
        await settle()
        assert ep.codec.counters.foreign_datagrams == 3
        for k in range(FOREIGN_SOURCES_NAMED + 5):  # a flood of sources: named up to a cap
            s = sock()
            s.sendto(b"\x00", ("127.0.0.1", port))
            if k % 16 == 15:
                await settle()
        await settle()
        assert ep.codec.counters.foreign_datagrams == 3 + FOREIGN_SOURCES_NAMED + 5

    pinned, foreign = [], []
    received = _udp_scenario(script, on_peer=pinned.append, on_foreign=foreign.append)
    assert [m.get_type() for m in received] == ["HEARTBEAT", "HEARTBEAT"]
    assert len(pinned) == 1
    assert len(foreign) == FOREIGN_SOURCES_NAMED and len(set(foreign)) == len(foreign)
    assert all(host == "127.0.0.1" and port > 0 for host, port in foreign)


def test_an_unchecked_header_claiming_the_rest_of_a_datagram_hides_no_frame() -> None:
    """Found by fuzzing (tests/fuzz_targets.py, mavlink): a header of an id with no
    known CRC whose claimed length ended exactly at the datagram's end was taken
    for a message, and swallowed the valid HEARTBEAT inside it."""
    hb = MavlinkCodec(1, 1).encode(messages.heartbeat())
    fake = bytes([0xFD, len(hb) + 1, 0, 0, 0, 1, 1, 0x00, 0x00, 0x12]) + b"\x00"
    data = fake + hb + b"\x00\x00"          # claimed end = the datagram's end
    assert 10 + data[1] + 2 == len(data)
    codec = MavlinkCodec(1, 191)
    assert [m.get_type() for m in codec.decode(data, datagram=True)] == ["HEARTBEAT"]
    assert codec.counters.unknown_messages == {}
