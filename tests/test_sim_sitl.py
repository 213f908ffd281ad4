"""The PX4 stand-in's cascade (sim/px4.py) and the real-time driver (sim/sitl.py)."""

from __future__ import annotations

import math
import os
import socket
import time

import numpy as np
import pytest
from conftest import hover_truth

from doa_daemon.px4 import messages
from doa_daemon.px4.link import MavlinkCodec, mavlink
from doa_daemon.radar_tlv import StreamParser
from doa_daemon.sim.ego_path import EgoPathParams
from doa_daemon.sim.hil import free_udp_port
from doa_daemon.sim.px4 import (
    MODE_HOLD,
    MODE_OFFBOARD,
    MODE_POSCTL,
    PositionControlParams,
    PositionController,
)
from doa_daemon.sim.sitl import LiveRadar, SimPx4, closest_approach
from doa_daemon.sim.throw import throw_at
from doa_daemon.sim.vehicle import DOUBLE_INTEGRATOR, GRAVITY_MPS2, PX4_SITL, Vehicle

NAN3 = np.full(3, np.nan)
ZERO3 = np.zeros(3)


# ------------------------------------------------------------- position control
def test_at_the_setpoint_and_still_the_controller_asks_for_nothing() -> None:
    pc = PositionController()
    a = pc.update(np.array([1.0, 2.0, -1.5]), NAN3, NAN3, np.array([1.0, 2.0, -1.5]),
                  ZERO3, ZERO3, 0.01)
    assert np.allclose(a, 0.0)


def test_the_cascade_is_px4s_p_then_pid() -> None:
    p = PositionControlParams()
    pc = PositionController(p)
    # 1 m north of the setpoint, at rest: v_sp = -K_p, a = K_v v_sp (I starts at 0)
    a = pc.update(ZERO3, NAN3, NAN3, np.array([1.0, 0.0, 0.0]), ZERO3, ZERO3, 0.01)
    assert a[0] == pytest.approx(-p.xy_p * p.xy_vel_p) and a[1] == a[2] == 0.0
    # a velocity-only setpoint is tracked; an acceleration-only axis passes through
    pc.reset()
    a = pc.update(NAN3, np.array([1.0, np.nan, np.nan]), np.array([np.nan, 2.0, np.nan]),
                  ZERO3, ZERO3, ZERO3, 0.01)
    assert a[0] == pytest.approx(p.xy_vel_p) and a[1] == pytest.approx(2.0) and a[2] == 0.0


def test_the_output_is_limited_by_tilt_and_thrust() -> None:
    p = PositionControlParams()
    pc = PositionController(p)
    far = np.array([100.0, 100.0, 100.0])     # far away in every axis, down included
    a = pc.update(ZERO3, NAN3, NAN3, far, ZERO3, ZERO3, 0.01)
    assert math.hypot(a[0], a[1]) == pytest.approx(GRAVITY_MPS2 * math.tan(p.tilt_max_rad))
    assert a[2] == pytest.approx(-p.accel_up_max_mps2)      # climbing at full thrust
    # descending is bounded by the velocity limit first; a feed-forward shows the floor
    a = pc.update(NAN3, NAN3, np.array([0.0, 0.0, 50.0]), ZERO3, ZERO3, ZERO3, 0.01)
    assert a[2] == pytest.approx(p.accel_down_max_mps2)


@pytest.mark.parametrize("params", [DOUBLE_INTEGRATOR, PX4_SITL], ids=["di", "px4_sitl"])
def test_a_one_metre_step_settles_without_ringing(params) -> None:
    v = Vehicle(params, (0.0, 0.0, -1.5))
    pc = PositionController()
    target = np.array([0.0, 1.0, -1.5])
    east = []
    for _ in range(1000):                               # 10 s at 100 Hz
        v.command(pc.update(target, NAN3, NAN3, v.pos, v.vel, v.acc, 0.01))
        v.advance(0.01)
        east.append(float(v.pos[1]))
    east = np.array(east)
    assert abs(east[-1] - 1.0) < 0.02                   # there
    assert east.max() < 1.3                             # overshoot under 30 %
    assert np.argmax(east > 0.9) < 400                  # within 4 s


