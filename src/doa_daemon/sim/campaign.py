"""Closed-loop throw campaigns with the real chain: what ``doa-daemon sim`` runs.

One throw is flown end to end by the one closed-loop engine
(:class:`~doa_daemon.sim.engine.ClosedLoop`), in simulated time on a 1 ms grid:

    ball(s) + vehicle truth -> radar model (sim/radar.py) -> TLV bytes, after the
      radar's processing and their wire time
      -> core.Core (the daemon's frame path: parser, detection, ego check, SAFE-IMM,
         DR-ACBF) and the service's setpoint stream (doa_daemon.stream)
      -> the PX4 stand-in (sim/px4.py) -> the vehicle model (sim/vehicle.py)
    vehicle truth -> PX4's ego streams (sim/ego_path.py) -> the daemon

The radar sees the vehicle's true pose, attitude included (a hard manoeuvre tilts
the radar and can lose the ball); the daemon sees PX4's estimate as PX4 delivers it
(``settings.loop.ego``: by default PX4 SITL's rates, noise, link delay and jitter).
The radar is the letter's measured one by default (``settings.radar``,
:data:`~doa_daemon.sim.radar.RADAR_PROFILES`); the ``clean`` profile is the first
simulations' radar, which sees a ball in range in every frame.

Vehicle models: ``ideal`` (a double integrator with a 60-100 ms dead time) and
``px4`` (fitted to PX4 SITL's response to the daemon's setpoints: ~90 ms to the
first motion, tilt-rate-limited lag, lateral acceleration saturating near 6 m/s^2
with drag). ``slower`` scales a model by a factor: dead time and tilt time constant
times it, tilt rate and acceleration limit divided by it.

Scenario classes (:data:`SCENARIOS`): head-on throws at given speeds, a throw from
45 deg to the side, a lob under gravity, two balls together (one pair at 5 m/s from
+-25 deg; one from opposite sides at 20-40 deg, each at its own speed of 4-6.5 m/s,
the second up to 0.3 s later), a throw at a vehicle
flying forward at 1 m/s, and pass-bys that miss by 2 m and 3 m. Ball sizes:
tennis (0.1 m, RCS 0.001 m^2), handball (0.2 m, 0.01 m^2), basketball (0.3 m,
0.03 m^2).

What is scored, per throw:

* collision: the closest distance d_s between the vehicle's centre and a ball's
  centre fell below r_ego + r_ball (the configured UAV radius plus the ball's);
* saveable: the perfect-controller oracle avoids it. The oracle holds the nominal
  path until the first frame in which the radar has a point of a ball, then
  commands full lateral acceleration in the best of 16 horizontal directions
  (chosen with the truth) and holds it; the same vehicle model flies it;
* saveable on the side taken: the oracle restricted to the directions within
  90 deg of the manoeuvre's escape direction (the side: the perpendicular of the
  approach, before any retreat) at its first command. A saveable throw that is not
  saveable on that side was lost to the side choice (at first sight a ball aimed
  within a few tenths of a metre of the centre gives no side: its cross-range
  velocity is not yet observed), not to the manoeuvre;
* triggered, d_t, d_crit (at the first trigger), the lead of the first trigger
  before the closest approach, the excursion (the vehicle's largest horizontal
  distance from its nominal path in the 3 s after the release; the run lasts at least
  that long, and ``tail_s`` past the pass), the time from the pass until the vehicle is at rest
  and until it is back on its path (``--tail 4`` or more to see both), side flips (the
  sign of the lateral evasive correction, against the manoeuvre's own nominal, changing
  during one threat), the ball's
  track ids, and whether the manoeuvre ended before the ball had passed.

Each throw is seeded by (campaign seed, scenario, index), so a row is the same
throws whatever ``jobs`` is. Nothing here reads a wall clock.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from doa_daemon.config import Config
from doa_daemon.core import Core
from doa_daemon.pipeline.tracking import STATUS_CONFIRMED
from doa_daemon.pipeline.avoidance.trigger import C_FIRE
from doa_daemon.sim.ego_path import PERFECT_EGO_PATH, PX4_EGO_PATH, EgoPathParams
from doa_daemon.sim.engine import ClosedLoop, LoopSettings
from doa_daemon.sim.radar import (
    LETTER_RADAR,
    RADAR_PROFILES,
    RadarModel,
    RadarModelParams,
    SimObject,
)
from doa_daemon.sim.throw import Throw, throw_at
from doa_daemon.sim.vehicle import (
    DOUBLE_INTEGRATOR,
    GRAVITY_MPS2,
    PX4_SITL,
    Vehicle,
    VehicleParams,
)

__all__ = [
    "BALLS",
    "SCENARIOS",
    "VEHICLE_MODELS",
    "Ball",
    "CampaignRow",
    "Scenario",
    "SimSettings",
    "ThrowOutcome",
    "corridor",
    "format_rows",
    "run_campaign",
    "run_throw",
    "slower",
    "summarise",
]

#: the vehicle models, by the names ``doa-daemon sim --vehicle`` takes
VEHICLE_MODELS: dict[str, VehicleParams] = {"ideal": DOUBLE_INTEGRATOR, "px4": PX4_SITL}
#: dead time of the ideal model, drawn per throw (the letter's t_r: 60-100 ms)
IDEAL_DEAD_TIME_S = (0.06, 0.10)


@dataclass(frozen=True)
class Ball:
    radius_m: float
    rcs_m2: float


BALLS: dict[str, Ball] = {
    "tennis": Ball(0.05, 0.001),        # letter: <= 0.1 m
    "handball": Ball(0.10, 0.01),       # <= 0.2 m
    "basketball": Ball(0.15, 0.03),     # <= 0.3 m
}


@dataclass(frozen=True)
class Scenario:
    """A class of throws; each throw draws its start, aim and speed from these ranges.

    The ball starts ``start_distance_m`` away from the vehicle (or, in forward
    flight, from where the vehicle will be), ``azimuth_deg`` off the vehicle's
    heading (positive: to the right) with uniform jitter, and flies at a speed
    drawn from ``speed_mps`` towards an aim point ``miss_m`` from the vehicle
    (plus an aim error up to ``aim_error_m``). ``lob``: under gravity, the
    low-angle ballistic solution through the aim point. ``balls`` = 2 throws a
    second ball from ``second_azimuth_deg`` on the other side, released up to
    ``second_delay_s`` later.
    """

    name: str
    speed_mps: tuple[float, float]
    start_distance_m: tuple[float, float] = (4.0, 6.0)
    azimuth_deg: float = 0.0
    azimuth_jitter_deg: float = 10.0
    elevation_jitter_deg: float = 5.0
    miss_m: float = 0.0
    aim_error_m: float = 0.15
    lob: bool = False
    balls: int = 1
    second_azimuth_deg: float = 25.0
    second_delay_s: float = 0.1
    forward_mps: float = 0.0

    @property
    def threat(self) -> bool:
        """Throws of this class hit a vehicle that does not evade."""
        return self.miss_m == 0.0


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario("head-on-3", (3.0, 3.0)),
    Scenario("head-on-5", (5.0, 5.0)),
    Scenario("head-on-6.5", (6.5, 6.5)),
    Scenario("head-on-8.4", (8.4, 8.4)),
    Scenario("side-45", (5.0, 5.0), azimuth_deg=45.0, azimuth_jitter_deg=5.0),
    Scenario("lob-7", (7.0, 7.0), start_distance_m=(3.5, 4.5), lob=True),
    Scenario("two-balls", (5.0, 5.0), azimuth_deg=-25.0, azimuth_jitter_deg=5.0, balls=2),
    # from opposite sides (20-40 deg each), each at its own speed, the second up to 0.3 s
    # after the first
    Scenario("two-balls-opposite", (4.0, 6.5), azimuth_deg=-30.0, azimuth_jitter_deg=10.0,
             balls=2, second_azimuth_deg=30.0, second_delay_s=0.3),
    Scenario("forward-1", (5.0, 5.0), forward_mps=1.0),
    Scenario("pass-by-2", (3.0, 8.4), miss_m=2.0, aim_error_m=0.0),
    Scenario("pass-by-3", (3.0, 8.4), miss_m=3.0, aim_error_m=0.0),
)}


def corridor(cfg: Config, width_m: float, settings: SimSettings | None = None) -> Config:
    """``cfg`` with a flight volume: a corridor ``width_m`` wide across the hover's
    heading (east), centred on the hover point, open along it and up and down."""
    hover = (settings or SimSettings()).hover_ned_m
    open_m = cfg.px4.position_limit_m
    av = dataclasses.replace(cfg.avoidance,
                             volume_min_ned_m=(-open_m, hover[1] - 0.5 * width_m, -open_m),
                             volume_max_ned_m=(open_m, hover[1] + 0.5 * width_m, open_m))
    return dataclasses.replace(cfg, avoidance=av)


def slower(params: VehicleParams, factor: float) -> VehicleParams:
    """The same vehicle ``factor`` times slower: lags up, rates and limits down."""
    if not factor >= 1.0:
        raise ValueError(f"slower factor {factor} must be >= 1")
    return dataclasses.replace(
        params, dead_time_s=params.dead_time_s * factor,
        tilt_time_constant_s=params.tilt_time_constant_s * factor,
        tilt_rate_max_rps=params.tilt_rate_max_rps / factor,
        vertical_time_constant_s=params.vertical_time_constant_s * factor,
        a_max_mps2=params.a_max_mps2 / factor)


@dataclass(frozen=True)
class SimSettings:
    """The campaign's own constants; the loop's (frame period, radar latency, PX4's ego
    streams) are in ``loop`` (:class:`~doa_daemon.sim.engine.LoopSettings`)."""

    hover_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.5)
    release_s: float = 0.3           # the vehicle settles in its hold before the throw
    tail_s: float = 0.6              # flown past the last ball's nominal closest approach
    excursion_window_s: float = 3.0  # the excursion is the largest in this long after release
    rest_speed_mps: float = 0.1      # at rest: the horizontal speed below this ...
    rest_dwell_s: float = 0.2        # ... for this long
    back_radius_m: float = 0.2       # back: within this of the nominal path, to the end
    oracle_directions: int = 16
    truth_period_s: float = 0.005    # ground-truth samples of a recorded throw
    radar: RadarModelParams = field(default_factory=lambda: LETTER_RADAR)
    loop: LoopSettings = field(default_factory=LoopSettings)

    @property
    def step_s(self) -> float:
        return self.loop.step_s


#: the ego paths by the names ``doa-daemon sim --ego`` takes
EGO_PATHS: dict[str, EgoPathParams] = {"px4": PX4_EGO_PATH, "perfect": PERFECT_EGO_PATH}


def sim_settings(radar: str = "letter", ego: str = "px4", ego_lag_s: float = 0.0,
                 tail_s: float | None = None) -> SimSettings:
    """The settings ``doa-daemon sim`` flies: a radar profile (RADAR_PROFILES), an ego
    path (EGO_PATHS), lagging the truth by ``ego_lag_s`` for the whole throw; flown
    ``tail_s`` past the pass (None: the default)."""
    path = EGO_PATHS[ego]
    if ego_lag_s > 0.0:
        path = path.lagging(ego_lag_s)
    settings = SimSettings(radar=RADAR_PROFILES[radar], loop=LoopSettings(ego=path))
    return settings if tail_s is None else dataclasses.replace(settings, tail_s=tail_s)


@dataclass
class ThrowOutcome:
    scenario: str
    index: int
    speed_mps: float
    dead_time_s: float
    threat: bool
    collided: bool
    d_s_m: float
    saveable: bool
    oracle_d_s_m: float
    detected: bool
    triggered: bool
    triggers: int = 0
    d_t_m: float = math.nan
    d_crit_m: float = math.nan
    trigger_lead_s: float = math.nan       # first trigger -> true closest approach
    detect_lead_s: float = math.nan        # first detection -> true closest approach (t_ca)
    t_r_s: float = math.nan                # first evasive command -> first motion
    side_flips: int = 0
    ball_track_ids: int = 0
    ended_before_pass: bool = False
    fallbacks: int = 0
    frames: int = 0
    model_optimistic: bool = False         # the response monitor found the vehicle slower
    # the oracle restricted to the escape side the avoider took (full steps within 90 deg
    # of the manoeuvre's escape direction): a saveable throw that is not saveable on that side
    # was lost to the side choice, not to the manoeuvre
    side_saveable: bool = False
    # the vehicle's largest horizontal distance from its nominal path (the hold point, or
    # where forward flight would have taken it), in the excursion window after the
    # first release (the run lasts at least that long) [m]
    excursion_m: float = 0.0
    # from the last ball's closest approach: until the vehicle is at rest (its horizontal
    # speed below rest_speed_mps for rest_dwell_s), and until it is back (within
    # back_radius_m of its nominal path from then to the end of the run) [s]; NaN: not
    # within the run (fly a longer tail_s)
    rest_s: float = math.nan
    back_s: float = math.nan
    # with a flight volume (avoidance.volume_*): how far the vehicle's centre went
    # beyond it (0: never) [m]; NaN without one
    outside_volume_m: float = math.nan
    # the letter's safety criterion beside contact: d_s below R_sum (r_ego + r_obstacle)
    inside_r_sum: bool = False
    # confirmed tracks that were never a ball's (static scatterers, ghosts)
    other_tracks: int = 0
    # a trigger on which no firing track was a ball's: a manoeuvre the ball did not cause
    spurious_trigger: bool = False


# ----------------------------------------------------------------------- throws
def _rotation_z(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _make_throws(sc: Scenario, rng: np.random.Generator, settings: SimSettings,
                 vehicle_pos0: np.ndarray, vehicle_vel: np.ndarray) -> list[Throw]:
    throws = []
    for b in range(sc.balls):
        az = sc.azimuth_deg if b == 0 else sc.second_azimuth_deg
        az = math.radians(az + rng.uniform(-sc.azimuth_jitter_deg, sc.azimuth_jitter_deg))
        el = math.radians(rng.uniform(-sc.elevation_jitter_deg, sc.elevation_jitter_deg))
        dist = rng.uniform(*sc.start_distance_m)
        speed = rng.uniform(*sc.speed_mps)
        t0 = settings.release_s + (rng.uniform(0.0, sc.second_delay_s) if b else 0.0)
        direction = _rotation_z(az) @ np.array([math.cos(el), 0.0, -math.sin(el)])
        # aim at where the vehicle will be: its nominal motion is constant velocity
        target = vehicle_pos0 + vehicle_vel * t0
        start = target + dist * direction
        if np.any(vehicle_vel):
            flight = dist / speed
            for _ in range(20):        # fixed point of |target(t0 + T) - start| = v T
                aim = target + vehicle_vel * flight
                flight = float(np.linalg.norm(aim - start)) / speed
            target = target + vehicle_vel * flight
        if sc.aim_error_m > 0:
            err = rng.normal(size=3)
            err -= (err @ direction) * direction
            target = target + err / np.linalg.norm(err) * rng.uniform(0.0, sc.aim_error_m)
        throws.append(throw_at(target, start, speed, miss_m=sc.miss_m,
                               miss_angle_rad=rng.uniform(0.0, 2.0 * math.pi),
                               gravity_mps2=GRAVITY_MPS2 if sc.lob else 0.0, t0_s=t0))
    return throws


def _ball_positions(throw: Throw, t_s: np.ndarray) -> np.ndarray:
    dt = np.maximum(0.0, t_s - throw.t0_s)
    pos = throw.start_ned_m[None, :] + throw.velocity_ned_mps[None, :] * dt[:, None]
    pos[:, 2] += 0.5 * throw.gravity_mps2 * dt * dt
    return pos


def _nominal_config(cfg: Config, settings: SimSettings, forward_mps: float) -> Config:
    if forward_mps <= 0:
        return cfg
    far = tuple(float(x) for x in np.asarray(settings.hover_ned_m) + (100.0, 0.0, 0.0))
    px4 = dataclasses.replace(cfg.px4, nominal="waypoints", waypoints_ned_m=(far,),
                              cruise_speed_mps=forward_mps)
    return dataclasses.replace(cfg, px4=px4)


# ----------------------------------------------------------------------- oracle
def _oracle(throws: list[Throw], params: VehicleParams, settings: SimSettings,
            t_detect_s: float, t_end_s: float, vel0: np.ndarray, a_cmd_mps2: float,
            collision_m: list[float], side_ned: np.ndarray | None = None
            ) -> tuple[float, float]:
    """Closest margin d_s - r_collision of the best full lateral step from ``t_detect_s``,
    over all directions and over those within 90 deg of ``side_ned`` (-inf without)."""
    step = settings.step_s
    n = int(round((t_end_s - t_detect_s) / step)) + 1
    t = t_detect_s + step * np.arange(n)
    balls = [_ball_positions(th, t) for th in throws]
    pos0 = np.asarray(settings.hover_ned_m) + vel0 * t_detect_s
    best = best_side = -math.inf
    for k in range(settings.oracle_directions):
        ang = 2.0 * math.pi * k / settings.oracle_directions
        on_side = side_ned is not None and (
            math.cos(ang) * side_ned[0] + math.sin(ang) * side_ned[1] > 0.0)
        veh = Vehicle(params, pos0, vel0)
        veh.command((a_cmd_mps2 * math.cos(ang), a_cmd_mps2 * math.sin(ang), 0.0))
        traj = np.empty((n, 3))
        traj[0] = veh.pos
        veh.advance(step * (n - 1), traj[1:])
        margin = min(float(np.min(np.linalg.norm(b - traj, axis=1))) - c
                     for b, c in zip(balls, collision_m, strict=True))
        best = max(best, margin)
        if on_side:
            best_side = max(best_side, margin)
    return best, best_side


# ---------------------------------------------------------------------- the loop
def run_throw(cfg: Config, scenario: Scenario, params: VehicleParams, seed: int,
              index: int, ball: Ball = BALLS["tennis"],
              settings: SimSettings | None = None,
              dead_time_range_s: tuple[float, float] | None = None,
              record_path: str | Path | None = None, evade: bool = True) -> ThrowOutcome:
    """Fly one throw of ``scenario`` against ``params`` (module docstring).

    ``dead_time_range_s``: draw the vehicle's dead time per throw from this range
    (the ``ideal`` model's 60-100 ms) instead of using ``params.dead_time_s``.
    ``record_path``: write the run as the service records a flight (a msgpack
    recording, ``doa-daemon --replay`` / ``evaluate`` / ``identify`` read it) and its
    ground truth beside it (``<path>.truth.csv``, the vehicle and every ball at
    200 Hz, :mod:`doa_daemon.evaluation.truth`). ``evade`` False flies the throw
    without evasion: the chain runs, but PX4 gets only the nominal setpoints.
    """
    if record_path is not None:
        from doa_daemon.config import to_toml
        from doa_daemon.evaluation.truth import TruthWriter
        from doa_daemon.recording import Recorder

        path = Path(record_path)
        with Recorder(path, to_toml(cfg)) as recorder, \
                TruthWriter(path.with_name(path.name + ".truth.csv")) as truth:
            return _fly_throw(cfg, scenario, params, seed, index, ball, settings,
                              dead_time_range_s, recorder, truth, evade)
    return _fly_throw(cfg, scenario, params, seed, index, ball, settings, dead_time_range_s,
                      None, None, evade)


def _fly_throw(cfg: Config, scenario: Scenario, params: VehicleParams, seed: int,
               index: int, ball: Ball, settings: SimSettings | None,
               dead_time_range_s: tuple[float, float] | None, recorder, truth,
               evade: bool = True) -> ThrowOutcome:
    settings = settings or SimSettings()
    rng = np.random.default_rng([seed, _stable_hash(scenario.name), index])
    if dead_time_range_s is not None:
        params = params.with_dead_time(rng.uniform(*dead_time_range_s))
    vel0 = np.array([scenario.forward_mps, 0.0, 0.0])
    pos0 = np.asarray(settings.hover_ned_m, dtype=float)
    throws = _make_throws(scenario, rng, settings, pos0, vel0)
    cfg = _nominal_config(cfg, settings, scenario.forward_mps)
    collision = [cfg.avoidance.r_ego_m + ball.radius_m] * len(throws)
    t_pass = max(th.closest_approach(pos0 + vel0 * th.t0_s)[0] for th in throws)
    # at least the excursion window after the first release (a pass-by passes early, and
    # its escape goes on), and tail_s past the pass
    t_end = max(t_pass + settings.tail_s,
                min(th.t0_s for th in throws) + settings.excursion_window_s)
    radar = RadarModel(cfg.mounting, settings.radar, seed=int(rng.integers(1 << 31)))
    radar.place_clutter(pos0, _LEVEL, floor_down_m=0.0)

    def objects(t_s: float) -> list[SimObject]:
        return [SimObject(th.position(t_s), th.velocity(t_s), ball.radius_m, ball.rcs_m2)
                for th in throws if t_s >= th.t0_s]

    out = ThrowOutcome(scenario.name, index, throws[0].speed_mps, params.dead_time_s,
                       scenario.threat, False, math.inf, False, math.nan, False, False)
    book = _Bookkeeping(out, throws, t_pass, pos0, vel0, evade, settings.radar)
    loop = ClosedLoop(cfg, params, radar, pos0_ned_m=pos0, vel0_ned_mps=vel0,
                      settings=settings.loop, seed=int(rng.integers(1 << 31)), evade=evade,
                      objects=objects, recorder=recorder, on_frame=book.frame)
    step = settings.step_s
    n_steps = int(round(t_end / step)) + 1
    truth_every = int(round(settings.truth_period_s / step))
    traj = np.empty((n_steps, 3))
    t_detect = math.nan
    first_command_s = math.nan
    escape_ned: np.ndarray | None = None
    px4 = loop.px4
    for k in range(n_steps):
        t_s = loop.t_s
        traj[k] = loop.vehicle.pos
        if truth is not None and k % truth_every == 0:
            truth.vehicle(loop.t_ns * 1e-9, loop.vehicle.pos, px4.q_ned_from_body())
            for b, th in enumerate(throws):
                if t_s >= th.t0_s:
                    truth.ball(loop.t_ns * 1e-9, b, th.position(t_s), ball.radius_m)
        made = loop.frames_made
        loop.step()
        if math.isnan(t_detect) and loop.frames_made > made and any(loop.last_object_points):
            t_detect = loop.last_measured_s
        if (math.isnan(first_command_s) and px4.setpoint.acceleration_only
                and math.isfinite(px4.setpoint.t_s)):
            first_command_s = px4.setpoint.t_s
            e = loop.core.chain.avoider.command.escape_ned
            escape_ned = np.array([e[0], e[1], 0.0])

    t_grid = step * np.arange(n_steps)
    margin = math.inf
    d_s = math.inf
    for th, c in zip(throws, collision, strict=True):
        d = np.linalg.norm(_ball_positions(th, t_grid) - traj, axis=1)
        d_s = min(d_s, float(d.min()))
        margin = min(margin, float(d.min()) - c)
    core = loop.core
    out.d_s_m = d_s
    out.collided = margin < 0.0
    out.inside_r_sum = d_s < cfg.avoidance.r_sum_m
    out.other_tracks = len(book.track_ids - book.ball_ids)
    out.spurious_trigger = book.spurious
    nominal = pos0 + np.outer(t_grid, vel0)
    away = np.linalg.norm((traj - nominal)[:, :2], axis=1)
    window = t_grid <= min(th.t0_s for th in throws) + settings.excursion_window_s
    out.excursion_m = float(np.max(away[window]))
    out.rest_s, out.back_s = _settling(traj, away, step, t_pass, settings)
    if cfg.avoidance.volume:
        lo = np.asarray(cfg.avoidance.volume_min_ned_m)
        hi = np.asarray(cfg.avoidance.volume_max_ned_m)
        out.outside_volume_m = float(np.max(np.maximum(np.maximum(lo - traj, traj - hi),
                                                       0.0)))
    out.frames = core.frames
    out.model_optimistic = evade and core.response.optimistic
    out.fallbacks = core.chain.avoider.counters["fallbacks"]
    out.ball_track_ids = len(book.ball_ids)
    out.detected = not math.isnan(t_detect)
    if out.detected:
        out.detect_lead_s = t_pass - t_detect
        oracle_margin, side_margin = _oracle(throws, params, settings, t_detect, t_end,
                                             vel0, cfg.avoidance.a_max_mps2, collision,
                                             escape_ned)
        out.oracle_d_s_m = oracle_margin + collision[0]
        out.saveable = oracle_margin >= 0.0
        out.side_saveable = side_margin >= 0.0
    if not math.isnan(first_command_s):
        i0 = int(round(first_command_s / step))
        # first motion: the lateral acceleration of the vehicle reaches 0.5 m/s^2
        vel = np.diff(traj[i0:], axis=0) / step
        acc = np.linalg.norm(np.diff(vel[:, :2], axis=0), axis=1) / step
        moving = np.flatnonzero(acc > 0.5)
        if moving.size:
            out.t_r_s = float(moving[0] * step)
    out.ended_before_pass = (out.triggered and not math.isnan(book.manoeuvre_end_s)
                             and book.manoeuvre_end_s < t_pass)
    return out


def _settling(traj: np.ndarray, away: np.ndarray, step_s: float, t_pass_s: float,
              settings: SimSettings) -> tuple[float, float]:
    """(rest_s, back_s) of :class:`ThrowOutcome` from the trajectory sampled every
    ``step_s`` and its distance ``away`` from the nominal path."""
    i_pass = min(int(math.ceil(t_pass_s / step_s)), len(traj) - 1)
    speed = np.linalg.norm(np.diff(traj[:, :2], axis=0), axis=1) / step_s
    dwell = max(1, int(round(settings.rest_dwell_s / step_s)))
    slow = (speed < settings.rest_speed_mps).astype(np.int64)
    # windows of `dwell` samples that are all slow, by a running sum
    run = np.convolve(slow, np.ones(dwell, dtype=np.int64), mode="valid")
    resting = np.flatnonzero(run[i_pass:] == dwell)
    rest_s = float(resting[0] * step_s) if resting.size else math.nan
    # from each sample to the end, the largest distance from the path
    later = np.maximum.accumulate(away[::-1])[::-1]
    back = np.flatnonzero(later[i_pass:] <= settings.back_radius_m)
    back_s = float(back[0] * step_s) if back.size else math.nan
    return rest_s, back_s


#: a level vehicle facing north
_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
#: a confirmed track this near a ball (and moving alike) is that ball's [m]
_BALL_TRACK_M = 1.0


class _Bookkeeping:
    """What a throw's frames show: triggers, side flips, the ball's track ids, the end."""

    def __init__(self, out: ThrowOutcome, throws: list[Throw], t_pass: float,
                 pos0: np.ndarray, vel0: np.ndarray, evade: bool,
                 radar: RadarModelParams) -> None:
        self.out, self.throws, self.t_pass = out, throws, t_pass
        self.pos0, self.vel0, self.evade = pos0, vel0, evade
        # a ball's track: within 1 m of it, or three of the radar's cluster errors
        worst = max((max(e) for e in radar.cluster_error_std_m or ()), default=0.0)
        self.near_m = _BALL_TRACK_M + 3.0 * worst
        self.ball_ids: set[int] = set()
        self.track_ids: set[int] = set()
        self.spurious = False
        self.side_ref: np.ndarray | None = None
        self.side_sign = 0
        self.last_active = False
        self.manoeuvre_end_s = math.nan

    def frame(self, loop: ClosedLoop) -> None:
        out, core, t_s = self.out, loop.core, loop.t_s
        cmd = core.chain.avoider.command
        tr = core.chain.tracks
        if cmd.triggered and self.evade:
            out.triggers += 1
            self.spurious |= not self._fired_by_a_ball(core, tr, t_s)
            if not out.triggered:
                out.triggered = True
                out.d_t_m, out.d_crit_m = cmd.d_t_m, cmd.d_crit_m
                out.trigger_lead_s = self.t_pass - t_s if len(self.throws) > 1 else (
                    self.throws[0].closest_approach(self.pos0 + self.vel0 * t_s)[0] - t_s)
        if cmd.triggered and cmd.threats == 1 and self.evade:
            self.side_ref = None           # a manoeuvre of its own (a new one, or after
            self.side_sign = 0             # a settling): its own side
        if core.evasive_active and self.evade and t_s < self.t_pass and cmd.threats:
            # (a settling manoeuvre, with no threat left, brakes: its correction turns
            # by design). The correction is the one of the manoeuvre's own nominal: the
            # brake, with avoidance.brake_when_clear, is no side flip
            corr = core.evasive_accel - cmd.nominal_ned_mps2
            corr[2] = 0.0
            norm = np.linalg.norm(corr)
            if self.side_ref is None and norm > 1.0:
                self.side_ref = corr / norm
                self.side_sign = 1
            elif self.side_ref is not None and norm > 1.0:
                sign = 1 if corr @ self.side_ref > 0 else -1
                if sign != self.side_sign:
                    out.side_flips += 1
                    self.side_sign = sign
        elif self.last_active:
            self.manoeuvre_end_s = t_s
        self.last_active = core.evasive_active
        for i in np.flatnonzero(tr.status == STATUS_CONFIRMED):
            self.track_ids.add(int(tr.track_id[i]))
            if self._near_a_ball(tr.pos[i], tr.vel[i], t_s):
                self.ball_ids.add(int(tr.track_id[i]))

    def _near_a_ball(self, pos: np.ndarray, vel: np.ndarray, t_s: float) -> bool:
        """A track at ``pos`` moving at ``vel`` is a ball's: within 1 m of one whatever
        its velocity (a young track's velocity errs by metres per second with the
        letter's radar), or within ``near_m`` moving alike (within the larger of
        2 m/s and half its speed)."""
        for th in self.throws:
            if t_s < th.t0_s:
                continue
            miss = float(np.linalg.norm(pos - th.position(t_s)))
            if miss <= _BALL_TRACK_M:
                return True
            if miss > self.near_m:
                continue
            v = th.velocity(t_s)
            if np.linalg.norm(vel - v) <= max(2.0, 0.5 * float(np.linalg.norm(v))):
                return True
        return False

    def _fired_by_a_ball(self, core: Core, tr, t_s: float) -> bool:
        """Whether a track that fired in this frame is a ball's."""
        obs = core.chain.avoider.obstacles
        for i in np.flatnonzero(obs[:, C_FIRE] > 0.5):
            if (int(tr.track_id[i]) in self.ball_ids
                    or self._near_a_ball(tr.pos[i], tr.vel[i], t_s)):
                return True
        return False


def _stable_hash(text: str) -> int:
    h = 2166136261
    for ch in text.encode():
        h = ((h ^ ch) * 16777619) & 0xFFFFFFFF
    return h


# --------------------------------------------------------------------- campaigns
@dataclass
class CampaignRow:
    scenario: str
    vehicle: str
    n: int
    saveable: int
    collisions: int
    saveable_avoided: int
    triggers: int
    detected: int
    d_t_median_m: float
    d_s_median_m: float
    trigger_lead_median_s: float
    side_flips: int
    tracks_per_ball: float
    ended_before_pass: int
    fallbacks: int
    model_warnings: int
    side_saveable: int = 0     # saveable throws not lost to the side taken (or untriggered)
    excursion_median_m: float = math.nan   # the vehicle's largest distance from its path
    excursion_max_m: float = math.nan
    inside_r_sum: int = 0          # throws with d_s < R_sum (the letter's criterion)
    other_tracks_per_throw: float = math.nan   # tracks that were never a ball's
    spurious_triggers: int = 0     # throws with a manoeuvre the ball did not cause
    # after the closest approach, until at rest and until back on the path (ThrowOutcome):
    # medians and 95th percentiles, a throw not at rest, or not back, within the run
    # counting as never (inf) [s]
    rest_median_s: float = math.nan
    rest_p95_s: float = math.nan
    back_median_s: float = math.nan
    back_p95_s: float = math.nan
    outside_volume_max_m: float = math.nan   # the farthest beyond the flight volume [m]

    @property
    def collision_rate(self) -> float:
        return self.collisions / self.n if self.n else math.nan

    @property
    def inside_r_sum_rate(self) -> float:
        return self.inside_r_sum / self.n if self.n else math.nan

    @property
    def spurious_trigger_rate(self) -> float:
        return self.spurious_triggers / self.n if self.n else math.nan

    @property
    def trigger_rate(self) -> float:
        return self.triggers / self.n if self.n else math.nan

    @property
    def saveable_avoided_rate(self) -> float:
        return self.saveable_avoided / self.saveable if self.saveable else math.nan

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.update(collision_rate=self.collision_rate, trigger_rate=self.trigger_rate,
                 saveable_avoided_rate=self.saveable_avoided_rate,
                 inside_r_sum_rate=self.inside_r_sum_rate,
                 spurious_trigger_rate=self.spurious_trigger_rate)
        return d


def summarise(scenario: str, vehicle: str, outcomes: Sequence[ThrowOutcome]) -> CampaignRow:
    def median(values: Iterable[float]) -> float:
        a = np.array([v for v in values if math.isfinite(v)])
        return float(np.median(a)) if a.size else math.nan

    trig = [o for o in outcomes if o.triggered]
    return CampaignRow(
        scenario=scenario, vehicle=vehicle, n=len(outcomes),
        saveable=sum(o.saveable for o in outcomes),
        collisions=sum(o.collided for o in outcomes),
        saveable_avoided=sum(o.saveable and not o.collided for o in outcomes),
        triggers=len(trig), detected=sum(o.detected for o in outcomes),
        d_t_median_m=median(o.d_t_m for o in trig),
        d_s_median_m=median(o.d_s_m for o in outcomes),
        trigger_lead_median_s=median(o.trigger_lead_s for o in trig),
        side_flips=sum(o.side_flips for o in outcomes),
        tracks_per_ball=(float(np.mean([o.ball_track_ids for o in outcomes]))
                         if outcomes else math.nan),
        ended_before_pass=sum(o.ended_before_pass for o in outcomes),
        fallbacks=sum(o.fallbacks for o in outcomes),
        model_warnings=sum(o.model_optimistic for o in outcomes),
        side_saveable=sum(o.saveable and (o.side_saveable or not o.triggered)
                          for o in outcomes),
        excursion_median_m=median(o.excursion_m for o in outcomes),
        excursion_max_m=max((o.excursion_m for o in outcomes), default=math.nan),
        inside_r_sum=sum(o.inside_r_sum for o in outcomes),
        other_tracks_per_throw=(float(np.mean([o.other_tracks for o in outcomes]))
                                if outcomes else math.nan),
        spurious_triggers=sum(o.spurious_trigger for o in outcomes),
        rest_median_s=_late_quantile((o.rest_s for o in outcomes), 0.5),
        rest_p95_s=_late_quantile((o.rest_s for o in outcomes), 0.95),
        back_median_s=_late_quantile((o.back_s for o in outcomes), 0.5),
        back_p95_s=_late_quantile((o.back_s for o in outcomes), 0.95),
        outside_volume_max_m=max((o.outside_volume_m for o in outcomes), default=math.nan))


def _late_quantile(values: Iterable[float], q: float) -> float:
    """The q-quantile of times, a NaN (not within the run) counting as infinitely late."""
    a = np.array([v if math.isfinite(v) else math.inf for v in values])
    return float(np.quantile(a, q, method="higher")) if a.size else math.nan


_WORKER: dict = {}


def _worker_init(cfg: Config) -> None:
    core = Core(cfg, live_clock=False)
    core.warm_up()
    _WORKER["cfg"] = cfg


def _worker_throw(args: tuple) -> ThrowOutcome:
    scenario, params, seed, index, ball, settings, dead_range, record_path, evade = args
    return run_throw(_WORKER["cfg"], scenario, params, seed, index, ball, settings,
                     dead_range, record_path, evade)


def run_campaign(cfg: Config, scenarios: Sequence[Scenario], vehicle: str,
                 throws: int, seed: int, *, slower_factor: float = 1.0,
                 ball: Ball = BALLS["tennis"], settings: SimSettings | None = None,
                 jobs: int | None = None, record_dir: str | Path | None = None,
                 evade: bool = True, progress: Callable[[int, int], None] | None = None
                 ) -> tuple[list[CampaignRow], list[ThrowOutcome]]:
    """Every scenario ``throws`` times against the named vehicle model (``slower_factor``
    times slower); rows in scenario order and every outcome. ``record_dir``: write
    every throw as a recording with its truth (:func:`run_throw`), named
    ``<vehicle>-<scenario>-<index>.rec``. ``evade`` False: the same throws without
    evasion (what the vehicle would suffer)."""
    settings = settings or SimSettings()
    params = slower(VEHICLE_MODELS[vehicle], slower_factor)
    dead_range = (tuple(x * slower_factor for x in IDEAL_DEAD_TIME_S)
                  if vehicle == "ideal" else None)
    def record_path(sc: Scenario, i: int) -> Path | None:
        return None if record_dir is None else Path(record_dir) / f"{vehicle}-{sc.name}-{i:03d}.rec"

    tasks = [(sc, params, seed, i, ball, settings, dead_range, record_path(sc, i), evade)
             for sc in scenarios for i in range(throws)]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(tasks)))
    outcomes: list[ThrowOutcome] = []
    if jobs == 1:
        _worker_init(cfg)
        for k, task in enumerate(tasks):
            outcomes.append(_worker_throw(task))
            if progress:
                progress(k + 1, len(tasks))
    else:
        with ProcessPoolExecutor(jobs, initializer=_worker_init, initargs=(cfg,)) as pool:
            for k, res in enumerate(pool.map(_worker_throw, tasks, chunksize=4)):
                outcomes.append(res)
                if progress:
                    progress(k + 1, len(tasks))
    rows = [summarise(sc.name, vehicle, [o for o in outcomes if o.scenario == sc.name])
            for sc in scenarios]
    return rows, outcomes


