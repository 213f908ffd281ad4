"""A closed-loop PX4 stand-in and a live radar, for running the real daemon without hardware.

:class:`SimPx4` plays PX4 on UDP loopback, as PX4 SITL's offboard link would: it
flies a :class:`~doa_daemon.sim.vehicle.Vehicle` in real time (integrated by the
wall clock, 1 ms steps), takes the daemon's SET_POSITION_TARGET_LOCAL_NED, and
reports what the vehicle does:

- **setpoints** (MAV_FRAME_LOCAL_NED): each of position, velocity and
  acceleration is used when its type_mask bits are clear, as PX4 does. Acceleration
  only (type_mask 3135, the evasive command) goes to the vehicle as it is; position
  (2552, the nominal hold) goes through :class:`PositionController`, PX4's cascade
  p -> v_sp (P, saturated) -> a_sp (PID, tilt- and thrust-limited), with PX4's
  multicopter defaults (:class:`PositionControlParams`). The vehicle model adds the
  dead time and the tilt-rate-limited response (``sim.vehicle``). A setpoint with
  the force bit, another frame, or another target system is ignored and counted;
- **modes**: setpoints act only while ``armed`` and in OFFBOARD; in any other
  mode the vehicle holds where it was (a pilot in position mode, sticks centred).
  ``armed`` and ``custom_mode`` are attributes a test sets to play the pilot;
  MAV_CMD_DO_SET_MODE to OFFBOARD is accepted only while setpoints stream (newer
  than 0.5 s, PX4 wants > 2 Hz). In OFFBOARD, no setpoint for ``offboard_loss_s``
  (PX4's COM_OF_LOSS_T, 1 s) is the offboard-loss failsafe: the mode becomes HOLD
  (AUTO_LOITER) and the vehicle holds (PX4 without RC would return home);
- **telemetry**: HEARTBEAT at 1 Hz (quadrotor, PX4, armed flag, custom mode),
  LOCAL_POSITION_NED and ATTITUDE_QUATERNION (the tilt included, from
  ``Vehicle.q_ned_from_body``) at PX4's onboard-link rates until
  MAV_CMD_SET_MESSAGE_INTERVAL asks for others; COMMAND_ACK for each command.

:class:`LiveRadar` is the radar's data UART: every frame period it places the
scripted throws (``sim.throw``) and a static room, as seen from the vehicle's
*current* pose and attitude, through :class:`~doa_daemon.sim.radar.RadarModel`,
encodes the frame (``radar_tlv.encode_frame``, AWR2944 SDK 3.x header) and writes
it into a pty at the configured baud (``sim.hil.RadarPty``). A frame is the
scene at the instant it is made; its bytes then take their wire time.

Ground truth is kept for a report: the vehicle's state at every physics step
(:meth:`SimPx4.truth`) and each ball's analytic flight (:class:`Throw`);
:func:`closest_approach` gives when and how close a ball came.

Everything runs in threads of the calling process; the daemon is a subprocess
(``sim.hil.DaemonProcess``) or PX4's place is taken by this module for a real
daemon started by hand.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from doa_daemon.config import MountingConfig
from doa_daemon.px4.link import MavlinkCodec, mavlink
from doa_daemon.px4.messages import TYPE_MASK_ACCELERATION, TYPE_MASK_POSITION
from doa_daemon.radar_tlv import encode_frame
from doa_daemon.sim.hil import RadarPty, UdpPeer
from doa_daemon.sim.radar import RadarModel, RadarModelParams, SimObject
from doa_daemon.sim.scene import AWR2944_PLATFORM, MCUPLUS_SDK_VERSION
from doa_daemon.sim.throw import Throw, throw_at
from doa_daemon.sim.vehicle import GRAVITY_MPS2, PX4_SITL, Vehicle, VehicleParams

__all__ = ["MODE_HOLD", "MODE_OFFBOARD", "MODE_POSCTL", "Approach", "LiveRadar",
           "PositionControlParams", "PositionController", "SimPx4", "closest_approach"]

#: PX4 custom_mode values as HEARTBEAT carries them (main mode << 16 | sub mode << 24).
MODE_POSCTL = 3 << 16
MODE_OFFBOARD = 6 << 16
MODE_HOLD = (4 << 16) | (3 << 24)      # AUTO_LOITER

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED
_IGNORE_POS = 1 | 2 | 4
_IGNORE_VEL = 8 | 16 | 32
_IGNORE_ACC = 64 | 128 | 256
_FORCE = 512
# PX4's default stream rates on an onboard link [Hz] (until SET_MESSAGE_INTERVAL)
_DEFAULT_RATES_HZ = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
                     mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0}


@dataclass(frozen=True)
class PositionControlParams:
    """PX4's multicopter position control gains and limits (``MPC_*`` defaults)."""

    xy_p: float = 0.95             # MPC_XY_P [1/s]
    z_p: float = 1.0               # MPC_Z_P [1/s]
    xy_vel_p: float = 1.8          # MPC_XY_VEL_P_ACC [1/s]
    xy_vel_i: float = 0.4          # MPC_XY_VEL_I_ACC [1/s^2]
    xy_vel_d: float = 0.2          # MPC_XY_VEL_D_ACC [-]
    z_vel_p: float = 4.0           # MPC_Z_VEL_P_ACC [1/s]
    z_vel_i: float = 2.0           # MPC_Z_VEL_I_ACC [1/s^2]
    z_vel_d: float = 0.0           # MPC_Z_VEL_D_ACC [-]
    xy_vel_max_mps: float = 12.0   # MPC_XY_VEL_MAX
    z_vel_max_up_mps: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_down_mps: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = math.radians(45.0)   # MPC_TILTMAX_AIR
    thrust_hover: float = 0.5      # MPC_THR_HOVER
    thrust_min: float = 0.12       # MPC_THR_MIN
    thrust_max: float = 1.0        # MPC_THR_MAX

    @property
    def accel_up_max_mps2(self) -> float:
        """Upward acceleration at full thrust: (T_max / T_hover - 1) g."""
        return (self.thrust_max / self.thrust_hover - 1.0) * GRAVITY_MPS2

    @property
    def accel_down_max_mps2(self) -> float:
        """Downward acceleration at minimum thrust: (1 - T_min / T_hover) g."""
        return (1.0 - self.thrust_min / self.thrust_hover) * GRAVITY_MPS2


