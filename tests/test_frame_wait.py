"""The frame-wait estimate: a lower bound of how long each frame sat in the receive buffer.

The oracle is a byte-level model of the line: the radar sends frame k from
``t_k = k T (+ jitter)`` at the baud rate, the kernel buffers what arrives, and the
reader takes ``min(read_size, what has arrived)`` at its own times, so each frame's
true wait (read time minus the arrival of its last byte) is known. The estimate runs
in the real :class:`~doa_daemon.core.Core` (its arrival estimate, then
:class:`~doa_daemon.frame_wait.FrameWait`).
"""

from __future__ import annotations

import dataclasses
import random

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.radar_tlv import encode_frame

BAUD = 3_125_000
NS_PER_BYTE = 10 * 10**9 // BAUD        # 3.2 us
T_NS = 10_000_000                       # the configured frame period
JITTER_NS = int(Config().radar.output_jitter_s * 1e9)


def _cfg(frame_period_s: float = 0.010) -> Config:
    base = Config()
    return dataclasses.replace(base, radar=dataclasses.replace(
        base.radar, data_baud=BAUD, frame_period_s=frame_period_s, dialect="sdk3"))


class _Waits:
    """Observer: (frame number, estimated wait) of every frame the core processed."""

    def __init__(self) -> None:
        self.rows: list[tuple[int, int]] = []

    def on_decision(self, core, frame, cmd, t_ns) -> None:
        if frame is not None:
            self.rows.append((frame.frame_number, core.last_wait_ns))


def _frames(n: int, rng: random.Random, first: int = 0) -> list[bytes]:
    """``n`` frames numbered from ``first``, 100 B to 2.5 kB (a range profile's worth)."""
    return [encode_frame("sdk3", first + k, extra_tlvs=[(2, bytes(rng.randrange(60, 2400)))])
            for k in range(n)]


def _line(frames: list[bytes], period_ns: int, rng: random.Random, jitter_ns: int = 0,
          t0_ns: int = 1_000_000_000):
    """The stream and the arrival time of each byte: frame k from k T + jitter (at most
    what leaves the frame inside its period: a radar that keeps up with itself)."""
    stream = bytearray()
    arrival = []
    last = []                       # (end offset, arrival of the last byte) per frame
    for k, raw in enumerate(frames):
        room = period_ns - len(raw) * NS_PER_BYTE      # a frame and its jitter fit a period
        assert room > 0, "frames must fit their period"
        start = t0_ns + k * period_ns + rng.randint(0, min(jitter_ns, room - 1))
        arrival += [start + (i + 1) * NS_PER_BYTE for i in range(len(raw))]
        stream += raw
        last.append((len(stream), arrival[-1]))
    return bytes(stream), np.array(arrival), last


def _read(stream: bytes, arrival: np.ndarray, read_times_ns, read_size: int):
    """What the reader gets: at each time, min(read_size, the bytes arrived and unread)."""
    pos, out = 0, []
    for t in read_times_ns:
        avail = int(np.searchsorted(arrival, t, side="right"))
        n = min(read_size, avail - pos)
        if n > 0:
            out.append((t, stream[pos:pos + n]))
            pos += n
    return out, pos


def _prompt(arrival: np.ndarray) -> list[int]:
    """A reader that reads every 0.2 ms from the first byte to the last."""
    return [*range(int(arrival[0]), int(arrival[-1]), 200_000), int(arrival[-1])]


