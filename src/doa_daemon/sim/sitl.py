"""The real-time driver: the simulated PX4 on UDP and a live radar on a pty.

The real daemon runs without hardware against the one simulated world
(:mod:`doa_daemon.sim.px4`, :mod:`.ego_path`, :mod:`.radar`), driven by the wall
clock instead of the virtual one of :mod:`.engine`:

:class:`SimPx4` plays PX4 on UDP loopback, as PX4 SITL's offboard link would: a thin
MAVLink bridge to :class:`~doa_daemon.sim.px4.Px4`, flown in real time (integrated by
the wall clock, 1 ms steps):

- **setpoints** (SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED): each of
  position, velocity and acceleration is used when its type_mask bits are clear, as
  PX4 does, and goes to the model. A setpoint with the force bit, another frame, or
  another target system is ignored and counted;
- **modes**: ``armed`` and ``custom_mode`` are the model's (a test sets them to play
  the pilot); MAV_CMD_DO_SET_MODE to OFFBOARD goes to the model, which accepts it only
  while setpoints stream; the offboard-loss failsafe is the model's;
- **telemetry**: HEARTBEAT at 1 Hz (quadrotor, PX4, armed flag, custom mode), and
  LOCAL_POSITION_NED and ATTITUDE_QUATERNION as PX4 delivers them
  (:class:`~doa_daemon.sim.ego_path.EgoPath`: stamped, noisy, late by the link's delay
  and jitter) at PX4's onboard-link rates until MAV_CMD_SET_MESSAGE_INTERVAL asks for
  others; COMMAND_ACK for each command.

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
from dataclasses import dataclass, replace

import numpy as np

from doa_daemon.config import MountingConfig
from doa_daemon.px4.link import MavlinkCodec, mavlink
from doa_daemon.px4.messages import TYPE_MASK_ACCELERATION, TYPE_MASK_POSITION
from doa_daemon.radar_tlv import encode_frame
from doa_daemon.sim.ego_path import PX4_EGO_PATH, EgoPath, EgoPathParams
from doa_daemon.sim.hil import _SO_TIMESTAMPNS, RadarPty, ReceivedMessage, UdpPeer, receive_stamped
from doa_daemon.sim.px4 import MODE_OFFBOARD, PositionControlParams, Px4
from doa_daemon.sim.radar import RadarModel, RadarModelParams, SimObject
from doa_daemon.sim.scene import AWR2944_PLATFORM, MCUPLUS_SDK_VERSION
from doa_daemon.sim.throw import Throw, throw_at
from doa_daemon.sim.vehicle import GRAVITY_MPS2, PX4_SITL, Vehicle, VehicleParams

__all__ = ["Approach", "FakeVehicle", "LiveRadar", "SimPx4", "closest_approach"]

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED
_IGNORE_POS = 1 | 2 | 4
_IGNORE_VEL = 8 | 16 | 32
_IGNORE_ACC = 64 | 128 | 256
_FORCE = 512
_IGNORE_YAW = 1024
_LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_AQ = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
# PX4's default stream rates on an onboard link [Hz] (until SET_MESSAGE_INTERVAL)
_DEFAULT_RATES_HZ = {_LPN: 30.0, _AQ: 50.0}


class SimPx4(UdpPeer):
    """PX4 on UDP loopback flying the simulated vehicle in real time (module docstring).

    ``daemon_port``: where the daemon listens (``px4.connection = udpin:127.0.0.1:PORT``).
    ``ego``: what PX4's ego streams are like (noise, delay, faults; their rates are the
    requested ones). Sim time :meth:`now_s` is ``time.monotonic()`` minus the start.
    """

    def __init__(self, daemon_port: int, *, params: VehicleParams = PX4_SITL,
                 pos_ned_m=(0.0, 0.0, -1.5), yaw_rad: float = 0.0, armed: bool = True,
                 custom_mode: int = MODE_OFFBOARD,
                 control: PositionControlParams | None = None,
                 offboard_loss_s: float = 1.0, physics_hz: float = 500.0,
                 ego: EgoPathParams = PX4_EGO_PATH, seed: int = 0,
                 system_id: int = 1, component_id: int = 1) -> None:
        self.daemon_addr = ("127.0.0.1", daemon_port)
        self.model = Px4(Vehicle(params, pos_ned_m), control=control, armed=armed,
                         custom_mode=custom_mode, offboard_loss_s=offboard_loss_s,
                         yaw_rad=yaw_rad)
        self.physics_period_s = 1.0 / physics_hz
        self.system_id = system_id
        self.codec = MavlinkCodec(system_id, component_id)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.rates_hz = dict(_DEFAULT_RATES_HZ)
        self._ego_params = ego
        self._seed = seed
        self._ego = self._ego_path()
        self.heartbeat_enabled = True
        self.setpoints = {TYPE_MASK_ACCELERATION: 0, TYPE_MASK_POSITION: 0, "other": 0}
        self.ignored = 0              # setpoints not for us, or not usable
        self.mode_requests: list[tuple[float, bool]] = []   # (t_s, accepted)
        self.received: list[tuple[float, mavlink.MAVLink_message]] = []
        self._lock = threading.Lock()
        self._truth: list[tuple[float, ...]] = []
        v = self.model.vehicle
        self._snapshot = (0.0, v.pos.copy(), v.vel.copy(), self.model.q_ned_from_body())
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._threads = [threading.Thread(target=self._physics_loop, daemon=True),
                         threading.Thread(target=self._recv_loop, daemon=True)]

    # ------------------------------------------------------------------ the model's
    vehicle = property(lambda self: self.model.vehicle)
    failsafes = property(lambda self: self.model.failsafes)

    @property
    def armed(self) -> bool:
        return self.model.armed

    @armed.setter
    def armed(self, value: bool) -> None:
        with self._lock:
            self.model.armed = value

    @property
    def custom_mode(self) -> int:
        return self.model.custom_mode

    @custom_mode.setter
    def custom_mode(self, value: int) -> None:
        with self._lock:
            self.model.custom_mode = value

    @property
    def yaw_rad(self) -> float:
        return self.model.yaw_rad

    @property
    def offboard(self) -> bool:
        return self.model.offboard

    # ------------------------------------------------------------------ life cycle
    def start(self) -> SimPx4:
        self.vehicle.advance(self.vehicle.params.step_s)   # compile/load its kernel now
        self.vehicle.t_s = 0.0
        self._t0 = time.monotonic()
        return super().start()

    def now_s(self) -> float:
        return time.monotonic() - self._t0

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
    def _ego_path(self) -> EgoPath:
        """PX4's ego streams at the rates in force (a new path when they change)."""
        params = replace(self._ego_params, position_rate_hz=self.rates_hz[_LPN],
                         attitude_rate_hz=self.rates_hz[_AQ])
        self._seed += 1
        return EgoPath(params, seed=self._seed)

    def _physics_loop(self) -> None:
        model, v = self.model, self.model.vehicle
        step = v.params.step_s
        steps_done = 0
        next_hb = 0.0
        while not self._stop.is_set():
            now = self.now_s()
            target = int(now / step)
            if target > steps_done:
                with self._lock:
                    model.advance(steps_done * step, (target - steps_done) * step)
                    snap = (v.t_s, v.pos.copy(), v.vel.copy(), model.q_ned_from_body())
                    self._snapshot = snap
                    self._truth.append((v.t_s, *snap[1], *snap[2], *v.acc))
                    ego = self._ego
                steps_done = target
                if ego.params.position_rate_hz > 0 and ego.params.attitude_rate_hz > 0:
                    ego.record(snap[0], snap[1], snap[2], snap[3])
                    for sample in ego.due(now):
                        self._send_sample(sample)
            if now >= next_hb:
                next_hb = now + 1.0
                if self.heartbeat_enabled:
                    self._send_heartbeat()
            time.sleep(max(0.0, self.physics_period_s - (self.now_s() - now)))

    # ------------------------------------------------------------------ MAVLink
    def _send_heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        self._send(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, self.custom_mode,
            mavlink.MAV_STATE_ACTIVE, 3))

    def _send_sample(self, sample) -> None:
        ms = int(round(sample.t_stamp_s * 1000)) & 0xFFFFFFFF
        if sample.kind == "position":
            self._send(mavlink.MAVLink_local_position_ned_message(
                ms, *map(float, sample.pos), *map(float, sample.vel)))
        else:
            self._send(mavlink.MAVLink_attitude_quaternion_message(
                ms, *map(float, sample.q), 0.0, 0.0, 0.0))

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
        pos = (msg.x, msg.y, msg.z) if not mask & _IGNORE_POS else None
        vel = (msg.vx, msg.vy, msg.vz) if not mask & _IGNORE_VEL else None
        acc = (msg.afx, msg.afy, msg.afz) if not mask & _IGNORE_ACC else None
        values = np.array([x for part in (pos, vel, acc) if part for x in part], float)
        if not values.size or np.isinf(values).any() or np.isnan(values).all():
            self.ignored += 1
            return
        with self._lock:
            self.model.set_setpoint(now, pos, vel, acc,
                                    math.nan if mask & _IGNORE_YAW else msg.yaw)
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
                    self._ego = self._ego_path()
                result = mavlink.MAV_RESULT_ACCEPTED
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            wants_offboard = int(msg.param1) & 1 and int(msg.param2) == 6
            with self._lock:
                accepted = bool(wants_offboard and self.model.request_offboard(now))
                self.mode_requests.append((now, accepted))
            result = (mavlink.MAV_RESULT_ACCEPTED if accepted
                      else mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        self._send(mavlink.MAVLink_command_ack_message(msg.command, result))


class FakeVehicle(SimPx4):
    """PX4 holding a pose it is told: the stand-in of the end-to-end, fault and latency
    tests and of the daemon's benchmarks.

    The same PX4 as :class:`SimPx4` on the wire (its link, its HEARTBEAT, its mode and
    arming), without the flight: LOCAL_POSITION_NED and ATTITUDE_QUATERNION at
    ``state_hz`` say ``pos``, ``vel``, ``q`` (which a test may change), setpoints move
    nothing and commands get no answer. Every message the daemon sends is kept with
    its *kernel* receive time (:func:`~doa_daemon.sim.hil.receive_stamped`), so a
    latency measured from it does not include this process's scheduling delay.
    """

    def __init__(self, daemon_port: int, *, pos=(0.0, 0.0, -1.5), vel=(0.0, 0.0, 0.0),
                 q=(1.0, 0.0, 0.0, 0.0), heartbeat_hz: float = 2.0,
                 state_hz: float = 100.0, custom_mode: int = MODE_OFFBOARD) -> None:
        super().__init__(daemon_port, pos_ned_m=pos, custom_mode=custom_mode)
        self.pos, self.vel, self.q = list(pos), list(vel), list(q)
        self.heartbeat_hz, self.state_hz = heartbeat_hz, state_hz
        self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        self.received: list[ReceivedMessage] = []   # type: ignore[assignment]
        self._threads = [threading.Thread(target=self._send_loop, daemon=True),
                         threading.Thread(target=self._recv_loop, daemon=True)]

    def start(self) -> FakeVehicle:
        self._t0 = time.monotonic()
        return UdpPeer.start(self)     # no flight: no vehicle kernel to load

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.daemon_addr)

    def messages(self, kind: str | None = None) -> list[ReceivedMessage]:  # type: ignore[override]
        with self._lock:
            items = list(self.received)
        return [r for r in items if kind is None or r.msg.get_type() == kind]

    def _send_loop(self) -> None:
        t0 = time.monotonic()
        next_state = next_hb = t0
        while not self._stop.is_set():
            now = time.monotonic()
            boot_ms = int((now - t0) * 1000)
            if now >= next_hb:
                next_hb += 1.0 / self.heartbeat_hz
                if self.heartbeat_enabled:
                    self._send_heartbeat()
            if now >= next_state:
                next_state += 1.0 / self.state_hz
                self._send(mavlink.MAVLink_local_position_ned_message(
                    boot_ms, *self.pos, *self.vel))
                self._send(mavlink.MAVLink_attitude_quaternion_message(
                    boot_ms, *self.q, 0.0, 0.0, 0.0))
            time.sleep(max(0.0, min(next_hb, next_state) - time.monotonic()))

    def _recv_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, t_ns = receive_stamped(self.sock)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            msgs = self.codec.decode(data, datagram=True)
            with self._lock:
                self.received.extend(ReceivedMessage(t_ns, m) for m in msgs)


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
