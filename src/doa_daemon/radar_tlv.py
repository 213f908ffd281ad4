"""The radar's wire format: a streaming parser and an encoder of TI mmWave data-port frames.

A TI radar sends frames on its data UART: the magic word ``02 01 04 03 06 05 08 07``,
a header, then ``numTLVs`` type-length-value records. :class:`StreamParser` takes the
bytes as they arrive, in any chunking (one byte at a time included), and yields each
:class:`Frame` in the ``feed`` call that brings its last byte (or, rarely, the few bytes
after it, rule 3). :func:`encode_frame` writes the same dialects (tests, the simulator,
the bundled sample capture).

Header dialects (``RadarConfig.dialect``; facts in ``notes/ti-uart-format.md``):

=====================  ======  ======================  ==========================
name                   header  totalPacketLen          TLV length
=====================  ======  ======================  ==========================
``sdk1``               36 B    padded to 32 B          payload only; Q-format points
``sdk3`` (AWR294x too) 40 B    padded to 32 B          payload only
``area_scanner_44``    44 B    padded to 32 B          payload only
``people_counting_48`` 48 B    exact, header checksum  includes the 8-byte TLV header
``overhead_52``        52 B    exact, header checksum  includes the 8-byte TLV header
=====================  ======  ======================  ==========================

The 40-byte header is shared by the mmWave SDK 2.x xWR16xx demo, the SDK 3.x
out-of-box demos, the AWR294x MCU+ SDK demo, the L-SDK 5 (xWRL6432) demos and the
toolbox's newer 3D people counting; they differ in their point TLVs, which are told
apart by type (and, for type 1, by the header's SDK version).

Point-cloud payloads decoded into the frame's preallocated arrays (every other TLV is
skipped by its length and counted per type; its bytes stay readable through
:meth:`StreamParser.frame_bytes` and :func:`tlv_payloads`):

- type 1, float (SDK >= 3: ``sdk3``, ``area_scanner_44``, AWR294x): ``f32 x, y, z, v``
  per point, 16 B (TI's ``DPIF_PointCloudCartesian``);
- type 1, Q-format (SDK 1.x/2.x: ``sdk1``, and a 40-byte header whose version major is
  1 or 2, the xWR16xx demo): descriptor ``u16 count, u16 Q``, then 12-B records
  ``u16 rangeIdx, i16 dopplerIdx, u16 peakVal, i16 x, y, z``: metres = raw / 2**Q and
  ``v = dopplerIdx * sdk1_velocity_resolution_mps``;
- type 7 side info (with type 1): ``i16 snr, i16 noise`` in 0.1 dB per point (signed;
  TI's own Python reads them unsigned);
- type 301 (L-SDK 5.x, xWRL6432 ``MMWDEMO_OUTPUT_EXT_MSG_DETECTED_POINTS``): units
  ``f32 xyzUnit [m], dopplerUnit [m/s], snrUnit [dB], noiseUnit [dB]`` and
  ``u16 numDetectedPoints[2]`` (major, minor motion), then 10 B per point
  ``i16 x, y, z, doppler, u8 snr, noise`` (value = raw * unit); the two counts must add
  up to the records. The L-SDK header's numDetectedObj and timeCpuCycles are not
  reliable (0 in TI's own recordings) and are not checked;
- type 1020 (SDK dialects) and type 6 (``people_counting_48``), compressed points:
  units ``f32 elevation, azimuth, doppler, range, snr``, then 8 B per point
  ``i8 el, i8 az, i16 doppler, u16 range, u16 snr`` (value = raw * unit) and
  ``x = r sin(az) cos(el), y = r cos(az) cos(el), z = r sin(el)``;
- type 1000 (people-counting toolbox ``MMWDEMO_OUTPUT_MSG_SPHERICAL_POINTS``): 16 B per
  point ``f32 range, azimuth, elevation, doppler``, same spherical conversion, no SNR;
- type 6 (``overhead_52``): TI's legacy overhead people-counting point cloud, 20 B per
  point ``f32 range, azimuth, elevation, doppler, snr``, same spherical conversion.

Deliberately not decoded as points: 302/303 (L-SDK range profiles, ``u32`` per bin),
304/305 (range-azimuth heat maps), 306 (L-SDK stats: processing and UART times, power
rails, four temperatures; :func:`decode_stats_tlv` reads it, ``inspect`` shows it), 2/3/5
(range and noise profiles, range-Doppler map), 6 in the SDK dialects (stats), 8 (static
azimuth-elevation heat map; static points in the area scanner), 9 (temperatures), 1010
and up (tracker outputs). None of them carries the detected points the pipeline needs.

Synchronisation rules (no length field is ever trusted):

1. Search the magic word. Without one, keep only the last 7 bytes (a magic word may
   straddle two reads); the rest is counted in ``bytes_skipped``.
2. Validate the header: ``header <= totalPacketLen <= max_frame_bytes``, a multiple of
   32 for the padded dialects, ``numTLVs <= max_tlvs``, and the checksum (the folded
   16-bit sum of the header's words, inverted, is 0) for the 48/52-byte headers. An
   invalid header is dropped by reason and the search resumes past its magic word.
3. A magic word that *begins* inside the claimed span, even one that ends after it,
   means the frame is not intact (frames never nest: bytes were lost, and the next
   frame started early): it is dropped (``truncated``) and parsing restarts at that magic
   word. So a frame one byte short, whose claimed span takes the first byte of the next
   magic word, is never accepted. When the claimed span ends in the first 1-7 bytes of
   the magic word, the frame is held until the next bytes show whether a magic word
   really begins there (a frame whose last byte happens to be 0x02: about 1 in 256 with
   TI's garbage padding; in a live stream it is then emitted with the next frame's first
   bytes, stamped with the time of its own last byte). At ``flush`` a held frame is
   accepted: no magic word followed it. A radar sends its frames back to back, so the
   bytes already in after a complete frame must confirm where it ends: they must begin
   a magic word (else ``truncated``: bytes were lost inside the frame *and* of the next
   frame's magic word, so its claimed span took bytes that came after it), and once the
   next header's frame number is in, that header must be this radar's (the same
   version and platform) and, all in, valid (else ``unconfirmed``), and it must number
   this frame (a sub-frame) or the next one (else ``sequence_gap``): whole frames or
   bytes were lost after it, and the loss may have taken its tail and left a claimed
   span that ends on a later frame's boundary. A frame with nothing after it yet is
   accepted at once (the radar idles between frames: it is not held for the next
   one); the cost of the rule is the frame in front of a damaged magic word or header,
   dropped with it, and the frame before a radar restart.
4. Once all claimed bytes are in, walk the TLV chain: every TLV must have a type (TI
   numbers them from 1) and fit inside the frame (``tlv_overrun``); point payloads must be whole records whose count matches
   the header's numDetectedObj (types 1/7) or their own counts (301), and each other
   (``bad_payload``); the chain must end less than 32 bytes before ``totalPacketLen`` on
   the padded dialects and exactly on it on the others (``padding``). Padding content is
   never read (TI sends garbage there; the real captures have 0 to 28 bytes of it).
5. Every decoded point value must be finite (``nonfinite_point``), every point within
   ``max_point_range_m`` of the radar and its |radial velocity| within
   ``max_point_speed_mps`` (``point_out_of_limits``), and the SNR finite: otherwise the
   whole frame is dropped, because a value the radar cannot have sent means the frame
   was damaged on the wire. TI's SDK frames carry no CRC, so a flipped bit that leaves
   the values plausible cannot be detected; lost bytes always can (rule 3).
6. ``dialect = "auto"`` detects the dialect on the first frame that tells it, then
   judges every later frame exactly as that dialect configured would (found in review: judged
   per frame, auto accepted damaged frames that another header size happened to
   explain). Detection: a valid 48- or 52-byte checksum proposes those dialects (and
   when that frame's TLV chain fails, the SDK headers are tried before it is dropped);
   otherwise the frame is tried with the 40-, 44- and 36-byte headers and the one whose
   TLV chain is consistent wins; among several, the one whose point-cloud TLV carries
   the header's numDetectedObj points. A frame that several sizes explain without a
   point in any of their readings (one without TLVs fits all three) is accepted before
   the dialect is known as the first of them in the order 40, 44, 36 bytes,
   provisionally: it carries no values either way, and it does not decide the dialect.
   A frame with points still explained by more than one header size is dropped as
   ``ambiguous_dialect`` rather than guessed. A
   frame no header size explains is dropped with the reason of the size whose chain
   got furthest (so a valid SDK 3.6 header with a damaged TLV reads ``tlv_overrun``,
   not "no dialect"). Once detected, a frame the dialect rejects (by its structure;
   values out of limits are damage, rule 5) is also tried in every dialect before it
   is dropped for the detected dialect's reason: when :data:`_RELOCK_FRAMES` frames in
   a row are explained by one other dialect, that one is the stream's dialect from
   the third on (another radar on the port).

Drop reasons (``ParserCounters.dropped``): ``truncated``, ``unconfirmed`` and
``sequence_gap`` (rule 3),
``truncated_at_eof`` (``flush`` with a frame still arriving), ``bad_length``,
``too_many_tlvs`` and ``checksum`` (rule 2), ``tlv_overrun``, ``bad_payload`` and
``padding`` (rule 4), ``nonfinite_point`` and ``point_out_of_limits`` (rule 5),
``ambiguous_dialect`` (rule 6), ``not_consumed`` (frames of a feed whose generator was
left early).

Points beyond ``max_points`` are counted in ``Frame.points_overflow`` and the counters,
never lost silently (they are not decoded, so rule 5 covers the stored points). A
stream whose frames carry no point TLV at all (guiMonitor detectedObjects 0, or an
unknown point format) is counted (``frames_without_points``) and
:func:`point_tlv_warning` says so. The parser never raises on bad data: it counts
(:class:`ParserCounters`). The hot path allocates no per-point objects: one Numba
kernel (``_step``) decodes into preallocated slots.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from doa_daemon.config import RadarConfig

__all__ = [
    "DIALECTS",
    "DROP_REASONS",
    "HEADER_BYTES",
    "MAGIC",
    "POINT_TLV_TYPES",
    "Frame",
    "ParserCounters",
    "StreamParser",
    "decode_stats_tlv",
    "encode_frame",
    "ext_stats_payload",
    "point_tlv_warning",
    "sdk_stats_payload",
    "temperature_payload",
    "tlv_payloads",
]

MAGIC = b"\x02\x01\x04\x03\x06\x05\x08\x07"
_MAGIC_T = (0x02, 0x01, 0x04, 0x03, 0x06, 0x05, 0x08, 0x07)  # the same, for the kernel
DIALECTS = ("sdk1", "sdk3", "area_scanner_44", "people_counting_48", "overhead_52")
HEADER_BYTES = {"sdk1": 36, "sdk3": 40, "area_scanner_44": 44,
                "people_counting_48": 48, "overhead_52": 52}

# Dialect codes used inside the kernel (indices into DIALECTS).
_SDK1, _SDK3, _AREA44, _PC48, _OH52 = range(5)
_AUTO = -1
_SDK_FAMILY = 5          # auto mode: an SDK header whose size (36/40/44) is still open
_HDR_LEN = (36, 40, 44, 48, 52)

SEGMENT_BYTES = 32       # TI pads SDK frames to a multiple of this (MMWDEMO_OUTPUT_MSG_SEGMENT_LEN)
TLV_HEADER_BYTES = 8
_MAGIC_LEN = 8
_MIN_AUTO_PROBE = 48     # bytes needed to test the 48-byte checksum in auto mode

# TLV types (TI mmw demo / industrial toolbox names in the comments).
TLV_DETECTED_POINTS = 1        # MMWDEMO_OUTPUT_MSG_DETECTED_POINTS
TLV_PC_POINT_CLOUD = 6         # people counting point cloud (stats in the SDK dialects)
TLV_SDK_STATS = 6              # MMWDEMO_OUTPUT_MSG_STATS (SDK dialects)
TLV_SIDE_INFO = 7              # MMWDEMO_OUTPUT_MSG_DETECTED_POINTS_SIDE_INFO
TLV_TEMPERATURE = 9            # MMWDEMO_OUTPUT_MSG_TEMPERATURE_STATS
TLV_EXT_POINTS = 301           # MMWDEMO_OUTPUT_EXT_MSG_DETECTED_POINTS (L-SDK 5)
TLV_EXT_RANGE_PROFILE = 302    # MMWDEMO_OUTPUT_EXT_MSG_RANGE_PROFILE_MAJOR (L-SDK 5)
TLV_EXT_STATS = 306            # MMWDEMO_OUTPUT_MSG_EXT_STATS (L-SDK 5)
TLV_SPHERICAL_POINTS = 1000    # MMWDEMO_OUTPUT_MSG_SPHERICAL_POINTS
TLV_COMPRESSED_POINTS = 1020   # MMWDEMO_OUTPUT_MSG_COMPRESSED_POINTS
#: TLV types that carry the point cloud in some dialect
POINT_TLV_TYPES = (TLV_DETECTED_POINTS, TLV_PC_POINT_CLOUD, TLV_EXT_POINTS,
                   TLV_SPHERICAL_POINTS, TLV_COMPRESSED_POINTS)

# Record sizes.
FLOAT_POINT_BYTES = 16
Q_DESCRIPTOR_BYTES = 4
Q_POINT_BYTES = 12
SIDE_INFO_BYTES = 4
COMPRESSED_UNITS_BYTES = 20
COMPRESSED_POINT_BYTES = 8
LEGACY_POLAR_POINT_BYTES = 20
EXT_UNITS_BYTES = 20           # 4 f32 units + u16 numDetectedPoints[2]
EXT_POINT_BYTES = 10
SPHERICAL_POINT_BYTES = 16
SIDE_INFO_DB_PER_LSB = 0.1     # side info is in 0.1 dB steps
_MAX_Q_FORMAT = 31

# Payload kinds of a TLV.
(_P_OTHER, _P_FLOAT, _P_Q, _P_COMPRESSED, _P_LEGACY, _P_SIDE, _P_EXT,
 _P_SPHERICAL) = range(8)

# Drop reasons (codes are indices into DROP_REASONS).
DROP_REASONS = ("truncated", "truncated_at_eof", "bad_length", "too_many_tlvs", "checksum",
                "tlv_overrun", "padding", "bad_payload", "nonfinite_point",
                "point_out_of_limits", "ambiguous_dialect", "sequence_gap", "unconfirmed",
                "not_consumed")
(_R_TRUNCATED, _R_EOF, _R_BAD_LENGTH, _R_TOO_MANY_TLVS, _R_CHECKSUM, _R_TLV_OVERRUN,
 _R_PADDING, _R_BAD_PAYLOAD, _R_NONFINITE, _R_LIMITS, _R_AMBIGUOUS, _R_SEQUENCE,
 _R_UNCONFIRMED, _R_NOT_CONSUMED) = range(len(DROP_REASONS))
_R_OK = -1
_R_NEED = -2

# Parser state (int64 array). _S_LAST: dialect of the last accepted frame (a tie-break
# only); _S_EXCL: auto mode, 1 + the drop reason of a checksum dialect whose TLV chain
# failed on the current candidate (the SDK headers are tried next), else 0. _S_HELD: the
# current candidate is complete but held by rule 3; _S_HOLDS counts the holds begun.
# Auto mode (rule 6): _S_LOCK, the dialect detected (-1: none yet), judged as if it had
# been configured; _S_PROBE, the candidate failed it and is being judged unlocked, and
# _S_LOCK_FAIL is 1 + the locked dialect's reason; _S_RIVAL, the other dialect that
# explained the last _S_RIVALS such candidates in a row.
(_S_START, _S_END, _S_SCAN, _S_CAND, _S_TOTAL, _S_INNER, _S_HYP, _S_LAST, _S_COUNTED,
 _S_BASE, _S_HINT, _S_SRC, _S_EXCL, _S_HELD, _S_HOLDS, _S_LOCK, _S_PROBE, _S_LOCK_FAIL,
 _S_RIVAL, _S_RIVALS) = range(20)
_N_STATE = 20
#: auto mode: candidates in a row that the detected dialect rejects and another one
#: explains before that other one becomes the detected dialect (the radar changed)
_RELOCK_FRAMES = 3

# Counters (int64 array); frames by dialect follow _C_BY_DIALECT, drop reasons _C_DROPPED.
(_C_BYTES_IN, _C_BYTES_SKIPPED, _C_BYTES_FRAMED, _C_FRAMES, _C_MAGIC, _C_OVERFLOW,
 _C_NONFINITE, _C_TLV_UNTRACKED, _C_NO_POINT_TLV, _C_LIMITS) = range(10)
_C_BY_DIALECT = 10
_C_DROPPED = _C_BY_DIALECT + len(DIALECTS)
_N_COUNTERS = _C_DROPPED + len(DROP_REASONS)

# Configuration (int64 array, and float64 array of the point limits).
_CFG_DIALECT, _CFG_MAX_FRAME, _CFG_MAX_TLVS = range(3)
_CFG_MAX_RANGE2_M2, _CFG_MAX_SPEED_MPS = range(2)

# Frame header fields (int64 array of a slot).
(_H_DIALECT, _H_VERSION, _H_PLATFORM, _H_FRAME, _H_SUBFRAME, _H_TIME, _H_NUM_OBJ,
 _H_NUM_TLVS, _H_TOTAL, _H_NUM_STATIC, _H_N_POINTS, _H_OVERFLOW, _H_HAS_SIDE,
 _H_OFFSET, _H_NONFINITE, _H_POINT_TLV, _H_OUT_OF_LIMITS, _H_HELD) = range(18)
_N_HEADER = 18
_ABSENT = -1             # a header field this dialect does not have

_TLV_TABLE_SIZE = 64     # distinct TLV types counted; more are counted as untracked
_EV_NEED_DATA = 0
_EV_FRAME = 1
_NO_POINTS_WARN_FRAMES = 10  # point_tlv_warning speaks after this many frames without points

# Encoder defaults: the real captures' values (notes/ti-uart-format.md).
DEFAULT_PADDING_FILL = 0xA5
DEFAULT_Q_FORMAT = 9
DEFAULT_COMPRESSED_UNITS = (0.01, 0.01, 0.00028, 0.00025, 0.04)  # el rad, az rad, m/s, m, snr
#: xyzUnit [m], dopplerUnit [m/s], snrUnit, noiseUnit: the IWRL6432 L-SDK 5.3 capture's
DEFAULT_EXT_UNITS = (0.00040871754, 0.00018850049, 0.25, 1.0)
DEFAULT_VERSION = {"sdk1": 0x01020000, "sdk3": 0x03050004, "area_scanner_44": 0x03050004,
                   "people_counting_48": 0x03050004, "overhead_52": 0x03030003}
DEFAULT_PLATFORM = {"sdk1": 0xA1443, "sdk3": 0xA1843, "area_scanner_44": 0xA6843,
                    "people_counting_48": 0xA6843, "overhead_52": 0xA1642}


# ------------------------------------------------------------------ byte access (Numba)
@njit(cache=True)
def _u16(buf, i):
    return np.int64(buf[i]) | (np.int64(buf[i + 1]) << 8)


@njit(cache=True)
def _i16(buf, i):
    v = _u16(buf, i)
    return v - 65536 if v >= 32768 else v


@njit(cache=True)
def _i8(buf, i):
    v = np.int64(buf[i])
    return v - 256 if v >= 128 else v


@njit(cache=True)
def _u32(buf, i):
    return (np.int64(buf[i]) | (np.int64(buf[i + 1]) << 8) | (np.int64(buf[i + 2]) << 16)
            | (np.int64(buf[i + 3]) << 24))


@njit(cache=True)
def _f32(buf, i):
    return np.float64(buf[i:i + 4].view(np.float32)[0])


@njit(cache=True)
def _find_magic(buf, lo, hi):
    """First index i in [lo, hi - 8] where the magic word starts, else -1."""
    i = max(lo, 0)
    last = hi - _MAGIC_LEN
    while i <= last:
        if (buf[i] == 0x02 and buf[i + 1] == 0x01 and buf[i + 2] == 0x04
                and buf[i + 3] == 0x03 and buf[i + 4] == 0x06 and buf[i + 5] == 0x05
                and buf[i + 6] == 0x08 and buf[i + 7] == 0x07):
            return i
        i += 1
    return -1


@njit(cache=True)
def _magic_may_begin(buf, lo, end, stop):
    """True when a magic word may begin in [lo, stop) with only its first bytes in yet.

    That is: ``buf[i:end]`` equals the first ``end - i`` bytes of the magic word for
    some ``i`` in ``[max(lo, end - 7), min(stop, end))``. (At most one such ``i`` can
    exist: 0x02 occurs only at the start of the magic word.)
    """
    i = max(lo, end - (_MAGIC_LEN - 1))
    hi = min(stop, end)
    while i < hi:
        if buf[i] == 0x02:
            k = end - i
            match = True
            for j in range(1, k):
                if buf[i + j] != _MAGIC_T[j]:
                    match = False
                    break
            if match:
                return True
        i += 1
    return False


@njit(cache=True)
def _boundary(buf, start, stop, end, d, cfg_i):
    """Rule 3's second half: what the bytes already in after a complete frame's claimed
    end say of it. _R_TRUNCATED when they do not begin a magic word (bytes were lost
    inside the frame, and its claimed span took bytes of what came after it); once the
    next header's frame number is in, _R_UNCONFIRMED when that header is not this
    radar's (its version or platform differ) or, all in, not valid, and _R_SEQUENCE
    when it numbers a frame other than this one's (a sub-frame) or the one after it
    (either way bytes or frames were lost right after this frame, and the loss may have
    taken its tail); else _R_OK (nothing after it yet included: the radar idles
    between frames, the frame is not held for the next)."""
    for j in range(min(end - stop, _MAGIC_LEN)):
        if buf[stop + j] != _MAGIC_T[j]:
            return _R_TRUNCATED
    field = 24 if d == _OH52 else 20          # frameNumber's offset in the header
    platform = 12 if d == _OH52 else 16
    if end < stop + field + 4:
        return _R_OK
    # the next header must be this radar's (same version and platform) and, once all
    # of it is in, valid: a damaged one means bytes were lost right after this frame,
    # and the loss may have reached into it
    if (_u32(buf, stop + 8) != _u32(buf, start + 8)
            or _u32(buf, stop + platform) != _u32(buf, start + platform)):
        return _R_UNCONFIRMED
    hlen = _HDR_LEN[_SDK1] if d == _SDK_FAMILY else _HDR_LEN[d]
    if end >= stop + hlen and _check_header(buf, stop, d, cfg_i)[0] != _R_OK:
        return _R_UNCONFIRMED
    mine = _u32(buf, start + field)
    nxt = _u32(buf, stop + field)
    if nxt != mine and nxt != ((mine + 1) & 0xFFFFFFFF):
        return _R_SEQUENCE
    return _R_OK


@njit(cache=True)
def _checksum_ok(buf, s, nbytes):
    """TI header checksum: the folded 16-bit sum of all header words, inverted, is 0."""
    acc = np.int64(0)
    for i in range(s, s + nbytes, 2):
        acc += _u16(buf, i)
    while acc >> 16:
        acc = (acc & 0xFFFF) + (acc >> 16)
    return (~acc & 0xFFFF) == 0


@njit(cache=True)
def _total_len(buf, s, d):
    return _u32(buf, s + 20) if d == _OH52 else _u32(buf, s + 12)


@njit(cache=True)
def _num_tlvs(buf, s, d):
    if d == _PC48:
        return _u16(buf, s + 44)
    if d == _OH52:
        return _u16(buf, s + 48)
    return _u32(buf, s + 32)


@njit(cache=True)
def _check_header(buf, s, d, cfg_i):
    """Cheap header invariants for dialect ``d`` (or the SDK family): (reason, total)."""
    pc = d == _PC48 or d == _OH52
    if pc and not _checksum_ok(buf, s, _HDR_LEN[d]):
        return _R_CHECKSUM, 0
    total = _total_len(buf, s, d)
    min_len = _HDR_LEN[_SDK1] if d == _SDK_FAMILY else _HDR_LEN[d]
    if total < min_len or total > cfg_i[_CFG_MAX_FRAME]:
        return _R_BAD_LENGTH, total
    if not pc and total % SEGMENT_BYTES != 0:
        return _R_BAD_LENGTH, total
    if _num_tlvs(buf, s, d) > cfg_i[_CFG_MAX_TLVS]:
        return _R_TOO_MANY_TLVS, total
    return _R_OK, total


@njit(cache=True)
def _judge_header(buf, s, end, st, cfg_i, d):
    """Classify the candidate at ``s`` in dialect ``d`` (_AUTO: any): (reason or
    _R_NEED/_R_OK, total, hypothesis)."""
    avail = end - s
    if d >= 0:
        if avail < _HDR_LEN[d]:
            return _R_NEED, 0, d
        reason, total = _check_header(buf, s, d, cfg_i)
        return reason, total, d
    if avail < _MIN_AUTO_PROBE:
        return _R_NEED, 0, _SDK_FAMILY
    if st[_S_EXCL] == 0:
        if _checksum_ok(buf, s, _HDR_LEN[_PC48]):
            reason, total = _check_header(buf, s, _PC48, cfg_i)
            if reason == _R_OK:
                return reason, total, _PC48
        if avail < _HDR_LEN[_OH52]:
            return _R_NEED, 0, _SDK_FAMILY
        if _checksum_ok(buf, s, _HDR_LEN[_OH52]):
            reason, total = _check_header(buf, s, _OH52, cfg_i)
            if reason == _R_OK:
                return reason, total, _OH52
    reason, total = _check_header(buf, s, _SDK_FAMILY, cfg_i)
    return reason, total, _SDK_FAMILY


@njit(cache=True)
def _payload_kind(d, tlv_type, q_points):
    if d == _PC48:
        if tlv_type == TLV_PC_POINT_CLOUD or tlv_type == TLV_COMPRESSED_POINTS:
            return _P_COMPRESSED
        return _P_SPHERICAL if tlv_type == TLV_SPHERICAL_POINTS else _P_OTHER
    if d == _OH52:
        return _P_LEGACY if tlv_type == TLV_PC_POINT_CLOUD else _P_OTHER
    if tlv_type == TLV_DETECTED_POINTS:
        return _P_Q if q_points else _P_FLOAT
    if tlv_type == TLV_SIDE_INFO:
        return _P_SIDE
    if d != _SDK1:
        if tlv_type == TLV_COMPRESSED_POINTS:
            return _P_COMPRESSED
        if tlv_type == TLV_EXT_POINTS:
            return _P_EXT
        if tlv_type == TLV_SPHERICAL_POINTS:
            return _P_SPHERICAL
    return _P_OTHER


@njit(cache=True)
def _point_count(buf, p0, plen, kind):
    """Points in a point-cloud payload of ``plen`` bytes, or -1 when it is malformed."""
    if kind == _P_FLOAT:
        return plen // FLOAT_POINT_BYTES if plen % FLOAT_POINT_BYTES == 0 else -1
    if kind == _P_Q:
        if plen < Q_DESCRIPTOR_BYTES:
            return -1
        n = _u16(buf, p0)
        if plen != Q_DESCRIPTOR_BYTES + Q_POINT_BYTES * n or _u16(buf, p0 + 2) > _MAX_Q_FORMAT:
            return -1
        return n
    if kind == _P_COMPRESSED:
        body = plen - COMPRESSED_UNITS_BYTES
        if body < 0 or body % COMPRESSED_POINT_BYTES != 0:
            return -1
        return body // COMPRESSED_POINT_BYTES
    if kind == _P_EXT:
        body = plen - EXT_UNITS_BYTES
        if body < 0 or body % EXT_POINT_BYTES != 0:
            return -1
        n = body // EXT_POINT_BYTES
        if _u16(buf, p0 + 16) + _u16(buf, p0 + 18) != n:
            return -1
        return n
    if kind == _P_SPHERICAL:
        return plen // SPHERICAL_POINT_BYTES if plen % SPHERICAL_POINT_BYTES == 0 else -1
    if plen % LEGACY_POLAR_POINT_BYTES != 0:
        return -1
    return plen // LEGACY_POLAR_POINT_BYTES


@njit(cache=True)
def _spherical_to_xyz(points, i, r, az, el):
    """x = r sin(az) cos(el), y = r cos(az) cos(el), z = r sin(el) (TI radar frame)."""
    ce = math.cos(el)
    points[i, 0] = r * math.sin(az) * ce
    points[i, 1] = r * math.cos(az) * ce
    points[i, 2] = r * math.sin(el)


@njit(cache=True)
def _decode_points(buf, p0, kind, stored, vres_mps, points, snr, noise):
    """Decode the first ``stored`` points of a point-cloud payload into the slot."""
    if kind == _P_FLOAT:
        raw = buf[p0:p0 + FLOAT_POINT_BYTES * stored].view(np.float32)
        for i in range(stored):
            for c in range(4):
                points[i, c] = raw[4 * i + c]
    elif kind == _P_Q:
        scale = 1.0 / (1 << _u16(buf, p0 + 2))
        for i in range(stored):
            q = p0 + Q_DESCRIPTOR_BYTES + Q_POINT_BYTES * i
            points[i, 0] = _i16(buf, q + 6) * scale
            points[i, 1] = _i16(buf, q + 8) * scale
            points[i, 2] = _i16(buf, q + 10) * scale
            points[i, 3] = _i16(buf, q + 2) * vres_mps
    elif kind == _P_COMPRESSED:
        u_el = _f32(buf, p0)
        u_az = _f32(buf, p0 + 4)
        u_dop = _f32(buf, p0 + 8)
        u_rng = _f32(buf, p0 + 12)
        u_snr = _f32(buf, p0 + 16)
        for i in range(stored):
            q = p0 + COMPRESSED_UNITS_BYTES + COMPRESSED_POINT_BYTES * i
            _spherical_to_xyz(points, i, _u16(buf, q + 4) * u_rng, _i8(buf, q + 1) * u_az,
                              _i8(buf, q) * u_el)
            points[i, 3] = _i16(buf, q + 2) * u_dop
            snr[i] = _u16(buf, q + 6) * u_snr
            noise[i] = np.nan
    elif kind == _P_EXT:
        u_xyz = _f32(buf, p0)
        u_dop = _f32(buf, p0 + 4)
        u_snr = _f32(buf, p0 + 8)
        u_noise = _f32(buf, p0 + 12)
        for i in range(stored):
            q = p0 + EXT_UNITS_BYTES + EXT_POINT_BYTES * i
            points[i, 0] = _i16(buf, q) * u_xyz
            points[i, 1] = _i16(buf, q + 2) * u_xyz
            points[i, 2] = _i16(buf, q + 4) * u_xyz
            points[i, 3] = _i16(buf, q + 6) * u_dop
            snr[i] = np.float64(buf[q + 8]) * u_snr
            noise[i] = np.float64(buf[q + 9]) * u_noise
    elif kind == _P_SPHERICAL:
        for i in range(stored):
            q = p0 + SPHERICAL_POINT_BYTES * i
            _spherical_to_xyz(points, i, _f32(buf, q), _f32(buf, q + 4), _f32(buf, q + 8))
            points[i, 3] = _f32(buf, q + 12)
    else:
        for i in range(stored):
            q = p0 + LEGACY_POLAR_POINT_BYTES * i
            _spherical_to_xyz(points, i, _f32(buf, q), _f32(buf, q + 4), _f32(buf, q + 8))
            points[i, 3] = _f32(buf, q + 12)
            snr[i] = _f32(buf, q + 16)
            noise[i] = np.nan


@njit(cache=True)
def _check_points(points, snr, stored, has_snr, cfg_f, hdr):
    """Rule 5: a drop reason (_R_NONFINITE, _R_LIMITS) or _R_OK; counts into ``hdr``.

    The values are checked as stored (float32), so that what passes is what the
    pipeline gets.
    """
    nonfinite = 0
    outside = 0
    r2_max = cfg_f[_CFG_MAX_RANGE2_M2]
    v_max = cfg_f[_CFG_MAX_SPEED_MPS]
    for i in range(stored):
        x = np.float64(points[i, 0])
        y = np.float64(points[i, 1])
        z = np.float64(points[i, 2])
        v = np.float64(points[i, 3])
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z) and np.isfinite(v)
                and (not has_snr or np.isfinite(np.float64(snr[i])))):
            nonfinite += 1
        elif x * x + y * y + z * z > r2_max or abs(v) > v_max:
            outside += 1
    hdr[_H_NONFINITE] = nonfinite
    hdr[_H_OUT_OF_LIMITS] = outside
    if nonfinite:
        return _R_NONFINITE
    if outside:
        return _R_LIMITS
    return _R_OK


@njit(cache=True)
def _walk(buf, s, total, d, decode, vres_mps, cfg_f, hdr, points, snr, noise, tlvs):
    """Walk the TLV chain of a complete frame in dialect ``d`` (rules 4 and 5).

    Returns (reason, chain end, points in its point-cloud TLV or -1 without one, TLVs
    walked before a failure). With ``decode`` the points land in the slot, are checked
    (rule 5) and ``hdr`` gets the point fields; without it the chain is only checked
    (used to choose among SDK header sizes).
    """
    pc = d == _PC48 or d == _OH52
    stop = s + total
    ntlv = _num_tlvs(buf, s, d)
    num_obj = _ABSENT if pc else _u32(buf, s + 28)
    major = (_u32(buf, s + 8) >> 24) & 0xFF
    q_points = d == _SDK1 or (not pc and (major == 1 or major == 2))
    pos = s + _HDR_LEN[d]
    point_kind = _P_OTHER
    point_type = -1
    n_raw = 0
    pt_pos = -1
    side_pos = -1
    side_n = 0
    for i in range(ntlv):
        if pos + TLV_HEADER_BYTES > stop:
            return _R_TLV_OVERRUN, pos, -1, i
        tlv_type = _u32(buf, pos)
        length = _u32(buf, pos + 4)
        if tlv_type == 0:      # TI numbers TLV types from 1: the walk has left the chain
            return _R_TLV_OVERRUN, pos, -1, i
        if pc:
            if length < TLV_HEADER_BYTES:
                return _R_TLV_OVERRUN, pos, -1, i
            length -= TLV_HEADER_BYTES
        p0 = pos + TLV_HEADER_BYTES
        if length > stop - p0:
            return _R_TLV_OVERRUN, pos, -1, i
        kind = _payload_kind(d, tlv_type, q_points)
        if kind == _P_SIDE:
            if side_pos >= 0 or length % SIDE_INFO_BYTES != 0:
                return _R_BAD_PAYLOAD, pos, -1, i
            side_pos = p0
            side_n = length // SIDE_INFO_BYTES
        elif kind != _P_OTHER:
            n = _point_count(buf, p0, length, kind)
            if point_kind != _P_OTHER or n < 0:
                return _R_BAD_PAYLOAD, pos, -1, i
            point_kind = kind
            point_type = tlv_type
            n_raw = n
            pt_pos = p0
        tlvs[i, 0] = tlv_type
        tlvs[i, 1] = kind
        pos = p0 + length
    pad = stop - pos
    if (pc and pad != 0) or pad >= SEGMENT_BYTES:
        return _R_PADDING, pos, -1, ntlv
    if (point_kind == _P_FLOAT or point_kind == _P_Q) and n_raw != num_obj:
        return _R_BAD_PAYLOAD, pos, -1, ntlv
    if side_pos >= 0:
        if point_kind != _P_OTHER and point_kind != _P_FLOAT and point_kind != _P_Q:
            return _R_BAD_PAYLOAD, pos, -1, ntlv   # side info belongs to type 1 only
        if side_n != (n_raw if point_kind != _P_OTHER else num_obj):
            return _R_BAD_PAYLOAD, pos, -1, ntlv
    n_cloud = n_raw if point_kind != _P_OTHER else -1
    if not decode:
        return _R_OK, pos, n_cloud, ntlv
    stored = min(n_raw, points.shape[0])
    if point_kind != _P_OTHER:
        _decode_points(buf, pt_pos, point_kind, stored, vres_mps, points, snr, noise)
    if side_pos >= 0:
        for i in range(stored):
            snr[i] = _i16(buf, side_pos + SIDE_INFO_BYTES * i) * SIDE_INFO_DB_PER_LSB
            noise[i] = _i16(buf, side_pos + SIDE_INFO_BYTES * i + 2) * SIDE_INFO_DB_PER_LSB
    has_side = (side_pos >= 0 or point_kind == _P_COMPRESSED or point_kind == _P_LEGACY
                or point_kind == _P_EXT)
    reason = _check_points(points, snr, stored, has_side, cfg_f, hdr)
    if reason != _R_OK:
        return reason, pos, n_cloud, ntlv
    hdr[_H_N_POINTS] = stored
    hdr[_H_OVERFLOW] = n_raw - stored
    hdr[_H_HAS_SIDE] = 1 if has_side else 0
    hdr[_H_NUM_TLVS] = ntlv
    hdr[_H_POINT_TLV] = point_type
    return _R_OK, pos, n_cloud, ntlv


@njit(cache=True)
def _fill_header(buf, s, d, total, base, hdr):
    """Copy the header fields of dialect ``d`` (``_ABSENT`` where it has none)."""
    hdr[_H_DIALECT] = d
    hdr[_H_VERSION] = _u32(buf, s + 8)
    hdr[_H_TOTAL] = total
    hdr[_H_OFFSET] = base + s
    hdr[_H_NUM_STATIC] = _ABSENT
    if d == _PC48:
        hdr[_H_PLATFORM] = _u32(buf, s + 16)
        hdr[_H_FRAME] = _u32(buf, s + 20)
        hdr[_H_SUBFRAME] = _u32(buf, s + 24)
        hdr[_H_TIME] = _ABSENT
        hdr[_H_NUM_OBJ] = _ABSENT
    elif d == _OH52:
        hdr[_H_PLATFORM] = _u32(buf, s + 12)
        hdr[_H_TIME] = _u32(buf, s + 16)
        hdr[_H_FRAME] = _u32(buf, s + 24)
        hdr[_H_SUBFRAME] = _u32(buf, s + 28)
        hdr[_H_NUM_OBJ] = _ABSENT
    else:
        hdr[_H_PLATFORM] = _u32(buf, s + 16)
        hdr[_H_FRAME] = _u32(buf, s + 20)
        hdr[_H_TIME] = _u32(buf, s + 24)
        hdr[_H_NUM_OBJ] = _u32(buf, s + 28)
        hdr[_H_SUBFRAME] = _ABSENT if d == _SDK1 else _u32(buf, s + 36)
        if d == _AREA44:
            hdr[_H_NUM_STATIC] = _u32(buf, s + 40)


@njit(cache=True)
def _count_tlvs(tlvs, ntlv, table, ctr):
    """Per-type counts of the accepted frame's TLVs: table rows are (type, seen, skipped)."""
    for i in range(ntlv):
        tlv_type = tlvs[i, 0]
        row = -1
        for r in range(table.shape[0]):
            if table[r, 0] == tlv_type or table[r, 0] == -1:
                row = r
                break
        if row < 0:
            ctr[_C_TLV_UNTRACKED] += 1
            continue
        table[row, 0] = tlv_type
        table[row, 1] += 1
        if tlvs[i, 1] == _P_OTHER:
            table[row, 2] += 1


