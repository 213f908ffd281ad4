"""The relay (px4/relay.py): forwarding both ways unchanged, the nominal it feeds, the
guard on relayed setpoints, the lost application's hold, mode changes refused during a
manoeuvre; its configuration. The end to end flight: tests/test_px4_relay_e2e.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config, Px4Config, config_from_mapping
from doa_daemon.errors import ConfigError
from doa_daemon.pipeline.ego import EgoState
from doa_daemon.px4.guard import SetpointGuard
from doa_daemon.px4.link import MavlinkCodec, mavlink
from doa_daemon.px4.nominal import NominalController
from doa_daemon.px4.relay import EARTH_RADIUS_M, Relay
from doa_daemon.px4.signing import SignatureChecker, SigningClock

APP = (245, 190)          # MAVSDK's ids
MS = 1_000_000
POS_VEL = 64 | 128 | 256 | 2048
POS_ONLY = 8 | 16 | 32 | 64 | 128 | 256 | 2048
VEL_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048
ACC_ONLY = 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 2048


class Endpoint:
    """What the relay writes to (the PX4 or the application side): frames kept."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def send_frame(self, frame) -> bool:
        self.frames.append(bytes(frame))
        return True


class Log:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict]] = []

    def _add(self, event: str, **fields) -> None:
        self.events.append((event, fields))

    info = warning = error = _add

    def names(self) -> list[str]:
        return [e for e, _ in self.events]


class Rig:
    def __init__(self, *, secret: bytes | None = None, **px4) -> None:
        cfg = Config()
        cfg = dataclasses.replace(cfg, px4=dataclasses.replace(
            cfg.px4, nominal="relay", relay_connection="udpin:127.0.0.1:0", **px4))
        self.cfg = cfg
        self.ego = EgoState()
        self.ego.assign((1.0, 2.0, -1.5), (0.0, 0.0, 0.0),
                        (math.cos(0.25), 0.0, 0.0, math.sin(0.25)), 1)   # yaw 0.5 rad
        self.nominal = NominalController(cfg.px4)
        self.guard = SetpointGuard(cfg.avoidance.a_max_mps2, cfg.px4.position_limit_m)
        self.vehicle = Endpoint()
        self.manoeuvre = False
        self.anchors: list[int] = []
        self.log = Log()
        self.vehicle_codec = (MavlinkCodec(1, 191, secret=secret, clock=SigningClock(None))
                              if secret else MavlinkCodec(1, 191))
        self.relay = Relay(cfg, nominal=self.nominal, ego=self.ego, guard=self.guard,
                           manoeuvre=lambda: self.manoeuvre, anchor=self.anchors.append,
                           vehicle=lambda: self.vehicle, vehicle_codec=self.vehicle_codec,
                           log=self.log)
        self.app_side = Endpoint()
        self.relay.endpoint = self.app_side
        self.app = MavlinkCodec(*APP)        # the application's own encoder
        self.px4 = MavlinkCodec(1, 1)        # PX4's

    def send(self, msg, t_ns: int = 0) -> bytes:
        """The application sends ``msg``: its frame, decoded by the relay's codec."""
        frame = self.app.encode(msg)
        (decoded,) = self.relay.codec.decode(frame, datagram=True)
        self.relay.from_app(decoded, t_ns)
        return frame

    def from_px4(self, msg) -> bytes:
        frame = self.px4.encode(msg)
        (decoded,) = self.vehicle_codec.decode(frame, datagram=True)
        self.relay.from_vehicle(decoded)
        return frame


def local(x=0.0, y=0.0, z=-1.5, vx=0.0, vy=0.0, vz=0.0, ax=0.0, ay=0.0, az=0.0,
          mask=POS_VEL, frame=mavlink.MAV_FRAME_LOCAL_NED, yaw=0.0):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, x, y, z, vx, vy, vz, ax, ay, az, yaw, 0.0)


def command(cmd: int, *params: float):
    p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
    return mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p)