class PositionController:
    """PX4's cascade, per axis, for a setpoint whose unused parts are NaN.

        v_sp = K_p (p_sp - p) + v_ff               (position given; v_ff if given)
        v_sp <- |v_sp,xy| <= v_xy,max, -v_up,max <= v_sp,z <= v_down,max
        a_sp = K_v (v_sp - v) + I - K_d a + a_ff   (velocity known; a_ff if given)
        a_sp <- |a_sp,xy| <= g tan(tilt_max), -a_up,max <= a_sp,z <= a_down,max
        I   += K_i e dt,  e = (v_sp - v) - 2 / K_v (a_sp - sat(a_sp))   (horizontal)

    An axis with neither position nor velocity takes the acceleration as given.
    ``a`` is the vehicle's present acceleration (PX4's D term acts on the
    velocity's derivative). Reference: PX4 ``PositionControl.cpp``.
    """

    def __init__(self, params: PositionControlParams | None = None) -> None:
        self.params = params or PositionControlParams()
        self.integral = np.zeros(3)

    def reset(self) -> None:
        self.integral[:] = 0.0

    def update(self, pos_sp, vel_sp, acc_sp, pos, vel, acc, dt_s: float) -> np.ndarray:
        p = self.params
        kp = (p.xy_p, p.xy_p, p.z_p)
        kv = (p.xy_vel_p, p.xy_vel_p, p.z_vel_p)
        ki = (p.xy_vel_i, p.xy_vel_i, p.z_vel_i)
        kd = (p.xy_vel_d, p.xy_vel_d, p.z_vel_d)
        v_sp = np.full(3, np.nan)
        for i in range(3):
            if math.isfinite(pos_sp[i]):
                v_sp[i] = kp[i] * (pos_sp[i] - pos[i])
                if math.isfinite(vel_sp[i]):
                    v_sp[i] += vel_sp[i]
            elif math.isfinite(vel_sp[i]):
                v_sp[i] = vel_sp[i]
        vh = math.hypot(v_sp[0], v_sp[1])
        if math.isfinite(vh) and vh > p.xy_vel_max_mps:
            v_sp[:2] *= p.xy_vel_max_mps / vh
        if math.isfinite(v_sp[2]):
            v_sp[2] = min(max(v_sp[2], -p.z_vel_max_up_mps), p.z_vel_max_down_mps)
        a = np.zeros(3)
        err = np.zeros(3)
        for i in range(3):
            ff = acc_sp[i] if math.isfinite(acc_sp[i]) else 0.0
            if math.isfinite(v_sp[i]):
                err[i] = v_sp[i] - vel[i]
                a[i] = kv[i] * err[i] + self.integral[i] - kd[i] * acc[i] + ff
            else:
                a[i] = ff
                self.integral[i] = 0.0
        limited = self._limit(a)
        # anti-windup as PX4's: horizontally the tracking form (Rundqwist), the error
        # less 2 / K_v times the saturation; vertically no integration that would
        # push a saturated thrust further, and |I_z| <= g
        for i in range(2):
            err[i] -= 2.0 / kv[i] * (a[i] - limited[i])
        if limited[2] != a[2] and err[2] * a[2] > 0.0:
            err[2] = 0.0
        for i in range(3):
            if math.isfinite(v_sp[i]):
                self.integral[i] += ki[i] * err[i] * dt_s
        self.integral[2] = min(max(self.integral[2], -GRAVITY_MPS2), GRAVITY_MPS2)
        return limited

    def _limit(self, a: np.ndarray) -> np.ndarray:
        p = self.params
        out = a.copy()
        out[2] = min(max(out[2], -p.accel_up_max_mps2), p.accel_down_max_mps2)
        h_max = GRAVITY_MPS2 * math.tan(p.tilt_max_rad)
        h = math.hypot(out[0], out[1])
        if h > h_max:
            out[:2] *= h_max / h
        return out


