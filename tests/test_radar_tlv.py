"""The data-port parser and encoder: real captures, every dialect, corruption, misuse.

Oracles: the captures' index file, the bytes themselves decoded independently here with
``struct``/``numpy``, and the encoder (whose output is checked field by field).
"""

from __future__ import annotations

import csv
import math
import random
import struct
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from doa_daemon.config import RadarConfig
from doa_daemon.radar_tlv import (
    DIALECTS,
    HEADER_BYTES,
    MAGIC,
    Frame,
    StreamParser,
    encode_frame,
)

OOB = "iwr1843-sdk3.5-oob"
OTHER = "other-dialects"
PADDED = ("sdk1", "sdk3", "area_scanner_44")
VRES = RadarConfig.sdk1_velocity_resolution_mps
UNITS32 = [float(np.float32(u)) for u in (0.01, 0.01, 0.00028, 0.00025, 0.04)]
EXT32 = [float(np.float32(u)) for u in (0.0004, 0.0002, 0.25, 1.0)]


# ------------------------------------------------------------------------- helpers
def chunked(data: bytes, rng: random.Random, max_chunk: int) -> Iterable[bytes]:
    i = 0
    while i < len(data):
        k = rng.randint(1, max_chunk)
        yield data[i:i + k]
        i += k


#: point limits wide enough for the encoder round trips (rule 5 has tests of its own)
WIDE = {"max_point_range_m": 1e9, "max_point_speed_mps": 1e9}


def parse(chunks: Iterable[bytes], **kwargs) -> tuple[list[Frame], StreamParser]:
    parser = StreamParser(**kwargs)
    frames = []
    for chunk in chunks:
        frames.extend(f.copy() for f in parser.feed(chunk, arrival_ns=0))
    frames.extend(f.copy() for f in parser.flush())
    return frames, parser


def index_rows(captures: Path) -> list[dict[str, str]]:
    with open(captures / OOB / "session-a.index.csv", newline="") as f:
        return list(csv.DictReader(f))


def signature(frame: Frame) -> tuple:
    """Everything a sent frame determines (not where or when it arrived)."""
    h = frame.header()
    for key in ("stream_offset", "arrival_ns"):
        h.pop(key)
    n = frame.n_points
    side = (frame.snr_db[:n].tobytes(), frame.noise_db[:n].tobytes()) if frame.has_side_info \
        else None
    return tuple(sorted(h.items())), frame.points[:n].tobytes(), side


def check_accounting(parser: StreamParser) -> None:
    c = parser.counters
    assert c.bytes_in == c.bytes_framed + c.bytes_skipped + c.bytes_pending
    assert c.magic_words >= c.frames + c.dropped_total - c.dropped.get("not_consumed", 0)


# ------------------------------------------------------------------- real captures
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_session_a_yields_the_178_complete_frames_of_its_index(captures, seed) -> None:
    data = (captures / OOB / "session-a.bin").read_bytes()
    rows = index_rows(captures)
    ok = [r for r in rows if r["status"] == "ok"]
    frames, parser = parse(chunked(data, random.Random(seed), 5000))
    assert len(ok) == 178 and len(frames) == 178
    assert [f.stream_offset for f in frames] == [int(r["offset"]) for r in ok]
    assert [f.frame_number for f in frames] == [int(r["frameNumber"]) for r in ok]
    assert [f.n_points for f in frames] == [int(r["numDetectedObj"]) for r in ok]
    assert [f.total_packet_len for f in frames] == [int(r["totalPacketLen"]) for r in ok]
    c = parser.counters
    assert c.dropped == {"truncated": 4}
    assert c.magic_words == 182 and c.frames == 178
    assert c.dialect == "sdk3" and c.checksum_failures == 0
    assert c.bytes_skipped == sum(int(r["bytesUntilNextMagic"]) for r in rows
                                  if r["status"] == "TRUNCATED")
    assert c.tlvs_seen == {1: 178, 7: 178, 2: 178, 6: 178, 9: 178}
    assert c.tlvs_skipped == {2: 178, 6: 178, 9: 178}
    check_accounting(parser)


def test_session_a_points_and_side_info_match_an_independent_decode(captures) -> None:
    data = (captures / OOB / "session-a.bin").read_bytes()
    frames, _ = parse([data])
    for f in frames:
        o, n = f.stream_offset, f.n_points
        assert struct.unpack_from("<2I", data, o + 40) == (1, 16 * n)
        expected = np.frombuffer(data, "<f4", count=4 * n, offset=o + 48).reshape(n, 4)
        np.testing.assert_array_equal(f.points[:n], expected)
        side = o + 48 + 16 * n
        assert struct.unpack_from("<2I", data, side) == (7, 4 * n)
        raw = np.frombuffer(data, "<i2", count=2 * n, offset=side + 8).reshape(n, 2)
        np.testing.assert_array_equal(f.snr_db[:n], (raw[:, 0] * 0.1).astype(np.float32))
        np.testing.assert_array_equal(f.noise_db[:n], (raw[:, 1] * 0.1).astype(np.float32))
        assert f.has_side_info and f.dialect == "sdk3"
        assert (f.version, f.platform) == (0x03050004, 0xA1843)


def test_clean_capture_one_byte_at_a_time_emits_each_frame_on_its_last_byte(captures) -> None:
    data = (captures / OOB / "clean-15-frames.bin").read_bytes()
    parser = StreamParser()
    seen = []
    for i in range(len(data)):
        for f in parser.feed(data[i:i + 1], arrival_ns=i):
            seen.append((i, f.copy()))
    parser.flush()
    assert len(seen) == 15
    for i, f in seen:
        assert i == f.stream_offset + f.total_packet_len - 1 == f.arrival_ns
    assert [f.frame_number for _, f in seen] == list(range(138, 153))
    assert all(f.n_points == f.num_detected_obj > 0 for _, f in seen)
    whole, _ = parse([data])
    assert [signature(f) for _, f in seen] == [signature(f) for f in whole]
    c = parser.counters
    assert c.dropped == {} and c.bytes_skipped == 0 and c.bytes_framed == len(data)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # read-only path
@given(st.lists(st.integers(1, 3000), min_size=1, max_size=60))
def test_clean_capture_in_any_chunking_gives_the_same_15_frames(captures, sizes) -> None:
    data = (captures / OOB / "clean-15-frames.bin").read_bytes()
    chunks, i, k = [], 0, 0
    while i < len(data):
        chunks.append(data[i:i + sizes[k % len(sizes)]])
        i += sizes[k % len(sizes)]
        k += 1
    frames, parser = parse(chunks)
    assert [f.frame_number for f in frames] == list(range(138, 153))
    assert parser.counters.dropped == {}


def test_area_scanner_44_byte_header(captures) -> None:
    data = (captures / OTHER / "awr6843-area-scanner-44B-header.bin").read_bytes()
    for dialect in ("auto", "area_scanner_44"):
        frames, parser = parse([data], dialect=dialect)
        assert len(frames) == 1
        f = frames[0]
        assert (f.dialect, f.frame_number, f.n_points, f.num_static_obj) == (
            "area_scanner_44", 159, 26, 1)
        expected = np.frombuffer(data, "<f4", count=4 * 26, offset=44 + 8).reshape(26, 4)
        np.testing.assert_array_equal(f.points[:26], expected)
        assert parser.counters.tlvs_skipped == {8: 1, 9: 1, 10: 1, 11: 1}


