"""The frame path: evasive setpoints go out in the callback that completed the frame."""

from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest

from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.sim.sample import SAMPLE_PATH


class _Sink:
    def __init__(self) -> None:
        self.sent: list[tuple[int, np.ndarray]] = []
        self.ended = 0

    def evasive(self, accel, stamp_ns) -> bool:
        self.sent.append((stamp_ns, accel.copy()))
        return True

    def manoeuvre_ended(self) -> None:
        self.ended += 1


# A 500 kbaud line: 20 us a byte, so the sample's 200 frames span about 2.2 s. A read
# of many frames holds frames that waited for it (up to 0.6 s here): the bound on a
# frame's wait is lifted for the tests of timing and chunking (its own tests follow).
CFG = dataclasses.replace(Config(), radar=dataclasses.replace(Config().radar, data_baud=500_000),
                          avoidance=dataclasses.replace(Config().avoidance,
                                                        max_frame_wait_s=10.0))
NS_PER_BYTE = 20_000


def _feed_sample(chunking: int, seed: int = 0):
    sink = _Sink()
    core = Core(CFG, sink=sink, live_clock=False)
    core.set_ego(1, (0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    data = SAMPLE_PATH.read_bytes()
    rng = random.Random(seed)
    # Each read at the time the line delivered its last byte.
    i, t0 = 0, 1_000_000_000
    while i < len(data):
        n = min(rng.randint(1, chunking), len(data) - i)
        core.feed(data[i:i + n], t0 + (i + n) * NS_PER_BYTE)
        i += n
    return core, sink


def test_every_active_frame_sends_its_command_at_once_with_its_stamp() -> None:
    core, sink = _feed_sample(chunking=4096)
    assert core.frames == 200 and core.triggers >= 1
    assert len(sink.sent) == core.commands_sent > 10
    stamps = [s for s, _ in sink.sent]
    assert stamps == sorted(set(stamps))  # one command per frame, stamped by its arrival
    assert sink.ended >= 1


def test_chunking_does_not_change_the_commands() -> None:
    """Frames that arrive together keep their spacing: dt never collapses to 0."""
    a_core, a = _feed_sample(chunking=7, seed=1)
    b_core, b = _feed_sample(chunking=30_000, seed=2)   # several frames per read
    assert a_core.frames == b_core.frames == 200
    assert a_core.chain.tracker.counters.as_dict() == b_core.chain.tracker.counters.as_dict()
    assert [s for s, _ in a.sent] == [s for s, _ in b.sent]
    for (_, x), (_, y) in zip(a.sent, b.sent):
        assert x.tobytes() == y.tobytes()


def test_coasting_without_frames_expires_the_tracks() -> None:
    sink = _Sink()
    core = Core(Config(), sink=sink, live_clock=False)
    core.set_ego(1, (0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    data = SAMPLE_PATH.read_bytes()
    core.feed(data[: len(data) // 3], 1_000_000_000)  # up to mid-flight
    confirmed = int((core.chain.tracks.status == 2).sum())
    for k in range(Config().tracker.delete_misses + 1):
        core.coast(2_000_000_000 + k * 10_000_000)
    assert confirmed >= 0 and int((core.chain.tracks.status > 0).sum()) == 0
    assert core.coasts == Config().tracker.delete_misses + 1


def test_nothing_is_placed_in_ned_or_anchored_before_the_first_ego_sample() -> None:
    """Frames (and coasting steps) before PX4's first pose are counted and skipped:
    anchoring the nominal path at an unknown (zero) pose pulled the vehicle to the
    origin at 5 m/s^2."""
    sink = _Sink()
    core = Core(CFG, sink=sink, live_clock=False)
    data = SAMPLE_PATH.read_bytes()
    core.coast(500_000_000)
    core.feed(data[:20_000], 1_000_000_000)
    assert core.frames == 0 and core.steps_without_ego >= 2
    assert not core.nominal.anchored and not sink.sent
    core.set_ego(2_000_000_000, (0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    core.feed(data[20_000:], 2_000_000_000 + 20_000 * NS_PER_BYTE)
    assert core.frames > 0 and core.nominal.anchored
    np.testing.assert_allclose(core.nominal.pos_sp_ned_m, (0.0, 0.0, -1.5))


def test_a_frame_held_by_the_parser_keeps_the_time_of_its_last_byte() -> None:
    """radar_tlv rule 3: a frame ending in 0x02 waits for the next bytes; the tracker
    must still see it at the time its own last byte arrived."""
    from doa_daemon.radar_tlv import encode_frame

    held = encode_frame("sdk3", 1, [[0.0, 3.0, 0.0, 1.0]] * 2, padding_fill=0x02)
    nxt = encode_frame("sdk3", 2, [[0.0, 3.0, 0.0, 1.0]] * 2)
    seen: list[int] = []

    class _Observer:
        def on_decision(self, core, frame, cmd, t_ns) -> None:
            seen.append(t_ns)

    core = Core(CFG, observer=_Observer(), live_clock=False)
    core.set_ego(1, (0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert core.feed(held, 1_000_000_000) == 0             # held: 02 may begin a magic word
    assert core.feed(nxt, 1_010_000_000) == 2
    assert seen == [1_000_000_000, 1_010_000_000]


# -- issue 19 item 5: frames that waited in the receive buffer --------------------------
def _sample_frames() -> list[bytes]:
    from doa_daemon.replay import split_frames

    return split_frames(SAMPLE_PATH.read_bytes())


def _served(stall_from_frame: int | None, stall_ms: int):
    """The sample throw on a 3.125 Mbaud line at 10 ms a frame, read every 0.2 ms,
    except that the reader stalls ``stall_ms`` once frame ``stall_from_frame`` is in
    (then reads the backlog a full read at a time, as the service does)."""
    from test_frame_wait import _line, _read

    rng = random.Random(7)
    frames = _sample_frames()
    stream, arrival, last = _line(frames, 10_000_000, rng)
    times, t = [], int(arrival[0])
    stall_at = last[stall_from_frame][1] if stall_from_frame is not None else None
    while t <= int(arrival[-1]) + 1_000_000:
        times.append(t)
        t += 200_000
        if stall_at is not None and t > stall_at:
            t, stall_at = t + stall_ms * 1_000_000, None
    reads, _ = _read(stream, arrival, times, Core(Config()).read_size)
    return reads, last


class _Decisions(_Sink):
    """The sink, and per frame: its number, the wait the core estimated, whether a
    command went out from it."""

    def __init__(self) -> None:
        super().__init__()
        self.frames: list[tuple[int, int, bool]] = []
        self._seen = 0

    def on_decision(self, core, frame, cmd, t_ns) -> None:
        if frame is not None:
            self.frames.append((frame.frame_number, core.last_wait_ns,
                                len(self.sent) > self._seen))
        self._seen = len(self.sent)


def _run_served(reads):
    sink = _Decisions()
    core = Core(Config(), sink=sink, observer=sink, live_clock=False)
    core.set_ego(1, (0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    for t, chunk in reads:
        core.feed(chunk, t)
    return core, sink


@pytest.mark.parametrize("stall_from", [20, 40])
def test_no_evasive_setpoint_comes_from_a_frame_that_waited_too_long(stall_from) -> None:
    """Read as it arrives, the sample throw triggers at frame 31 and the manoeuvre's
    commands go out. With the reader stalled 300 ms from frame 20 (before the trigger)
    or 40 (in the manoeuvre) on, the frames of the backlog update the tracks but none
    starts the manoeuvre or sends a command: every command sent comes from a frame
    whose wait was within avoidance.max_frame_wait_s, and the fresh frames after the
    backlog evade."""
    bound_ns = Config().avoidance.max_frame_wait_s * 1e9
    fresh_core, fresh = _run_served(_served(None, 0)[0])
    assert fresh_core.frames == 200 and fresh_core.frames_stale == 0
    fresh_sent = [n for n, _, sent in fresh.frames if sent]
    assert len(fresh_sent) > 10 and min(fresh_sent) == 31

    core, stalled = _run_served(_served(stall_from, 300)[0])
    assert core.frames == 200
    stale = [n for n, w, _ in stalled.frames if w > bound_ns]
    backlog = set(range(stall_from + 1, stall_from + 26))   # 250 ms of its 300 ms
    assert backlog <= set(stale) and core.frames_stale == len(stale)
    sent = [(n, w) for n, w, s in stalled.frames if s]
    assert sent, "the fresh frames after the backlog must still evade"
    assert all(w <= bound_ns for _, w in sent), sent[:5]
    assert not set(stale) & {n for n, _ in sent}
    after = min(n for n, _ in sent if n > stall_from)
    assert after > max(stale) and core.chain.avoider.counters["manoeuvres"] >= 1
    if stall_from < 31:         # nothing started before the stall, nor in the backlog
        assert min(n for n, _ in sent) == after


def test_a_frame_is_placed_with_the_pose_at_its_measurement_time() -> None:
    """The vehicle flies east at 3 m/s; PX4's samples come every 11 ms, each valid
    8 ms before it arrives. A frame whose last byte arrives at t is placed with the
    pose at t - wire time - radar.measurement_latency_s, interpolated between the
    samples valid around then, not with the newest sample."""
    from doa_daemon.radar_tlv import encode_frame

    core = Core(CFG, live_clock=False)
    core.warm_up()
    v = np.array([0.0, 3.0, 0.0])
    t_rx = 1_000_000_000
    for k in range(20):
        t_valid = 900_000_000 + k * 11_000_000
        core.set_ego(t_valid + 8_000_000, v * t_valid * 1e-9, v, (1.0, 0.0, 0.0, 0.0),
                     t_valid, t_valid)
    frame = encode_frame("sdk3", 1, [[0.0, 3.0, 0.0, 1.0]] * 2)
    core.feed(frame + encode_frame("sdk3", 2, [[0.0, 3.0, 0.0, 1.0]] * 2)[:8], t_rx)
    assert core.frames == 1
    wire_ns = len(frame) * 10 * 10**9 // CFG.radar.data_baud
    t_meas = t_rx - 8 * 10 * 10**9 // CFG.radar.data_baud - wire_ns \
        - CFG.radar.measurement_latency_s * 1e9
    np.testing.assert_allclose(core.frame_ego.pos_ned_m, v * t_meas * 1e-9, atol=1e-6)
    assert not np.allclose(core.ego.pos_ned_m, core.frame_ego.pos_ned_m, atol=1e-3)
