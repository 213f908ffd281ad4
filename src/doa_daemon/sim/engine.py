"""The virtual-clock closed loop: the daemon's frame path and stream against the simulated world.

One engine for every simulation that needs no real time (campaigns, ``evaluate``'s
own tests, the acceptance, property tests), on a 1 ms grid:

    world: Px4 (sim/px4.py) flying a Vehicle (sim/vehicle.py), balls (the caller's)
      -> the radar model (sim/radar.py) sees them and the room from the vehicle's true
         pose at the frame's measurement instant; the frame (TLV, AWR2944 SDK 3.x
         header) reaches the daemon ``radar_processing_s`` later plus its wire time
      -> PX4's ego streams (sim/ego_path.py): sampled, stamped, noisy, late, faulty
    the daemon: core.Core (parser, detection, ego check, SAFE-IMM, DR-ACBF) fed the
      frames' bytes and the ego samples as the service is (px4.vehicle.VehicleMonitor,
      its boot clock included), and the service's setpoint stream
      (doa_daemon.stream.SetpointStream, px4.offboard.OffboardPolicy): the evasive
      command at once, the 200 Hz tick, the coasting of an overdue frame
      -> the setpoints go back to Px4 (``command_delay_s`` later).

Nothing here reads a wall clock; a run is reproducible from its seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from doa_daemon.config import Config
from doa_daemon.core import Core, FrameObserver
from doa_daemon.px4.link import mavlink
from doa_daemon.px4.offboard import OffboardPolicy
from doa_daemon.px4.vehicle import VehicleMonitor
from doa_daemon.radar_tlv import encode_frame
from doa_daemon.recording import Recorder
from doa_daemon.sim.ego_path import PX4_EGO_PATH, EgoPath, EgoPathParams, EgoSample
from doa_daemon.sim.px4 import MODE_OFFBOARD, Px4
from doa_daemon.sim.radar import RadarModel, SimObject
from doa_daemon.sim.scene import AWR2944_PLATFORM, MCUPLUS_SDK_VERSION
from doa_daemon.sim.vehicle import Vehicle, VehicleParams
from doa_daemon.stream import SetpointStream

__all__ = ["T0_NS", "ClosedLoop", "LoopSettings"]

#: the virtual clock's origin [ns] (0 means "never" for the daemon's sample ages)
T0_NS = 1_000_000_000
#: the radar's R5F core clock, for the frames' timeCpuCycles [Hz]
_R5F_CLOCK_HZ = 300e6
_MAVLINK_HEADER = mavlink.MAVLink_header


@dataclass(frozen=True)
class LoopSettings:
    """The closed loop's own constants (module docstring)."""

    step_s: float = 0.001
    frame_period_s: float = 0.010
    #: from a frame's measurement to its first byte on the UART (the radar's own; the
    #: daemon assumes ``radar.measurement_latency_s``)
    radar_processing_s: float = 0.004
    ego: EgoPathParams = field(default_factory=lambda: PX4_EGO_PATH)
    heartbeat_period_s: float = 1.0
    #: a setpoint reaches PX4 this long after the daemon decided it (and the core's
    #: clock shows it as t_cm): an injected processing delay
    command_delay_s: float = 0.0


class _Px4Output:
    """The stream's setpoints into the PX4 stand-in, ``command_delay_s`` late."""

    def __init__(self, loop: ClosedLoop) -> None:
        self._loop = loop
        self.ready = True
        self._queue: list[tuple[float, str, np.ndarray, float]] = []

    def acceleration(self, accel_ned_mps2: np.ndarray, stamp_ns: int) -> bool:
        if not self._loop.evade:
            return False                    # a run without evasion: PX4 keeps its hold
        self._put("acceleration", accel_ned_mps2, math.nan)
        return True

    def position(self, pos_ned_m: np.ndarray, yaw_rad: float, stamp_ns: int) -> bool:
        self._put("position", pos_ned_m, yaw_rad)
        return True

    def _put(self, kind: str, value: np.ndarray, yaw_rad: float) -> None:
        loop = self._loop
        t_s = loop.t_s + loop.settings.command_delay_s
        if loop.settings.command_delay_s <= 0.0:
            self._apply(t_s, kind, value, yaw_rad)
        else:
            self._queue.append((t_s, kind, np.array(value, dtype=float), yaw_rad))

    def release(self, t_s: float) -> None:
        """The delayed setpoints due by ``t_s`` reach PX4."""
        while self._queue and self._queue[0][0] <= t_s + 1e-12:
            self._apply(*self._queue.pop(0))

    def _apply(self, t_s: float, kind: str, value: np.ndarray, yaw_rad: float) -> None:
        px4 = self._loop.px4
        if kind == "acceleration":
            px4.acceleration_setpoint(t_s, value)
        else:
            px4.position_setpoint(t_s, value, yaw_rad=yaw_rad)


