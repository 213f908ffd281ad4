"""The MAVLink byte link to PX4: transports owned by the event loop, pymavlink as codec.

pymavlink's ``mavutil`` connections block and poll; here the asyncio loop owns the
file descriptors and pymavlink only encodes and decodes (MAVLink 2, ``common``
dialect). A connection string names the transport:

- ``serial:/dev/serial0:921600``: a UART (the Pi's PL011 on a Pixhawk's TELEM2);
- ``udpin:0.0.0.0:14540``: listen; the peer is pinned (``px4.peer_address``, or
  the first source that sends a valid message of the target system,
  authenticated when there is a signing key) for the life of the process, and
  datagrams from any other source are counted and ignored (PX4 SITL's offboard
  link sends from 14580 to 14540; mavlink-router endpoints alike);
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
from doa_daemon.px4.signing import (
    SIGNATURE_BLOCK_LEN,
    SignatureChecker,
    SigningClock,
    signature_of,
)
from doa_daemon.serial_port import LoopSerial

__all__ = ["EXTRA_CRC", "FOREIGN_SOURCES_NAMED", "LinkCounters", "MavlinkCodec",
           "MavlinkEndpoint", "mavlink", "parse_connection"]

#: other sources reported by name (``on_foreign``); more are counted only
FOREIGN_SOURCES_NAMED = 64


@dataclass
class LinkCounters:
    bytes_in: int = 0
    bytes_out: int = 0
    messages_in: int = 0
    messages_out: int = 0
    bad_bytes: int = 0             # bytes that belong to no valid frame (line noise)
    writes_dropped: int = 0
    by_type: dict[str, int] = field(default_factory=dict)
    unknown_messages: dict[int, int] = field(default_factory=dict)  # valid, id not in dialect
    unsigned_dropped: int = 0      # signing = require: valid but unsigned frames
    bad_signature: int = 0         # signed frames whose signature does not match the key
    replayed: int = 0              # correctly signed, but an old timestamp
    signature_damaged: int = 0     # signed frames whose signature block was cut short
    foreign_datagrams: int = 0     # udpin: datagrams from a source other than the peer


class _Sink:
    """The file-like object pymavlink writes encoded messages to."""

    def __init__(self) -> None:
        self.last = b""

    def write(self, buf: bytes | bytearray) -> None:
        self.last = bytes(buf)


_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01
_V2_HEADER, _V1_HEADER, _CRC, _SIGNATURE = 10, 6, 2, SIGNATURE_BLOCK_LEN
# CRC_EXTRA of messages PX4 sends that pymavlink's `common` dialect lacks (MAVLink's
# message definitions): LINK_NODE_STATUS, TIME_ESTIMATE_TO_TARGET,
# CURRENT_EVENT_SEQUENCE, CURRENT_MODE. With it their CRC is checked and they are
# counted as valid but unknown messages, never as line noise.
EXTRA_CRC: dict[int, int] = {8: 117, 380: 232, 411: 106, 436: 193}
_OK, _BAD, _SHORT, _UNCHECKED = 0, 1, 2, 3


def _crc_extra(msg_id: int) -> int | None:
    known = mavlink.mavlink_map.get(msg_id)
    return known.crc_extra if known is not None else EXTRA_CRC.get(msg_id)


class MavlinkCodec:
    """Encode our messages, decode theirs; robust to garbage (never raises).

    Framing and checking are ours, unpacking pymavlink's. A candidate frame
    starts at a 0xFD (v2) or 0xFE (v1) byte and is as long as its header says;
    its CRC (with the message's CRC_EXTRA) is checked here. A candidate that
    fails is a false start: the scan resumes one byte later, so garbage costs at
    most the bytes it occupies and never the valid messages after it (pymavlink's
    own parser skips the whole claimed length). For datagram transports each
    datagram is framed on its own: a frame never spans datagrams.

    - A valid frame of a message id the dialect lacks is counted in
      ``counters.unknown_messages`` (by id) and skipped, not counted as bad bytes:
      its CRC is checked where its CRC_EXTRA is known (:data:`EXTRA_CRC`), else it
      must end exactly where a checked frame or the datagram begins, and no
      checked frame may begin inside it. With ``keep_unknown`` (the relay forwards
      what it cannot read, :mod:`doa_daemon.px4.relay`) such a frame is also returned,
      as a ``MAVLink_unknown`` whose ``get_msgbuf()`` is the frame and whose header
      (ids, sequence) is read from it.
    - A signed frame (incompat flag 0x01) whose 13-byte signature block was cut
      short does not take the next frame's bytes as its signature: where a valid
      frame begins inside the claimed signature block, the damaged frame ends
      there (``signature_damaged``) and the next frame is decoded.
    - With a signing key (``px4.signing`` = sign or require) outgoing frames are
      signed and incoming signatures checked (:mod:`doa_daemon.px4.signing`); a
      wrong or replayed signature drops the frame (``bad_signature``,
      ``replayed``); ``require_signed`` also drops unsigned frames
      (``unsigned_dropped``).
    """

    def __init__(self, source_system: int, source_component: int, *,
                 secret: bytes | None = None, clock: SigningClock | None = None,
                 link_id: int = 0, require_signed: bool = False,
                 keep_unknown: bool = False) -> None:
        self._sink = _Sink()
        self.keep_unknown = keep_unknown
        self.mav = mavlink.MAVLink(self._sink, srcSystem=source_system,
                                   srcComponent=source_component)
        # decoding uses a MAVLink object of its own, without a key: signatures are
        # checked by our framing, so that a bad one is counted, not a decode error
        self._decoder = mavlink.MAVLink(_Sink(), srcSystem=source_system,
                                        srcComponent=source_component)
        self.counters = LinkCounters()
        self._buf = bytearray()
        self.require_signed = require_signed
        self.clock = clock
        self.checker: SignatureChecker | None = None
        if secret is not None:
            self.clock = clock if clock is not None else SigningClock(None)
            self.mav.signing.secret_key = secret
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.checker = SignatureChecker(secret, self.clock)
        elif require_signed:
            raise ValueError("require_signed needs a secret")

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        """Pack ``msg`` as MAVLink 2 with our ids and the next sequence number
        (signed with the next timestamp when there is a key)."""
        if self.checker is not None:
            self.mav.signing.timestamp = self.clock.now()
        self.mav.send(msg)
        self.counters.messages_out += 1
        return self._sink.last

    def resign(self, frame: bytes | bytearray) -> bytes | None:
        """A received MAVLink 2 frame signed anew with our key, link id and next
        timestamp: its header (ids, sequence) and payload unchanged, the signed flag
        set, its CRC recomputed (the flag is part of it), any old signature replaced.
        None when it cannot be: a MAVLink 1 frame, or a message whose CRC_EXTRA is
        unknown. Without a key, the frame as it is."""
        if self.checker is None:
            return bytes(frame)
        if frame[0] != _V2 or len(frame) < _V2_HEADER + _CRC:
            return None
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        extra = _crc_extra(msg_id)
        if extra is None:
            return None
        out = bytearray(frame[:_V2_HEADER + frame[1]])
        out[2] |= _SIGNED
        crc = mavlink.x25crc(bytes(out[1:]) + bytes((extra,))).crc
        out += crc.to_bytes(2, "little")
        out.append(self.mav.signing.link_id)
        out += self.clock.now().to_bytes(6, "little")
        out += signature_of(self.mav.signing.secret_key, out)
        self.counters.messages_out += 1
        return bytes(out)

    def _unknown(self, msg_id: int, frame: bytearray) -> mavlink.MAVLink_message:
        """A frame of an id the dialect lacks, kept whole (``keep_unknown``)."""
        msg = mavlink.MAVLink_unknown(msg_id, bytes(frame))
        if frame[0] == _V2:
            msg._header = mavlink.MAVLink_header(msg_id, frame[2], frame[3], frame[1],
                                                 frame[4], frame[5], frame[6])
        else:
            msg._header = mavlink.MAVLink_header(msg_id, 0, 0, frame[1], frame[2],
                                                 frame[3], frame[4])
        msg.doa_authenticated = False
        return msg

    # -- framing --------------------------------------------------------------------
    @staticmethod
    def _frame_at(buf: bytearray, i: int, n: int) -> tuple[int, int, int, int]:
        """(verdict, body length, frame length with signature, message id) at ``i``."""
        if buf[i] == _V2:
            if n - i < _V2_HEADER:
                return _SHORT, 0, 0, -1
            flags = buf[i + 2]
            if flags & ~_SIGNED:      # an incompat flag we do not know: not ours to read
                return _BAD, 0, 0, -1
            body = _V2_HEADER + buf[i + 1] + _CRC
            size = body + (_SIGNATURE if flags & _SIGNED else 0)
            msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
        else:
            if n - i < _V1_HEADER:
                return _SHORT, 0, 0, -1
            body = size = _V1_HEADER + buf[i + 1] + _CRC
            msg_id = buf[i + 5]
        if n - i < body:
            return _SHORT, body, size, msg_id
        extra = _crc_extra(msg_id)
        if extra is None:
            return _UNCHECKED, body, size, msg_id
        crc = mavlink.x25crc(bytes(buf[i + 1:i + body - _CRC]) + bytes((extra,))).crc
        if crc != buf[i + body - 2] | buf[i + body - 1] << 8:
            return _BAD, body, size, msg_id
        return _OK, body, size, msg_id

    def _next_frame(self, buf: bytearray, lo: int, hi: int, n: int,
                    datagram: bool) -> int | None:
        """First j in [lo, hi) where a checked frame begins; -1 when a candidate there
        is still incomplete on a stream (wait for more bytes); None when there is none."""
        j = lo
        while j < hi:
            v2, v1 = buf.find(b"\xfd", j, hi), buf.find(b"\xfe", j, hi)
            j = min(x for x in (v2, v1, hi) if x >= 0)
            if j >= hi:
                return None
            verdict = self._frame_at(buf, j, n)[0] if n - j >= 3 else _SHORT
            if verdict == _OK:
                return j
            if verdict == _SHORT and not datagram:
                return -1
            j += 1
        return None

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
            verdict, body, size, msg_id = self._frame_at(buf, i, n)
            if verdict == _SHORT:
                if datagram:  # nothing more will come: a false start
                    c.bad_bytes += 1
                    i += 1
                    continue
                break
            if verdict == _BAD:
                c.bad_bytes += 1
                i += 1
                continue
            if verdict == _UNCHECKED:
                # No CRC to check: a real message of an id we lack ends exactly
                # where the datagram or a checked frame begins; anything else is a
                # false start, so a fake header can never hide the frames behind it.
                if i + size == n and datagram:
                    ends_right = True
                elif i + size >= n:
                    if not datagram:
                        break          # wait for what follows it
                    ends_right = False
                else:
                    nxt = self._frame_at(buf, i + size, n)[0] if n - i - size >= 3 else _SHORT
                    if nxt == _SHORT and not datagram:
                        break
                    ends_right = nxt == _OK
                if ends_right:   # ...and no checked frame may begin inside it
                    inside = self._next_frame(buf, i + 1, i + size, n, datagram)
                    if inside == -1:
                        break
                    ends_right = inside is None
                if not ends_right:
                    c.bad_bytes += 1
                    i += 1
                    continue
                c.unknown_messages[msg_id] = c.unknown_messages.get(msg_id, 0) + 1
                if self.keep_unknown:
                    out.append(self._unknown(msg_id, buf[i:i + size]))
                i += size
                continue
            # a CRC-checked frame: [i, i + body) is intact
            end, accept, authenticated = i + size, True, False
            if size > body:   # signed
                end, accept, authenticated = self._signature(buf, i, body, size, n, datagram)
                if end < 0:
                    break      # the signature block is not all here yet
            elif self.require_signed:
                c.unsigned_dropped += 1
                accept = False
            frame = buf[i:end]
            i = end
            if msg_id not in mavlink.mavlink_map:
                c.unknown_messages[msg_id] = c.unknown_messages.get(msg_id, 0) + 1
                if accept and self.keep_unknown:
                    out.append(self._unknown(msg_id, frame))
                continue
            if not accept:
                continue
            if len(frame) < size:     # a cut signature: pymavlink wants the full block
                frame += bytes(size - len(frame))
            try:
                msg = self._decoder.decode(frame)
            except Exception:  # noqa: BLE001 - MAVError, struct.error: CRC-valid yet unreadable
                c.bad_bytes += len(frame)
                continue
            c.messages_in += 1
            c.by_type[msg.get_type()] = c.by_type.get(msg.get_type(), 0) + 1
            msg.doa_authenticated = authenticated
            out.append(msg)
        if datagram:
            c.bad_bytes += n - i
            i = n
        del buf[:i]
        return out

    def _signature(self, buf: bytearray, i: int, body: int, size: int, n: int,
                   datagram: bool) -> tuple[int, bool, bool]:
        """(end of the frame, accept it, authenticated) for a signed frame at ``i``
        whose body is valid; end -1: wait for more bytes."""
        c = self.counters
        complete = n - i >= size
        if complete and self.checker is not None:
            system, component = buf[i + 5], buf[i + 6]
            result = self.checker.check(buf[i:i + size], system, component)
            if result == "ok":
                return i + size, True, True
            if result == "replayed":
                c.replayed += 1
                return i + size, False, False
        # The signature is unchecked (no key) or wrong: was the block cut short and
        # is the next frame inside it?
        nxt = self._next_frame(buf, i + body, min(i + size, n), n, datagram)
        if nxt == -1:
            return -1, False, False
        if nxt is not None:
            c.signature_damaged += 1
            return nxt, self.checker is None, False
        if not complete:
            if not datagram:
                return -1, False, False
            c.signature_damaged += 1
            return n, self.checker is None, False
        if self.checker is not None:
            c.bad_signature += 1
            return i + size, False, False
        return i + size, True, False


class MavlinkEndpoint:
    """A MAVLink transport registered with the running event loop.

    ``on_message(msg, t_ns)`` is called for every decoded message with its
    receive time (``time.monotonic_ns``); ``send(msg)`` encodes and writes at once.
    ``on_error(reason)`` is called once when the transport fails (a serial device
    that disappears); the owner decides when to reopen.

    UDP peer pinning (``udpin``): with ``peer`` the vehicle is that address and
    nothing else; without, the first source whose datagram carries a valid
    message of ``target_system`` (authenticated, when the codec has a key)
    becomes the peer, reported once by ``on_peer(addr)``, and stays the peer for
    the life of the endpoint, whatever its silences: a vehicle that comes back
    from the same address is heard again, and no other source ever takes its
    place (found in review: one unsigned HEARTBEAT of system 1 from any local socket,
    sent while the vehicle was silent for the heartbeat timeout, took the
    setpoint stream). Everything from other sources is counted
    (``foreign_datagrams``) and ignored: it can neither redirect the setpoint
    stream nor reach the vehicle monitor; ``on_foreign(addr)`` reports each such
    source the first time it sends (the first :data:`FOREIGN_SOURCES_NAMED` of
    them; a flood of sources is counted, not remembered). ``guard`` (a
    :class:`~doa_daemon.px4.guard.SetpointGuard`) checks every outgoing message
    just before it is encoded.
    """

    def __init__(self, spec: ConnectionSpec, codec: MavlinkCodec,
                 on_message: Callable[[mavlink.MAVLink_message, int], None],
                 on_error: Callable[[str], None], clock_ns: Callable[[], int], *,
                 peer: tuple[str, int] | None = None, target_system: int = 1,
                 target_component: int = 0,
                 on_peer: Callable[[tuple[str, int]], None] | None = None,
                 on_foreign: Callable[[tuple[str, int]], None] | None = None,
                 guard=None) -> None:
        self.spec = spec
        self.codec = codec
        self._on_message = on_message
        self._on_error_cb = on_error
        self._clock_ns = clock_ns
        self._serial: LoopSerial | None = None
        self._udp: asyncio.DatagramTransport | None = None
        self._peer: tuple[str, int] | None = peer
        self._target = (target_system, target_component)
        self._on_peer = on_peer
        self._on_foreign = on_foreign
        self._foreign_seen: set[tuple[str, int]] = set()
        self.guard = guard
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

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._peer

    def _from_target(self, msg) -> bool:
        system, component = self._target
        return ((not system or msg.get_srcSystem() == system)
                and (not component or msg.get_srcComponent() == component)
                and (self.codec.checker is None or msg.doa_authenticated))

    def _foreign(self, addr: tuple[str, int]) -> None:
        self.codec.counters.foreign_datagrams += 1
        seen = self._foreign_seen
        if addr in seen or len(seen) >= FOREIGN_SOURCES_NAMED:
            return
        seen.add(addr)
        if self._on_foreign is not None:
            self._on_foreign(addr)

    def _datagram(self, data: bytes, addr) -> None:
        addr = tuple(addr[:2])
        if addr == self._peer:
            self._deliver(data, self._clock_ns(), datagram=True)
            return
        if self.spec.kind != "udpin" or self._peer is not None:
            self._foreign(addr)
            return
        # no peer yet: pin the first source that proves to be the vehicle, for good;
        # its datagram is delivered, any other dropped
        t_ns = self._clock_ns()
        msgs = self.codec.decode(data, datagram=True)
        if not any(self._from_target(m) for m in msgs):
            self._foreign(addr)
            return
        self._peer = addr
        if self._on_peer is not None:
            self._on_peer(addr)
        for msg in msgs:
            self._on_message(msg, t_ns)

    # -- output ----------------------------------------------------------------------
    def send(self, msg: mavlink.MAVLink_message) -> bool:
        """Encode and write ``msg`` now; False (counted) when it could not go out."""
        if self.guard is not None:
            msg = self.guard.filter(msg)
        return self.send_frame(self.codec.encode(msg))

    def send_frame(self, buf: bytes | bytearray) -> bool:
        """Write one encoded frame as it is (the relay's forwarding: its caller has
        checked and, where we sign, re-signed it); False (counted) when it could not
        go out."""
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
