"""OBSTACLE_DISTANCE publication (px4/obstacles) on a virtual clock: the frame path
(core) over a simulated room, the publisher ticked every setpoint period, its
messages encoded by our codec and decoded by pymavlink's own parser."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from doa_daemon.config import Config, ObstacleDistanceConfig, RadarConfig
from doa_daemon.core import Core
from doa_daemon.pipeline.detection.obstacle_map import SECTOR_DEG, SECTORS, UNKNOWN_CM
from doa_daemon.px4.link import MavlinkCodec
from doa_daemon.px4.obstacles import ObstaclePublisher
from doa_daemon.sim.radar import CLEAN_RADAR
from doa_daemon.sim.scene import Room, ThrowScene, scene_frames

TICK_NS = 5_000_000          # the 200 Hz setpoint period
START_NS = 1_000_000_000
#: the simulated radar without multipath ghosts: the check is the room's geometry (a
#: static ghost in the band reads as a near obstacle for one period: README)
RADAR = dataclasses.replace(CLEAN_RADAR, ghost_points_per_frame=0.0)


def room_nearest_m(room: Room, cfg: Config, widen_deg: float = 0.0) -> np.ndarray:
    """Per sector: the nearest wall within its window widened by ``widen_deg`` on each
    side, as far as the simulated radar sees (+-80 deg), the vehicle facing north
    (inf where the radar sees none of it)."""
    half = 0.5 * SECTOR_DEG + cfg.obstacle_distance.sector_margin_deg + widen_deg
    fov = math.degrees(RADAR.fov_azimuth_rad)
    centres = (np.arange(SECTORS) * SECTOR_DEG + 180.0) % 360.0 - 180.0
    return np.array([room.nearest_within_m(max(c - half, -fov), min(c + half, fov))
                     for c in centres])


def check_room_sectors(msgs, room: Room, cfg: Config, covered: np.ndarray) -> None:
    """The decoded OBSTACLE_DISTANCE messages against the room's geometry."""
    # the radar's azimuth error moves a wall's points across a window's edge: along an
    # oblique wall that is a nearer distance, so the lower bound is the nearest wall
    # within the window widened by 2.5 sigma of it
    near = room_nearest_m(room, cfg, 2.5 * math.degrees(RADAR.angle_std_rad))[covered]
    far = room_nearest_m(room, cfg)[covered]
    bin_m = cfg.detection.range_resolution_m
    assert np.isfinite(far).all()          # the radar sees a wall in every one
    readings = []
    for m in msgs:
        assert (m.frame, m.increment, m.increment_f, m.angle_offset) == (
            mavlink.MAV_FRAME_BODY_FRD, 5, 5.0, 0.0)
        assert m.sensor_type == mavlink.MAV_DISTANCE_SENSOR_RADAR
        assert (m.min_distance, m.max_distance) == (20, 1500)
        d = np.array(m.distances, dtype=float)
        assert (d[~covered] == UNKNOWN_CM).all()
        readings.append(d[covered] / 100.0)
    readings = np.array(readings)
    # each sector's typical reading is the wall's distance within one range bin; a
    # single period's nearest of some 30 returns reaches further into the tails of the
    # range and azimuth noise (a real-daemon run of this test beside the whole suite
    # had one more than two bins short of the widened bound): a few of them may be,
    # none lies beyond the wall by more than one bin
    typical = np.median(readings, axis=0)
    assert ((typical >= near - bin_m) & (typical <= far + bin_m)).all(), np.round(typical - far, 2)
    assert (readings <= far + bin_m).all()
    short = readings < near - 2 * bin_m
    assert short.mean() <= 0.01, (short.sum(), readings.size)


