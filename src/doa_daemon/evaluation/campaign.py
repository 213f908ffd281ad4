"""A simulated throw campaign with known truth: a recording and its truth CSV.

For ``evaluate``'s own tests, and until ``doa-daemon sim`` writes campaigns: throws at
a hovering vehicle, closed loop. Every frame period the radar model
(:mod:`doa_daemon.sim.radar`) sees the ball and the room from the vehicle's pose, the
frame's bytes go through :class:`~doa_daemon.core.Core` with a
:class:`~doa_daemon.recording.Recorder` (exactly as the service records a flight), and
the command drives the vehicle model (:mod:`doa_daemon.sim.vehicle`): the evasive
acceleration while a manoeuvre is in force, else the nominal controller's hold (PX4's
position controller's stand-in). The vehicle and the ball are written to the truth CSV
through :class:`~doa_daemon.evaluation.truth.TruthWriter` at ``truth_rate_hz``. Each
throw is released once the manoeuvre of the one before is over and the vehicle is back
at its hold and at rest (the letter's throws are separate too), and ends when the ball
is 2 m past the vehicle.

Known errors can be injected (:class:`InjectedErrors`), so that a test checks that
``evaluate`` reports them: a rigid radar offset (every point of every frame moved by d
in the radar frame: the letter's antenna-phase-centre offset; moving the ball instead
would not do, since the radar sees the ball's surface along its line of sight, so a
sideways shift of the ball moves its reflection by only (r_c - r) / r_c of it), a
radar jitter (every point of a frame moved by one N(0, sigma^2 I) draw, each frame), a
processing delay (the core's clock advances by it while a frame is processed, so the
recorded t_cm is that delay, and the command reaches the vehicle that much later), and
the vehicle's dead time (the physical reaction delay t_r). Delays are rounded to the
vehicle model's 1 ms step.

How another simulator writes its truth the same way (``doa-daemon sim``): open a
``TruthWriter(path)`` beside the Recorder, and at every truth sample (the recording's
clock, seconds) call ``writer.vehicle(t_s, pos_ned_m, q_ned_from_body)`` and, while a
ball flies, ``writer.ball(t_s, throw_id, centre_ned_m, radius_m)``; close it with the
recording. ``evaluate RECORDING --truth TRUTH.csv`` then scores the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from doa_daemon.config import Config, to_toml
from doa_daemon.evaluation.truth import TruthWriter
from doa_daemon.radar_tlv import encode_frame
from doa_daemon.sim.radar import RadarModel, RadarModelParams, SimObject
from doa_daemon.sim.throw import Throw, throw_at
from doa_daemon.sim.vehicle import Vehicle, VehicleParams

__all__ = ["CampaignResult", "CampaignSpec", "InjectedErrors", "simulate_campaign"]

AWR2944_PLATFORM = 0x2944
MCUPLUS_SDK_VERSION = 0x04070000
R5F_CLOCK_HZ = 300e6               # the sample capture's timeCpuCycles clock
_BALL_RCS_PER_R2 = 0.01 / 0.1 ** 2  # the scene's handball: 0.01 m^2 at r = 0.1 m


@dataclass(frozen=True)
class InjectedErrors:
    """Errors put into the campaign on purpose (module docstring)."""

    radar_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # radar frame x, y, z
    radar_noise_m: float = 0.0          # per-axis std of a frame's rigid jitter
    processing_delay_s: float = 0.0     # the recorded t_cm
    vehicle_dead_time_s: float = 0.08   # the vehicle model's T_d (t_r)


@dataclass(frozen=True)
class CampaignSpec:
    """What to throw: ``throws`` throws, cycling through ``ball_radii_m``."""

    throws: int = 10
    seed: int = 1
    ball_radii_m: tuple[float, ...] = (0.05, 0.1, 0.15)
    speed_mps: tuple[float, float] = (8.0, 10.0)     # drawn uniformly per throw
    start_distance_m: float = 5.0
    miss_m: tuple[float, float] = (0.1, 0.4)
    gravity_mps2: float = 9.81
    release_s: float = 0.5            # least hover before a release
    # settled: the vehicle is at rest (a hold still pulling it back would act during
    # the next reaction's dead time, and t_r would measure that, not the dead time)
    settle_max_s: float = 10.0        # most time waited for the vehicle to settle
    settle_speed_mps: float = 0.005   # settled: slower than this,
    settle_distance_m: float = 0.02   # and this near the hover point
    flight_max_s: float = 2.0         # a throw ends when the ball is 2 m past, or then
    frame_period_s: float = 0.010
    truth_rate_hz: float = 200.0
    hover_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.5)
    errors: InjectedErrors = field(default_factory=InjectedErrors)
    radar: RadarModelParams | None = None
    vehicle: VehicleParams | None = None


@dataclass
class CampaignResult:
    recording: Path
    truth: Path
    throws: int
    frames: int
    triggers: int


class _Clock:
    """The core's clock: the frame's time plus the injected processing delay."""

    def __init__(self) -> None:
        self.now_ns = 0

    def __call__(self) -> int:
        return self.now_ns


def simulate_campaign(recording_path: str | Path, truth_path: str | Path,
                      spec: CampaignSpec | None = None, cfg: Config | None = None
                      ) -> CampaignResult:
    """Run the campaign; write the recording and its truth CSV (module docstring)."""
    from doa_daemon.core import Core
    from doa_daemon.recording import Recorder

    spec = spec or CampaignSpec()
    cfg = cfg or Config()
    err = spec.errors
    rng = np.random.default_rng(spec.seed)
    noise_rng = np.random.default_rng(spec.seed + 7919)   # apart: the same throws either way
    vehicle_params = (spec.vehicle or VehicleParams()).with_dead_time(err.vehicle_dead_time_s)
    radar = RadarModel(cfg.mounting, spec.radar, seed=spec.seed)
    vehicle = Vehicle(vehicle_params, pos_ned_m=spec.hover_ned_m)
    clock = _Clock()
    delay_ns = int(round(err.processing_delay_s * 1e9))
    offset_radar = np.asarray(err.radar_offset_m, dtype=float)
    period_ns = int(round(spec.frame_period_s * 1e9))
    cycles_per_frame = int(R5F_CLOCK_HZ * spec.frame_period_s)
    recording_path, truth_path = Path(recording_path), Path(truth_path)
    hover = np.asarray(spec.hover_ned_m, dtype=float)
    with Recorder(recording_path, to_toml(cfg)) as rec, TruthWriter(truth_path) as truth:
        core = Core(cfg, recorder=rec, clock_ns=clock, live_clock=True)
        core.warm_up()
        sim = _Loop(core, vehicle, radar, truth, clock, delay_ns, offset_radar, noise_rng,
                    err, period_ns, cycles_per_frame, 1.0 / spec.truth_rate_hz)
        q = vehicle.q_ned_from_body()
        core.set_ego(sim.t_ns, vehicle.pos, vehicle.vel, q)
        radar.place_clutter(vehicle.pos, q, floor_down_m=0.0)
        for k in range(spec.throws):
            # settle: the manoeuvre over, the vehicle back at its hold and at rest
            t_settle = sim.t_ns * 1e-9
            while sim.t_ns * 1e-9 - t_settle < spec.settle_max_s and (
                    sim.t_ns * 1e-9 - t_settle < spec.release_s or core.evasive_active
                    or np.linalg.norm(vehicle.vel) > spec.settle_speed_mps
                    or np.linalg.norm(vehicle.pos - hover) > spec.settle_distance_m):
                sim.frame(None)
            radius = float(spec.ball_radii_m[k % len(spec.ball_radii_m)])
            target = vehicle.pos.copy()
            start = target + np.array([spec.start_distance_m, 0.0, 0.0])
            release_s = sim.t_ns * 1e-9
            throw = throw_at(target, start, float(rng.uniform(*spec.speed_mps)),
                             miss_m=float(rng.uniform(*spec.miss_m)),
                             miss_angle_rad=float(rng.uniform(0, 2 * math.pi)),
                             gravity_mps2=spec.gravity_mps2, t0_s=release_s)
            ball = _Ball(throw, target, k, radius, _BALL_RCS_PER_R2 * radius ** 2)
            while sim.t_ns * 1e-9 - release_s < spec.flight_max_s and ball.ahead(
                    sim.t_ns * 1e-9):
                sim.frame(ball)
    return CampaignResult(recording_path, truth_path, spec.throws, sim.frames, core.triggers)


@dataclass
class _Ball:
    throw: Throw
    target: np.ndarray
    throw_id: int
    radius_m: float
    rcs_m2: float

    def ahead(self, t_s: float) -> bool:
        """The ball has not yet flown ``_PAST_M`` past the point it was aimed at."""
        direction = self.throw.velocity_ned_mps / max(self.throw.speed_mps, 1e-9)
        return float((self.throw.position(t_s) - self.target) @ direction) < _PAST_M


class _Loop:
    """One frame period of the closed loop at a time (simulate_campaign)."""

    def __init__(self, core, vehicle: Vehicle, radar: RadarModel, truth: TruthWriter,
                 clock: _Clock, delay_ns: int, offset_radar: np.ndarray,
                 noise_rng: np.random.Generator, err: InjectedErrors, period_ns: int,
                 cycles_per_frame: int, truth_dt_s: float) -> None:
        self.core, self.vehicle, self.radar, self.truth = core, vehicle, radar, truth
        self.clock, self.delay_ns, self.offset_radar = clock, delay_ns, offset_radar
        self.noise_rng, self.err, self.period_ns = noise_rng, err, period_ns
        self.cycles_per_frame, self.truth_dt_s = cycles_per_frame, truth_dt_s
        self.t_ns = 1_000_000_000
        self.next_truth_s = self.t_ns * 1e-9
        self.frames = 0

    def frame(self, ball: _Ball | None) -> None:
        core, vehicle, err = self.core, self.vehicle, self.err
        t_s = self.t_ns * 1e-9
        q = vehicle.q_ned_from_body()
        core.set_ego(self.t_ns, vehicle.pos, vehicle.vel, q)
        objects = []
        if ball is not None and ball.ahead(t_s):
            objects.append(SimObject(ball.throw.position(t_s), ball.throw.velocity(t_s),
                                     ball.radius_m, ball.rcs_m2))
        points, snr, noise = self.radar.observe(objects, vehicle.pos, vehicle.vel, q)
        # the injected errors move the frame's points rigidly in the radar frame (Doppler
        # untouched): a mounting offset, and a per-frame jitter
        shift = self.offset_radar + (self.noise_rng.normal(0.0, err.radar_noise_m, 3)
                                     if err.radar_noise_m > 0 else 0.0)
        points[:, :3] += shift.astype(np.float32)
        data = encode_frame("sdk3", self.frames, points, snr_db=snr, noise_db=noise,
                            platform=AWR2944_PLATFORM, version=MCUPLUS_SDK_VERSION,
                            time_cpu_cycles=(self.frames * self.cycles_per_frame) & 0xFFFFFFFF)
        self.clock.now_ns = self.t_ns + self.delay_ns
        core.feed(data, self.t_ns)
        self.frames += 1
        cmd = (core.evasive_accel if core.evasive_active
               else core.nominal.accel_nominal_ned_mps2).copy()
        # the command leaves once the frame is processed, then the vehicle acts on it
        self._advance(ball, t_s, t_s + err.processing_delay_s)
        vehicle.command(cmd)
        self.t_ns += self.period_ns
        self._advance(ball, t_s + err.processing_delay_s, self.t_ns * 1e-9)

    def _advance(self, ball: _Ball | None, t_from_s: float, t_to_s: float) -> None:
        """Move the vehicle from t_from to t_to, writing truth samples on their grid."""
        t = t_from_s
        while self.next_truth_s < t_to_s - 1e-12:
            ts = self.next_truth_s
            if ts > t:
                self.vehicle.advance(ts - t)
                t = ts
            self.truth.vehicle(ts, self.vehicle.pos, self.vehicle.q_ned_from_body())
            if ball is not None and ts >= ball.throw.t0_s and ball.ahead(ts):
                self.truth.ball(ts, ball.throw_id, ball.throw.position(ts), ball.radius_m)
            self.next_truth_s += self.truth_dt_s
        if t_to_s > t:
            self.vehicle.advance(t_to_s - t)


_PAST_M = 2.0   # a ball this far past the vehicle (along its throw) is gone