def test_people_counting_48_byte_header_compressed_points(captures) -> None:
    data = (captures / OTHER / "iwr6843-3d-people-counting-48B-header-3-frames.bin").read_bytes()
    frames, parser = parse([data])
    assert [(f.frame_number, f.total_packet_len, f.n_points) for f in frames] == [
        (1, 108, 4), (2, 132, 7), (3, 140, 8)]
    assert parser.counters.dialect == "people_counting_48"
    assert parser.counters.dropped == {}
    # first point of frame 1, decoded by hand: units then i8 el, i8 az, i16 dop, u16 r, u16 snr
    units = struct.unpack_from("<5f", data, 56)
    el, az, dop, rng, snr = struct.unpack_from("<2bh2H", data, 76)
    r, a, e = rng * units[3], az * units[1], el * units[0]
    expected = [r * math.sin(a) * math.cos(e), r * math.cos(a) * math.cos(e), r * math.sin(e),
                dop * units[2]]
    np.testing.assert_allclose(frames[0].points[0], expected, rtol=1e-6)
    assert frames[0].snr_db[0] == pytest.approx(snr * units[4], rel=1e-6)
    assert math.isnan(frames[0].noise_db[0]) and frames[0].has_side_info


def test_people_counting_truncated_fourth_frame_is_dropped_at_eof(captures) -> None:
    data = (captures / OTHER / "iwr6843-3d-people-counting-48B-header-4th-truncated.bin"
            ).read_bytes()
    frames, parser = parse(chunked(data, random.Random(4), 17))
    assert [f.frame_number for f in frames] == [1, 2, 3]
    assert parser.counters.dropped == {"truncated_at_eof": 1}
    check_accounting(parser)


@pytest.mark.parametrize("dialect", ["auto", "overhead_52"])
def test_overhead_52_corrupt_tlv_length_is_rejected_cleanly(captures, dialect) -> None:
    data = (captures / OTHER / "iwr6843ods-overhead-52B-header-corrupt-tlv.bin").read_bytes()
    frames, parser = parse([data], dialect=dialect)
    c = parser.counters
    assert frames == [] and c.dropped == {"tlv_overrun": 1}
    assert c.bytes_skipped == len(data) and c.checksum_failures == 0
    if dialect == "auto":
        assert c.dialect is None and c.dialect_hint == "overhead_52"


def test_wrong_configured_dialect_never_raises_and_says_why(captures) -> None:
    data = (captures / OOB / "clean-15-frames.bin").read_bytes()
    frames, parser = parse([data], dialect="people_counting_48")
    assert frames == [] and parser.counters.dropped == {"checksum": 15}
    frames, parser = parse([data], dialect="area_scanner_44")
    assert frames == [] and sum(parser.counters.dropped.values()) == 15


# ------------------------------------------------------------------------ encoder
FLOAT32 = st.floats(-200.0, 200.0, width=32, allow_nan=False, allow_infinity=False)
EXTRA_TYPES = {"sdk1": (2, 3, 5, 6, 9), "sdk3": (2, 3, 5, 6, 9, 1010),
               "area_scanner_44": (2, 8, 9, 10, 11), "people_counting_48": (7, 8, 9),
               "overhead_52": (7, 8, 9)}


def point_forms(dialect: str) -> st.SearchStrategy[str]:
    """The point TLVs a dialect's frames may carry (see :func:`frame_specs`)."""
    if dialect == "sdk1":
        return st.just("q")
    if dialect == "overhead_52":
        return st.just("legacy")
    if dialect == "people_counting_48":
        return st.sampled_from(("compressed", "spherical"))
    return st.sampled_from(("float", "q", "compressed", "ext", "spherical"))


@st.composite
def frame_specs(draw, dialect: str, min_points: int = 0, form: str | None = None) -> dict:
    """Encoder arguments and the frame the parser must produce from them.

    ``spec["form"]``: the point TLV drawn (float/q type 1, compressed 1020 or type 6,
    ext 301, spherical 1000, legacy type 6 of the 52-byte header), or ``form``.
    """
    n = draw(st.integers(min_points, 12))
    spec: dict = {"frame_number": draw(st.integers(0, 2**32 - 1)), "kwargs": {}}
    kw = spec["kwargs"]
    if form is None:
        form = draw(point_forms(dialect))
    if form == "q":  # on the Q grid, so the round trip is exact
        q = draw(st.integers(6, 12))
        raw = np.array(draw(st.lists(st.tuples(*[st.integers(-30000, 30000)] * 4),
                                     min_size=n, max_size=n)), dtype=np.float64).reshape(-1, 4)
        pts = np.column_stack([raw[:, :3] / (1 << q), raw[:, 3] * VRES])
        kw["q_format"] = q
        if dialect != "sdk1":  # a 40/44-byte header of SDK 2.x (xWR16xx) sends Q points
            kw["version"] = draw(st.sampled_from((0x01020000, 0x02010004)))
        expected = pts.astype(np.float32)
    elif form == "compressed":  # from raw quantised values, so re-encoding finds them
        raw = np.array(draw(st.lists(st.tuples(
            st.integers(-120, 120), st.integers(-120, 120), st.integers(-30000, 30000),
            st.integers(1, 60000), st.integers(0, 60000)), min_size=n, max_size=n)),
            dtype=np.float64).reshape(-1, 5)
        el, az = raw[:, 0] * UNITS32[0], raw[:, 1] * UNITS32[1]
        r = raw[:, 3] * UNITS32[3]
        pts = np.column_stack([r * np.sin(az) * np.cos(el), r * np.cos(az) * np.cos(el),
                               r * np.sin(el), raw[:, 2] * UNITS32[2]])
        kw["snr_db"] = raw[:, 4] * UNITS32[4]
        if dialect != "people_counting_48":
            kw["point_tlv"] = "compressed"
        kw["compressed_units"] = UNITS32
        expected = pts.astype(np.float32)
    elif form == "ext":  # the L-SDK point cloud, from raw quantised values
        raw = np.array(draw(st.lists(st.tuples(
            *[st.integers(-30000, 30000)] * 4, st.integers(0, 255), st.integers(0, 255)),
            min_size=n, max_size=n)), dtype=np.float64).reshape(-1, 6)
        pts = np.column_stack([raw[:, :3] * EXT32[0], raw[:, 3] * EXT32[1]])
        kw.update(point_tlv="ext", ext_units=EXT32, snr_db=raw[:, 4] * EXT32[2],
                  noise_db=raw[:, 5] * EXT32[3], ext_minor_points=draw(st.integers(0, n)))
        expected = pts.astype(np.float32)
    else:
        pts = np.array(draw(st.lists(st.tuples(*[FLOAT32] * 4), min_size=n, max_size=n)),
                       dtype=np.float64).reshape(-1, 4)
        if form in ("legacy", "spherical"):
            pts[:, 1] = np.abs(pts[:, 1]) + 0.5  # in front of the radar
        if form == "legacy":
            kw["snr_db"] = np.array(draw(st.lists(st.floats(0, 60, width=32), min_size=n,
                                                  max_size=n)))
        if form == "spherical":
            kw["point_tlv"] = "spherical"
        expected = pts.astype(np.float32)
    if form in ("float", "q") and dialect in PADDED and draw(st.booleans()):
        kw["snr_db"] = np.array(draw(st.lists(st.integers(-3000, 3000), min_size=n,
                                              max_size=n))) * 0.1
        kw["noise_db"] = np.array(draw(st.lists(st.integers(-3000, 3000), min_size=n,
                                                max_size=n))) * 0.1
    kw["extra_tlvs"] = draw(st.lists(st.tuples(st.sampled_from(EXTRA_TYPES[dialect]),
                                               st.binary(max_size=40)), max_size=3))
    if dialect in PADDED:
        kw["padding_fill"] = draw(st.integers(1, 255))
        kw["subframe_number"] = draw(st.integers(0, 3))
        kw["time_cpu_cycles"] = draw(st.integers(0, 2**32 - 1))
    spec["points"] = pts
    spec["expected"] = expected
    spec["form"] = form
    return spec


