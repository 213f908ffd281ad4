"""A simulated throw campaign with known truth: a recording and its truth CSV.

For ``evaluate``: throws at a hovering vehicle, flown by the one closed-loop engine
(:class:`~doa_daemon.sim.engine.ClosedLoop`: the radar model, PX4's ego streams, the
daemon's frame path and setpoint stream, the PX4 stand-in), recorded exactly as the
service records a flight (:class:`~doa_daemon.recording.Recorder`), with the vehicle
and the ball written to the truth CSV through
:class:`~doa_daemon.evaluation.truth.TruthWriter` at ``truth_rate_hz``. Each throw is
released once the manoeuvre of the one before is over and the vehicle is back at its
hold and at rest (the letter's throws are separate too), and ends when the ball is
2 m past the vehicle. ``stationary``: the vehicle is never given an evasive command
(the letter's stationary experiment held the UAV on a stand).

Known errors can be injected (:class:`InjectedErrors`), so that a test checks that
``evaluate`` reports them: a rigid radar offset (every point of every frame moved by d
in the radar frame: the letter's antenna-phase-centre offset; moving the ball instead
would not do, since the radar sees the ball's surface along its line of sight, so a
sideways shift of the ball moves its reflection by only (r_c - r) / r_c of it), a
radar jitter (every point of a frame moved by one N(0, sigma^2 I) draw, each frame), a
processing delay (the core's clock advances by it while a frame is processed, so the
recorded t_cm is that delay, and the command reaches the vehicle that much later), and
the vehicle's dead time (the physical reaction delay t_r). Delays are rounded to the
engine's 1 ms step.

:func:`letter_stationary_spec` is the letter's stationary experiment (V-B): the three
ball sizes thrown from 5 m at the speeds the letter reports, the UAV held still.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from doa_daemon.config import Config, to_toml
from doa_daemon.evaluation.truth import TruthWriter
from doa_daemon.sim.ego_path import PX4_EGO_PATH, EgoPathParams
from doa_daemon.sim.engine import ClosedLoop, LoopSettings
from doa_daemon.sim.radar import RadarModel, RadarModelParams, SimObject
from doa_daemon.sim.throw import Throw, throw_at
from doa_daemon.sim.vehicle import VehicleParams

__all__ = ["CampaignResult", "CampaignSpec", "InjectedErrors", "letter_stationary_spec",
           "simulate_campaign"]

_BALL_RCS_PER_R2 = 0.01 / 0.1 ** 2  # the scene's handball: 0.01 m^2 at r = 0.1 m
_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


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
    ego: EgoPathParams = field(default_factory=lambda: PX4_EGO_PATH)
    #: the UAV held still: never an evasive command (the letter's stationary experiment)
    stationary: bool = False
    #: per ball size (its index in ball_radii_m), the throws' speed range; None:
    #: ``speed_mps`` for every size
    speed_by_size_mps: tuple[tuple[float, float], ...] | None = None


@dataclass
class CampaignResult:
    recording: Path
    truth: Path
    throws: int
    frames: int
    triggers: int


def letter_stationary_spec(throws_per_size: int = 50, seed: int = 1,
                           radar: RadarModelParams | None = None) -> CampaignSpec:
    """The letter's stationary experiment (V-B, light): the three balls (<= 0.1, 0.2,
    0.3 m) thrown 50 times each from 5 m at the UAV held on its stand, at the speeds its
    Table IV implies (the tennis ball's average 3.4 m/s, the larger balls faster: their
    t_ca is shorter), aimed within 0.4 m; with the letter's radar by default."""
    from doa_daemon.sim.radar import LETTER_RADAR

    return CampaignSpec(
        throws=3 * throws_per_size, seed=seed, ball_radii_m=(0.05, 0.1, 0.15),
        speed_by_size_mps=((3.0, 3.8), (3.3, 4.3), (3.8, 5.0)), start_distance_m=5.0,
        miss_m=(0.0, 0.4), gravity_mps2=0.0, stationary=True,
        radar=radar if radar is not None else LETTER_RADAR)