@njit(cache=True)
def _advance(st, ctr, new_start):
    """Move the read index; bytes passed over and not yet counted become skipped."""
    lo = max(st[_S_START], st[_S_COUNTED])
    if new_start > lo:
        ctr[_C_BYTES_SKIPPED] += new_start - lo
    st[_S_START] = new_start
    st[_S_SCAN] = new_start
    st[_S_COUNTED] = max(st[_S_COUNTED], new_start)


@njit(cache=True)
def _drop(st, ctr, reason, resume):
    """Drop the current candidate for ``reason`` and resume the search at ``resume``
    (a candidate the detected dialect rejected is dropped for that dialect's reason)."""
    if st[_S_PROBE] != 0:
        reason = st[_S_LOCK_FAIL] - 1
        st[_S_PROBE] = 0
    ctr[_C_DROPPED + reason] += 1
    st[_S_CAND] = 0
    st[_S_EXCL] = 0
    st[_S_HELD] = 0
    _advance(st, ctr, resume)


@njit(cache=True)
def _bit_count(mask):
    n = 0
    while mask:
        n += mask & 1
        mask >>= 1
    return n


@njit(cache=True)
def _choose_sdk_header(buf, s, total, vres_mps, cfg_f, hdr, points, snr, noise, tlvs, last):
    """Auto mode, rule 6: (dialect, reason, provisional) of the SDK header size that
    explains the frame.

    A size explains the frame when its TLV chain is consistent; among several, the ones
    whose point-cloud TLV carries the header's numDetectedObj (> 0) points, then the
    dialect ``last`` of the previous accepted frame. A frame that several sizes explain
    with no points in any of their readings (one without TLVs fits them all; a small
    sub-frame number reads as a TLV type) is taken as the first of them in the order
    40, 44, 36 bytes, provisionally: it carries no values either way, only its header
    fields beyond byte 36 depend on the choice. Without a winner the dialect is -1 and the reason says why: ambiguous,
    or the failure of the size whose chain got furthest (ties: 40, 44, 36 bytes).
    """
    num_obj = _u32(buf, s + 28)
    consistent = 0
    valued = 0
    strong = 0
    far_tlvs = -1
    far_reason = _R_TLV_OVERRUN
    for d in (_SDK3, _AREA44, _SDK1):
        reason, _, n_cloud, walked = _walk(buf, s, total, d, False, vres_mps, cfg_f, hdr,
                                           points, snr, noise, tlvs)
        if reason == _R_OK:
            consistent |= 1 << d
            if n_cloud > 0:
                valued |= 1 << d
            if num_obj > 0 and n_cloud == num_obj:
                strong |= 1 << d
        elif walked > far_tlvs:
            far_tlvs = walked
            far_reason = reason
    pool = strong if strong else consistent
    if pool == 0:
        return -1, far_reason, False
    if _bit_count(pool) == 1:
        for d in (_SDK3, _AREA44, _SDK1):
            if pool & (1 << d):
                return d, _R_OK, False
    if last >= 0 and last <= _AREA44 and pool & (1 << last):
        return last, _R_OK, False
    if pool & valued == 0:
        for d in (_SDK3, _AREA44, _SDK1):
            if pool & (1 << d):
                return d, _R_OK, True
    return -1, _R_AMBIGUOUS, False


