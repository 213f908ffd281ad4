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