def numbered(specs: list[dict], first: int) -> list[dict]:
    """The frames of one radar's stream (drawn with one point form): numbered one after
    the other, all of the first one's SDK version, as a radar sends them."""
    version = specs[0]["kwargs"].get("version")
    for k, spec in enumerate(specs):
        spec["frame_number"] = (first + k) & 0xFFFFFFFF
        if version is not None:
            spec["kwargs"]["version"] = version
    return specs


def encode(dialect: str, spec: dict) -> bytes:
    try:
        return encode_frame(dialect, spec["frame_number"], spec["points"], **spec["kwargs"])
    except ValueError:  # the payload happened to contain the magic word
        assume(False)
        raise


def expected_side_info(dialect: str, spec: dict) -> tuple[np.ndarray, np.ndarray] | None:
    kw = spec["kwargs"]
    n = len(spec["points"])
    if "snr_db" not in kw or n == 0:
        return None
    snr = np.asarray(kw["snr_db"], dtype=np.float64)
    if spec["form"] == "ext":
        return (np.rint(snr / EXT32[2]) * EXT32[2]).astype(np.float32), \
            (np.rint(np.asarray(kw["noise_db"]) / EXT32[3]) * EXT32[3]).astype(np.float32)
    if "noise_db" in kw:
        noise = np.asarray(kw["noise_db"], dtype=np.float64)
        return (np.rint(snr * 10) * 0.1).astype(np.float32), \
            (np.rint(noise * 10) * 0.1).astype(np.float32)
    if dialect == "overhead_52":
        return snr.astype(np.float32), np.full(n, np.nan, np.float32)
    return (np.rint(snr / UNITS32[4]) * UNITS32[4]).astype(np.float32), \
        np.full(n, np.nan, np.float32)


POINT_TLV_OF_FORM = {"float": 1, "q": 1, "compressed": 1020, "ext": 301, "spherical": 1000,
                     "legacy": 6}