@njit(cache=True)
def _load(buf, st, ctr, src):
    """Copy what fits of ``src[st[_S_SRC]:]`` into the buffer, compacting it first.

    Compaction moves the pending bytes (fewer than max_frame_bytes, the buffer holds
    twice that) to the front, so it happens at most once per max_frame_bytes of input.
    """
    start = st[_S_START]
    end = st[_S_END]
    want = src.shape[0] - st[_S_SRC]
    if buf.shape[0] - end < want and start > 0:
        for i in range(end - start):  # forward copy: the destination is below the source
            buf[i] = buf[start + i]
        for i in (_S_START, _S_END, _S_SCAN, _S_INNER, _S_COUNTED):
            st[i] = max(st[i] - start, 0)
        st[_S_BASE] += start
        end = st[_S_END]
    k = min(buf.shape[0] - end, want)
    lo = st[_S_SRC]
    for i in range(k):   # a loop: a slice copy costs ~4 s of compile time per process
        buf[end + i] = src[lo + i]
    st[_S_END] = end + k
    st[_S_SRC] = lo + k
    ctr[_C_BYTES_IN] += k


@njit(cache=True)
def _step(buf, st, cfg_i, cfg_f, vres_mps, hdr, points, snr, noise, ctr, tlvs, table, src,
          eof):
    """Parse on from where the last call stopped, loading ``src`` as room allows.

    Returns ``_EV_FRAME`` with the frame in (hdr, points, snr, noise), or
    ``_EV_NEED_DATA`` once ``src`` is used up. Drops are counted in ``ctr``. ``eof``:
    no byte will follow (``flush``), so a held frame (rule 3) is decided now.
    """
    while True:
        if _parse(buf, st, cfg_i, cfg_f, vres_mps, hdr, points, snr, noise, ctr, tlvs,
                  table, eof) == _EV_FRAME:
            return _EV_FRAME
        if st[_S_SRC] >= src.shape[0]:
            return _EV_NEED_DATA
        _load(buf, st, ctr, src)