class Run:
    """Frames of a room fed at their times, the publisher ticked at 200 Hz."""

    def __init__(self, rate_hz: float = 10.0, duration_s: float = 2.0,
                 gap_s: tuple[float, float] | None = None) -> None:
        self.cfg = Config(radar=RadarConfig(max_points=256),
                          obstacle_distance=ObstacleDistanceConfig(enabled=True,
                                                                   rate_hz=rate_hz))
        self.room = Room()
        self.codec = MavlinkCodec(1, 191)
        self.parser = mavlink.MAVLink(None)
        self.received: list[tuple[int, object]] = []
        self.events: list[tuple[int, str]] = []
        self.now_ns = START_NS
        self.pub = ObstaclePublisher(self.cfg, self._send)
        self.core = Core(self.cfg, observer=self, live_clock=False,
                         clock_ns=lambda: self.now_ns)
        self.core.set_ego(START_NS, (0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
        scene = ThrowScene(ball=False, room=self.room, duration_s=duration_s)
        pending = [(START_NS + int(round(t * 1e9)), data)
                   for t, data in scene_frames(scene, params=RADAR)]
        if gap_s is not None:
            lo, hi = (START_NS + int(g * 1e9) for g in gap_s)
            pending = [(t, d) for t, d in pending if not lo <= t < hi]
        end_ns = START_NS + int(duration_s * 1e9)
        i = 0
        while self.now_ns <= end_ns:
            while i < len(pending) and pending[i][0] <= self.now_ns:
                self.core.set_ego(pending[i][0], (0.0, 0.0, -1.5), (0.0, 0.0, 0.0),
                                  (1.0, 0.0, 0.0, 0.0))
                self.core.feed(pending[i][1], pending[i][0])
                i += 1
            event = self.pub.tick(self.now_ns, self.now_ns // 1000)
            if event is not None:
                self.events.append((self.now_ns, event))
            self.now_ns += TICK_NS

    def on_decision(self, core, frame, cmd, t_ns) -> None:
        if frame is not None:
            self.pub.frame(frame.points, frame.n_points, core.chain.detector, core.frame_ego,
                           t_ns)

    def _send(self, msg) -> bool:
        for m in self.parser.parse_buffer(self.codec.encode(msg)) or []:
            self.received.append((self.now_ns, m))
        return True

    def messages(self):
        return [(t, m) for t, m in self.received if m.get_type() == "OBSTACLE_DISTANCE"]


@pytest.fixture(scope="module")
def steady() -> Run:
    return Run()


def test_the_sectors_are_the_rooms_walls_within_one_range_bin(steady) -> None:
    msgs = [m for _, m in steady.messages()]
    assert len(msgs) >= 15
    check_room_sectors(msgs, steady.room, steady.cfg, steady.pub.map.covered)


def test_the_rate_is_respected_on_the_virtual_clock(steady) -> None:
    times = np.array([t for t, _ in steady.messages()])
    period_ns = int(1e9 / steady.cfg.obstacle_distance.rate_hz)
    # one message per period from the first tick on, none in between
    assert (np.diff(times) == period_ns).all()
    assert len(times) == (steady.now_ns - TICK_NS - START_NS) // period_ns
    fast = Run(rate_hz=20.0, duration_s=1.0)
    t20 = np.array([t for t, _ in fast.messages()])
    assert (np.diff(t20) == 50_000_000).all() and len(t20) == 20


def test_a_stalled_radar_stops_the_messages_and_their_return_resumes_them() -> None:
    run = Run(duration_s=2.5, gap_s=(1.0, 2.0))
    times = np.array([t for t, _ in run.messages()]) - START_NS
    # the period that saw the last frame before the gap is sent, then nothing until a
    # frame comes again: PX4 times its sectors out itself (0.5 s)
    assert not ((times > 1.1e9) & (times < 2.0e9)).any()
    assert ((times > 2.0e9) & (times <= 2.1e9)).any()
    assert [e for _, e in run.events] == ["paused", "resumed"]
    paused_at = run.events[0][0] - START_NS
    assert 1.5e9 <= paused_at <= 1.6e9           # PX4's 0.5 s timeout after the last frame
    assert run.pub.skipped >= 9 and run.pub.send_failed == 0


def test_a_send_that_fails_is_counted() -> None:
    cfg = Config(obstacle_distance=ObstacleDistanceConfig(enabled=True))
    pub = ObstaclePublisher(cfg, lambda msg: False)
    pub.tick(START_NS, 0)
    pub.map.frames = 1          # as if a frame had been folded in
    pub.tick(START_NS + pub.period_ns, 0)
    assert (pub.sent, pub.send_failed) == (0, 1)