SET_OFFBOARD = (mavlink.MAV_CMD_DO_SET_MODE, 1.0, 6.0)


# ------------------------------------------------------------- forwarding unchanged
_other_messages = st.one_of(
    st.builds(lambda n: mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, n, 4, 3),
        st.integers(0, 2**32 - 1)),
    st.builds(lambda i: mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_XY_VEL_MAX", i),
              st.integers(-1, 1000)),
    st.builds(lambda n: mavlink.MAVLink_mission_count_message(1, 1, n, 0), st.integers(0, 500)),
    st.builds(lambda f: command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, f),
              st.sampled_from([0.0, 1.0])),
    st.builds(lambda x, y: local(x, y), st.floats(-100, 100), st.floats(-100, 100)),
    st.builds(lambda lat, lon: mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY, lat, lon, 10.0,
        0, 0, 0, 0, 0, 0, 0, 0), st.integers(-90 * 10**7, 90 * 10**7),
        st.integers(-180 * 10**7, 180 * 10**7)),
    st.just(mavlink.MAVLink_set_attitude_target_message(
        0, 1, 1, 0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.5)),
)


@settings(max_examples=50, deadline=None)
@given(st.lists(_other_messages, min_size=1, max_size=20))
def test_outside_a_manoeuvre_every_frame_reaches_px4_byte_for_byte(messages) -> None:
    """The application's frames reach PX4 as they were sent: header (its system and
    component ids, its sequence numbers) and payload, in order."""
    r = Rig()
    sent = [r.send(m) for m in messages]
    assert r.vehicle.frames == sent
    assert [f[4] for f in r.vehicle.frames] == [i & 0xFF for i in range(len(sent))]
    assert all((f[5], f[6]) == APP for f in r.vehicle.frames)
    assert r.relay.counters.to_vehicle == r.relay.counters.from_app == len(sent)


def test_px4_s_frames_reach_the_application_unchanged_and_unknown_ids_too() -> None:
    r = Rig()
    r.vehicle_codec.keep_unknown = True            # as the service wires it
    frames = [r.from_px4(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3)),
              r.from_px4(mavlink.MAVLink_local_position_ned_message(5, 1.0, 2.0, -1.5,
                                                                    0.1, 0.0, 0.0))]
    # CURRENT_MODE (id 436), which pymavlink's common dialect lacks, as PX4 sends it
    header = bytes((0xFD, 9, 0, 0, 7, 1, 1)) + (436).to_bytes(3, "little")
    body = header + bytes(range(9))
    crc = mavlink.x25crc(body[1:] + bytes((193,))).crc
    current_mode = body + crc.to_bytes(2, "little")
    (unknown,) = r.vehicle_codec.decode(current_mode, datagram=True)
    assert unknown.get_srcSystem() == 1 and unknown.get_seq() == 7
    r.relay.from_vehicle(unknown)
    assert r.app_side.frames == [*frames, current_mode]
    # ...and the application's own frames of such ids reach PX4 too
    (back,) = r.relay.codec.decode(current_mode, datagram=True)
    r.relay.from_app(back, 0)
    assert r.vehicle.frames == [current_mode]


def test_where_the_daemon_signs_forwarded_frames_are_re_signed_unchanged_inside() -> None:
    secret = bytes(range(1, 33))
    r = Rig(secret=secret)
    frame = r.send(local(3.0, 4.0))
    (out,) = r.vehicle.frames
    assert out[2] & 1 and len(out) == len(frame) + 13        # signed now
    assert out[:2] == frame[:2] and out[3:10] == frame[3:10]    # ids, sequence, msg id
    assert out[10:len(frame) - 2] == frame[10:-2]               # the payload
    checker = SignatureChecker(secret)
    assert checker.check(out, *APP) == "ok"
    # PX4's codec (with the key) reads it as the application's message
    px4 = MavlinkCodec(1, 1, secret=secret, require_signed=True)
    (msg,) = px4.decode(out, datagram=True)
    assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.x) == (*APP, 3.0)
    # a MAVLink 1 frame cannot be signed: dropped, counted
    v1 = mavlink.MAVLink(None, srcSystem=APP[0], srcComponent=APP[1])
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(v1, force_mavlink1=True)
    (decoded,) = r.relay.codec.decode(hb, datagram=True)
    r.relay.from_app(decoded, 0)
    assert r.relay.counters.unsignable_dropped == 1 and len(r.vehicle.frames) == 1