@njit(cache=True)
def _parse(buf, st, cfg_i, cfg_f, vres_mps, hdr, points, snr, noise, ctr, tlvs, table, eof):
    """Advance over ``buf[start:end]`` until a frame is ready or the bytes run out."""
    while True:
        start = st[_S_START]
        end = st[_S_END]
        # the dialect this candidate is judged in: the configured one, else the one
        # detected (auto mode locks on its first frame, rule 6), else any (_AUTO)
        eff = cfg_i[_CFG_DIALECT]
        if eff < 0 and st[_S_LOCK] >= 0 and st[_S_PROBE] == 0:
            eff = st[_S_LOCK]
        auto = eff < 0
        locked = cfg_i[_CFG_DIALECT] < 0 and eff >= 0
        if st[_S_CAND] == 0:
            p = _find_magic(buf, max(st[_S_SCAN], start), end)
            if p < 0:
                _advance(st, ctr, max(start, end - (_MAGIC_LEN - 1)))
                return _EV_NEED_DATA
            _advance(st, ctr, p)
            ctr[_C_MAGIC] += 1
            st[_S_CAND] = 1
            st[_S_TOTAL] = 0
            st[_S_EXCL] = 0
            st[_S_INNER] = p + _MAGIC_LEN
            start = p
        if st[_S_TOTAL] == 0:
            reason, total, hyp = _judge_header(buf, start, end, st, cfg_i, eff)
            if reason == _R_NEED:
                # a magic word inside a header that never completes still ends this one
                q = _find_magic(buf, st[_S_INNER], end)
                if q >= 0:
                    _drop(st, ctr, _R_TRUNCATED, q)
                    continue
                st[_S_INNER] = max(st[_S_INNER], end - (_MAGIC_LEN - 1))
                return _EV_NEED_DATA
            if reason != _R_OK:
                if st[_S_EXCL] != 0:  # the checksum dialect's own failure says more
                    reason = st[_S_EXCL] - 1
                if locked:
                    _probe(st, reason)
                    continue
                _drop(st, ctr, reason, start + _MAGIC_LEN)
                continue
            st[_S_TOTAL] = total
            st[_S_HYP] = hyp
        total = st[_S_TOTAL]
        stop = start + total
        # rule 3: a magic word beginning before `stop` (it may end up to 7 bytes after it)
        hi = min(end, stop + _MAGIC_LEN - 1)
        q = _find_magic(buf, st[_S_INNER], hi)
        if q >= 0:
            _drop(st, ctr, _R_TRUNCATED, q)
            continue
        st[_S_INNER] = max(st[_S_INNER], hi - (_MAGIC_LEN - 1))
        if end < stop:
            return _EV_NEED_DATA
        if (not eof and end < stop + _MAGIC_LEN - 1
                and _magic_may_begin(buf, st[_S_INNER], end, stop)):
            if st[_S_HELD] == 0:
                st[_S_HELD] = 1
                st[_S_HOLDS] += 1
            return _EV_NEED_DATA  # held: the next bytes tell
        reason = _boundary(buf, start, stop, end, st[_S_HYP], cfg_i)
        if reason != _R_OK:
            _drop(st, ctr, reason, start + _MAGIC_LEN)
            continue
        d = st[_S_HYP]
        decided = False
        provisional = False
        if d == _SDK_FAMILY:
            last = st[_S_LAST]
            if _u32(buf, start + 28) > 0 and last >= 0 and last <= _AREA44:
                # the common case, exactly as rule 6 decides it: when the previous
                # frame's header size explains this one with its numDetectedObj points,
                # that size wins whatever the others say (decoded at once)
                reason, _, n_cloud, _ = _walk(buf, start, total, last, True, vres_mps, cfg_f,
                                              hdr, points, snr, noise, tlvs)
                decided = n_cloud == _u32(buf, start + 28) and (
                    reason == _R_OK or reason == _R_NONFINITE or reason == _R_LIMITS)
                d = last
            if not decided:
                d, reason, provisional = _choose_sdk_header(buf, start, total, vres_mps,
                                                            cfg_f, hdr, points, snr, noise,
                                                            tlvs, last)
                if d < 0:
                    if st[_S_EXCL] != 0:
                        reason = st[_S_EXCL] - 1
                    _drop(st, ctr, reason, start + _MAGIC_LEN)
                    continue
        if not decided:
            reason, _, _, _ = _walk(buf, start, total, d, True, vres_mps, cfg_f, hdr, points,
                                    snr, noise, tlvs)
        if reason != _R_OK:
            if st[_S_PROBE] == 0:    # (a probe's reading in another dialect counts nothing)
                ctr[_C_NONFINITE] += hdr[_H_NONFINITE] if reason == _R_NONFINITE else 0
                ctr[_C_LIMITS] += hdr[_H_OUT_OF_LIMITS] if reason == _R_LIMITS else 0
            if d == _PC48 or d == _OH52:
                st[_S_HINT] = d
                if auto and st[_S_EXCL] == 0:
                    # a 16-bit checksum can pass by chance: try the SDK headers too
                    st[_S_EXCL] = reason + 1
                    st[_S_TOTAL] = 0
                    continue
            if st[_S_EXCL] != 0:
                reason = st[_S_EXCL] - 1
            if locked and reason != _R_NONFINITE and reason != _R_LIMITS:
                _probe(st, reason)       # (a value failure is damage, not another radar)
                continue
            _drop(st, ctr, reason, start + _MAGIC_LEN)
            continue
        if st[_S_PROBE] != 0:
            # the detected dialect rejected it, another explains it: the radar changed
            # only once _RELOCK_FRAMES in a row say so; until then it is dropped
            if d != st[_S_RIVAL]:
                st[_S_RIVAL] = d
                st[_S_RIVALS] = 0
            st[_S_RIVALS] += 1
            if st[_S_RIVALS] < _RELOCK_FRAMES:
                _drop(st, ctr, st[_S_LOCK_FAIL] - 1, start + _MAGIC_LEN)
                continue
            st[_S_PROBE] = 0
            st[_S_LOCK] = d
        elif cfg_i[_CFG_DIALECT] < 0 and not provisional:
            st[_S_LOCK] = d
        st[_S_RIVALS] = 0
        if not provisional:
            st[_S_LAST] = d
        hdr[_H_HELD] = st[_S_HELD]
        st[_S_HELD] = 0
        _fill_header(buf, start, d, total, st[_S_BASE], hdr)
        _count_tlvs(tlvs, hdr[_H_NUM_TLVS], table, ctr)
        ctr[_C_FRAMES] += 1
        ctr[_C_BY_DIALECT + d] += 1
        if hdr[_H_POINT_TLV] < 0:
            ctr[_C_NO_POINT_TLV] += 1
        ctr[_C_BYTES_FRAMED] += stop - max(start, st[_S_COUNTED])
        ctr[_C_OVERFLOW] += hdr[_H_OVERFLOW]
        # no magic word begins before `stop` (rule 3), so the search resumes there
        st[_S_COUNTED] = stop
        st[_S_START] = stop
        st[_S_SCAN] = stop
        st[_S_CAND] = 0
        st[_S_EXCL] = 0
        return _EV_FRAME