@dataclass
class _Setpoint:
    pos: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    acc: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    yaw_rad: float = math.nan
    t_s: float = -math.inf       # sim time it arrived


class SimPx4(UdpPeer):
    """PX4 on UDP loopback flying a simulated vehicle in real time (module docstring).

    ``daemon_port``: where the daemon listens (``px4.connection = udpin:127.0.0.1:PORT``).
    Sim time :meth:`now_s` is ``time.monotonic()`` minus the start.
    """

    def __init__(self, daemon_port: int, *, params: VehicleParams = PX4_SITL,
                 pos_ned_m=(0.0, 0.0, -1.5), yaw_rad: float = 0.0, armed: bool = True,
                 custom_mode: int = MODE_OFFBOARD,
                 control: PositionControlParams | None = None,
                 offboard_loss_s: float = 1.0, physics_hz: float = 500.0,
                 system_id: int = 1, component_id: int = 1) -> None:
        self.daemon_addr = ("127.0.0.1", daemon_port)
        self.vehicle = Vehicle(params, pos_ned_m)
        self.yaw_rad = yaw_rad
        self.armed = armed
        self.custom_mode = custom_mode
        self.controller = PositionController(control)
        self.offboard_loss_s = offboard_loss_s
        self.physics_period_s = 1.0 / physics_hz
        self.system_id = system_id
        self.codec = MavlinkCodec(system_id, component_id)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.rates_hz = dict(_DEFAULT_RATES_HZ)
        self.heartbeat_enabled = True
        self.setpoints = {TYPE_MASK_ACCELERATION: 0, TYPE_MASK_POSITION: 0, "other": 0}
        self.ignored = 0              # setpoints not for us, or not usable
        self.failsafes = 0
        self.mode_requests: list[tuple[float, bool]] = []   # (t_s, accepted)
        self.received: list[tuple[float, mavlink.MAVLink_message]] = []
        self._sp = _Setpoint()
        self._hold = np.array(pos_ned_m, dtype=float)
        self._lock = threading.Lock()
        self._truth: list[tuple[float, ...]] = []
        self._snapshot = (0.0, self.vehicle.pos.copy(), self.vehicle.vel.copy(),
                          self.vehicle.q_ned_from_body(yaw_rad))
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._threads = [threading.Thread(target=self._physics_loop, daemon=True),
                         threading.Thread(target=self._recv_loop, daemon=True)]

    # ------------------------------------------------------------------ life cycle
    def start(self) -> SimPx4:
        self.vehicle.advance(self.vehicle.params.step_s)   # compile/load its kernel now
        self.vehicle.t_s = 0.0
        self._t0 = time.monotonic()
        return super().start()

    def now_s(self) -> float:
        return time.monotonic() - self._t0

    @property
    def offboard(self) -> bool:
        return (self.custom_mode >> 16) & 0xFF == 6

    # ------------------------------------------------------------------ what it knows
    def snapshot(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """(t_s, pos_ned_m, vel_ned_mps, q_ned_from_body) of the latest physics step."""
        with self._lock:
            return self._snapshot

    def truth(self) -> np.ndarray:
        """Every physics step: rows (t_s, pos N E D [m], vel [m/s], acc [m/s^2])."""
        with self._lock:
            return np.array(self._truth, dtype=float).reshape(-1, 10)

    def messages(self, kind: str | None = None) -> list[tuple[float, mavlink.MAVLink_message]]:
        with self._lock:
            items = list(self.received)
        return [r for r in items if kind is None or r[1].get_type() == kind]

    # ------------------------------------------------------------------ physics
    def _physics_loop(self) -> None:
        v = self.vehicle
        step = v.params.step_s
        steps_done = 0
        next_hb = 0.0
        next_msg = dict.fromkeys(self.rates_hz, 0.0)
        while not self._stop.is_set():
            now = self.now_s()
            target = int(now / step)
            if target > steps_done:
                dt = (target - steps_done) * step
                self._command(now, dt)
                v.advance(dt)
                steps_done = target
                snap = (v.t_s, v.pos.copy(), v.vel.copy(), v.q_ned_from_body(self.yaw_rad))
                with self._lock:
                    self._snapshot = snap
                    self._truth.append((v.t_s, *snap[1], *snap[2], *v.acc))
            if now >= next_hb:
                next_hb = now + 1.0
                if self.heartbeat_enabled:
                    self._send_heartbeat()
            for msg_id, rate in list(self.rates_hz.items()):
                if rate > 0 and now >= next_msg.get(msg_id, 0.0):
                    next_msg[msg_id] = now + 1.0 / rate
                    self._send_state(msg_id, now)
            time.sleep(max(0.0, self.physics_period_s - (self.now_s() - now)))

    def _command(self, now: float, dt: float) -> None:
        """Choose this step's acceleration command from the mode and the setpoint."""
        v = self.vehicle
        with self._lock:
            sp = self._sp
            streamed = math.isfinite(sp.t_s)       # before any setpoint: hold, no failsafe
            if self.offboard and streamed and now - sp.t_s > self.offboard_loss_s:
                # offboard loss failsafe (COM_OF_LOSS_T): hold where it is
                self.custom_mode = MODE_HOLD
                self.failsafes += 1
                self._hold = v.pos.copy()
            flying = self.armed and self.offboard and streamed
            if flying:
                pos_sp, vel_sp, acc_sp = sp.pos.copy(), sp.vel.copy(), sp.acc.copy()
                if math.isfinite(sp.yaw_rad):
                    self.yaw_rad = sp.yaw_rad
                self._hold = v.pos.copy()
        if not self.armed:
            v.command((0.0, 0.0, 0.0))
            self.controller.reset()
            return
        if not flying:
            pos_sp, vel_sp, acc_sp = self._hold, np.full(3, np.nan), np.full(3, np.nan)
        if np.isnan(pos_sp).all() and np.isnan(vel_sp).all():
            self.controller.reset()
            v.command(np.nan_to_num(acc_sp))       # acceleration only: as it is
            return
        v.command(self.controller.update(pos_sp, vel_sp, acc_sp, v.pos, v.vel, v.acc, dt))

    # ------------------------------------------------------------------ MAVLink
    def _send_heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        self._send(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, self.custom_mode,
            mavlink.MAV_STATE_ACTIVE, 3))

    def _send_state(self, msg_id: int, now: float) -> None:
        _, pos, vel, q = self.snapshot()
        ms = int(now * 1000) & 0xFFFFFFFF
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self._send(mavlink.MAVLink_local_position_ned_message(ms, *map(float, pos),
                                                                  *map(float, vel)))
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            self._send(mavlink.MAVLink_attitude_quaternion_message(ms, *map(float, q),
                                                                   0.0, 0.0, 0.0))

    def _recv_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            now = self.now_s()
            for msg in self.codec.decode(data, datagram=True):
                with self._lock:
                    self.received.append((now, msg))
                kind = msg.get_type()
                if kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self._on_setpoint(msg, now)
                elif kind == "COMMAND_LONG":
                    self._on_command(msg, now)

    def _on_setpoint(self, msg, now: float) -> None:
        mask = msg.type_mask
        if (msg.target_system != self.system_id or msg.coordinate_frame != 1
                or mask & _FORCE):
            self.ignored += 1
            return
        sp = _Setpoint(t_s=now)
        if not mask & _IGNORE_POS:
            sp.pos[:] = (msg.x, msg.y, msg.z)
        if not mask & _IGNORE_VEL:
            sp.vel[:] = (msg.vx, msg.vy, msg.vz)
        if not mask & _IGNORE_ACC:
            sp.acc[:] = (msg.afx, msg.afy, msg.afz)
        if not mask & 1024:
            sp.yaw_rad = msg.yaw
        values = np.concatenate([sp.pos, sp.vel, sp.acc])
        if np.isinf(values).any() or np.isnan(values).all():
            self.ignored += 1
            return
        with self._lock:
            self._sp = sp
            key = mask if mask in self.setpoints else "other"
            self.setpoints[key] += 1

    def _on_command(self, msg, now: float) -> None:
        if msg.target_system != self.system_id:
            return
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1), msg.param2
            if msg_id in _DEFAULT_RATES_HZ:
                with self._lock:
                    self.rates_hz[msg_id] = (_DEFAULT_RATES_HZ[msg_id] if interval_us == 0
                                             else 0.0 if interval_us < 0
                                             else 1e6 / interval_us)
                result = mavlink.MAV_RESULT_ACCEPTED
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            wants_offboard = int(msg.param1) & 1 and int(msg.param2) == 6
            with self._lock:
                streaming = now - self._sp.t_s < 0.5
                accepted = bool(wants_offboard and streaming)
                if accepted:
                    self.custom_mode = MODE_OFFBOARD
                self.mode_requests.append((now, accepted))
            result = (mavlink.MAV_RESULT_ACCEPTED if accepted
                      else mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        self._send(mavlink.MAVLink_command_ack_message(msg.command, result))


# ---------------------------------------------------------------------- the radar
class LiveRadar:
    """The radar's data port as a pty, framing the scene around the vehicle as it is now.

    ``link``: the path the daemon opens (``radar.data_port``); frames at
    ``frame_period_s``, written at ``baud``. Throws are added with :meth:`throw`
    (or :meth:`throw_at_vehicle`) and kept in :attr:`throws` as ground truth.
    """

    def __init__(self, link: str, px4: SimPx4, *, baud: int = 3_125_000,
                 frame_period_s: float = 0.010, mounting: MountingConfig | None = None,
                 params: RadarModelParams | None = None, seed: int = 0,
                 ball_radius_m: float = 0.1, ball_rcs_m2: float = 0.01,
                 floor_down_m: float = 0.0) -> None:
        self.px4 = px4
        self.pty = RadarPty(link, baud)
        self.frame_period_s = frame_period_s
        self.model = RadarModel(mounting or MountingConfig(), params, seed=seed)
        self.ball_radius_m = ball_radius_m
        self.ball_rcs_m2 = ball_rcs_m2
        self.floor_down_m = floor_down_m
        self.throws: list[Throw] = []
        self.frames_written = 0
        self.frames_late = 0          # frame slots skipped because the writer fell behind
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    @property
    def link(self) -> str:
        return self.pty.link

    def start(self) -> LiveRadar:
        self.pty.plug()
        _, pos, _, q = self.px4.snapshot()
        self.model.place_clutter(pos, q, floor_down_m=self.floor_down_m)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.pty.unplug()

    def throw(self, throw: Throw) -> Throw:
        with self._lock:
            self.throws.append(throw)
        return throw

    def throw_at_vehicle(self, speed_mps: float, *, in_s: float = 0.0,
                         distance_m: float = 5.0, height_m: float = 0.0,
                         miss_m: float = 0.0, miss_angle_rad: float = 0.0,
                         gravity_mps2: float = GRAVITY_MPS2) -> Throw:
        """A ball released ``in_s`` from now, ``distance_m`` ahead of the vehicle (its
        heading) and ``height_m`` above it, aimed at where the vehicle is now."""
        _, pos, _, _ = self.px4.snapshot()
        yaw = self.px4.yaw_rad
        ahead = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        start = pos + distance_m * ahead + np.array([0.0, 0.0, -height_m])
        return self.throw(throw_at(pos.copy(), start, speed_mps, miss_m=miss_m,
                                   miss_angle_rad=miss_angle_rad, gravity_mps2=gravity_mps2,
                                   t0_s=self.px4.now_s() + in_s))

    def _objects(self, t_s: float) -> list[SimObject]:
        with self._lock:
            throws = list(self.throws)
        out = []
        for th in throws:
            if t_s < th.t0_s:
                continue
            pos = th.position(t_s)
            if pos[2] >= self.floor_down_m - self.ball_radius_m:
                continue                      # on the floor: out of the game
            out.append(SimObject(pos, th.velocity(t_s), self.ball_radius_m,
                                 self.ball_rcs_m2))
        return out

    def _loop(self) -> None:
        k = 0
        start = time.monotonic()
        cycles_per_frame = int(300e6 * self.frame_period_s)   # R5F at 300 MHz
        while not self._stop.is_set():
            due = start + k * self.frame_period_s
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif -delay > self.frame_period_s:   # fell behind: skip, as a radar would not
                behind = int(-delay / self.frame_period_s)
                self.frames_late += behind
                k += behind
            t_s, pos, vel, q = self.px4.snapshot()
            points, snr, noise = self.model.observe(self._objects(t_s), pos, vel, q)
            data = encode_frame("sdk3", k, points, snr_db=snr, noise_db=noise,
                                platform=AWR2944_PLATFORM, version=MCUPLUS_SDK_VERSION,
                                time_cpu_cycles=(k * cycles_per_frame) & 0xFFFFFFFF)
            try:
                self.pty.write_paced(data)
            except OSError:
                return                       # unplugged
            self.frames_written += 1
            k += 1


# ---------------------------------------------------------------------- the report
@dataclass(frozen=True)
class Approach:
    """A ball's closest approach to the vehicle (centre to centre)."""

    t_s: float
    distance_m: float
    vehicle_ned_m: np.ndarray
    ball_ned_m: np.ndarray
    #: the vehicle's displacement from its position at release, at the closest approach
    evasion_ned_m: np.ndarray


def closest_approach(throw: Throw, truth: np.ndarray, horizon_s: float = 3.0,
                     step_s: float = 0.0005) -> Approach | None:
    """When and how close ``throw`` came to the vehicle of ``truth`` (SimPx4.truth()).

    The vehicle's track is interpolated linearly on a ``step_s`` grid from the
    release to ``horizon_s`` later (or the end of the truth); None without truth
    over the release.
    """
    t = truth[:, 0]
    t_end = min(throw.t0_s + horizon_s, float(t[-1])) if len(t) else -math.inf
    if not len(t) or t_end <= throw.t0_s or t[0] > throw.t0_s:
        return None
    grid = np.arange(throw.t0_s, t_end, step_s)
    vehicle = np.stack([np.interp(grid, t, truth[:, 1 + i]) for i in range(3)], axis=1)
    dt = grid - throw.t0_s
    ball = throw.start_ned_m + throw.velocity_ned_mps * dt[:, None]
    ball[:, 2] += 0.5 * throw.gravity_mps2 * dt * dt
    dist = np.linalg.norm(ball - vehicle, axis=1)
    k = int(np.argmin(dist))
    return Approach(float(grid[k]), float(dist[k]), vehicle[k], ball[k],
                    vehicle[k] - vehicle[0])
