"""The MAVLink byte link to PX4: transports owned by the event loop, pymavlink as codec.

pymavlink's ``mavutil`` connections block and poll; here the asyncio loop owns the
file descriptors and pymavlink only encodes and decodes (MAVLink 2, ``common``
dialect). A connection string names the transport:

- ``serial:/dev/serial0:921600``: a UART (the Pi's PL011 on a Pixhawk's TELEM2);
- ``udpin:0.0.0.0:14540``: listen, answer whoever last sent to us (PX4 SITL's
  offboard link sends from 14580 to 14540; mavlink-router endpoints alike);
- ``udpout:127.0.0.1:14580``: send to a fixed address, accept replies from it.

Nothing here raises on bad bytes: undecodable input is counted
(:attr:`LinkCounters.bad_bytes`, ``bad_messages``) and the stream goes on. A write
that cannot complete at once is dropped and counted, never blocks the loop.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from doa_daemon.config import ConnectionSpec, parse_connection
from doa_daemon.serial_port import LoopSerial

__all__ = ["LinkCounters", "MavlinkCodec", "MavlinkEndpoint", "mavlink", "parse_connection"]


@dataclass
class LinkCounters:
    bytes_in: int = 0
    bytes_out: int = 0
    messages_in: int = 0
    messages_out: int = 0
    bad_bytes: int = 0
    writes_dropped: int = 0
    by_type: dict[str, int] = field(default_factory=dict)


class _Sink:
    """The file-like object pymavlink writes encoded messages to."""

    def __init__(self) -> None:
        self.last = b""

    def write(self, buf: bytes | bytearray) -> None:
        self.last = bytes(buf)


_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01
_V2_HEADER, _V1_HEADER, _CRC, _SIGNATURE = 10, 6, 2, 13


class MavlinkCodec:
    """Encode our messages, decode theirs; robust to garbage (never raises).

    Framing is ours, decoding pymavlink's: a candidate frame starts at a 0xFD (v2)
    or 0xFE (v1) byte and is as long as its header says; pymavlink checks its CRC
    (with the message's CRC_EXTRA) and unpacks it. A candidate that fails is a
    false start: the scan resumes one byte later, so garbage costs at most the
    bytes it occupies and never the valid messages after it (pymavlink's own
    parser skips the whole claimed length). For datagram transports each datagram
    is framed on its own: a frame never spans datagrams.
    """

    def __init__(self, source_system: int, source_component: int) -> None:
        self._sink = _Sink()
        self.mav = mavlink.MAVLink(self._sink, srcSystem=source_system,
                                   srcComponent=source_component)
        self.counters = LinkCounters()
        self._buf = bytearray()

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        """Pack ``msg`` as MAVLink 2 with our ids and the next sequence number."""
        self.mav.send(msg)
        self.counters.messages_out += 1
        return self._sink.last

    def decode(self, data: bytes, datagram: bool = False) -> list[mavlink.MAVLink_message]:
        """All valid messages completed by ``data`` (bad bytes are counted, dropped)."""
        c = self.counters
        c.bytes_in += len(data)
        buf = self._buf
        buf += data
        out: list[mavlink.MAVLink_message] = []
        i, n = 0, len(buf)
        while i < n:
            v2, v1 = buf.find(b"\xfd", i), buf.find(b"\xfe", i)
            start = min(x for x in (v2, v1, n) if x >= 0)
            c.bad_bytes += start - i
            i = start
            if n - i < 3:
                break
            if buf[i] == _V2:
                size = _V2_HEADER + buf[i + 1] + _CRC + (_SIGNATURE if buf[i + 2] & _SIGNED else 0)
            else:
                size = _V1_HEADER + buf[i + 1] + _CRC
            if n - i < size:
                if datagram:  # nothing more will come: a false start
                    c.bad_bytes += 1
                    i += 1
                    continue
                break
            try:
                msg = self.mav.decode(buf[i:i + size])
            except Exception:  # noqa: BLE001 - MAVError, struct.error: a false start
                msg = None
            if msg is None or isinstance(msg, mavlink.MAVLink_unknown):
                # No CRC to check an unknown message id against: treat it as a false
                # start too, so a fake header can never hide the frames behind it.
                c.bad_bytes += 1
                i += 1
                continue
            i += size
            c.messages_in += 1
            c.by_type[msg.get_type()] = c.by_type.get(msg.get_type(), 0) + 1
            out.append(msg)
        if datagram:
            c.bad_bytes += n - i
            i = n
        del buf[:i]
        return out


class MavlinkEndpoint:
    """A MAVLink transport registered with the running event loop.

    ``on_message(msg, t_ns)`` is called for every decoded message with its
    receive time (``time.monotonic_ns``); ``send(msg)`` encodes and writes at once.
    ``on_error(reason)`` is called once when the transport fails (a serial device
    that disappears); the owner decides when to reopen.
    """

    def __init__(self, spec: ConnectionSpec, codec: MavlinkCodec,
                 on_message: Callable[[mavlink.MAVLink_message, int], None],
                 on_error: Callable[[str], None], clock_ns: Callable[[], int]) -> None:
        self.spec = spec
        self.codec = codec
        self._on_message = on_message
        self._on_error_cb = on_error
        self._clock_ns = clock_ns
        self._serial: LoopSerial | None = None
        self._udp: asyncio.DatagramTransport | None = None
        self._peer: tuple[str, int] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.is_open = False

    # -- opening ---------------------------------------------------------------------
    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        if self.spec.kind == "serial":
            self._serial = LoopSerial(self.spec.where, self.spec.number,
                                      self._deliver,
                                      self._on_error, self._clock_ns, read_size=4096)
            self._serial.open(self._loop)
        else:
            endpoint = self

            class _Proto(asyncio.DatagramProtocol):
                def datagram_received(self, data: bytes, addr) -> None:
                    endpoint._datagram(data, addr)

                def error_received(self, exc: Exception) -> None:
                    # ICMP port unreachable while the peer is down: count, keep going.
                    endpoint.codec.counters.writes_dropped += 1

            addr = (self.spec.where, self.spec.number)
            if self.spec.kind == "udpin":
                transport, _ = await self._loop.create_datagram_endpoint(
                    _Proto, local_addr=addr)
            else:
                transport, _ = await self._loop.create_datagram_endpoint(
                    _Proto, remote_addr=addr)
                self._peer = addr
            self._udp = transport
        self.is_open = True

    def close(self) -> None:
        if self._serial is not None:
            self._serial.close()
        if self._udp is not None:
            self._udp.close()
        self._serial = None
        self._udp = None
        self.is_open = False

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._udp is None:
            return None
        return self._udp.get_extra_info("sockname")

    # -- input -----------------------------------------------------------------------
    def _on_error(self, reason: str) -> None:
        self.is_open = False
        self._on_error_cb(reason)

    def _deliver(self, data: bytes, t_ns: int, datagram: bool = False) -> None:
        for msg in self.codec.decode(data, datagram):
            self._on_message(msg, t_ns)

    def _datagram(self, data: bytes, addr) -> None:
        if self.spec.kind == "udpin":
            self._peer = addr
        elif addr != self._peer:
            return
        self._deliver(data, self._clock_ns(), datagram=True)

    # -- output ----------------------------------------------------------------------
    def send(self, msg: mavlink.MAVLink_message) -> bool:
        """Encode and write ``msg`` now; False (counted) when it could not go out."""
        buf = self.codec.encode(msg)
        counters = self.codec.counters
        if self._udp is not None:
            if self._peer is None:  # udpin before the vehicle spoke: nobody to talk to
                counters.writes_dropped += 1
                return False
            self._udp.sendto(buf, self._peer if self.spec.kind == "udpin" else None)
            counters.bytes_out += len(buf)
            return True
        n = self._serial.write(buf) if self._serial is not None else 0
        if n < len(buf):  # a full buffer or a failed device: the message is lost, counted
            counters.writes_dropped += 1
        counters.bytes_out += n
        return n == len(buf)