@njit(cache=True)
def _probe(st, reason):
    """Auto mode: the detected dialect rejected the candidate for ``reason``; judge it
    again in any dialect (rule 6) before it is dropped for that reason."""
    st[_S_PROBE] = 1
    st[_S_LOCK_FAIL] = reason + 1
    st[_S_TOTAL] = 0
    st[_S_EXCL] = 0


@njit(cache=True)
def _flush(st, ctr):
    """End of stream: a pending candidate is dropped as truncated_at_eof."""
    if st[_S_CAND] != 0:
        ctr[_C_DROPPED + _R_EOF] += 1
        st[_S_CAND] = 0
        st[_S_EXCL] = 0
        st[_S_HELD] = 0
        st[_S_PROBE] = 0
    _advance(st, ctr, st[_S_END])


# ------------------------------------------------------------------------ Python API
class Frame:
    """One radar frame in preallocated arrays (see docs/architecture.md "Frame").

    ``points`` is float32 (max_points, 4): x_m, y_m, z_m, v_mps in the radar frame
    (x across, y along boresight, z up; v radial, positive when the range grows);
    rows ``[:n_points]`` are valid. ``snr_db``/``noise_db`` (max_points,) are valid when
    ``has_side_info`` (``noise_db`` is NaN for the compressed forms, which carry none).
    Header fields a dialect does not have read -1. A frame yielded by
    :meth:`StreamParser.feed` is a slot of the parser's ring: it stays valid until
    ``slots`` newer frames are yielded; :meth:`copy` detaches one.
    """

    __slots__ = ("_h", "arrival_ns", "noise_db", "points", "snr_db")

    def __init__(self, max_points: int) -> None:
        self.points = np.zeros((max_points, 4), dtype=np.float32)
        self.snr_db = np.zeros(max_points, dtype=np.float32)
        self.noise_db = np.zeros(max_points, dtype=np.float32)
        self._h = np.full(_N_HEADER, _ABSENT, dtype=np.int64)
        self.arrival_ns = 0

    @property
    def dialect(self) -> str:
        return DIALECTS[int(self._h[_H_DIALECT])]

    @property
    def version(self) -> int:
        return int(self._h[_H_VERSION])

    @property
    def platform(self) -> int:
        return int(self._h[_H_PLATFORM])

    @property
    def frame_number(self) -> int:
        return int(self._h[_H_FRAME])

    @property
    def subframe_number(self) -> int:
        return int(self._h[_H_SUBFRAME])

    @property
    def time_cpu_cycles(self) -> int:
        """timeCpuCycles (SDK dialects) or the 52-byte header's timestamp."""
        return int(self._h[_H_TIME])

    @property
    def num_detected_obj(self) -> int:
        return int(self._h[_H_NUM_OBJ])

    @property
    def num_tlvs(self) -> int:
        return int(self._h[_H_NUM_TLVS])

    @property
    def total_packet_len(self) -> int:
        return int(self._h[_H_TOTAL])

    @property
    def num_static_obj(self) -> int:
        return int(self._h[_H_NUM_STATIC])

    @property
    def n_points(self) -> int:
        return int(self._h[_H_N_POINTS])

    @property
    def points_overflow(self) -> int:
        """Points the frame carried beyond ``max_points`` (dropped, counted)."""
        return int(self._h[_H_OVERFLOW])

    @property
    def has_side_info(self) -> bool:
        return bool(self._h[_H_HAS_SIDE])

    @property
    def point_tlv_type(self) -> int:
        """Type of the TLV the points came from (1, 6, 301, 1000, 1020), -1 for none."""
        return int(self._h[_H_POINT_TLV])

    @property
    def stream_offset(self) -> int:
        """Byte offset of the frame's magic word in the stream fed so far."""
        return int(self._h[_H_OFFSET])

    def header(self) -> dict[str, Any]:
        """The header fields and the frame's bookkeeping as a plain dict."""
        return {name: getattr(self, name) for name in (
            "dialect", "version", "platform", "frame_number", "subframe_number",
            "time_cpu_cycles", "num_detected_obj", "num_tlvs", "total_packet_len",
            "num_static_obj", "n_points", "points_overflow", "has_side_info",
            "point_tlv_type", "stream_offset", "arrival_ns")}

    def copy(self) -> Frame:
        """A detached copy that later frames do not overwrite."""
        other = Frame(self.points.shape[0])
        other.points[:] = self.points
        other.snr_db[:] = self.snr_db
        other.noise_db[:] = self.noise_db
        other._h[:] = self._h
        other.arrival_ns = self.arrival_ns
        return other

    def __repr__(self) -> str:
        return (f"Frame({self.dialect}, frame_number={self.frame_number}, "
                f"n_points={self.n_points}, offset={self.stream_offset})")