def test_the_application_never_sees_the_daemon_s_own_messages() -> None:
    """Only what PX4 sends goes to the application: the relay has no path for the
    daemon's HEARTBEAT, setpoints or telemetry (they go through the vehicle endpoint)."""
    r = Rig()
    r.send(local())
    r.relay.in_charge(10 * MS)
    assert r.app_side.frames == []


# ------------------------------------------------------------- the nominal it feeds
def test_a_setpoint_is_followed_as_the_nominal_through_the_daemon_s_pd_law() -> None:
    r = Rig()
    kp, kd = r.cfg.px4.nominal_kp_per_s2, r.cfg.px4.nominal_kd_per_s
    r.ego.vel_ned_mps[:] = (0.2, 0.0, 0.0)
    r.send(local(1.5, 2.0, -1.5, 0.0, 0.3, 0.0))                 # position + velocity
    r.nominal.update(r.ego, 0.0)
    a = r.nominal.accel_nominal_ned_mps2
    np.testing.assert_allclose(a, (kp * 0.5 - kd * 0.2, kd * 0.3, 0.0), atol=1e-12)
    r.send(local(vx=1.0, mask=VEL_ONLY))                          # velocity only
    r.nominal.update(r.ego, 0.0)
    np.testing.assert_allclose(a, (kd * 0.8, 0.0, 0.0), atol=1e-12)
    r.send(local(ax=0.5, ay=-0.5, az=0.1, mask=ACC_ONLY))         # acceleration only
    r.nominal.update(r.ego, 0.0)
    np.testing.assert_allclose(a, (0.5, -0.5, 0.1), atol=1e-12)
    r.send(mavlink.MAVLink_set_attitude_target_message(           # attitude: brake
        0, 1, 1, 0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.5))
    r.nominal.update(r.ego, 0.0)
    np.testing.assert_allclose(a, (-kd * 0.2, 0.0, 0.0), atol=1e-12)
    # saturated as the path's
    r.send(local(100.0, 2.0, -1.5, mask=POS_ONLY))
    r.nominal.update(r.ego, 0.0)
    assert np.linalg.norm(a) == pytest.approx(r.cfg.px4.nominal_accel_limit_mps2)


def test_body_offset_and_global_setpoints_are_turned_into_local_ned() -> None:
    r = Rig()
    yaw = 0.5
    r.send(local(1.0, 0.0, 0.0, mask=POS_ONLY, frame=mavlink.MAV_FRAME_BODY_OFFSET_NED))
    np.testing.assert_allclose(r.nominal.target_pos_ned_m,
                               (1.0 + math.cos(yaw), 2.0 + math.sin(yaw), -1.5), atol=1e-12)
    r.send(local(vx=1.0, mask=VEL_ONLY, frame=mavlink.MAV_FRAME_BODY_NED))
    np.testing.assert_allclose(r.nominal.target_vel_ned_mps, (math.cos(yaw), math.sin(yaw),
                                                              0.0), atol=1e-12)
    r.send(local(0.5, 0.0, 0.0, mask=POS_ONLY, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED))
    np.testing.assert_allclose(r.nominal.target_pos_ned_m, (1.5, 2.0, -1.5))

    def global_sp(frame, alt):
        return mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, frame, POS_ONLY, 473_977_420 + 900, 85_455_940, alt, 0, 0, 0,
            0, 0, 0, 0, 0)

    r.send(global_sp(mavlink.MAV_FRAME_GLOBAL_INT, 500.0))       # no origin yet: brake
    assert np.isnan(r.nominal.target_pos_ned_m).all()
    r.from_px4(mavlink.MAVLink_gps_global_origin_message(473_977_420, 85_455_940, 488_000))
    r.send(global_sp(mavlink.MAV_FRAME_GLOBAL_INT, 490.0))
    north = math.radians(900e-7) * EARTH_RADIUS_M                 # 0.1 m
    np.testing.assert_allclose(r.nominal.target_pos_ned_m, (north, 0.0, -2.0), atol=1e-9)
    r.send(global_sp(mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 2.0))   # needs home
    assert math.isnan(r.nominal.target_pos_ned_m[2])
    r.from_px4(mavlink.MAVLink_home_position_message(0, 0, 0, 0.0, 0.0, -0.1,
                                                     (1, 0, 0, 0), 0, 0, 0))
    r.send(global_sp(mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 2.0))
    assert r.nominal.target_pos_ned_m[2] == pytest.approx(-2.1)


