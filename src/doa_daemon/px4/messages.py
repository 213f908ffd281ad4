"""The MAVLink messages we send to PX4, built from plain numbers.

Setpoints are SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED (1):

- position (nominal path): type_mask 2552 = ignore velocity (8|16|32), acceleration
  (64|128|256) and yaw rate (2048); position and yaw are used;
- acceleration only (evasion): type_mask 3135 = ignore position (1|2|4), velocity
  (8|16|32), yaw (1024) and yaw rate (2048); the acceleration bits and the force bit
  (512) clear: PX4 takes it as an acceleration and holds its heading
  (../notes/px4-offboard.md, measured in SITL);
- velocity only (a stop, used by the setpoint guard when it has no position to
  hold yet): type_mask 3527 = ignore position (1|2|4), acceleration (64|128|256),
  yaw (1024) and yaw rate (2048); a zero velocity makes PX4 brake where it is.

OBSTACLE_DISTANCE (the radar's static returns for PX4's Collision Prevention) is
sent in MAV_FRAME_BODY_FRD with 5 degree sectors from the front
(:mod:`~doa_daemon.pipeline.detection.obstacle_map` says why that layout).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "PX4_CUSTOM_MAIN_MODE_OFFBOARD",
    "TYPE_MASK_ACCELERATION",
    "TYPE_MASK_POSITION",
    "TYPE_MASK_VELOCITY",
    "acceleration_setpoint",
    "heartbeat",
    "named_value",
    "obstacle_distance",
    "position_setpoint",
    "request_message_interval",
    "set_offboard_mode",
    "velocity_setpoint",
]

TYPE_MASK_POSITION = 8 | 16 | 32 | 64 | 128 | 256 | 2048          # 2552
TYPE_MASK_ACCELERATION = 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 2048    # 3135
TYPE_MASK_VELOCITY = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048     # 3527
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


def heartbeat() -> mavlink.MAVLink_message:
    """Our 1 Hz HEARTBEAT as an onboard controller (not an autopilot)."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
        mavlink.MAV_STATE_ACTIVE, 3)


def position_setpoint(time_boot_ms: int, target_system: int, target_component: int,
                      pos_ned_m, yaw_rad: float) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component,
        mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_POSITION,
        float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]),
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(yaw_rad), 0.0)


def acceleration_setpoint(time_boot_ms: int, target_system: int, target_component: int,
                          accel_ned_mps2) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component,
        mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_ACCELERATION,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        float(accel_ned_mps2[0]), float(accel_ned_mps2[1]), float(accel_ned_mps2[2]),
        0.0, 0.0)


def velocity_setpoint(time_boot_ms: int, target_system: int, target_component: int,
                      vel_ned_mps) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component,
        mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_VELOCITY,
        0.0, 0.0, 0.0, float(vel_ned_mps[0]), float(vel_ned_mps[1]), float(vel_ned_mps[2]),
        0.0, 0.0, 0.0, 0.0, 0.0)


def request_message_interval(target_system: int, target_component: int, message_id: int,
                             rate_hz: float) -> mavlink.MAVLink_message:
    """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 interval [us]."""
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        float(message_id), 1e6 / rate_hz, 0, 0, 0, 0, 0)


def set_offboard_mode(target_system: int, target_component: int) -> mavlink.MAVLink_message:
    """MAV_CMD_DO_SET_MODE with base mode 'custom' and PX4's custom main mode OFFBOARD."""
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, mavlink.MAV_CMD_DO_SET_MODE, 0,
        float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_CUSTOM_MAIN_MODE_OFFBOARD),
        0, 0, 0, 0, 0)


def named_value(time_boot_ms: int, name: str, value: float) -> mavlink.MAVLink_message:
    """NAMED_VALUE_FLOAT (name at most 10 characters), shown by QGroundControl's
    MAVLink Inspector and plottable there."""
    if len(name) > 10:
        raise ValueError(f"NAMED_VALUE_FLOAT name {name!r} is longer than 10 characters")
    return mavlink.MAVLink_named_value_float_message(time_boot_ms & 0xFFFFFFFF,
                                                     name.encode("ascii"), float(value))


def obstacle_distance(time_usec: int, distances_cm, min_distance_cm: int,
                      max_distance_cm: int) -> mavlink.MAVLink_message:
    """OBSTACLE_DISTANCE from the radar: 72 sectors of 5 deg clockwise from the front
    (sector 0 straight ahead), body frame (MAV_FRAME_BODY_FRD); ``increment`` and
    ``increment_f`` both 5 so that every PX4 release reads the same layout."""
    step = 360 // len(distances_cm)
    return mavlink.MAVLink_obstacle_distance_message(
        time_usec & 0xFFFFFFFFFFFFFFFF, mavlink.MAV_DISTANCE_SENSOR_RADAR,
        [int(d) for d in distances_cm], step, int(min_distance_cm), int(max_distance_cm),
        increment_f=float(step), angle_offset=0.0, frame=mavlink.MAV_FRAME_BODY_FRD)