@dataclass(frozen=True)
class ParserCounters:
    """What the parser saw. ``bytes_in == bytes_framed + bytes_skipped + bytes_pending``."""

    bytes_in: int
    bytes_framed: int          # bytes of yielded frames (magic word to totalPacketLen)
    bytes_skipped: int         # every other byte: noise between frames, dropped frames
    bytes_pending: int         # held for a frame still arriving
    magic_words: int           # frame candidates examined
    frames: int                # frames yielded
    dropped: dict[str, int]    # candidates rejected, by reason (DROP_REASONS)
    checksum_failures: int     # 48/52-byte headers whose checksum failed
    tlvs_seen: dict[int, int]  # TLVs of yielded frames, by type
    tlvs_skipped: dict[int, int]  # of those, the ones skipped by length (not decoded)
    tlvs_untracked: int        # TLVs of types beyond the per-type table
    points_overflow: int       # points beyond max_points
    points_nonfinite: int      # points with a NaN or infinite value (their frames dropped)
    points_out_of_limits: int  # points beyond the range/speed limits (their frames dropped)
    frames_without_points: int  # yielded frames that carried no point-cloud TLV
    frames_by_dialect: dict[str, int]  # yielded frames per header dialect
    dialect: str | None        # configured, or the dialect of most frames; None while unknown
    dialect_hint: str | None   # auto mode: dialect of a rejected frame's valid checksum

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


def point_tlv_warning(counters: ParserCounters) -> str | None:
    """A warning when a stream's frames carry no point cloud at all, else None.

    Said once ``_NO_POINTS_WARN_FRAMES`` frames have arrived without a point TLV and not
    one with it: the radar runs, but nothing reaches the pipeline.
    """
    c = counters
    if c.frames < _NO_POINTS_WARN_FRAMES or c.frames_without_points < c.frames:
        return None
    seen = ", ".join(str(t) for t in sorted(c.tlvs_seen)) or "none"
    known = ", ".join(map(str, POINT_TLV_TYPES))
    return (f"no point cloud in {c.frames:,} frames (TLV types seen: {seen}): the radar "
            "sends no detected points (guiMonitor detectedObjects 0?) or uses a point "
            f"format this parser does not decode (it decodes TLV {known})")


class StreamParser:
    """Streaming parser of the TI data port (rules in the module docstring).

    ``feed(data)`` is a generator: iterate it to the end. It yields each frame whose
    last byte is in ``data``, stamped with ``arrival_ns``. ``flush()`` at the end of a
    stream returns a frame held by rule 3 and reports a frame still arriving as dropped
    (``truncated_at_eof``).
    """

    def __init__(self, dialect: str = "auto", *,
                 max_points: int = RadarConfig.max_points,
                 max_frame_bytes: int = RadarConfig.max_frame_bytes,
                 max_tlvs: int = RadarConfig.max_tlvs,
                 sdk1_velocity_resolution_mps: float = RadarConfig.sdk1_velocity_resolution_mps,
                 slots: int = RadarConfig.frame_slots,
                 max_point_range_m: float = RadarConfig.max_point_range_m,
                 max_point_speed_mps: float = RadarConfig.max_point_speed_mps) -> None:
        if dialect != "auto" and dialect not in DIALECTS:
            raise ValueError(f"dialect {dialect!r} is not one of auto, {', '.join(DIALECTS)}")
        for name, value, low in (("max_points", max_points, 1), ("slots", slots, 1),
                                 ("max_tlvs", max_tlvs, 1),
                                 ("max_frame_bytes", max_frame_bytes, _HDR_LEN[_OH52])):
            if value < low:
                raise ValueError(f"{name} must be at least {low}, got {value}")
        for name, fvalue in (("sdk1_velocity_resolution_mps", sdk1_velocity_resolution_mps),
                             ("max_point_range_m", max_point_range_m),
                             ("max_point_speed_mps", max_point_speed_mps)):
            if not (fvalue > 0 and math.isfinite(fvalue)):
                raise ValueError(f"{name} must be positive and finite, got {fvalue}")
        self._configured = dialect
        self._buf = np.zeros(2 * max_frame_bytes, dtype=np.uint8)
        self._st = np.zeros(_N_STATE, dtype=np.int64)
        self._st[_S_LAST] = -1
        self._st[_S_HINT] = -1
        self._st[_S_LOCK] = -1
        self._st[_S_RIVAL] = -1
        self._ctr = np.zeros(_N_COUNTERS, dtype=np.int64)
        self._cfg_i = np.array([_AUTO if dialect == "auto" else DIALECTS.index(dialect),
                                max_frame_bytes, max_tlvs], dtype=np.int64)
        self._cfg_f = np.array([float(max_point_range_m) ** 2, float(max_point_speed_mps)])
        self._vres_mps = float(sdk1_velocity_resolution_mps)
        self._tlvs = np.zeros((max_tlvs, 2), dtype=np.int64)
        self._table = np.zeros((_TLV_TABLE_SIZE, 3), dtype=np.int64)
        self._table[:, 0] = -1
        self._ring = [Frame(max_points) for _ in range(slots)]
        self._next = 0
        self._scratch = Frame(max_points)
        self._empty = np.zeros(0, dtype=np.uint8)
        self._empty.flags.writeable = False  # the same kernel signature as feed()'s input
        self._active: Iterator[Frame] | None = None
        self._active_started = False
        # arrival_ns of the feed that brought the last byte of a frame held by rule 3
        # (the feed in which the kernel's hold count last moved)
        self._held_ns = 0
        self._holds_seen = 0
        self._last_ns = 0
        self._last_frame: Frame | None = None  # frame_bytes() serves this one

    @classmethod
    def from_config(cls, radar: RadarConfig) -> StreamParser:
        return cls(radar.dialect, max_points=radar.max_points,
                   max_frame_bytes=radar.max_frame_bytes, max_tlvs=radar.max_tlvs,
                   sdk1_velocity_resolution_mps=radar.sdk1_velocity_resolution_mps,
                   slots=radar.frame_slots, max_point_range_m=radar.max_point_range_m,
                   max_point_speed_mps=radar.max_point_speed_mps)

    # ------------------------------------------------------------------ feeding
    def feed(self, data: bytes | bytearray | memoryview | np.ndarray,
             arrival_ns: int | None = None) -> Iterator[Frame]:
        """Parse ``data``; yield every frame completed by it (``arrival_ns``: its time).

        ``arrival_ns`` defaults to ``time.monotonic_ns()`` now; replay passes recorded
        times. A frame held by rule 3 and released by this feed is stamped with the time
        of the feed that brought its last byte. ``data`` is any bytes-like object (not
        resized while the generator runs). Leaving the generator early (``break``) is
        allowed: the rest of ``data`` is parsed at the next call and its frames are
        counted as ``not_consumed``.
        """
        self._settle_previous()
        stamp = time.monotonic_ns() if arrival_ns is None else int(arrival_ns)
        src = np.frombuffer(data, dtype=np.uint8)
        src.flags.writeable = False  # one kernel signature whatever the caller passes
        gen = self._feed(src, stamp)
        self._active = gen
        self._active_started = False
        return gen

    def flush(self) -> list[Frame]:
        """End of stream: return a frame held by rule 3 (now accepted: no magic word
        followed it), and count a frame still arriving as dropped (truncated_at_eof)."""
        self._settle_previous()
        self._st[_S_SRC] = 0
        out = []
        while self._step(self._ring[self._next], self._empty, eof=1):
            out.append(self._emit(self._last_ns))
        _flush(self._st, self._ctr)
        return out

    def frame_bytes(self, frame: Frame) -> bytes | None:
        """The raw bytes (magic word to totalPacketLen) of the frame just yielded.

        Valid inside the loop body that received ``frame`` from :meth:`feed` (or right
        after :meth:`flush` returned it); None once the parser has moved on. ``inspect``
        reads the TLVs the kernel skips (stats, temperature) from these bytes.
        """
        if frame is not self._last_frame:
            return None
        i = frame.stream_offset - int(self._st[_S_BASE])
        if i < 0 or i + frame.total_packet_len > int(self._st[_S_END]):
            return None
        return self._buf[i:i + frame.total_packet_len].tobytes()

    def warm_up(self) -> None:
        """Compile (or load from cache) the kernel on a sample of every dialect."""
        sample = np.array([[0.5, 2.0, 0.1, -1.0], [0.1, 3.0, -0.2, 0.5]])
        for dialect in DIALECTS:
            probe = StreamParser(dialect, max_points=1, slots=1)
            for _ in probe.feed(encode_frame(dialect, 1, sample, snr_db=(10.0, 11.0)), 0):
                pass
            probe.flush()
        probe = StreamParser(max_points=1, slots=1)
        for _ in probe.feed(encode_frame("sdk3", 1, sample, point_tlv="ext"), 0):
            pass
        probe.flush()

    def _settle_previous(self) -> None:
        self._last_frame = None
        gen = self._active
        if gen is None:
            return
        self._active = None
        if not self._active_started:
            raise RuntimeError("the previous StreamParser.feed() generator was never "
                               "iterated, so its bytes were not parsed; iterate feed() "
                               "to the end (for frame in parser.feed(data): ...)")
        gen.close()  # type: ignore[attr-defined]

    def _emit(self, arrival_ns: int) -> Frame:
        frame = self._ring[self._next]
        if frame._h[_H_HELD] and self._st[_S_HOLDS] == self._holds_seen:
            arrival_ns = self._held_ns  # its hold (and last byte) began in an earlier feed
        frame.arrival_ns = arrival_ns
        self._next = (self._next + 1) % len(self._ring)
        self._last_frame = frame
        return frame

    def _feed(self, src: np.ndarray, arrival_ns: int) -> Iterator[Frame]:
        self._active_started = True
        self._st[_S_SRC] = 0
        done = False
        try:
            while self._step(self._ring[self._next], src, 0):
                yield self._emit(arrival_ns)
                self._last_frame = None
            done = True
            self._last_ns = arrival_ns
            holds = int(self._st[_S_HOLDS])
            if holds != self._holds_seen:  # a hold began in this feed
                self._holds_seen = holds
                self._held_ns = arrival_ns
        finally:
            if not done:
                self._drain(src)

    def _drain(self, src: np.ndarray) -> None:
        """Parse the rest of an abandoned feed; its frames are dropped as not_consumed."""
        self._last_frame = None
        while self._step(self._scratch, src, 0):
            self._ctr[_C_FRAMES] -= 1
            self._ctr[_C_BY_DIALECT + self._scratch._h[_H_DIALECT]] -= 1
            if self._scratch._h[_H_POINT_TLV] < 0:
                self._ctr[_C_NO_POINT_TLV] -= 1
            self._ctr[_C_DROPPED + _R_NOT_CONSUMED] += 1

    def _step(self, slot: Frame, src: np.ndarray, eof: int) -> bool:
        return _step(self._buf, self._st, self._cfg_i, self._cfg_f, self._vres_mps, slot._h,
                     slot.points, slot.snr_db, slot.noise_db, self._ctr, self._tlvs,
                     self._table, src, eof) == _EV_FRAME

    # ---------------------------------------------------------------- reporting
    @property
    def counters(self) -> ParserCounters:
        c = self._ctr
        st = self._st
        table = self._table[self._table[:, 0] >= 0]
        hint = int(st[_S_HINT])
        pending = int(st[_S_END] - max(st[_S_START], st[_S_COUNTED]))
        by_dialect = {name: int(c[_C_BY_DIALECT + i]) for i, name in enumerate(DIALECTS)
                      if c[_C_BY_DIALECT + i]}
        if self._configured != "auto":
            dialect: str | None = self._configured
        else:
            dialect = max(by_dialect, key=by_dialect.__getitem__) if by_dialect else None
        return ParserCounters(
            bytes_in=int(c[_C_BYTES_IN]), bytes_framed=int(c[_C_BYTES_FRAMED]),
            bytes_skipped=int(c[_C_BYTES_SKIPPED]), bytes_pending=max(pending, 0),
            magic_words=int(c[_C_MAGIC]), frames=int(c[_C_FRAMES]),
            dropped={name: int(c[_C_DROPPED + i]) for i, name in enumerate(DROP_REASONS)
                     if c[_C_DROPPED + i]},
            checksum_failures=int(c[_C_DROPPED + _R_CHECKSUM]),
            tlvs_seen={int(t): int(n) for t, n, _ in table},
            tlvs_skipped={int(t): int(k) for t, _, k in table if k},
            tlvs_untracked=int(c[_C_TLV_UNTRACKED]),
            points_overflow=int(c[_C_OVERFLOW]), points_nonfinite=int(c[_C_NONFINITE]),
            points_out_of_limits=int(c[_C_LIMITS]),
            frames_without_points=int(c[_C_NO_POINT_TLV]), frames_by_dialect=by_dialect,
            dialect=dialect, dialect_hint=DIALECTS[hint] if hint >= 0 else None)