# ------------------------------------------------------------- manoeuvres
def test_during_a_manoeuvre_setpoints_are_withheld_then_handed_back_at_once() -> None:
    r = Rig()
    first = r.send(local(1.0, 2.0), 0)
    r.manoeuvre = True
    assert not r.relay.in_charge(10 * MS)
    r.send(local(1.2, 2.0), 20 * MS)
    latest = r.send(local(1.4, 2.0), 40 * MS)
    assert r.vehicle.frames == [first]                     # withheld...
    np.testing.assert_allclose(r.nominal.target_pos_ned_m, (1.4, 2.0, -1.5))   # ...followed
    r.manoeuvre = False                                    # it settled
    assert r.relay.in_charge(50 * MS)
    assert r.vehicle.frames == [first, latest]             # the latest, unchanged, at once
    assert r.relay.in_charge(60 * MS) and len(r.vehicle.frames) == 2   # once
    c = r.relay.counters
    assert (c.setpoints_withheld, c.handbacks, c.setpoints_forwarded) == (2, 1, 2)
    assert "relay_control_returned" in r.log.names()


def test_a_mode_change_during_a_manoeuvre_is_refused_with_an_ack_the_app_understands() -> None:
    r = Rig()
    r.from_px4(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3))
    px4_seq = r.app_side.frames[-1][4]
    r.manoeuvre = True
    r.send(command(*SET_OFFBOARD))
    assert r.vehicle.frames == []
    (ack_frame,) = r.app_side.frames[1:]
    (ack,) = MavlinkCodec(*APP).decode(ack_frame, datagram=True)
    assert ack.get_type() == "COMMAND_ACK" and ack.command == mavlink.MAV_CMD_DO_SET_MODE
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)   # PX4's name
    assert (ack.target_system, ack.target_component) == APP
    assert ack.get_seq() == (px4_seq + 1) & 0xFF
    for cmd in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
        r.send(command(cmd))
    r.send(mavlink.MAVLink_set_mode_message(1, 1, 6 << 16))        # no ack: dropped
    assert r.vehicle.frames == [] and r.relay.counters.commands_refused == 4
    assert r.log.names().count("relay_command_refused") == 4
    arm = r.send(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0))
    assert r.vehicle.frames == [arm]                               # the kill switch passes
    r.manoeuvre = False
    mode = r.send(command(*SET_OFFBOARD))
    assert r.vehicle.frames == [arm, mode]


def test_a_stream_rate_that_would_starve_the_ego_state_is_denied() -> None:
    r = Rig()
    lpn = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    for interval_us in (1e5, 0.0, -1.0):                   # 10 Hz, default, off
        r.send(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, interval_us))
    assert r.vehicle.frames == [] and r.relay.counters.intervals_refused == 3
    acks = [m for f in r.app_side.frames for m in MavlinkCodec(*APP).decode(f, True)]
    assert {a.result for a in acks} == {mavlink.MAV_RESULT_DENIED}
    faster = r.send(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 2500.0))   # 400 Hz
    other = r.send(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 1e6))        # 1 Hz GPI
    assert r.vehicle.frames == [faster, other]