def simulate_campaign(recording_path: str | Path, truth_path: str | Path,
                      spec: CampaignSpec | None = None, cfg: Config | None = None
                      ) -> CampaignResult:
    """Run the campaign; write the recording and its truth CSV (module docstring)."""
    from doa_daemon.recording import Recorder

    spec = spec or CampaignSpec()
    cfg = cfg or Config()
    err = spec.errors
    rng = np.random.default_rng(spec.seed)
    noise_rng = np.random.default_rng(spec.seed + 7919)   # apart: the same throws either way
    vehicle = (spec.vehicle or VehicleParams()).with_dead_time(err.vehicle_dead_time_s)
    radar = RadarModel(cfg.mounting, spec.radar, seed=spec.seed)
    hover = np.asarray(spec.hover_ned_m, dtype=float)
    radar.place_clutter(hover, _LEVEL, floor_down_m=0.0)
    offset = np.asarray(err.radar_offset_m, dtype=float)

    def shift(points: np.ndarray) -> None:
        # the injected errors move the frame's points rigidly in the radar frame
        # (Doppler untouched): a mounting offset, and a per-frame jitter
        jitter = (noise_rng.normal(0.0, err.radar_noise_m, 3) if err.radar_noise_m > 0
                  else 0.0)
        points[:, :3] += (offset + jitter).astype(np.float32)

    flying: list[_Ball] = []

    def objects(t_s: float) -> list[SimObject]:
        return [SimObject(b.throw.position(t_s), b.throw.velocity(t_s), b.radius_m,
                          b.rcs_m2) for b in flying if b.ahead(t_s)]

    settings = LoopSettings(frame_period_s=spec.frame_period_s, ego=spec.ego,
                            command_delay_s=err.processing_delay_s)
    recording_path, truth_path = Path(recording_path), Path(truth_path)
    with Recorder(recording_path, to_toml(cfg)) as rec, TruthWriter(truth_path) as truth:
        loop = ClosedLoop(cfg, vehicle, radar, pos0_ned_m=hover, settings=settings,
                          seed=spec.seed, evade=not spec.stationary, objects=objects,
                          recorder=rec, points_hook=shift)
        loop.core.warm_up()
        clock = _TruthClock(loop, truth, 1.0 / spec.truth_rate_hz)
        for k in range(spec.throws):
            # settle: the manoeuvre over, the vehicle back at its hold and at rest
            t_settle = loop.t_s
            while loop.t_s - t_settle < spec.settle_max_s and (
                    loop.t_s - t_settle < spec.release_s or loop.core.evasive_active
                    or np.linalg.norm(loop.vehicle.vel) > spec.settle_speed_mps
                    or np.linalg.norm(loop.vehicle.pos - hover) > spec.settle_distance_m):
                clock.step(None)
            size = k % len(spec.ball_radii_m)
            radius = float(spec.ball_radii_m[size])
            speeds = (spec.speed_by_size_mps[size] if spec.speed_by_size_mps is not None
                      else spec.speed_mps)
            target = loop.vehicle.pos.copy()
            start = target + np.array([spec.start_distance_m, 0.0, 0.0])
            release_s = loop.t_s
            throw = throw_at(target, start, float(rng.uniform(*speeds)),
                             miss_m=float(rng.uniform(*spec.miss_m)),
                             miss_angle_rad=float(rng.uniform(0, 2 * math.pi)),
                             gravity_mps2=spec.gravity_mps2, t0_s=release_s)
            ball = _Ball(throw, target, k, radius, _BALL_RCS_PER_R2 * radius ** 2)
            flying[:] = [ball]
            while loop.t_s - release_s < spec.flight_max_s and ball.ahead(loop.t_s):
                clock.step(ball)
            flying.clear()
    return CampaignResult(recording_path, truth_path, spec.throws, loop.core.frames,
                          loop.core.triggers)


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


class _TruthClock:
    """Steps the loop, writing the truth samples on their grid (on the recording's
    clock: the loop's ns / 1e9)."""

    def __init__(self, loop: ClosedLoop, truth: TruthWriter, dt_s: float) -> None:
        self.loop, self.truth, self.dt_s = loop, truth, dt_s
        self.next_s = 0.0

    def step(self, ball: _Ball | None) -> None:
        loop = self.loop
        if loop.t_s >= self.next_s - 1e-12:
            ts = loop.t_ns * 1e-9
            self.truth.vehicle(ts, loop.vehicle.pos, loop.px4.q_ned_from_body())
            if ball is not None and loop.t_s >= ball.throw.t0_s and ball.ahead(loop.t_s):
                self.truth.ball(ts, ball.throw_id, ball.throw.position(loop.t_s),
                                ball.radius_m)
            self.next_s += self.dt_s
        loop.step()


_PAST_M = 2.0   # a ball this far past the vehicle (along its throw) is gone