# ------------------------------------------------------------ reading skipped TLVs
def tlv_payloads(frame_bytes: bytes, dialect: str) -> list[tuple[int, bytes]]:
    """(type, payload) of every TLV of one accepted frame's raw bytes (Python, not hot).

    ``frame_bytes`` come from :meth:`StreamParser.frame_bytes`, so the chain is known to
    be consistent; the TLV length excludes its 8-byte header except in the 48/52-byte
    dialects.
    """
    d = DIALECTS.index(dialect)
    hlen = _HDR_LEN[d]
    if d == _PC48:
        ntlv = struct.unpack_from("<H", frame_bytes, 44)[0]
    elif d == _OH52:
        ntlv = struct.unpack_from("<H", frame_bytes, 48)[0]
    else:
        ntlv = struct.unpack_from("<I", frame_bytes, 32)[0]
    extra = TLV_HEADER_BYTES if d in (_PC48, _OH52) else 0
    out = []
    pos = hlen
    for _ in range(ntlv):
        tlv_type, length = struct.unpack_from("<2I", frame_bytes, pos)
        payload_len = length - extra
        out.append((tlv_type, frame_bytes[pos + 8:pos + 8 + payload_len]))
        pos += 8 + payload_len
    return out


#: SDK stats TLV 6 (MmwDemo_output_message_stats, SDK 1.x-3.x and the AWR294x demo)
SDK_STATS_FIELDS = ("inter_frame_processing_time_us", "transmit_output_time_us",
                    "inter_frame_processing_margin_us", "inter_chirp_processing_margin_us",
                    "active_frame_cpu_load_pct", "inter_frame_cpu_load_pct")
#: L-SDK stats TLV 306 (MmwDemo_output_message_stats of the xWRL6432 demos)
EXT_STATS_FIELDS = ("inter_frame_processing_time_us", "transmit_output_time_us",
                    "power_1v8_100uw", "power_3v3_100uw", "power_1v2_100uw",
                    "power_1v2_rf_100uw", "temp_rx_c", "temp_tx_c", "temp_pm_c", "temp_dig_c")
_POWER_NOT_MEASURED = 0xFFFF
#: rlRfTempData_t sensors after tempReportValid and time (TLV 9, SDK 3.x: 10 of them)
TEMPERATURE_SENSORS = ("rx0", "rx1", "rx2", "rx3", "tx0", "tx1", "tx2", "pm", "dig0", "dig1")


def decode_stats_tlv(tlv_type: int, payload: bytes, dialect: str) -> dict[str, Any] | None:
    """The stats (6 in the SDK dialects, 306) or temperature (9) TLV as a dict, else None.

    - type 6, SDK: six u32 (SDK_STATS_FIELDS), 24 B;
    - type 306, L-SDK: u32 processing and UART times [us], u16 power of the 1.8 V,
      3.3 V, 1.2 V and 1.2 V RF rails [100 uW] (0xFFFF, not measured, reads None), i16
      Rx, Tx, PM, digital temperatures [deg C], 24 B;
    - type 9, SDK: i32 tempReportValid (0: valid), u32 time [ms], then i16 sensor
      temperatures [deg C] (rx0-3, tx0-2, pm, dig0-1 on SDK 3.x; more on 4-TX devices).
    A payload of another size, or the type 6 point cloud of the people-counting
    dialects, gives None.
    """
    if tlv_type == TLV_SDK_STATS and dialect in ("sdk1", "sdk3", "area_scanner_44"):
        if len(payload) != 24:
            return None
        return dict(zip(SDK_STATS_FIELDS, struct.unpack("<6I", payload), strict=True))
    if tlv_type == TLV_EXT_STATS:
        if len(payload) != 24:
            return None
        values = struct.unpack("<2I4H4h", payload)
        return {name: (None if name.startswith("power") and v == _POWER_NOT_MEASURED else v)
                for name, v in zip(EXT_STATS_FIELDS, values, strict=True)}
    if tlv_type == TLV_TEMPERATURE and dialect in ("sdk1", "sdk3", "area_scanner_44"):
        if len(payload) < 8 or len(payload) % 2:
            return None
        valid, time_ms = struct.unpack_from("<iI", payload)
        sensors = struct.unpack_from(f"<{(len(payload) - 8) // 2}h", payload, 8)
        names = (TEMPERATURE_SENSORS if len(sensors) == len(TEMPERATURE_SENSORS)
                 else tuple(f"sensor{i}" for i in range(len(sensors))))
        return {"report_valid": valid == 0, "time_ms": time_ms,
                "temperatures_c": dict(zip(names, sensors, strict=True))}
    return None


# --------------------------------------------------------------------------- encoder
def _checksum(header: bytes) -> int:
    """The u16 that makes the folded sum of the header's words invert to 0."""
    acc = sum(struct.unpack(f"<{len(header) // 2}H", header))
    while acc >> 16:
        acc = (acc & 0xFFFF) + (acc >> 16)
    return ~acc & 0xFFFF


def _quantise(values: np.ndarray, unit: float, lo: int, hi: int, what: str) -> np.ndarray:
    raw = np.rint(values / unit)
    if raw.size and (raw.min() < lo or raw.max() > hi):
        raise ValueError(f"{what} out of range for unit {unit}: {values.min()}..{values.max()}")
    return raw.astype(np.int64)