# ------------------------------------------------------------- the guard
@pytest.mark.parametrize("msg, reason", [
    (local(math.nan), "not_finite"),
    (local(vy=math.inf), "not_finite"),
    (local(2000.0), "position_out_of_limits"),
    (local(ax=50.0, mask=ACC_ONLY), "acceleration_out_of_limits"),
    (local(yaw=4.0), "yaw_out_of_limits"),
    (mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 6, POS_ONLY, 95 * 10**7, 0, 10.0, 0, 0, 0, 0, 0, 0, 0, 0),
     "position_out_of_limits"),
    (mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0, (2.0, 0.0, 0.0, 0.0),
                                                 0, 0, 0, 0.5), "attitude_not_a_rotation"),
    (mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0, (1.0, 0.0, 0.0, 0.0),
                                                 0, 0, 0, 1.5), "thrust_out_of_limits"),
    (mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0, (1.0, 0.0, 0.0, 0.0),
                                                 math.nan, 0, 0, 0.5), "not_finite"),
], ids=lambda x: x if isinstance(x, str) else "")
def test_a_setpoint_the_guard_refuses_is_dropped_counted_and_not_followed(msg, reason) -> None:
    r = Rig()
    good = r.send(local(1.0, 2.0), 0)
    r.send(msg, 10 * MS)
    assert r.vehicle.frames == [good]
    assert r.relay.counters.setpoints_refused == 1
    assert r.guard.counts == {f"relayed_{reason}": 1}
    np.testing.assert_allclose(r.nominal.target_pos_ned_m, (1.0, 2.0, -1.5))
    assert r.log.names().count("relay_setpoint_refused") == 1


def test_a_nan_in_a_field_px4_does_not_read_passes() -> None:
    r = Rig()
    frame = r.send(local(1.0, 2.0, -1.5, math.nan, math.nan, math.nan, mask=POS_ONLY))
    assert r.vehicle.frames == [frame] and not r.guard.counts


def test_refused_setpoints_that_persist_end_in_the_daemon_s_hold() -> None:
    r = Rig()
    r.send(local(1.0, 2.0), 0)
    for k in range(1, 20):                                  # 50 ms apart: 0.95 s of NaN
        r.send(local(math.nan), k * 50 * MS)
        r.relay.in_charge(k * 50 * MS)
    assert r.relay.counters.setpoints_refused == 19
    assert r.relay.counters.timeouts == 1 and r.anchors == [550 * MS]
    assert r.log.names().count("relay_setpoint_refused") == 1   # logged once


# ------------------------------------------------------------- the lost application
def test_a_silent_application_is_lost_after_the_timeout_and_the_daemon_holds() -> None:
    r = Rig(relay_timeout_s=0.3)
    assert not r.relay.in_charge(0)                         # never heard: the daemon's
    r.send(local(1.0, 2.0), 100 * MS)
    assert r.relay.in_charge(100 * MS) and r.relay.in_charge(400 * MS)
    assert r.nominal.following
    assert not r.relay.in_charge(401 * MS)                  # lost
    assert not r.nominal.following and r.anchors == [401 * MS]
    assert r.log.names().count("relay_application_lost") == 1
    assert not r.relay.in_charge(500 * MS) and r.anchors == [401 * MS]   # once
    r.send(local(1.0, 2.0), 600 * MS)                       # back
    assert r.relay.in_charge(600 * MS) and r.nominal.following
    assert r.relay.counters.timeouts == 1


