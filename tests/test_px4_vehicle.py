"""Vehicle monitor: ego state from PX4 messages, heartbeat-based link state."""

from __future__ import annotations

from doa_daemon.config import Px4Config
from doa_daemon.px4.link import MavlinkCodec, mavlink
from doa_daemon.px4.vehicle import VehicleMonitor


def _from_vehicle(msg, system=1, component=1):
    codec = MavlinkCodec(system, component)
    return MavlinkCodec(9, 9).decode(codec.encode(msg))[0]


def test_ego_state_and_link_transitions() -> None:
    mon = VehicleMonitor(Px4Config(heartbeat_timeout_s=1.0))
    hb = _from_vehicle(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED | 1, 6 << 16, mavlink.MAV_STATE_ACTIVE, 3))
    assert mon.on_message(hb, 1_000) == "link_up"
    assert mon.status.armed and mon.status.offboard
    assert mon.on_message(hb, 2_000) is None
    mon.on_message(_from_vehicle(mavlink.MAVLink_local_position_ned_message(
        0, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)), 3_000)
    mon.on_message(_from_vehicle(mavlink.MAVLink_attitude_quaternion_message(
        0, 2.0, 0.0, 0.0, 0.0, 0, 0, 0)), 3_000)  # not unit: normalised
    assert list(mon.ego.pos_ned_m) == [1.0, 2.0, -3.0]
    assert list(mon.ego.q_ned_from_body) == [1.0, 0.0, 0.0, 0.0]
    assert mon.ego_fresh(3_000 + 100_000_000)
    assert not mon.ego_fresh(3_000 + 300_000_000)
    assert mon.check_link(1_000 + 900_000_000) is None
    assert mon.check_link(2_000 + 1_100_000_000) == "link_lost"
    assert mon.check_link(2_000 + 1_200_000_000) is None  # reported once
    assert mon.on_message(hb, 5_000_000_000) == "link_up"


def test_other_systems_are_ignored() -> None:
    mon = VehicleMonitor(Px4Config())
    pos = _from_vehicle(mavlink.MAVLink_local_position_ned_message(0, 9, 9, 9, 0, 0, 0),
                        system=2)
    mon.on_message(pos, 1)
    assert mon.ignored_foreign == 1 and mon.ego.pos_t_ns == 0


def test_degenerate_quaternion_keeps_previous_attitude() -> None:
    mon = VehicleMonitor(Px4Config())
    mon.on_message(_from_vehicle(mavlink.MAVLink_attitude_quaternion_message(
        0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0)), 10)
    assert mon.ego.att_t_ns == 0 and list(mon.ego.q_ned_from_body) == [1, 0, 0, 0]


# ------------------------------------------------------------------ sample times
from doa_daemon.px4.vehicle import BootClock  # noqa: E402

MS = 1_000_000


def test_boot_clock_takes_the_fastest_sample_as_the_offset() -> None:
    """Samples stamped by the autopilot's boot clock arrive 2-40 ms late (a loaded
    link): each is placed at its stamp plus the least delay seen, never later than its
    arrival, and a delayed one does not move the offset."""
    clock = BootClock()
    offset = 7_000 * MS                                  # our clock = boot + 7 s
    delays = [20, 2, 35, 5, 40, 2, 11]
    slack = clock.max_drift * 100 * MS                   # what drift may add in 0.1 s
    for k, d in enumerate(delays):
        boot = (100 + 10 * k) * MS
        valid = clock.valid_ns(boot, boot + offset + d * MS)
        assert valid <= boot + offset + d * MS
        if k >= 1:                                       # after the 2 ms sample
            assert abs(valid - (boot + offset + 2 * MS)) <= slack
    assert abs(clock.offset_ns - (offset + 2 * MS)) <= slack


def test_boot_clock_follows_drift_slowly_and_restarts_on_a_reboot() -> None:
    clock = BootClock(max_drift_ppm=100.0)
    clock.valid_ns(0, 5_000 * MS)
    # our clock runs faster by 50 ppm: after 100 s the difference grew by 5 ms
    valid = clock.valid_ns(100_000 * MS, 105_000 * MS + 5 * MS)
    assert valid == 105_000 * MS + 5 * MS                # followed (within 100 ppm)
    # the autopilot reboots: its clock starts again near zero
    valid = clock.valid_ns(50 * MS, 200_000 * MS)
    assert clock.reboots == 1 and valid == 200_000 * MS


def test_the_monitor_stamps_ego_samples_with_their_validity_time() -> None:
    mon = VehicleMonitor(Px4Config())
    rx = 9_000 * MS
    mon.on_message(_from_vehicle(mavlink.MAVLink_local_position_ned_message(
        1_000, 1.0, 2.0, -3.0, 0, 0, 0)), rx)
    mon.on_message(_from_vehicle(mavlink.MAVLink_attitude_quaternion_message(
        1_010, 1.0, 0.0, 0.0, 0.0, 0, 0, 0)), rx + 30 * MS)     # 20 ms later on the link
    assert mon.ego.pos_valid_ns == rx and mon.ego.pos_t_ns == rx
    assert abs(mon.ego.att_valid_ns - (rx + 10 * MS)) <= mon.clock.max_drift * 30 * MS
    assert mon.ego.att_t_ns == rx + 30 * MS