def format_rows(rows: Sequence[CampaignRow]) -> str:
    """A Markdown table of the campaign (one row per scenario); the settling column
    only when a row flew long enough to show it (``tail_s``)."""
    settling = any(math.isfinite(r.rest_p95_s) or math.isfinite(r.rest_median_s)
                   for r in rows)
    volume = any(math.isfinite(r.outside_volume_max_m) for r in rows)
    head = ("| scenario | vehicle | throws | saveable | contact | inside R_sum | "
            "saveable avoided | saveable on the side taken | "
            "triggers | d_t median (m) | trigger lead median (s) | d_s median (m) | "
            "excursion median / max (m) | "
            + ("at rest / back after the pass, median; p95 (s) | " if settling else "")
            + ("farthest outside the volume (m) | " if volume else "")
            + "side flips | tracks/ball | other tracks/throw | triggers not by a ball | "
            "ended early | slower-vehicle warnings |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]

    def pct(k: int, n: int) -> str:
        return f"{k} ({100.0 * k / n:.0f} %)" if n else "-"

    def num(x: float, digits: int = 2) -> str:
        return f"{x:.{digits}f}" if math.isfinite(x) else "-"

    for r in rows:
        lines.append(
            f"| {r.scenario} | {r.vehicle} | {r.n} | {pct(r.saveable, r.n)} | "
            f"{pct(r.collisions, r.n)} | {pct(r.inside_r_sum, r.n)} | "
            f"{pct(r.saveable_avoided, r.saveable)} | "
            f"{pct(r.side_saveable, r.saveable)} | "
            f"{pct(r.triggers, r.n)} | {num(r.d_t_median_m)} | "
            f"{num(r.trigger_lead_median_s)} | {num(r.d_s_median_m)} | "
            f"{num(r.excursion_median_m, 1)} / {num(r.excursion_max_m, 1)} | "
            + (f"{num(r.rest_median_s, 1)} / {num(r.back_median_s, 1)}; "
               f"{num(r.rest_p95_s, 1)} / {num(r.back_p95_s, 1)} | " if settling else "")
            + (f"{num(r.outside_volume_max_m)} | " if volume else "")
            + f"{r.side_flips} | "
            f"{num(r.tracks_per_ball, 1)} | {num(r.other_tracks_per_throw, 2)} | "
            f"{pct(r.spurious_triggers, r.n)} | {r.ended_before_pass} | {r.model_warnings} |")
    return "\n".join(lines)


def stderr_progress(done: int, total: int) -> None:
    """A one-line progress bar on stderr."""
    width = 30
    filled = int(width * done / total)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} throws")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


