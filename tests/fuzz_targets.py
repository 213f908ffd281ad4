"""Fuzz targets: four parsers of untrusted bytes, each with an oracle, and their seeds.

Each target takes one input (``bytes``) and raises on a defect: an exception other
than the one the parser is documented to raise, or an oracle that fails.

- ``radar_tlv``: :class:`~doa_daemon.radar_tlv.StreamParser`. Oracle: chunking
  (the bytes split where the input's first two bytes say) can only add frames that
  end where a read ends (rule 3: the bytes after a frame confirm it; a frame with
  none after it yet is accepted), never lose or change one (a parser set to SDK 3;
  under "auto" the first frames choose the dialect, by design); and a trailing
  intact SDK 3 frame is always recovered after any bytes.
- ``mavlink``: :class:`~doa_daemon.px4.link.MavlinkCodec` on a stream and per
  datagram, with and without a signing key. Oracle: chunking invariance on a
  stream; an intact (signed, where there is a key) HEARTBEAT appended to any bytes
  is always decoded (resynchronisation never loses a valid frame), unless a
  CRC-valid frame of the input claimed its bytes.
- ``recording``: :func:`~doa_daemon.recording.read_recording` to the end. Only
  :class:`~doa_daemon.errors.InputError` may escape.
- ``config``: :func:`~doa_daemon.config.load_config`. Only ConfigError may escape;
  what loads must write back (``to_toml``) and load again to the same value.

Seeds come from the real captures (read from ../shared/captures at run time, never
copied into the repository), from the PX4 messages the link sees, a recording of
real capture bytes and the default configuration. ``tests/fuzz_main.py`` runs them
under atheris (coverage-guided); ``tests/test_fuzz.py`` runs a bounded campaign.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["SEEDS", "TARGETS"]

# a tmpfs where there is one: truncating a file on this disk costs ms per input
# (one directory, reused: a fuzzing process ends in libFuzzer's exit(), past atexit)
_TMP = (Path("/dev/shm") if os.path.isdir("/dev/shm") else Path(tempfile.gettempdir())) \
    / f"doa-fuzz-{os.getuid()}"


def _scratch(name: str) -> Path:
    _TMP.mkdir(parents=True, exist_ok=True)
    return _TMP / name


# ---------------------------------------------------------------- radar TLV parser
def _bounds(data: bytes, cuts: list[int]) -> list[int]:
    return [0, *sorted(c % (len(data) + 1) for c in cuts), len(data)]


def _frames(data: bytes, cuts: list[int], dialect: str = "auto") -> list[tuple]:
    from doa_daemon.radar_tlv import StreamParser

    parser = StreamParser(dialect, max_points=64, slots=2, max_frame_bytes=8192)
    out = []
    bounds = _bounds(data, cuts)
    for a, b in zip(bounds, bounds[1:]):
        for f in parser.feed(data[a:b], 0):
            n = f.n_points
            out.append((f.dialect, f.frame_number, n, f.points[:n].tobytes(),
                        f.stream_offset, f.stream_offset + f.total_packet_len))
    parser.flush()
    return out


#: what rule 3 reads after a frame to confirm it: the next magic word and header
_CONFIRMING_BYTES = 52


def radar_tlv(data: bytes) -> None:
    if len(data) < 2:
        return
    cuts, body = [data[0] * 37, data[1] * 101], data[2:]
    _frames(body, cuts)                                   # auto: never raises
    whole = _frames(body, [], "sdk3")
    parts = _frames(body, cuts, "sdk3")
    assert set(whole) <= set(parts), "chunking lost or changed a frame"
    ends = _bounds(body, cuts)
    for extra in set(parts) - set(whole):
        assert any(0 <= e - extra[5] < _CONFIRMING_BYTES for e in ends), \
            "chunking added a frame that does not end where a read does"
    tail = _TLV_TAIL()
    got = _frames(body + tail, [], "sdk3")
    assert got and got[-1][1] == 0xC0FFEE, "an intact frame after the input was lost"


def _tlv_tail() -> bytes:
    from doa_daemon.radar_tlv import encode_frame

    return encode_frame("sdk3", 0xC0FFEE, np.array([[0.5, 2.0, 0.1, -1.0]]))


_tail_cache: list[bytes] = []


def _TLV_TAIL() -> bytes:  # noqa: N802 - a cached constant
    if not _tail_cache:
        _tail_cache.append(_tlv_tail())
    return _tail_cache[0]


# ----------------------------------------------------------------- MAVLink framing
FUZZ_KEY = bytes(range(7, 39))
_MARKER_COMPONENT = 0xC0
_MAX_TIMESTAMP = (1 << 48) - 1


def _codec(signed: bool):
    from doa_daemon.px4.link import MavlinkCodec
    from doa_daemon.px4.signing import SigningClock

    if signed:
        return MavlinkCodec(1, 191, secret=FUZZ_KEY, clock=SigningClock(None),
                            require_signed=True)
    return MavlinkCodec(1, 191)


def _marker(signed: bool) -> bytes:
    from doa_daemon.px4.link import MavlinkCodec, mavlink
    from doa_daemon.px4.signing import SigningClock

    sender = (MavlinkCodec(1, _MARKER_COMPONENT, secret=FUZZ_KEY, clock=SigningClock(None),
                           link_id=_MARKER_COMPONENT) if signed
              else MavlinkCodec(1, _MARKER_COMPONENT))
    if signed:   # the largest timestamp: never older than anything the input carried
        sender.clock.last = _MAX_TIMESTAMP - 1
    return sender.encode(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0xC0FFEE, 0, 3))


def _key(msgs) -> list[tuple]:
    return [(m.get_type(), bytes(m.get_msgbuf())) for m in msgs]


def mavlink(data: bytes) -> None:
    if not data:
        return
    signed = bool(data[0] & 1)
    cut = data[0] * 3 + (data[1] if len(data) > 1 else 0)
    body = data[1:]
    whole = _codec(signed).decode(body)
    split = _codec(signed)
    parts = split.decode(body[:cut]) + split.decode(body[cut:])
    assert _key(parts) == _key(whole), "the messages depend on how the bytes were chunked"
    marker = _marker(signed)
    codec = _codec(signed)
    data = body + marker
    got = codec.decode(data, datagram=True)
    if any(m.get_type() == "HEARTBEAT" and m.custom_mode == 0xC0FFEE for m in got):
        return
    # Two legitimate losses. A CRC-valid frame in the input claimed the marker's
    # bytes (libFuzzer sees the CRC comparison and solves it; anyone can compute a
    # CRC, so within one datagram a valid frame may hide what follows it; frames
    # never span datagrams). Or the input carried a correctly signed frame of the
    # marker's stream with the largest timestamp, so the marker is a replay (in
    # process, libFuzzer can learn a signature from the comparison; on the link no
    # one can).
    buf = bytearray(data)
    for i in range(len(body)):
        if buf[i] in (0xFD, 0xFE):
            verdict, _, size, _ = codec._frame_at(buf, i, len(buf))
            if verdict == 0 and i + size > len(body):   # a CRC-valid frame claims it
                return
    key = (1, _MARKER_COMPONENT, _MARKER_COMPONENT)
    assert signed and codec.checker.streams.get(key) == _MAX_TIMESTAMP, \
        "an intact frame after the input was lost"


# ---------------------------------------------------------------- recording reader
def recording(data: bytes) -> None:
    from doa_daemon.errors import InputError
    from doa_daemon.recording import RecordingInfo, read_recording

    path = _scratch("input.rec")
    path.write_bytes(data)
    try:
        for _ in read_recording(path, RecordingInfo()):
            pass
    except InputError:
        pass


# ------------------------------------------------------------------ config loader
def config(data: bytes) -> None:
    from doa_daemon.config import load_config, to_toml
    from doa_daemon.errors import ConfigError

    path = _scratch("input.toml")
    path.write_bytes(data)
    try:
        cfg = load_config(path)
    except ConfigError:
        return
    path.write_text(to_toml(cfg))
    assert load_config(path) == cfg, "to_toml does not load back to the same value"


TARGETS = {"radar_tlv": radar_tlv, "mavlink": mavlink, "recording": recording,
           "config": config}


# --------------------------------------------------------------------------- seeds
def _captures() -> Path | None:
    from conftest import CAPTURES

    return CAPTURES if CAPTURES is not None and CAPTURES.is_dir() else None


def _capture_frames(limit_bytes: int = 8192) -> list[bytes]:
    from doa_daemon.radar_tlv import MAGIC

    root = _captures()
    out: list[bytes] = []
    if root is None:
        return out
    for path in sorted(root.rglob("*.bin")):
        data = path.read_bytes()
        starts = [i for i in range(len(data)) if data.startswith(MAGIC, i)][:12]
        for a, b in zip(starts, [*starts[1:], len(data)]):
            if b - a <= limit_bytes:
                out.append(data[a:b])
        if len(data) <= limit_bytes:
            out.append(data)
    return out


def _tlv_seeds() -> list[bytes]:
    from doa_daemon.radar_tlv import DIALECTS, encode_frame

    frames = _capture_frames()
    pts = np.array([[0.5, 2.0, 0.1, -1.0], [-1.0, 4.0, 0.3, 2.5]])
    frames += [encode_frame(d, 7, pts, snr_db=(10.0, 12.0)) for d in DIALECTS]
    seeds = [b"\x00\x00" + f for f in frames]
    seeds += [b"\x03\x05" + a + b for a, b in zip(frames, frames[1:])]
    return seeds


def _mavlink_seeds() -> list[bytes]:
    from doa_daemon.px4 import messages
    from doa_daemon.px4.link import EXTRA_CRC, MavlinkCodec, mavlink as mav
    from doa_daemon.px4.signing import SigningClock

    msgs = [
        mav.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3),
        mav.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -1.5, 0.1, 0.0, 0.0),
        mav.MAVLink_attitude_quaternion_message(1000, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mav.MAVLink_odometry_message(1000, 1, 12, 1.0, 2.0, -1.5, [1.0, 0, 0, 0], 0.1, 0, 0,
                                     0, 0, 0, [0.0] * 21, [0.0] * 21, 0, 0, 0),
        mav.MAVLink_command_ack_message(176, 0),
        messages.acceleration_setpoint(5, 1, 1, (0.0, 5.0, 0.0)),
    ]
    plain = MavlinkCodec(1, 1)
    signer = MavlinkCodec(1, 1, secret=FUZZ_KEY, clock=SigningClock(None))
    frames = [plain.encode(m) for m in msgs] + [signer.encode(m) for m in msgs]
    for msg_id, extra in EXTRA_CRC.items():        # PX4 messages the dialect lacks
        header = bytes([0xFD, 4, 0, 0, 0, 1, 1, msg_id & 0xFF, msg_id >> 8 & 0xFF, 0])
        crc = mav.x25crc(header[1:] + bytes(4) + bytes([extra])).crc
        frames.append(header + bytes(4) + crc.to_bytes(2, "little"))
    seeds = [bytes([flag, 0]) + f for f in frames for flag in (0, 1)]
    seeds += [bytes([flag, 9]) + b"".join(frames[k:k + 3]) for k in range(0, len(frames), 3)
              for flag in (0, 1)]
    return seeds


def _recording_seeds() -> list[bytes]:
    from doa_daemon.config import Config, to_toml
    from doa_daemon.recording import Recorder

    path = _scratch("seed.rec")
    with Recorder(path, to_toml(Config())) as rec:
        for i, frame in enumerate(_capture_frames(2048)[:2]):
            rec.raw(1000 + i, frame)
            rec.ego(1001 + i, (0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
        rec.anchor(2000)
        rec.coast(2001)
        rec.decision(2002, 7, (0.0, 5.0, 0.0), True, True, 2.0, 1.0, False, 3)
        rec.tracks(2002, [[1, 1.0, 2.0, 3.0, 0.0, -1.0, 0.0]])
        rec.latency(2002, [1, 2, 3], 4)
        rec.event(2003, "x", "y")
    whole = path.read_bytes()
    return [whole, whole[: len(whole) // 2]]


def _config_seeds() -> list[bytes]:
    from doa_daemon.config import Config, to_toml

    # one seed per section (the whole file is 10 kB: slow to mutate, no more coverage)
    sections = to_toml(Config()).split("\n[")
    seeds = [("[" + sec if k else sec).encode() for k, sec in enumerate(sections)]
    return [*seeds, b"[px4]\nsigning = 'require'\nsigning_key_file = '/k'\n",
            b"[mounting]\noffset_body_m = [0.1, 0, -0.05]\n",
            b"[px4]\nnominal = 'waypoints'\nwaypoints_ned_m = [[1, 2, -3], [4, 5, -6]]\n"]


SEEDS = {"radar_tlv": _tlv_seeds, "mavlink": _mavlink_seeds, "recording": _recording_seeds,
         "config": _config_seeds}