def _spherical(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(range, azimuth, elevation) of radar-frame points: the inverse of _spherical_to_xyz."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    r = np.sqrt(x * x + y * y + z * z)
    az = np.arctan2(x, y)
    el = np.arcsin(np.divide(z, r, out=np.zeros_like(z), where=r > 0))
    return r, az, el


def _compressed_payload(points: np.ndarray, snr: np.ndarray,
                        units: Sequence[float]) -> bytes:
    u_el, u_az, u_dop, u_rng, u_snr = (float(u) for u in units)
    r, az, el = _spherical(points)
    rec = np.zeros(len(points), dtype=[("el", "i1"), ("az", "i1"), ("dop", "<i2"),
                                       ("rng", "<u2"), ("snr", "<u2")])
    rec["el"] = _quantise(el, u_el, -128, 127, "elevation")
    rec["az"] = _quantise(az, u_az, -128, 127, "azimuth")
    rec["dop"] = _quantise(points[:, 3], u_dop, -32768, 32767, "doppler")
    rec["rng"] = _quantise(r, u_rng, 0, 65535, "range")
    rec["snr"] = _quantise(snr, u_snr, 0, 65535, "snr")
    return struct.pack("<5f", u_el, u_az, u_dop, u_rng, u_snr) + rec.tobytes()


def _ext_payload(points: np.ndarray, snr: np.ndarray, noise: np.ndarray,
                 units: Sequence[float], minor: int) -> bytes:
    """TLV 301: units, u16 counts (major, minor), then i16 x, y, z, doppler, u8 snr, noise."""
    u_xyz, u_dop, u_snr, u_noise = (float(u) for u in units)
    n = len(points)
    if not 0 <= minor <= n:
        raise ValueError(f"ext_minor_points must be 0..{n}, got {minor}")
    rec = np.zeros(n, dtype=[("x", "<i2"), ("y", "<i2"), ("z", "<i2"), ("dop", "<i2"),
                             ("snr", "u1"), ("noise", "u1")])
    for c, name in enumerate("xyz"):
        rec[name] = _quantise(points[:, c], u_xyz, -32768, 32767, name)
    rec["dop"] = _quantise(points[:, 3], u_dop, -32768, 32767, "doppler")
    rec["snr"] = _quantise(snr, u_snr, 0, 255, "snr")
    rec["noise"] = _quantise(noise, u_noise, 0, 255, "noise")
    return struct.pack("<4f2H", u_xyz, u_dop, u_snr, u_noise, n - minor, minor) + rec.tobytes()


def _q_payload(points: np.ndarray, q_format: int, vres_mps: float) -> bytes:
    if not 0 <= q_format <= _MAX_Q_FORMAT:
        raise ValueError(f"q_format must be 0..{_MAX_Q_FORMAT}, got {q_format}")
    rec = np.zeros(len(points), dtype=[("range_idx", "<u2"), ("doppler_idx", "<i2"),
                                       ("peak", "<u2"), ("x", "<i2"), ("y", "<i2"),
                                       ("z", "<i2")])
    unit = 1.0 / (1 << q_format)
    for c, name in enumerate("xyz"):
        rec[name] = _quantise(points[:, c], unit, -32768, 32767, name)
    rec["doppler_idx"] = _quantise(points[:, 3], vres_mps, -32768, 32767, "velocity")
    return struct.pack("<2H", len(points), q_format) + rec.tobytes()


def _side_info_payload(snr_db: np.ndarray, noise_db: np.ndarray) -> bytes:
    rec = np.zeros(len(snr_db), dtype=[("snr", "<i2"), ("noise", "<i2")])
    rec["snr"] = _quantise(snr_db, SIDE_INFO_DB_PER_LSB, -32768, 32767, "snr_db")
    rec["noise"] = _quantise(noise_db, SIDE_INFO_DB_PER_LSB, -32768, 32767, "noise_db")
    return rec.tobytes()


def _per_point(values: Sequence[float] | np.ndarray | None, n: int, what: str) -> np.ndarray:
    if values is None:
        return np.zeros(n)
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(arr) != n:
        raise ValueError(f"{what} has {len(arr)} values for {n} points")
    return arr


def sdk_stats_payload(inter_frame_processing_time_us: int = 0,
                      transmit_output_time_us: int = 0,
                      inter_frame_processing_margin_us: int = 0,
                      inter_chirp_processing_margin_us: int = 0,
                      active_frame_cpu_load_pct: int = 0,
                      inter_frame_cpu_load_pct: int = 0) -> bytes:
    """The SDK stats TLV 6 payload (SDK_STATS_FIELDS, six u32)."""
    return struct.pack("<6I", inter_frame_processing_time_us, transmit_output_time_us,
                       inter_frame_processing_margin_us, inter_chirp_processing_margin_us,
                       active_frame_cpu_load_pct, inter_frame_cpu_load_pct)


def ext_stats_payload(inter_frame_processing_time_us: int = 0,
                      transmit_output_time_us: int = 0,
                      power_100uw: Sequence[int] = (0, 0, 0, 0),
                      temperatures_c: Sequence[int] = (0, 0, 0, 0)) -> bytes:
    """The L-SDK stats TLV 306 payload (EXT_STATS_FIELDS)."""
    return struct.pack("<2I4H4h", inter_frame_processing_time_us, transmit_output_time_us,
                       *power_100uw, *temperatures_c)


def temperature_payload(temperatures_c: Sequence[int], *, report_valid: bool = True,
                        time_ms: int = 0) -> bytes:
    """The temperature TLV 9 payload: i32 tempReportValid, u32 time, i16 per sensor."""
    return struct.pack(f"<iI{len(temperatures_c)}h", 0 if report_valid else -1, time_ms,
                       *temperatures_c)


def encode_frame(dialect: str, frame_number: int,
                 points_xyzv: Sequence[Sequence[float]] | np.ndarray | None = None, *,
                 snr_db: Sequence[float] | np.ndarray | None = None,
                 noise_db: Sequence[float] | np.ndarray | None = None,
                 compressed: bool = False,
                 point_tlv: str | None = None,
                 extra_tlvs: Sequence[tuple[int, bytes]] = (),
                 padding_fill: int = DEFAULT_PADDING_FILL,
                 version: int | None = None, platform: int | None = None,
                 subframe_number: int = 0, time_cpu_cycles: int = 0,
                 num_static_obj: int = 0, num_detected_obj: int | None = None,
                 q_format: int = DEFAULT_Q_FORMAT,
                 velocity_resolution_mps: float = RadarConfig.sdk1_velocity_resolution_mps,
                 compressed_units: Sequence[float] = DEFAULT_COMPRESSED_UNITS,
                 ext_units: Sequence[float] = DEFAULT_EXT_UNITS,
                 ext_minor_points: int = 0) -> bytes:
    """One data-port frame of ``dialect``, as the radar would send it.

    Points (n, 4: x_m, y_m, z_m, v_mps) become, by ``point_tlv``:

    - None (default): type 1, Q-format for ``sdk1`` and for a 40/44-byte header whose
      ``version`` major is 1 or 2 (SDK 1.x/2.x), float otherwise; type 6 compressed
      points for ``people_counting_48`` (SNR from ``snr_db``), type 6 legacy polar
      points for ``overhead_52``;
    - ``"compressed"`` (or ``compressed=True``): type 1020 (SDK dialects);
    - ``"ext"``: type 301, the L-SDK 5 point cloud (``ext_units``; the last
      ``ext_minor_points`` count as minor motion; SNR/noise from ``snr_db``/``noise_db``);
    - ``"spherical"``: type 1000 (range, azimuth, elevation, doppler; no SNR).

    ``snr_db``/``noise_db`` become type 7 side info with type 1 points. ``extra_tlvs``
    (type, payload) follow (see :func:`sdk_stats_payload`, :func:`temperature_payload`,
    :func:`ext_stats_payload`). SDK frames are padded to 32 bytes with ``padding_fill``;
    the 48/52-byte headers get their checksum. ``num_detected_obj`` overrides the SDK
    header's count (default: the number of points). The quantised forms round to their
    units and raise ValueError for values they cannot carry, as they do for a frame that
    would contain the magic word after its start.
    """
    if dialect not in DIALECTS:
        raise ValueError(f"dialect {dialect!r} is not one of {', '.join(DIALECTS)}")
    if compressed:
        if point_tlv not in (None, "compressed"):
            raise ValueError("compressed=True contradicts point_tlv=" + repr(point_tlv))
        point_tlv = "compressed"
    if point_tlv not in (None, "compressed", "ext", "spherical"):
        raise ValueError(f"point_tlv {point_tlv!r} is not one of compressed, ext, spherical")
    d = DIALECTS.index(dialect)
    version = DEFAULT_VERSION[dialect] if version is None else version
    platform = DEFAULT_PLATFORM[dialect] if platform is None else platform
    pts = (np.zeros((0, 4)) if points_xyzv is None
           else np.asarray(points_xyzv, dtype=np.float64).reshape(-1, 4))
    n = len(pts)
    pc = d in (_PC48, _OH52)
    tlvs: list[tuple[int, bytes]] = []
    if point_tlv == "spherical" and d != _SDK1 and d != _OH52:
        if n:
            r, az, el = _spherical(pts)
            polar = np.stack([r, az, el, pts[:, 3]], axis=1)
            tlvs.append((TLV_SPHERICAL_POINTS, polar.astype("<f4").tobytes()))
    elif pc:
        if noise_db is not None or point_tlv is not None:
            raise ValueError(f"{dialect} carries neither noise_db nor another point TLV")
        snr = _per_point(snr_db, n, "snr_db")
        if n and d == _PC48:
            tlvs.append((TLV_PC_POINT_CLOUD, _compressed_payload(pts, snr, compressed_units)))
        elif n:
            r, az, el = _spherical(pts)
            polar = np.stack([r, az, el, pts[:, 3], snr], axis=1)
            tlvs.append((TLV_PC_POINT_CLOUD, polar.astype("<f4").tobytes()))
    elif point_tlv is not None:
        if d == _SDK1:
            raise ValueError(f"sdk1 has no {point_tlv} point cloud")
        snr = _per_point(snr_db, n, "snr_db")
        if point_tlv == "compressed" and n:
            tlvs.append((TLV_COMPRESSED_POINTS, _compressed_payload(pts, snr, compressed_units)))
        elif point_tlv == "ext":  # the L-SDK sends its point TLV even when empty
            tlvs.append((TLV_EXT_POINTS, _ext_payload(
                pts, snr, _per_point(noise_db, n, "noise_db"), ext_units, ext_minor_points)))
    else:
        q_points = d == _SDK1 or (version >> 24) & 0xFF in (1, 2)
        if n:
            payload = (_q_payload(pts, q_format, velocity_resolution_mps) if q_points
                       else pts.astype("<f4").tobytes())
            tlvs.append((TLV_DETECTED_POINTS, payload))
        if snr_db is not None:
            tlvs.append((TLV_SIDE_INFO, _side_info_payload(
                _per_point(snr_db, n, "snr_db"), _per_point(noise_db, n, "noise_db"))))
    tlvs.extend((int(t), bytes(p)) for t, p in extra_tlvs)
    extra = TLV_HEADER_BYTES if pc else 0
    body = b"".join(struct.pack("<2I", t, len(p) + extra) + p for t, p in tlvs)
    hlen = _HDR_LEN[d]
    if d == _PC48:
        total = hlen + len(body)
        fields = struct.pack("<9IH", version, total, platform, frame_number, subframe_number,
                             0, 0, 0, 0, len(tlvs))
        header = MAGIC + fields
        frame = header + struct.pack("<H", _checksum(header + b"\0\0")) + body
    elif d == _OH52:
        total = hlen + len(body)
        fields = struct.pack("<10IH", version, platform, time_cpu_cycles, total, frame_number,
                             subframe_number, 0, 0, 0, 0, len(tlvs))
        header = MAGIC + fields
        frame = header + struct.pack("<H", _checksum(header + b"\0\0")) + body
    else:
        total = -(-(hlen + len(body)) // SEGMENT_BYTES) * SEGMENT_BYTES
        header = MAGIC + struct.pack("<7I", version, total, platform, frame_number,
                                     time_cpu_cycles,
                                     n if num_detected_obj is None else num_detected_obj,
                                     len(tlvs))
        if d != _SDK1:
            header += struct.pack("<I", subframe_number)
        if d == _AREA44:
            header += struct.pack("<I", num_static_obj)
        frame = header + body + bytes([padding_fill]) * (total - hlen - len(body))
    if frame.find(MAGIC, 1) >= 0:
        raise ValueError("the encoded frame contains the magic word after its start")
    return frame