class _Clock:
    """The core's clock: the virtual time, plus the injected command delay."""

    def __init__(self, loop: ClosedLoop) -> None:
        self._loop = loop

    def __call__(self) -> int:
        loop = self._loop
        return loop.now_ns + int(round(loop.settings.command_delay_s * 1e9))


class ClosedLoop:
    """The daemon against the simulated world on a virtual clock (module docstring).

    ``objects(t_s)`` gives the moving objects at a frame's measurement time; each
    :meth:`step` advances the loop by ``settings.step_s``. ``evade`` False: the same
    run with PX4 never given an evasive command (what the vehicle would suffer).
    ``on_frame(loop)`` is called after each frame the daemon processed.
    """

    def __init__(self, cfg: Config, vehicle: VehicleParams, radar: RadarModel, *,
                 pos0_ned_m, vel0_ned_mps=(0.0, 0.0, 0.0), yaw_rad: float = 0.0,
                 settings: LoopSettings | None = None, seed: int = 0, evade: bool = True,
                 objects: Callable[[float], list[SimObject]] = lambda t_s: [],
                 recorder: Recorder | None = None, observer: FrameObserver | None = None,
                 on_frame: Callable[[ClosedLoop], None] | None = None,
                 points_hook: Callable[[np.ndarray], None] | None = None) -> None:
        self.cfg = cfg
        self.settings = settings = settings or LoopSettings()
        self.evade = evade
        self.objects = objects
        self.on_frame = on_frame
        self.points_hook = points_hook
        self.rng = np.random.default_rng(seed)
        self.px4 = Px4(Vehicle(vehicle, pos0_ned_m, vel0_ned_mps), custom_mode=MODE_OFFBOARD,
                       yaw_rad=yaw_rad)
        self.radar = radar
        self.ego_path = EgoPath(settings.ego, seed=int(self.rng.integers(1 << 31)),
                                step_s=settings.step_s)
        self.k = 0
        self.t_s = 0.0
        self.t_ns = T0_NS
        self.now_ns = T0_NS         # the time of the event being handled (a frame's arrival)
        self.core = Core(cfg, sink=self, recorder=recorder, observer=observer,
                         clock_ns=_Clock(self), live_clock=settings.command_delay_s > 0.0)
        self.monitor = VehicleMonitor(cfg.px4, self.core.ego)
        self.policy = OffboardPolicy(cfg.px4)
        self._output = _Px4Output(self)
        self.stream = SetpointStream(cfg.px4, self.core, self.monitor, self.policy,
                                     self._output)
        self._frame_every = int(round(settings.frame_period_s / settings.step_s))
        self._tick_every = max(1, int(round(1.0 / cfg.px4.setpoint_rate_hz / settings.step_s)))
        self._heartbeat_every = int(round(settings.heartbeat_period_s / settings.step_s))
        self.frame_phase = int(self.rng.integers(self._frame_every))
        self._wire_s_per_byte = 10.0 / cfg.radar.data_baud
        self._cycles_per_frame = int(_R5F_CLOCK_HZ * settings.frame_period_s)
        self._frame_period_ns = int(round(settings.frame_period_s * 1e9))
        self._silence_ns = int(round(cfg.daemon.radar_silence_s * 1e9))
        self._pending: list[tuple[int, bytes]] = []     # (delivery ns, bytes)
        self.frames_made = 0
        self.frames_lost = 0
        self.last_measured_s = math.nan     # measurement time of the last frame made
        self.last_objects: list[SimObject] = []
        self.last_object_points: list[int] = []

    # ------------------------------------------------------------------ the sink
    def evasive(self, accel_ned_mps2: np.ndarray, stamp_ns: int) -> bool:
        return self.stream.evasive(accel_ned_mps2, stamp_ns, self.now_ns)

    def manoeuvre_ended(self) -> None:
        self.stream.tick(self.now_ns, self.now_ns)

    # ------------------------------------------------------------------ the loop
    @property
    def vehicle(self) -> Vehicle:
        return self.px4.vehicle

    def run_until(self, t_end_s: float) -> None:
        while self.t_s < t_end_s - 1e-12:
            self.step()

    def step(self) -> None:
        """One step of the grid: truth, PX4's streams, the radar, the daemon, physics."""
        s, k = self.settings, self.k
        t_s, t_ns = self.t_s, self.t_ns
        self.now_ns = t_ns
        v = self.vehicle
        q = self.px4.q_ned_from_body()
        self.ego_path.record(t_s, v.pos, v.vel, q)
        for sample in self.ego_path.due(t_s):
            self._deliver_ego(sample)
        if k % self._heartbeat_every == 0:
            self._heartbeat(t_ns)
        if k % self._frame_every == self.frame_phase:
            self._measure(t_s, v, q)
        while self._pending and self._pending[0][0] <= t_ns:
            deliver_ns, data = self._pending.pop(0)
            self.now_ns = deliver_ns
            frames = self.core.feed(data, deliver_ns)
            self.now_ns = t_ns
            if frames and self.on_frame is not None:
                self.on_frame(self)
        if k % self._tick_every == 0:
            silent = (self.core.frames > 0
                      and t_ns - self.core.last_frame_ns >= self._silence_ns)
            self.core.coast_if_due(t_ns, self._frame_period_ns, silent)
            self.stream.tick(t_ns, t_ns)
        self._output.release(t_s)
        self.px4.advance(t_s, s.step_s)
        self.k += 1
        self.t_s = self.k * s.step_s
        self.t_ns = T0_NS + int(round(self.t_s * 1e9))

    # ------------------------------------------------------------------ internals
    def _measure(self, t_s: float, v: Vehicle, q: np.ndarray) -> None:
        """The radar measures now; its frame arrives after processing and wire time."""
        self.last_objects = self.objects(t_s)
        points, snr, noise = self.radar.observe(self.last_objects, v.pos, v.vel, q)
        self.last_object_points = list(self.radar.last_object_points)
        self.last_measured_s = t_s
        k = self.frames_made
        self.frames_made += 1
        if self.radar.frame_lost():
            self.frames_lost += 1
            return
        if self.points_hook is not None:
            self.points_hook(points)
        data = encode_frame("sdk3", k, points, snr_db=snr, noise_db=noise,
                            platform=AWR2944_PLATFORM, version=MCUPLUS_SDK_VERSION,
                            time_cpu_cycles=(k * self._cycles_per_frame) & 0xFFFFFFFF)
        deliver_s = t_s + self.settings.radar_processing_s + len(data) * self._wire_s_per_byte
        self._pending.append((T0_NS + int(round(deliver_s * 1e9)), data))

    def _deliver_ego(self, sample: EgoSample) -> None:
        boot_ms = int(round(sample.t_stamp_s * 1000.0))
        if sample.kind == "position":
            msg = mavlink.MAVLink_local_position_ned_message(
                boot_ms, *map(float, sample.pos), *map(float, sample.vel))
        else:
            msg = mavlink.MAVLink_attitude_quaternion_message(
                boot_ms, *map(float, sample.q), 0.0, 0.0, 0.0)
        msg._header = _MAVLINK_HEADER(msg.id, srcSystem=self.cfg.px4.target_system,
                                      srcComponent=max(1, self.cfg.px4.target_component))
        t_ns = T0_NS + int(round(sample.t_deliver_s * 1e9))
        if self.monitor.on_message(msg, t_ns) is None:
            self.core.ego_updated(t_ns)

    def _heartbeat(self, t_ns: int) -> None:
        px4 = self.px4
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if px4.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        msg = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, px4.custom_mode,
            mavlink.MAV_STATE_ACTIVE, 3)
        msg._header = _MAVLINK_HEADER(msg.id, srcSystem=self.cfg.px4.target_system,
                                      srcComponent=max(1, self.cfg.px4.target_component))
        self.monitor.on_message(msg, t_ns)
        for event in self.policy.observe(self.monitor.status):
            if event == "control_gained" and self.core.ego.known:
                self.core.anchor(t_ns)           # as the service: hold where it is now