@pytest.mark.parametrize("dialect", DIALECTS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_encode_then_parse_round_trips(dialect, data) -> None:
    spec = data.draw(frame_specs(dialect))
    raw = encode(dialect, spec)
    hlen = HEADER_BYTES[dialect]
    if dialect in PADDED:
        assert len(raw) % 32 == 0
    else:
        words = struct.unpack(f"<{hlen // 2}H", raw[:hlen])
        acc = sum(words)
        while acc >> 16:
            acc = (acc & 0xFFFF) + (acc >> 16)
        assert ~acc & 0xFFFF == 0
    rng = random.Random(len(raw))
    frames, parser = parse(chunked(raw, rng, 64), dialect=dialect, **WIDE)
    assert len(frames) == 1 and parser.counters.dropped == {}
    f = frames[0]
    n = len(spec["points"])
    form = spec["form"]
    assert (f.dialect, f.frame_number, f.n_points, f.total_packet_len) == (
        dialect, spec["frame_number"], n, len(raw))
    side_tlv = 1 if "noise_db" in spec["kwargs"] and form != "ext" else 0  # 7 even if empty
    point_tlv = 1 if n or form == "ext" else 0  # the L-SDK sends 301 even when empty
    assert f.num_tlvs == len(spec["kwargs"]["extra_tlvs"]) + point_tlv + side_tlv
    expected_type = 6 if dialect == "people_counting_48" and form == "compressed" else \
        POINT_TLV_OF_FORM[form]
    assert f.point_tlv_type == (expected_type if point_tlv else -1)
    if form in ("legacy", "spherical"):
        np.testing.assert_allclose(f.points[:n], spec["expected"], rtol=2e-5, atol=2e-5)
    elif form in ("compressed", "ext"):
        np.testing.assert_allclose(f.points[:n], spec["expected"], rtol=1e-5, atol=1e-6)
    else:
        np.testing.assert_array_equal(f.points[:n], spec["expected"])
    side = expected_side_info(dialect, spec)
    if side is not None:
        assert f.has_side_info
        tol = 2e-5 if dialect == "overhead_52" else 1e-5
        np.testing.assert_allclose(f.snr_db[:n], side[0], rtol=tol, atol=1e-6)
        np.testing.assert_allclose(f.noise_db[:n], side[1], rtol=tol, atol=1e-6)
    if dialect in PADDED:
        assert f.subframe_number == (-1 if dialect == "sdk1" else
                                     spec["kwargs"]["subframe_number"])
        assert f.time_cpu_cycles == spec["kwargs"]["time_cpu_cycles"]
    assert parser.counters.tlvs_skipped == _count_types(spec["kwargs"]["extra_tlvs"])


def _count_types(tlvs: Sequence[tuple[int, bytes]]) -> dict[int, int]:
    out: dict[int, int] = {}
    for t, _ in tlvs:
        out[t] = out.get(t, 0) + 1
    return out


def test_encoder_pads_with_the_filler_and_rejects_what_it_cannot_carry() -> None:
    raw = encode_frame("sdk3", 7, [[0.0, 1.0, 0.0, 0.0]] * 2, padding_fill=0x5A)
    assert len(raw) == 96 and raw[40 + 8 + 32:] == b"\x5a" * 16
    with pytest.raises(ValueError, match="magic word"):
        encode_frame("sdk3", 7, extra_tlvs=[(2, MAGIC)])
    with pytest.raises(ValueError, match="range"):
        encode_frame("people_counting_48", 1, [[0.0, 100.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="dialect"):
        encode_frame("sdk9", 1)


# ------------------------------------------------------------------- corruption
@st.composite
def corrupted_streams(draw, dialect: str):
    """Frames, back to back or separated by noise, then damaged: flips, insertions,
    deletions, lengths."""
    actual = draw(st.sampled_from(DIALECTS)) if dialect == "auto" else dialect
    form = draw(point_forms(actual))
    specs = numbered(draw(st.lists(frame_specs(actual, min_points=1 if dialect == "auto"
                                               else 0, form=form), min_size=1, max_size=6)),
                     draw(st.integers(0, 2**32 - 1)))
    frames = [encode(actual, s) for s in specs]
    noise = [draw(st.just(b"") | st.binary(max_size=40)) for _ in range(len(frames) + 1)]
    assume(not any(MAGIC[:2] in g for g in noise))  # no magic word can form in the noise
    stream = bytearray(noise[0])
    spans = []
    for raw, gap in zip(frames, noise[1:], strict=True):
        spans.append((len(stream), len(stream) + len(raw)))
        stream += raw + gap
    origin = list(range(len(stream)))
    for _ in range(draw(st.integers(0, 4))):
        op = draw(st.sampled_from(("flip", "insert", "delete", "length")))
        if not stream:
            break
        pos = draw(st.integers(0, len(stream) - 1))
        if op == "flip":
            stream[pos] ^= draw(st.integers(1, 255))
            origin[pos] = -1
        elif op == "insert":
            extra = draw(st.binary(min_size=1, max_size=12))
            stream[pos:pos] = extra
            origin[pos:pos] = [-1] * len(extra)
        elif op == "delete":
            k = draw(st.integers(1, 12))
            del stream[pos:pos + k]
            del origin[pos:pos + k]
        else:  # a garbage length: the frame's totalPacketLen or its first TLV's length
            i = draw(st.integers(0, len(spans) - 1))
            field = spans[i][0] + draw(st.sampled_from(
                (12, 20, HEADER_BYTES[actual] + 4)))
            if field in origin:
                at = origin.index(field)
                value = struct.pack("<I", draw(st.integers(0, 2**32 - 1)))
                stream[at:at + 4] = value
                origin[at:at + 4] = [-1] * len(stream[at:at + 4])
    return actual, specs, frames, spans, bytes(stream), origin


def reference_signatures(dialect: str, frames: Sequence[bytes]) -> list[tuple]:
    out = []
    for raw in frames:
        got, _ = parse([raw], dialect=dialect, **WIDE)
        assert len(got) == 1
        out.append(signature(got[0]))
    return out


def check_corruption(dialect: str, data) -> None:
    """Damage never raises, never invents a frame, and never costs an intact frame.

    A yielded frame whose bytes are undamaged must be the sent frame at that place,
    decoded as sent; a damaged one may only be some sent frame's content or contain the
    damage (a flipped payload byte is undetectable without a checksum). Every frame
    whose own bytes arrive undamaged and contiguous, followed by the end of the stream
    or by the next frame's header, undamaged (rule 3: what follows confirms its end),
    is yielded whatever happened elsewhere (auto mode only promises this once the
    dialect is known, so not checked there).
    """
    actual, specs, frames, spans, stream, origin = data.draw(corrupted_streams(dialect))
    refs = reference_signatures(actual, frames)
    seed = data.draw(st.integers(0, 2**16))
    got, parser = parse(chunked(stream, random.Random(seed), 300), dialect=dialect, **WIDE)
    check_accounting(parser)
    where = {o: i for i, o in enumerate(origin) if o >= 0}
    starts = {a: k for k, (a, _) in enumerate(spans)}
    for f in got:
        o, end = f.stream_offset, f.stream_offset + f.total_packet_len
        assert end <= len(stream)
        seg = origin[o:end]
        undamaged = seg[0] >= 0 and seg == list(range(seg[0], seg[0] + len(seg)))
        if undamaged:  # an undamaged span can only be a sent frame, decoded as sent
            assert seg[0] in starts, "a frame made of noise"
            assert signature(f) == refs[starts[seg[0]]]
        else:  # damaged: it must still be some sent frame's content, or contain the damage
            assert signature(f) in refs or -1 in seg or seg != sorted(seg) or \
                any(b - a != 1 for a, b in zip(seg, seg[1:], strict=False))
    yielded = {f.stream_offset for f in got}
    for k, (a, b) in enumerate(spans):
        pos = [where.get(i, -1) for i in range(a, b)]
        intact = pos[0] >= 0 and pos == list(range(pos[0], pos[0] + (b - a)))
        # rule 3: a magic word beginning inside a frame (formed with the bytes after it)
        # makes it not intact, whatever its own bytes
        intact = intact and stream.find(MAGIC, pos[0] + 1, pos[0] + (b - a) + 7) < 0
        intact = intact and _confirmed(origin, pos[0] + (b - a), spans, k, actual)
        if intact and dialect != "auto":
            assert pos[0] in yielded, f"intact frame {k} of {len(spans)} lost"
    offsets = [f.stream_offset for f in got]
    assert offsets == sorted(offsets) and len(set(offsets)) == len(offsets)


def _confirmed(origin: list[int], end: int, spans, k: int, dialect: str) -> bool:
    """Frame k ends at ``end`` of the damaged stream: is it followed by the stream's end
    or, right after it and undamaged, by the next frame's header (as much as came)?"""
    if end >= len(origin):
        return True
    if k + 1 >= len(spans) or spans[k + 1][0] != spans[k][1]:
        return False
    nxt = spans[k + 1][0]
    got = origin[end:end + HEADER_BYTES[dialect]]
    return got == list(range(nxt, nxt + len(got)))


CORRUPTION_HEALTH = [HealthCheck.too_slow, HealthCheck.filter_too_much]


@pytest.mark.parametrize("dialect", ("auto", *DIALECTS))
@settings(max_examples=80, deadline=None, suppress_health_check=CORRUPTION_HEALTH)
@given(data=st.data())
def test_corruption_never_invents_a_frame_and_every_intact_frame_survives(dialect, data) -> None:
    check_corruption(dialect, data)


@pytest.mark.soak
@pytest.mark.parametrize("dialect", ("auto", *DIALECTS))
@settings(max_examples=3000, deadline=None, suppress_health_check=CORRUPTION_HEALTH)
@given(data=st.data())
def test_corruption_soak(dialect, data) -> None:
    check_corruption(dialect, data)


@settings(max_examples=40, deadline=None)
@given(st.binary(min_size=0, max_size=3000), st.integers(1, 700))
def test_random_bytes_never_raise_and_never_make_a_frame(noise, chunk) -> None:
    assume(MAGIC not in noise)
    frames, parser = parse([noise[i:i + chunk] for i in range(0, len(noise), chunk)])
    assert frames == []
    assert parser.counters.bytes_skipped == len(noise)


def test_a_garbage_total_length_costs_its_frame_and_the_one_it_follows() -> None:
    """A damaged header costs its own frame and, when the two come in one read, the
    frame before it: its end is not confirmed (rule 3)."""
    good = [encode_frame("sdk3", i, [[0.1 * i, 2.0, 0.0, 0.5]], snr_db=[20.0]) for i in range(4)]
    broken = bytearray(good[1])
    broken[12:16] = struct.pack("<I", 60000)  # claims far more than it has
    stream = good[0] + bytes(broken) + good[2] + good[3]
    frames, parser = parse([stream[i:i + 50] for i in range(0, len(stream), 50)])
    assert [f.frame_number for f in frames] == [0, 2, 3]
    assert parser.counters.dropped == {"truncated": 1}
    broken[12:16] = struct.pack("<I", 0xFFFFFFF0)  # beyond max_frame_bytes
    frames, parser = parse([good[0] + bytes(broken) + good[2]])
    assert [f.frame_number for f in frames] == [2]
    assert parser.counters.dropped == {"bad_length": 1, "unconfirmed": 1}
    frames, parser = parse([good[0], bytes(broken) + good[2]])    # read as it came
    assert [f.frame_number for f in frames] == [0, 2]
    assert parser.counters.dropped == {"bad_length": 1}


def test_noise_without_a_magic_word_keeps_the_buffer_bounded() -> None:
    parser = StreamParser(max_frame_bytes=1024)
    rng = np.random.default_rng(5)
    for _ in range(200):
        chunk = rng.integers(0, 256, 4096, dtype=np.uint8)
        chunk[chunk == 0x02] = 0x03
        assert list(parser.feed(chunk.tobytes())) == []
        assert parser.counters.bytes_pending <= 7
    parser.flush()
    assert parser.counters.bytes_skipped == 200 * 4096


# --------------------------------------------------------------- buffers and flags
def test_points_beyond_max_points_are_counted_not_lost_silently() -> None:
    pts = np.arange(40, dtype=np.float64).reshape(10, 4)
    raw = encode_frame("sdk3", 1, pts, snr_db=np.arange(10.0), noise_db=np.zeros(10))
    frames, parser = parse([raw], max_points=4)
    f = frames[0]
    assert (f.n_points, f.points_overflow) == (4, 6)
    np.testing.assert_array_equal(f.points[:4], pts[:4].astype(np.float32))
    np.testing.assert_allclose(f.snr_db[:4], [0, 1, 2, 3])
    assert parser.counters.points_overflow == 6


def test_a_frame_with_a_non_finite_point_is_dropped_and_counted() -> None:
    good = encode_frame("sdk3", 1, [[0, 1, 0, 0], [1, 2, 3, 4]], snr_db=[1.0, 2.0],
                        noise_db=[0.0] * 2)
    pts = np.array([[0, 1, 0, 0], [np.nan, 1, 0, 0], [0, np.inf, 0, 0], [1, 2, 3, 4]], float)
    bad = encode_frame("sdk3", 2, pts, snr_db=[1.0, 2.0, 3.0, 4.0], noise_db=[0.0] * 4)
    good3 = encode_frame("sdk3", 3, [[0, 1, 0, 0], [1, 2, 3, 4]], snr_db=[1.0, 2.0],
                         noise_db=[0.0] * 2)
    frames, parser = parse([good + bad + good3])
    assert [f.frame_number for f in frames] == [1, 3]
    c = parser.counters
    assert c.dropped == {"nonfinite_point": 1} and c.points_nonfinite == 2
    check_accounting(parser)


@pytest.mark.parametrize(("point", "reason"), [
    ([0.0, 50.5, 0.0, 1.0], "point_out_of_limits"),       # beyond max_point_range_m
    ([30.0, 30.0, 30.0, 1.0], "point_out_of_limits"),     # |p| = 52 m
    ([0.0, 5.0, 0.0, -40.5], "point_out_of_limits"),      # beyond max_point_speed_mps
    ([0.0, -2.02e8, 0.0, 0.0], "point_out_of_limits"),    # issue 11's phantom point
    ([0.0, 5.0, 0.0, np.nan], "nonfinite_point"),
])
def test_a_point_outside_the_profile_limits_drops_its_frame(point, reason) -> None:
    ok = [[0.0, 49.9, 0.0, 39.9]]
    stream = b"".join(encode_frame("sdk3", i, p) for i, p in enumerate([ok, [point], ok]))
    frames, parser = parse([stream])
    assert [f.frame_number for f in frames] == [0, 2]
    assert parser.counters.dropped == {reason: 1}
    if reason == "point_out_of_limits":
        assert parser.counters.points_out_of_limits == 1
        wide, _ = parse([stream], max_point_range_m=1e9, max_point_speed_mps=1e9)
        assert [f.frame_number for f in wide] == [0, 1, 2]


def test_the_config_limits_reach_the_parser() -> None:
    radar = RadarConfig(max_point_range_m=5.0, max_point_speed_mps=2.0)
    parser = StreamParser.from_config(radar)
    assert list(parser.feed(encode_frame("sdk3", 1, [[0.0, 6.0, 0.0, 0.0]]))) == []
    assert parser.counters.dropped == {"point_out_of_limits": 1}
    with pytest.raises(ValueError, match="max_point_range_m"):
        StreamParser(max_point_range_m=float("nan"))


@pytest.mark.parametrize(("mutate", "reason"), [
    (lambda b: b.__setitem__(slice(44, 48), struct.pack("<I", 17)), "bad_payload"),
    (lambda b: b.__setitem__(slice(100, 104), struct.pack("<I", 100)), "tlv_overrun"),
    (lambda b: b.__setitem__(slice(28, 32), struct.pack("<I", 3)), "bad_payload"),
    (lambda b: b.__setitem__(slice(32, 36), struct.pack("<I", 500)), "too_many_tlvs"),
    (lambda b: b.__setitem__(slice(32, 36), struct.pack("<I", 0)), "padding"),
])
def test_inconsistent_frames_are_dropped_by_reason(mutate, reason) -> None:
    raw = bytearray(encode_frame("sdk3", 1, [[0, 1, 0, 0], [1, 2, 0, 0]], snr_db=[1.0, 2.0],
                                 extra_tlvs=[(2, bytes(64))]))
    mutate(raw)
    frames, parser = parse([bytes(raw)], dialect="sdk3")
    assert frames == [] and parser.counters.dropped == {reason: 1}


def test_auto_mode_takes_a_frame_without_tlvs_provisionally_then_locks() -> None:
    """A frame without TLVs fits the 36-, 40- and 44-byte headers alike: before the
    dialect is known it is taken as the 40-byte header (it carries no values either
    way), without deciding the dialect; the first frame that tells the sizes apart does, and from
    then on the stream is judged as that dialect, exactly as if it were configured."""
    empty = encode_frame("area_scanner_44", 1)            # no TLVs: fits 36, 40 and 44
    full = encode_frame("area_scanner_44", 2, [[0.5, 2, 0, 1]], snr_db=[12.0],
                        num_static_obj=3)
    frames, parser = parse([empty + full + encode_frame("area_scanner_44", 3)])
    assert [(f.frame_number, f.dialect) for f in frames] == [
        (1, "sdk3"), (2, "area_scanner_44"), (3, "area_scanner_44")]
    assert frames[1].num_static_obj == 3 and frames[0].n_points == frames[2].n_points == 0
    assert parser.counters.dropped == {} and parser.counters.dialect == "area_scanner_44"


def test_auto_mode_judges_as_the_detected_dialect_and_follows_a_radar_that_changed() -> None:
    """Issue 19 item 3: auto accepted frames that the detected dialect rejects (another
    header size explained them). Once detected, the dialect is the one frames are
    judged in; only when _RELOCK_FRAMES = 3 frames in a row fail it and another
    dialect explains them does auto take that one (a different radar on the port).
    A 44-byte frame of another platform in front of an SDK 3 stream is dropped (the
    next header, another radar's, does not confirm it: rule 3) and decides nothing
    (issue 11 had all 199 after it dropped); a people-counting stream that turns
    L-SDK costs its last frame (the same) and the next radar's first two."""
    pts = [[0.3, 2.5, 0.2, -1.0], [-0.4, 3.5, -0.1, 0.7]]
    area = encode_frame("area_scanner_44", 0, pts, snr_db=[15.0, 16.0], noise_db=[1, 2])
    sdk3 = [encode_frame("sdk3", i, pts, snr_db=[15.0, 16.0], noise_db=[1, 2])
            for i in range(1, 200)]
    frames, parser = parse([area + b"".join(sdk3)])
    assert [f.frame_number for f in frames] == list(range(1, 200))
    assert parser.counters.frames_by_dialect == {"sdk3": 199}
    assert parser.counters.dropped == {"unconfirmed": 1}
    pc = [encode_frame("people_counting_48", i, pts, snr_db=[15.0, 16.0]) for i in range(3)]
    lsdk = [encode_frame("sdk3", 3 + i, pts, point_tlv="ext", version=0x05030002,
                         platform=0xA6432, snr_db=[13.5, 14.0], noise_db=[73.0, 70.0],
                         num_detected_obj=0) for i in range(100)]
    frames, parser = parse([b"".join(pc) + b"".join(lsdk)])
    assert [f.frame_number for f in frames] == [0, 1, *range(5, 103)]
    assert parser.counters.frames_by_dialect == {"sdk3": 98, "people_counting_48": 2}
    assert sum(parser.counters.dropped.values()) == 3 and parser.counters.dialect == "sdk3"
    assert all(f.n_points == 2 for f in frames)


def test_a_damaged_tlv_under_a_valid_sdk_header_says_what_happened() -> None:
    """Issue 11 item 7: valid SDK 3.6 headers were reported as no_dialect."""
    raw = bytearray(encode_frame("sdk3", 5, [[0.5, 2.0, 0.0, 1.0]], snr_db=[10.0],
                                 version=0x03060000, extra_tlvs=[(2, bytes(64))]))
    raw[40 + 8 + 16 + 8 + 4 + 4:40 + 8 + 16 + 8 + 4 + 8] = struct.pack("<I", 10_000)
    frames, parser = parse([bytes(raw)])
    assert frames == [] and parser.counters.dropped == {"tlv_overrun": 1}
    raw = bytearray(encode_frame("sdk3", 5, [[0.5, 2.0, 0.0, 1.0]], snr_db=[10.0],
                                 version=0x03060000))
    raw[28:32] = struct.pack("<I", 3)   # numDetectedObj disagrees with the points
    frames, parser = parse([bytes(raw)])
    assert frames == [] and parser.counters.dropped == {"bad_payload": 1}


def test_sdk2_xwr16xx_sends_q_format_points_under_the_40_byte_header() -> None:
    pts = np.array([[0.5, 2.0, -0.25, 0.295 * 3]])
    raw = encode_frame("sdk3", 9, pts, version=0x02010004, platform=0xA1642, q_format=8)
    assert struct.unpack_from("<2I2H", raw, 40) == (1, 16, 1, 8)  # descriptor, not floats
    for dialect in ("auto", "sdk3"):
        (f,), parser = parse([raw], dialect=dialect)
        np.testing.assert_array_equal(f.points[:1], pts.astype(np.float32))
        assert f.dialect == "sdk3" and f.subframe_number == 0


@pytest.mark.parametrize("dialect", DIALECTS)
def test_auto_mode_identifies_every_dialect(dialect) -> None:
    pts = [[0.3, 2.5, 0.2, -1.0], [-0.4, 3.5, -0.1, 0.7]]
    kw = {"snr_db": [15.0, 16.0]} if dialect in ("people_counting_48", "overhead_52") else {
        "snr_db": [15.0, 16.0], "noise_db": [50.0, 51.0]}
    stream = b"".join(encode_frame(dialect, i, pts, **kw) for i in range(3))
    frames, parser = parse([stream])
    assert [f.frame_number for f in frames] == [0, 1, 2]
    assert parser.counters.dialect == dialect


def test_ring_slots_are_reused_and_copy_detaches() -> None:
    stream = b"".join(encode_frame("sdk3", i, [[float(i), 1, 0, 0]]) for i in range(6))
    parser = StreamParser(slots=2)
    held = list(parser.feed(stream))
    assert [f.frame_number for f in held] == [4, 5, 4, 5, 4, 5]  # two slots, overwritten
    parser = StreamParser(slots=2)
    copies = [f.copy() for f in parser.feed(stream)]
    assert [f.frame_number for f in copies] == list(range(6))
    assert [float(f.points[0, 0]) for f in copies] == [float(i) for i in range(6)]


def test_feed_misuse_is_loud_and_an_early_break_loses_nothing_silently() -> None:
    stream = b"".join(encode_frame("sdk3", i, [[0, 1, 0, 0]]) for i in range(5))
    parser = StreamParser()
    parser.feed(stream)  # never iterated
    with pytest.raises(RuntimeError, match="never iterated"):
        parser.feed(b"")
    parser = StreamParser()
    for f in parser.feed(stream):
        assert f.frame_number == 0
        break
    assert list(parser.feed(b"")) == []
    c = parser.counters
    assert c.frames == 1 and c.dropped == {"not_consumed": 4}
    check_accounting(parser)


def test_arrival_time_defaults_to_the_monotonic_clock_and_replay_sets_it() -> None:
    import time

    raw = encode_frame("sdk3", 1, [[0, 1, 0, 0]])
    parser = StreamParser()
    before = time.monotonic_ns()
    (f,) = parser.feed(raw)
    assert before <= f.arrival_ns <= time.monotonic_ns()
    (g,) = parser.feed(raw, arrival_ns=1234)
    assert g.arrival_ns == 1234 and g.stream_offset == len(raw)


def test_from_config_and_warm_up() -> None:
    cfg = RadarConfig(dialect="sdk3", max_points=8, frame_slots=2)
    parser = StreamParser.from_config(cfg)
    parser.warm_up()
    assert parser.counters.frames == 0 and parser.counters.dialect == "sdk3"
    (f,) = parser.feed(encode_frame("sdk3", 3, np.ones((9, 4))))
    assert (f.n_points, f.points_overflow, f.points.shape) == (8, 1, (8, 4))
    with pytest.raises(ValueError, match="dialect"):
        StreamParser("sdk9")


def test_feed_takes_any_bytes_like_object() -> None:
    raw = encode_frame("sdk3", 9, [[0.5, 1.5, 0.0, 0.25]])
    buffer = bytearray(raw)
    for data in (raw, buffer, memoryview(buffer), np.frombuffer(raw, dtype=np.uint8)):
        (f,) = StreamParser("sdk3").feed(data)
        assert f.frame_number == 9
    buffer.extend(b"\0")  # no view of the caller's buffer outlives the feed


def test_the_config_offers_exactly_the_parsers_dialects() -> None:
    import dataclasses

    (field,) = [f for f in dataclasses.fields(RadarConfig) if f.name == "dialect"]
    assert field.metadata["choices"] == ("auto", *DIALECTS)


# ------------------------------------------------------- every capture, counted exactly
#: (file, frames, drops, points): from the captures' README and session-a.index.csv
CAPTURE_COUNTS = [
    (f"{OOB}/clean-15-frames.bin", 15, {}, None),
    (f"{OOB}/session-a.bin", 178, {"truncated": 4}, None),
    (f"{OTHER}/awr6843-area-scanner-44B-header.bin", 1, {}, 26),
    (f"{OTHER}/iwr6843-3d-people-counting-48B-header-3-frames.bin", 3, {}, 19),
    (f"{OTHER}/iwr6843-3d-people-counting-48B-header-4th-truncated.bin", 3,
     {"truncated_at_eof": 1}, 19),
    (f"{OTHER}/iwr6843ods-overhead-52B-header-corrupt-tlv.bin", 0, {"tlv_overrun": 1}, 0),
    (f"{OTHER}/iwrl6432-lsdk5.3-100-frames.bin", 100, {}, 404),
]


@pytest.mark.parametrize(("name", "frames", "dropped", "points"), CAPTURE_COUNTS)
@pytest.mark.parametrize("chunk", [1, 61, 4096, 1 << 20])
def test_every_real_capture_is_counted_exactly(captures, name, frames, dropped, points,
                                               chunk) -> None:
    data = (captures / name).read_bytes()
    got, parser = parse(data[i:i + chunk] for i in range(0, len(data), chunk))
    c = parser.counters
    assert (len(got), c.frames, c.dropped) == (frames, frames, dropped)
    if points is not None:
        assert sum(f.n_points for f in got) == points
    check_accounting(parser)


def test_the_iwrl6432_lsdk_capture_yields_its_points(captures) -> None:
    """Issue 11 item 3: TLV 301 decoded, 302 and 306 skipped by length."""
    data = (captures / OTHER / "iwrl6432-lsdk5.3-100-frames.bin").read_bytes()
    frames, parser = parse([data])
    c = parser.counters
    assert [f.frame_number for f in frames] == list(range(1, 101))
    assert c.tlvs_seen == {301: 96, 302: 100, 306: 100} and c.tlvs_skipped == {302: 100,
                                                                              306: 100}
    assert c.frames_without_points == 4 and c.dialect == "sdk3"
    assert {(f.version, f.platform) for f in frames} == {(0x05030002, 0xA6432)}
    for f in frames:  # an independent decode of every TLV 301
        pos = f.stream_offset + 40
        for _ in range(f.num_tlvs):
            tlv_type, length = struct.unpack_from("<2I", data, pos)
            if tlv_type == 301:
                u_xyz, u_dop, u_snr, u_noise, major, minor = struct.unpack_from(
                    "<4f2H", data, pos + 8)
                raw = np.frombuffer(data, dtype=[("p", "<i2", 4), ("s", "u1"), ("n", "u1")],
                                    count=major + minor, offset=pos + 28)
                assert f.n_points == major + minor and f.point_tlv_type == 301
                xyz = raw["p"][:, :3] * np.float64(u_xyz)
                np.testing.assert_array_equal(f.points[:f.n_points, :3],
                                              xyz.astype(np.float32))
                np.testing.assert_array_equal(f.points[:f.n_points, 3],
                                              (raw["p"][:, 3] * np.float64(u_dop))
                                              .astype(np.float32))
                np.testing.assert_array_equal(f.snr_db[:f.n_points],
                                              (raw["s"] * np.float64(u_snr)).astype(np.float32))
                np.testing.assert_array_equal(f.noise_db[:f.n_points], (
                    raw["n"] * np.float64(u_noise)).astype(np.float32))
            pos += 8 + length
    assert sum(f.n_points for f in frames) == 404 and all(f.has_side_info for f in frames
                                                           if f.n_points)


def test_a_stream_without_point_tlvs_gets_a_warning(captures) -> None:
    from doa_daemon.radar_tlv import point_tlv_warning

    stream = b"".join(encode_frame("sdk3", i, extra_tlvs=[(2, bytes(64)), (6, bytes(24))])
                      for i in range(12))
    _, parser = parse([stream])
    text = point_tlv_warning(parser.counters)
    assert text is not None and "no point cloud in 12 frames" in text and "2, 6" in text
    _, parser = parse([(captures / OTHER / "iwrl6432-lsdk5.3-100-frames.bin").read_bytes()])
    assert point_tlv_warning(parser.counters) is None  # 96 of its 100 frames carry points


# ------------------------------------------------------------- rule 3: lost bytes
def test_a_frame_one_byte_short_is_never_accepted(captures) -> None:
    """Issue 11 item 1: a byte lost inside the last TLV (here the points, last) used to
    be accepted with that TLV shifted and the next magic word's first byte as data."""
    pts = np.array([[0.5, 2.0, 0.1, -1.0], [0.25, 3.0, -0.2, 0.5], [1.0, 4.0, 0.0, 2.0]])
    frames = [encode_frame("sdk3", i, pts + i * 0.01, padding_fill=0x5A) for i in range(3)]
    assert len(frames[1]) == 96 and struct.unpack_from("<I", frames[1], 44)[0] == 48
    for lost in range(40, 96):            # every byte after the header, padding included
        damaged = frames[0] + frames[1][:lost] + frames[1][lost + 1:] + frames[2]
        for chunk in (1, 7, 4096):
            got, parser = parse(damaged[i:i + chunk] for i in range(0, len(damaged), chunk))
            assert [f.frame_number for f in got] == [0, 2], (lost, chunk)
            assert parser.counters.dropped == {"truncated": 1}
    data = (captures / OOB / "clean-15-frames.bin").read_bytes()
    whole, _ = parse([data])
    last = whole[7]
    cut = last.stream_offset + last.total_packet_len - 3   # in the temperature TLV
    got, parser = parse([data[:cut] + data[cut + 1:]])
    assert [f.frame_number for f in got] == [n for n in range(138, 153) if n != 145]
    assert parser.counters.dropped == {"truncated": 1}


def test_a_frame_ending_like_a_magic_word_is_held_then_emitted() -> None:
    raw = encode_frame("sdk3", 1, [[0.0, 2.0, 0.0, 0.0]] * 2, padding_fill=0x02)
    assert raw[-1] == 0x02
    nxt = encode_frame("sdk3", 2, [[0.0, 2.0, 0.0, 0.0]])
    parser = StreamParser()
    assert list(parser.feed(raw, arrival_ns=10)) == []            # held: 02 may begin one
    (f,) = [g.copy() for g in parser.feed(nxt[:7], arrival_ns=20)]
    assert f.frame_number == 1 and f.arrival_ns == 10              # stamped by its last byte
    (g,) = list(parser.feed(nxt[7:], arrival_ns=30))
    assert g.frame_number == 2 and g.arrival_ns == 30
    parser = StreamParser()
    assert list(parser.feed(raw, arrival_ns=10)) == []
    (f,) = parser.flush()                                          # nothing followed
    assert f.frame_number == 1 and f.arrival_ns == 10
    assert parser.counters.dropped == {} and parser.counters.frames == 1
    parser = StreamParser()                                        # a real magic word did
    got = list(parser.feed(raw[:-1] + nxt, 0))
    assert [x.frame_number for x in got] == [2] and parser.counters.dropped == {"truncated": 1}


@st.composite
def lossy_streams(draw):
    """Back-to-back frames (what a radar sends), numbered as a radar numbers them, losing
    bytes the ways a UART overrun and a flaky line lose them (issue 19): 256-byte pieces
    at p = 0.2 or 0.5 (the pieces at any alignment), single bytes at 1e-3 or 1e-2, or
    one to four runs of 1 to 300 bytes anywhere, across frame boundaries and magic
    words included. Returns the dialect, the frames, where each began in the stream,
    the damaged stream and, per damaged byte, the stream position it came from."""
    dialect = draw(st.sampled_from(DIALECTS))
    form = draw(point_forms(dialect))
    specs = numbered(draw(st.lists(frame_specs(dialect, form=form), min_size=2, max_size=8)),
                     draw(st.integers(0, 2**32 - 1)))
    frames = [encode(dialect, s) for s in specs]
    starts = list(np.cumsum([0] + [len(f) for f in frames[:-1]]))
    stream = b"".join(frames)
    rng = random.Random(draw(st.integers(0, 2**32 - 1)))
    keep = np.ones(len(stream), dtype=bool)
    mode = draw(st.sampled_from(("pieces", "bytes", "runs")))
    if mode == "pieces":
        p, phase = draw(st.sampled_from((0.2, 0.5))), draw(st.integers(0, 255))
        for lo in range(-phase, len(stream), 256):
            if rng.random() < p:
                keep[max(lo, 0):lo + 256] = False
    elif mode == "bytes":
        rate = draw(st.sampled_from((1e-3, 1e-2)))
        keep = np.array([rng.random() >= rate for _ in range(len(stream))])
    else:
        for _ in range(draw(st.integers(1, 4))):
            at = draw(st.integers(0, len(stream) - 1))
            keep[at:at + draw(st.integers(1, 300))] = False
    origin = [int(i) for i in np.flatnonzero(keep)]
    return dialect, frames, starts, bytes(stream[i] for i in origin), origin


#: the bytes after a frame that confirm it (rule 3): the next magic word and header
CONFIRMING_BYTES = 52


def check_byte_loss(data, chunk_seed: int | None) -> int:
    """No frame followed by the next frame's magic word and header comes out with a
    changed point, SNR or noise value; every intact frame followed by the end or by
    the next frame's intact header comes out. Parsed as one read, or (``chunk_seed``)
    in random reads. A damaged frame can still come out when its claimed end is less
    than a header before the end of a read, the stream's end included: nothing after
    it confirms it (the radar idles between frames, so the parser does not hold a
    frame for the next one). Returns how many did."""
    dialect, frames, starts, stream, origin = data
    refs = reference_signatures(dialect, frames)
    if chunk_seed is None:
        chunks = [stream]
    else:
        chunks = list(chunked(stream, random.Random(chunk_seed), 600))
    ends = set(np.cumsum([len(c) for c in chunks]).tolist())
    got, parser = parse(chunks, dialect=dialect, **WIDE)
    check_accounting(parser)
    unconfirmed = 0
    for f in got:
        if signature(f) not in refs:
            end = f.stream_offset + f.total_packet_len
            assert any(0 <= e - end < CONFIRMING_BYTES for e in ends), \
                "a damaged frame confirmed by the bytes after it came out with changed values"
            unconfirmed += 1
    yielded = {signature(f) for f in got}
    spans = [(a, a + len(f)) for a, f in zip(starts, frames, strict=True)]
    where = {o: i for i, o in enumerate(origin)}
    for k, (a, b) in enumerate(spans):
        i = where.get(a)
        if i is None or origin[i:i + (b - a)] != list(range(a, b)):
            continue
        if _confirmed(origin, i + (b - a), spans, k, dialect):
            assert refs[k] in yielded, f"intact frame {k} of {len(frames)} lost"
    return unconfirmed


@settings(max_examples=400, deadline=None, suppress_health_check=CORRUPTION_HEALTH)
@given(data=lossy_streams())
def test_byte_loss_anywhere_never_yields_a_frame_with_changed_values(data) -> None:
    check_byte_loss(data, None)


@settings(max_examples=200, deadline=None, suppress_health_check=CORRUPTION_HEALTH)
@given(data=lossy_streams(), seed=st.integers(0, 2**16))
def test_byte_loss_in_random_reads_changes_a_value_only_at_a_read_s_end(data, seed) -> None:
    check_byte_loss(data, seed)




def check_auto_agrees(data, max_missed: int | None = None) -> None:
    """Auto mode against the stream's dialect configured: identical from the first
    frame that tells the dialect (the first with points) on, every frame, every field;
    before it, auto accepts only frames without points (provisionally, when they fit
    several header sizes), each one the configured dialect accepts too with the same
    values, and misses ``max_missed`` at most, or else only frames it dropped as
    ``ambiguous_dialect`` (frames with points that several header sizes explain: the
    hypothesis strategies' sub-frame numbers and zero static counts read as TLVs)."""
    dialect, frames, starts, stream, origin = data
    explicit, _ = parse([stream], dialect=dialect, **WIDE)
    auto, auto_parser = parse([stream], dialect="auto", **WIDE)
    told = next((i for i, f in enumerate(auto) if f.n_points > 0), len(auto))
    cut = auto[told].stream_offset if told < len(auto) else len(stream) + 1
    after = [(f.stream_offset, signature(f)) for f in explicit if f.stream_offset >= cut]
    assert [(f.stream_offset, signature(f)) for f in auto[told:]] == after
    before = {f.stream_offset: f for f in explicit if f.stream_offset < cut}
    for f in auto[:told]:
        e = before.pop(f.stream_offset)
        assert f.n_points == e.n_points == 0
        assert (f.frame_number, f.total_packet_len) == (e.frame_number, e.total_packet_len)
    allowed = (max_missed if max_missed is not None
               else auto_parser.counters.dropped.get("ambiguous_dialect", 0))
    assert len(before) <= allowed, f"auto missed {len(before)} frames before it told the dialect"


@settings(max_examples=300, deadline=None, suppress_health_check=CORRUPTION_HEALTH)
@given(data=lossy_streams())
def test_auto_mode_agrees_with_the_configured_dialect_after_the_first_frame(data) -> None:
    check_auto_agrees(data)


# -- issue 19 item 2's campaign: seeded streams at the issue's loss patterns -----------
def _campaign_stream(rng: random.Random):
    """One stream as :func:`lossy_streams` draws it, from ``rng`` (fast: no hypothesis):
    6 to 14 back-to-back frames of one dialect, 0 to 40 points, side info, a temperature
    TLV now and then; losses: 256-byte pieces at p = 0.2 or 0.5, single bytes at 1e-3
    or 1e-2, or one to four runs of 1 to 300 bytes anywhere."""
    dialect = rng.choice(DIALECTS)
    first = rng.randrange(2**32)
    frames = []
    for k in range(rng.randint(6, 14)):
        n = rng.randint(0, 40)
        pts = np.array([[rng.uniform(-2, 2), rng.uniform(3, 12), rng.uniform(-1, 1),
                         rng.uniform(-5, 5)] for _ in range(n)]).reshape(-1, 4)
        kw: dict = {}
        if dialect in PADDED:
            if rng.random() < 0.7:
                kw["snr_db"] = [round(rng.uniform(5, 40), 1) for _ in range(n)]
                kw["noise_db"] = [round(rng.uniform(50, 90), 1) for _ in range(n)]
            if rng.random() < 0.3:
                kw["extra_tlvs"] = [(9, bytes(rng.randrange(256) for _ in range(28)))]
        else:
            kw["snr_db"] = [round(rng.uniform(5, 40), 1) for _ in range(n)]
        try:
            frames.append(encode_frame(dialect, (first + k) & 0xFFFFFFFF, pts, **kw))
        except ValueError:                  # the payload held the magic word: skip it
            return None
    starts = list(np.cumsum([0] + [len(f) for f in frames[:-1]]))
    stream = b"".join(frames)
    keep = np.ones(len(stream), dtype=bool)
    mode = rng.choice(("pieces", "bytes", "runs"))
    if mode == "pieces":
        p, phase = rng.choice((0.2, 0.5)), rng.randrange(256)
        for lo in range(-phase, len(stream), 256):
            if rng.random() < p:
                keep[max(lo, 0):lo + 256] = False
    elif mode == "bytes":
        rate = rng.choice((1e-3, 1e-2))
        keep = np.array([rng.random() >= rate for _ in range(len(stream))])
    else:
        for _ in range(rng.randint(1, 4)):
            at = rng.randrange(len(stream))
            keep[at:at + rng.randint(1, 300)] = False
    origin = [int(i) for i in np.flatnonzero(keep)]
    return dialect, frames, starts, bytes(stream[i] for i in origin), origin


def run_loss_campaign(streams: int, seed: int) -> dict:
    """Every check of item 2 and 3 on ``streams`` seeded streams: no changed value, no
    intact (confirmed) frame lost, auto agreeing; returns how much damage was met."""
    rng = random.Random(seed)
    done = damaged = at_end = 0
    while done < streams:
        data = _campaign_stream(rng)
        if data is None:
            continue
        at_end += check_byte_loss(data, None)
        check_auto_agrees(data, max_missed=1)
        damaged += len(data[4]) < sum(len(f) for f in data[1])
        done += 1
    return {"streams": done, "damaged": damaged, "changed_at_the_end": at_end}


def test_a_loss_campaign_at_the_issue_s_patterns() -> None:
    got = run_loss_campaign(1_000, seed=19)
    assert got["damaged"] > 900                          # (what there was to survive)
    assert got["changed_at_the_end"] < 0.01 * got["streams"]


@pytest.mark.soak
@pytest.mark.timeout(7200)
def test_a_loss_campaign_of_100_000_streams() -> None:
    """Issue 19's done-when: 10^5 streams, 0 damaged frames with bytes after them
    accepted with changed values (and no confirmed intact frame lost, auto agreeing);
    a stream's last frame, damaged, nothing after it, is the one exception (counted)."""
    got = run_loss_campaign(100_000, seed=1)
    print("\nloss campaign:", got)
    assert got["streams"] == 100_000 and got["changed_at_the_end"] < 0.01 * got["streams"]