# --------------------------------------------------------------------- over UDP
class Daemonish:
    """The daemon's side of the link, driven by a test."""

    def __init__(self) -> None:
        self.port = free_udp_port()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", self.port))
        self.sock.settimeout(0.01)
        self.codec = MavlinkCodec(1, 191)
        self.peer = None
        self.inbox: list[mavlink.MAVLink_message] = []

    def send(self, px4: SimPx4, msg) -> None:
        self.sock.sendto(self.codec.encode(msg), px4.sock.getsockname())

    def pump(self, seconds: float, every=None, px4: SimPx4 | None = None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if every is not None:
                self.send(px4, every())
            try:
                self.inbox += self.codec.decode(self.sock.recv(4096), datagram=True)
            except TimeoutError:
                pass

    def of(self, kind: str):
        return [m for m in self.inbox if m.get_type() == kind]

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def link():
    d = Daemonish()
    made = []

    def start(**kw) -> SimPx4:
        px4 = SimPx4(d.port, **kw).start()
        made.append(px4)
        return px4

    yield d, start
    for px4 in made:
        px4.stop()
    d.close()


def _hold(pos=(0.0, 0.0, -1.5)):
    return lambda: messages.position_setpoint(0, 1, 1, pos, 0.0)


#: PX4's ego streams without their noise: the values reported are the truth's
EXACT_EGO = EgoPathParams(position_noise_m=0.0, velocity_noise_mps=0.0, attitude_noise_rad=0.0)


def test_it_reports_like_px4_and_honours_the_requested_rates(link) -> None:
    d, start = link
    px4 = start(ego=EXACT_EGO)
    d.pump(1.2)
    hb = d.of("HEARTBEAT")
    assert hb and hb[-1].custom_mode == MODE_OFFBOARD
    assert hb[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb[-1].autopilot == mavlink.MAV_AUTOPILOT_PX4
    pos = d.of("LOCAL_POSITION_NED")[-1]
    assert (pos.x, pos.y, pos.z) == pytest.approx((0.0, 0.0, -1.5))
    q = d.of("ATTITUDE_QUATERNION")[-1]
    assert (q.q1, q.q2, q.q3, q.q4) == pytest.approx((1.0, 0.0, 0.0, 0.0))
    d.send(px4, messages.request_message_interval(1, 1, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                                  100.0))
    d.inbox.clear()
    d.pump(1.0)
    acks = d.of("COMMAND_ACK")
    assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert px4.rates_hz[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(100.0)
    assert len(d.of("LOCAL_POSITION_NED")) > 2 * len(d.of("ATTITUDE_QUATERNION")) * 0.5


def test_an_acceleration_setpoint_acts_after_the_dead_time_and_tilts_it(link) -> None:
    d, start = link
    px4 = start()
    d.pump(0.3, _hold(), px4)
    sent = px4.now_s()
    d.pump(0.4, lambda: messages.acceleration_setpoint(0, 1, 1, (0.0, 5.0, 0.0)), px4)
    truth = px4.truth()
    arrival = next(t for t, m in px4.messages("SET_POSITION_TARGET_LOCAL_NED")
                   if m.type_mask == messages.TYPE_MASK_ACCELERATION)
    assert arrival >= sent
    moving = truth[np.abs(truth[:, 8]) > 0.05, 0]
    assert moving.size and moving[0] >= arrival + PX4_SITL.dead_time_s - 0.002
    assert truth[-1, 8] > 1.0 and truth[-1, 5] > 0.1      # east: accelerating, moving
    _, _, _, q = px4.snapshot()
    assert abs(q[1]) > 0.01                                # rolled towards east
    assert px4.setpoints[messages.TYPE_MASK_ACCELERATION] > 0


def test_a_position_setpoint_is_flown_to(link) -> None:
    d, start = link
    px4 = start()
    d.pump(4.0, _hold((0.0, 1.0, -2.0)), px4)
    _, pos, vel, _ = px4.snapshot()
    assert np.linalg.norm(pos - (0.0, 1.0, -2.0)) < 0.15 and np.linalg.norm(vel) < 0.5


def test_outside_offboard_or_disarmed_setpoints_do_not_move_it(link) -> None:
    d, start = link
    px4 = start(custom_mode=MODE_POSCTL)
    d.pump(0.8, lambda: messages.acceleration_setpoint(0, 1, 1, (0.0, 8.0, 0.0)), px4)
    _, pos, _, _ = px4.snapshot()
    assert np.linalg.norm(pos - (0.0, 0.0, -1.5)) < 0.01
    px4.armed = False
    px4.custom_mode = MODE_OFFBOARD
    d.pump(0.5, lambda: messages.acceleration_setpoint(0, 1, 1, (0.0, 8.0, 0.0)), px4)
    _, pos, _, _ = px4.snapshot()
    assert np.linalg.norm(pos - (0.0, 0.0, -1.5)) < 0.01
    assert not d.of("HEARTBEAT")[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_offboard_is_granted_only_to_a_streaming_companion_and_lost_without_it(link) -> None:
    d, start = link
    px4 = start(custom_mode=MODE_POSCTL)
    d.send(px4, messages.set_offboard_mode(1, 1))          # nothing streams yet
    d.pump(0.2)
    assert px4.custom_mode == MODE_POSCTL and px4.mode_requests[-1][1] is False
    d.pump(0.5, _hold(), px4)
    d.send(px4, messages.set_offboard_mode(1, 1))
    d.pump(0.2, _hold(), px4)
    assert px4.custom_mode == MODE_OFFBOARD and px4.mode_requests[-1][1] is True
    d.pump(1.4)                                            # the stream stops
    assert px4.custom_mode == MODE_HOLD and px4.failsafes == 1


def test_unusable_setpoints_are_ignored_and_counted(link) -> None:
    d, start = link
    px4 = start()
    bad_frame = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_BODY_NED, messages.TYPE_MASK_ACCELERATION,
        0, 0, 0, 0, 0, 0, 0.0, 9.0, 0.0, 0, 0)
    other_target = messages.acceleration_setpoint(0, 7, 1, (0.0, 9.0, 0.0))
    force = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, messages.TYPE_MASK_ACCELERATION | 512, 0, 0, 0, 0, 0, 0, 0.0, 9.0, 0.0, 0, 0)
    for msg in (bad_frame, other_target, force):
        d.send(px4, msg)
    d.pump(0.3)
    assert px4.ignored == 3
    _, pos, _, _ = px4.snapshot()
    assert np.linalg.norm(pos - (0.0, 0.0, -1.5)) < 0.01


# ------------------------------------------------------------------------ radar
def test_the_live_radar_frames_the_scene_and_sees_a_ball(link, tmp_path) -> None:
    d, start = link
    px4 = start()
    radar = LiveRadar(str(tmp_path / "radar"), px4).start()
    import tty

    fd = os.open(radar.link, os.O_RDONLY | os.O_NONBLOCK)
    tty.setraw(fd)                     # as pyserial opens it: no line discipline
    parser = StreamParser("auto", max_points=152)
    frames = []
    try:
        radar.throw_at_vehicle(8.0, in_s=0.2, miss_m=0.3)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            try:
                data = os.read(fd, 65536)
            except BlockingIOError:
                time.sleep(0.002)
                continue
            for f in parser.feed(data, time.monotonic_ns()):
                frames.append(f.points[:f.n_points].copy())
    finally:
        os.close(fd)
        radar.stop()
    assert len(frames) >= 50 and radar.frames_written >= len(frames)
    # the ball comes at about 8 m/s: points with a radial velocity near -8 m/s
    fast = [f for f in frames if (f[:, 3] < -5.0).any()]
    assert len(fast) >= 10


def test_closest_approach_of_a_still_vehicle_is_the_throws_own() -> None:
    target = np.array([0.0, 0.0, -1.5])
    throw = throw_at(target, target + (5.0, 0.0, 0.0), 8.0, miss_m=0.3, gravity_mps2=9.81,
                     t0_s=0.5)
    truth = hover_truth(target)
    t = truth[:, 0]
    approach = closest_approach(throw, truth)
    t_ref, d_ref = throw.closest_approach(target)
    assert approach.distance_m == pytest.approx(d_ref, abs=0.005)
    assert approach.t_s == pytest.approx(t_ref, abs=0.002)
    assert np.allclose(approach.evasion_ned_m, 0.0)
    assert closest_approach(throw, truth[t < 0.4]) is None