def test_lost_during_a_manoeuvre_the_hold_is_where_the_manoeuvre_ends() -> None:
    r = Rig(relay_timeout_s=0.3)
    r.send(local(1.0, 2.0), 0)
    r.manoeuvre = True
    assert not r.relay.in_charge(500 * MS)
    assert r.anchors == [] and not r.nominal.following
    r.manoeuvre = False
    assert not r.relay.in_charge(900 * MS)
    assert r.anchors == [900 * MS]
    assert r.relay.counters.handbacks == 0                 # nothing handed to a lost app


# ------------------------------------------------------------- configuration
@pytest.mark.parametrize("px4, fragment", [
    ({"nominal": "relay"}, "needs the application's endpoint"),
    ({"relay_connection": "udpin:127.0.0.1:14541"}, "only used with nominal = 'relay'"),
    ({"nominal": "relay", "relay_connection": "tcp:127.0.0.1:5760"}, "accepted: serial:DEVICE:BAUD"),
    ({"nominal": "relay", "relay_connection": "udpin:0.0.0.0:14540",
      "connection": "udpin:0.0.0.0:14540"}, "the vehicle's own endpoint"),
])
def test_relay_configuration_errors_name_the_key(px4, fragment) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_mapping({"px4": px4}, "doa.toml")
    assert info.value.key == "px4.relay_connection"
    assert fragment in info.value.reason and "doa.toml" in str(info.value)


def test_relay_timeout_is_validated_and_a_good_relay_config_loads() -> None:
    with pytest.raises(ConfigError) as info:
        config_from_mapping({"px4": {"nominal": "relay", "relay_timeout_s": 0.0,
                                     "relay_connection": "udpin:127.0.0.1:14541"}}, "doa.toml")
    assert info.value.key == "px4.relay_timeout_s"
    cfg = config_from_mapping({"px4": {"nominal": "relay",
                                       "relay_connection": "udpout:127.0.0.1:14541"}}, "x")
    assert cfg.px4.relay_connection == "udpout:127.0.0.1:14541"
    assert Px4Config().relay_timeout_s < 1.0               # below PX4's COM_OF_LOSS_T


# ------------------------------------------------------------- the stream yields
class _Out:
    ready = True

    def __init__(self) -> None:
        self.sent: list[str] = []

    def acceleration(self, accel, stamp_ns) -> bool:
        self.sent.append("acceleration")
        return True

    def position(self, pos, yaw, stamp_ns) -> bool:
        self.sent.append("position")
        return True


class _InCharge:
    def __init__(self) -> None:
        self.value = True

    def in_charge(self, now_ns: int) -> bool:
        return self.value


def test_the_stream_carries_nothing_of_ours_while_the_application_is_in_charge() -> None:
    from doa_daemon.core import Core
    from doa_daemon.px4.offboard import OffboardPolicy
    from doa_daemon.px4.vehicle import VehicleMonitor, VehicleStatus
    from doa_daemon.stream import RELAYED, SetpointStream

    cfg = Rig().cfg
    core = Core(cfg)
    monitor = VehicleMonitor(cfg.px4, core.ego)
    core.ego.assign((0.0, 0.0, -1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 1)
    policy = OffboardPolicy(cfg.px4)
    monitor.status = VehicleStatus(heartbeats=1, base_mode=128, custom_mode=6 << 16,
                                   link_up=True)
    policy.observe(monitor.status)
    out, relay = _Out(), _InCharge()
    stream = SetpointStream(cfg.px4, core, monitor, policy, out, relay=relay)
    assert stream.tick(1, 1) == RELAYED and out.sent == []
    relay.value = False                                     # lost: our hold
    assert stream.tick(2, 2) == "nominal" and out.sent == ["position"]
    relay.value = True
    core.evasive_active, core.evasive_stamp_ns = True, 3    # a manoeuvre is always ours
    assert stream.tick(3, 3) == "evasive" and out.sent[-1] == "acceleration"
    core.evasive_active = False
    stream.final_hold(4)                                    # and the exit's last hold
    assert out.sent[-1] == "position"