def _run(cfg: Config, reads) -> tuple[Core, list[tuple[int, int]]]:
    waits = _Waits()
    core = Core(cfg, observer=waits, live_clock=False)
    core.set_ego(1, (0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    for t, chunk in reads:
        core.feed(chunk, t)
    return core, waits.rows


def _truth(reads, last) -> list[int]:
    """Each frame's true wait: when the read holding its last byte came, minus then."""
    ends, truth = np.cumsum([len(c) for _, c in reads]), []
    for end, t_last in last:
        i = int(np.searchsorted(ends, end, side="left"))
        if i < len(reads):
            truth.append(reads[i][0] - t_last)
    return truth


def test_frames_read_as_they_arrive_waited_nothing() -> None:
    rng = random.Random(1)
    stream, arrival, last = _line(_frames(60, rng), T_NS, rng, JITTER_NS)
    reads, _ = _read(stream, arrival, _prompt(arrival),
                     Core(_cfg()).read_size)
    _, rows = _run(_cfg(), reads)
    assert len(rows) == 60 and max(w for _, w in rows) < 0.3e6   # under one read's 0.2 ms


def test_a_stalled_frame_path_sees_how_long_each_frame_waited() -> None:
    """The loop stalls 300 ms mid-stream; then it reads the backlog one full read at a
    time (a frame or two each): every frame of the backlog is seen to have waited,
    within the allowed jitter and its own wire time, though no read holds more than
    two of them."""
    rng = random.Random(2)
    stream, arrival, last = _line(_frames(100, rng), T_NS, rng)
    t_stall = int(arrival[0]) + 400_000_000
    prompt = list(range(int(arrival[0]), t_stall, 200_000))
    after = [t_stall + 300_000_000 + 100_000 * i for i in range(4000)]
    read_size = Core(_cfg()).read_size
    reads, _ = _read(stream, arrival, prompt + after, read_size)
    _, rows = _run(_cfg(), reads)
    truth = _truth(reads, last)
    assert len(rows) == len(truth) == 100
    waited = [(w, true) for (_, w), true in zip(rows, truth, strict=True) if true > 50e6]
    assert len(waited) >= 20
    for w, true in waited:
        assert true - JITTER_NS - 2_600 * NS_PER_BYTE - 0.1 * T_NS <= w <= true
    assert sum(len(c) == read_size for _, c in reads) >= 10       # read a read at a time


def test_a_frame_path_that_stays_behind_is_seen_behind() -> None:
    """The reader takes one full read every 25 ms, slower than the radar sends (a
    starved process): the backlog grows, and the estimate follows it up."""
    rng = random.Random(3)
    stream, arrival, last = _line(_frames(200, rng), T_NS, rng, JITTER_NS)
    read_size = Core(_cfg()).read_size
    t0 = int(arrival[0])
    prompt = list(range(t0, t0 + 200_000_000, 200_000))
    slow = range(t0 + 200_000_000, t0 + 20 * 10**9, 25_000_000)
    reads, _ = _read(stream, arrival, [*prompt, *slow], read_size)
    _, rows = _run(_cfg(), reads)
    truth = _truth(reads, last)
    pairs = list(zip([w for _, w in rows], truth))
    assert all(w <= true for w, true in pairs)
    late = [(w, true) for w, true in pairs if true > 200e6]
    assert late and all(w >= true - JITTER_NS - 0.05 * true for w, true in late)


def test_a_radar_slower_than_configured_is_measured_not_taken_for_a_backlog() -> None:
    """The radar runs at 40 ms while frame_period_s says 10 ms: read as they arrive, the
    frames waited nothing, and once the period is measured none is said to have waited
    more than the jitter allowed for (the shortest spacing may lack that much)."""
    rng = random.Random(4)
    stream, arrival, last = _line(_frames(40, rng), 4 * T_NS, rng, JITTER_NS)
    reads, _ = _read(stream, arrival, _prompt(arrival),
                     Core(_cfg()).read_size)
    core, rows = _run(_cfg(), reads)
    assert all(w <= JITTER_NS for _, w in rows[2:]), rows[:5]
    assert core.frame_wait.period_ns >= 4 * T_NS - JITTER_NS


def test_a_restarted_radar_numbers_anew_and_is_not_taken_for_old() -> None:
    """After a restart (frame numbers from 0 again, a second later) the first frames are
    fresh: a numbering that goes back gives no period bound."""
    rng = random.Random(5)
    before = _frames(30, rng, first=500)
    after = _frames(30, rng, first=0)
    s1, a1, _ = _line(before, T_NS, rng)
    s2, a2, _ = _line(after, T_NS, rng, t0_ns=int(a1[-1]) + 10**9)
    stream, arrival = s1 + s2, np.concatenate([a1, a2])
    reads, _ = _read(stream, arrival, _prompt(arrival),
                     Core(_cfg()).read_size)
    _, rows = _run(_cfg(), reads)
    assert [n for n, _ in rows] == list(range(500, 530)) + list(range(30))
    assert all(w < 0.3e6 for _, w in rows)


@st.composite
def _schedules(draw):
    """A radar (period up to the configured one, jitter within output_jitter_s) and a
    reader that reads promptly, stalls, or falls behind, in any order."""
    seed = draw(st.integers(0, 2**20))
    rng = random.Random(seed)
    period = draw(st.integers(T_NS // 2, T_NS))
    n = draw(st.integers(5, 60))
    frames = [encode_frame("sdk3", 7 + k, extra_tlvs=[(2, bytes(rng.randrange(
        0, min(2400, period // NS_PER_BYTE - 200))))]) for k in range(n)]
    jitter = draw(st.integers(0, JITTER_NS))
    stream, arrival, last = _line(frames, period, rng, jitter)
    t, end, times = int(arrival[0]), int(arrival[-1]) + 5 * 10**8, []
    while t < end:
        kind = draw(st.sampled_from(("prompt", "stall", "slow")))
        span = draw(st.integers(1, 100)) * 1_000_000
        step = {"prompt": 200_000, "stall": span, "slow": 25_000_000}[kind]
        times += list(range(t, t + span, step))
        t += span
    return stream, arrival, last, times + [end]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_schedules())
def test_the_estimate_never_says_a_frame_waited_longer_than_it_did(schedule) -> None:
    stream, arrival, last, times = schedule
    reads, _ = _read(stream, arrival, times, Core(_cfg()).read_size)
    _, rows = _run(_cfg(), reads)
    truth = _truth(reads, last)
    assert len(rows) == len(truth)
    for (_, w), true in zip(rows, truth, strict=True):
        assert 0 <= w <= true
