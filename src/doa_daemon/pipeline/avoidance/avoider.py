"""DR-ACBF avoidance: tracks + ego state -> the evasive acceleration (paper IV-D).

The letter's avoider (DR-ACBF; Mandaokar and Rinner, RA-L 2026) is known only
from its abstract and parameters. This is our formulation, in three stages that
carry the letter's stage names (Table IV):

* ``trigger`` (:mod:`.trigger`): per confirmed obstacle, the sliding-mode
  differentiator's acceleration envelope (:mod:`.differentiator`), the
  constant-velocity prediction over the grid 0, Delta, ..., tau, and the
  DR-CVaR clearance loss (Gaussian CVaR at alpha plus the type-2 Wasserstein
  radius). It fires when the obstacle could arrive within k_t times the time
  the configured vehicle needs to evade (its actuation delay and lag, then its
  achievable lateral acceleration, not the commanded a_max): no bet on the last
  feasible moment of a model. The timing uses the radar's precise range and
  range rate, so that a young track's cross-range uncertainty cannot fire it
  early.
* ``acbf`` (:mod:`.barrier`): the manoeuvre. A firing obstacle becomes a
  threat, remembered through track losses (re-identified when a new track takes
  its place, predicted on its last state when none does) until it has passed
  the vehicle; one escape side for all threats, changed only when the other side
  is clearly ahead. One half-space per obstacle on the commanded acceleration,
  built on the closest-approach miss vector: the effective clearance R_sum + d_cl,
  widened by the larger of the Cantelli tightening at the per-obstacle risk
  alpha_total / N and the DR-CVaR widening, plus the acceleration envelope,
  reached within the time left after the actuation delay and lag (divided by
  k_t), through the vehicle's command-to-achieved ratio; and no acceleration back
  towards a threat's path before it has passed. The stage also runs the hold
  (t_min to t_max) and the settling (once the threats have passed, a brake on the
  velocity the manoeuvre added until the vehicle is at rest) and, in lateral-only
  mode, restricts the correction to the horizontal plane.
* ``projection`` (:mod:`.projection`): the fixed-budget Gauss-Southwell
  (Hildreth) projection of the nominal acceleration onto the half-spaces, the
  actuator box and the speed barrier. The multipliers are warm-started from the
  previous frame, cold at each new trigger. When the budget ends with a
  constraint still violated, the fallback is full authority along the most
  violated obstacle normal.

Roles of the letter's parameters: H (``horizon_s``) bounds the closest-approach
times at which obstacles other than the manoeuvre's threats are constrained; tau
(``reaction_latency_s``) and Delta (``prediction_step_s``) span the trigger's
prediction grid. The vehicle's response (``actuation_delay_s``,
``actuation_lag_s``, ``lateral_accel_mps2``; ``doa-daemon identify`` measures
them) and the timing margin k_t (``timing_margin``) enter the trigger's timing
and the barrier's time to go.

Owner API (the stage contract of docs/architecture.md)::

    av = Avoider.from_config(cfg)      # or Avoider(cfg.avoidance, max_obstacles)
    av.warm_up()
    cmd = av.step(t_s, ego_pos_ned, ego_vel_ned, a_nominal_ned, tracks, stage_times)
    cmd.accel_ned_mps2, cmd.active, cmd.triggered, cmd.d_t_m, cmd.d_crit_m, ...

``tracks`` is any object with the Tracks contract's arrays ``status``,
``track_id``, ``pos``, ``vel``, ``acc`` and ``cov``. Only confirmed tracks
(status 2) count. The command object is preallocated and reused: copy it to
keep it. When no manoeuvre is in force the command is the nominal acceleration
(clipped to the box) and ``active`` is False.
"""

from __future__ import annotations

import math
import time
from typing import Protocol

import numba
import numpy as np

from doa_daemon.config import AvoidanceConfig, Config
from doa_daemon.pipeline.avoidance import barrier as _b
from doa_daemon.pipeline.avoidance import layout as _layout
from doa_daemon.pipeline.avoidance import trigger as _t
from doa_daemon.pipeline.avoidance import provenance as _pv
from doa_daemon.pipeline.avoidance.bounds import d_crit_m, t_evade_s
from doa_daemon.pipeline.latency import StageTimes
from doa_daemon.pipeline.avoidance.projection import (
    STATUS_CONVERGED,
    STATUS_FEASIBLE,
    STATUS_INFEASIBLE,
    project_command,
)

__all__ = ["AvoidanceCommand", "Avoider", "TrackArrays", "TracksLike"]


class TracksLike(Protocol):
    """The arrays of the Tracks contract the avoider reads (docs/architecture.md)."""

    status: np.ndarray      # (T,) int8: 0 free, 1 tentative, 2 confirmed
    track_id: np.ndarray    # (T,) int64
    pos: np.ndarray         # (T, 3) local NED [m]
    vel: np.ndarray         # (T, 3) [m/s]
    acc: np.ndarray         # (T, 3) [m/s^2]
    cov: np.ndarray         # (T, 6, 6) covariance of (x, y, z, vx, vy, vz)
    hits: np.ndarray        # (T,) int32: updates of the track (it changes: updated)


class AvoidanceCommand:
    """The avoider's decision (contract "AvoidanceCommand"), preallocated and reused.

    ``accel_ned_mps2`` (3,) commanded acceleration in local NED [m/s^2]; ``active``:
    a manoeuvre is in force, including its hold; ``triggered``: the trigger fired
    on this call; ``d_t_m`` / ``d_crit_m``: trigger distance and critical distance
    (eq. 2) at the most recent trigger (0 before the first); ``fallback``: the
    projection missed its budget and the safe fallback was used; ``residual``:
    largest remaining normalised constraint violation [m/s^2]; ``obstacle_id``:
    track_id of the threat (-1: none). Extensions of the contract:
    ``widening_m``, the clearance widening applied to the threat [m];
    ``escape_ned`` (3,), the manoeuvre's escape direction (the side; zero when
    idle); ``threats``, the threats the manoeuvre acts on, of which
    ``predicted_threats`` are evaded on their last state (their track is lost);
    ``volume_limited``, a face of the flight volume (``avoidance.volume_*``) bounded
    this command: the escape is the best that stays inside; ``nominal_ned_mps2`` (3,),
    the acceleration the command corrects: the nominal path's, or the manoeuvre's brake
    (while it settles, and throughout with ``avoidance.brake_when_clear``).
    """

    __slots__ = ("accel_ned_mps2", "active", "d_crit_m", "d_t_m", "escape_ned", "fallback",
                 "nominal_ned_mps2", "obstacle_id", "predicted_threats", "residual",
                 "threats", "triggered", "volume_limited", "widening_m")

    def __init__(self) -> None:
        self.accel_ned_mps2 = np.zeros(3)
        self.nominal_ned_mps2 = np.zeros(3)
        self.escape_ned = np.zeros(3)
        self.threats = 0
        self.predicted_threats = 0
        self.active = False
        self.triggered = False
        self.d_t_m = 0.0
        self.d_crit_m = 0.0
        self.fallback = False
        self.residual = 0.0
        self.obstacle_id = -1
        self.widening_m = 0.0
        self.volume_limited = False

    def __repr__(self) -> str:
        a = self.accel_ned_mps2
        return (f"AvoidanceCommand(accel=({a[0]:.2f}, {a[1]:.2f}, {a[2]:.2f}), "
                f"active={self.active}, triggered={self.triggered}, d_t={self.d_t_m:.2f}, "
                f"d_crit={self.d_crit_m:.2f}, fallback={self.fallback}, "
                f"obstacle_id={self.obstacle_id})")


_COUNTER_NAMES = (
    "calls", "nonfinite_ego", "nonfinite_nominal", "nominal_clipped",
    "projection_runs", "projection_converged", "projection_feasible", "fallbacks",
)
_TRIGGER_COUNTER_NAMES = ("nonfinite_tracks", "obstacles_considered", "obstacles_at_risk",
                          "obstacles_firing", "obstacles_too_slow")
_BARRIER_COUNTER_NAMES = ("triggers", "manoeuvres", "manoeuvres_ended", "hold_max_reached",
                          "threats_reidentified", "steps_predicting_a_threat",
                          "duplicate_tracks_of_a_threat", "threat_rows_passing_behind",
                          "fires_held_distrusted", "steps_bounded_by_the_volume",
                          "sides_taken_for_room", "sides_hedged")


class Avoider:
    """Owner of the DR-ACBF kernels and their preallocated state (module docstring).

    ``max_obstacles`` is the track capacity T (``tracker.max_tracks``).
    ``t_end_s`` is the assumed end-to-end latency used in d_crit; it is replaced by
    the measured t_det + t_avoid when ``step`` gets stage times and those are larger.
    """

    def __init__(self, cfg: AvoidanceConfig, max_obstacles: int, *,
                 t_end_s: float = 0.015) -> None:
        if max_obstacles < 1:
            raise ValueError("max_obstacles must be at least 1")
        self.cfg = cfg
        self.capacity = int(max_obstacles)
        self._t_end_s = float(t_end_s)
        t = self.capacity
        c_alpha = _t.gaussian_cvar_coefficient(cfg.cvar_alpha)
        w_theta = cfg.wasserstein_radius / math.sqrt(cfg.cvar_alpha)
        t_act = cfg.actuation_delay_s + cfg.actuation_lag_s
        p = np.zeros(_t.N_PARAMS)
        p[_t.P_R_SUM] = cfg.r_sum_m
        p[_t.P_C_ALPHA] = c_alpha
        p[_t.P_W_THETA] = w_theta
        p[_t.P_TAU] = cfg.reaction_latency_s
        p[_t.P_DELTA] = cfg.prediction_step_s
        p[_t.P_T_ACT] = t_act
        p[_t.P_T_DEC] = cfg.decision_latency_s + cfg.look_gap_s
        p[_t.P_SMD_GAMMA] = cfg.smd_lipschitz
        p[_t.P_SMD_L0], p[_t.P_SMD_L1], p[_t.P_SMD_L2] = cfg.smd_gains
        p[_t.P_SMD_EPS] = cfg.smd_regularisation
        p[_t.P_SMD_GAP] = cfg.smd_max_gap_s
        p[_t.P_A_LAT] = cfg.lateral_accel_mps2
        p[_t.P_MARGIN] = cfg.timing_margin
        p[_t.P_D_MAX] = cfg.r_sum_m
        p[_t.P_MIN_SPEED] = cfg.min_obstacle_speed_mps
        q = np.zeros(_layout.N_QPARAMS)
        q[_layout.Q_R_SUM] = cfg.r_sum_m
        q[_layout.Q_D_CL] = cfg.clearance_offset_m
        q[_layout.Q_A_MAX] = cfg.a_max_mps2
        q[_layout.Q_V_MAX] = cfg.v_max_mps
        q[_layout.Q_ALPHA_TOTAL] = cfg.alpha_total
        q[_layout.Q_C_ALPHA] = c_alpha
        q[_layout.Q_W_THETA] = w_theta
        q[_layout.Q_H] = cfg.horizon_s
        q[_layout.Q_T_ACT] = t_act
        q[_layout.Q_HOLD_MIN] = cfg.hold_min_s
        q[_layout.Q_HOLD_MAX] = cfg.hold_max_s
        q[_layout.Q_LATERAL] = 1.0 if cfg.lateral_only else 0.0
        q[_layout.Q_SPEED_GAIN] = cfg.speed_barrier_gain
        q[_layout.Q_AUTHORITY] = cfg.barrier_authority
        q[_layout.Q_A_LAT] = min(cfg.lateral_accel_mps2, cfg.a_max_mps2)
        q[_layout.Q_MARGIN] = cfg.timing_margin
        q[_layout.Q_PASS_MARGIN] = cfg.pass_margin_s
        q[_layout.Q_MAX_COAST] = cfg.max_prediction_s
        q[_layout.Q_REID_GATE] = cfg.reidentify_gate_m
        q[_layout.Q_RETURN_GAIN] = cfg.no_return_gain_per_s
        q[_layout.Q_RETREAT_MAX] = math.radians(cfg.max_retreat_deg)
        q[_layout.Q_BRAKE_GAIN] = cfg.brake_gain_per_s
        q[_layout.Q_REST_SPEED] = cfg.rest_speed_mps
        q[_layout.Q_BRAKE_WHEN_CLEAR] = 1.0 if cfg.brake_when_clear else 0.0
        q[_layout.Q_SIDE_SIGMA] = cfg.side_known_sigma
        q[_layout.Q_SIDE_GAP] = cfg.side_hedge_gap
        if cfg.volume:
            q[_layout.Q_VOLUME] = 1.0
            q[_layout.Q_VOL_MIN:_layout.Q_VOL_MIN + 3] = cfg.volume_min_ned_m
            q[_layout.Q_VOL_MAX:_layout.Q_VOL_MAX + 3] = cfg.volume_max_ned_m
        q[_layout.Q_VOL_GAIN] = cfg.volume_gain_per_s
        q[_layout.Q_R_EGO] = cfg.r_ego_m
        self._p, self._q = p, q
        self._dim = 2 if cfg.lateral_only else 3
        # trigger stage
        self._obs = np.zeros((t, _t.N_COLS))
        self._miss_cov = np.zeros((t, 3, 3))
        self._smd_z = np.zeros((t, 3, 3))
        self._smd_id = np.full(t, -1, dtype=np.int64)
        self._smd_t = np.zeros(t)
        self._tcount = np.zeros(_t.N_COUNTERS, dtype=np.int64)
        # barrier stage: rows for the track slots, the threats, the box and the speed
        k = cfg.max_threats
        rows = t + k + 2 * 3 + 1
        self._state = np.zeros(_layout.N_STATE)
        self._mem = np.zeros((k, _layout.M_COLS))
        self._mem_cov = np.zeros((k, 6, 6))
        self._mem_obs = np.zeros((k, _t.N_COLS))
        self._mem_mc = np.zeros((k, 3, 3))
        self._work66 = np.zeros((6, 6))
        self._fired_prev = np.zeros(t, dtype=np.int8)
        self._may_start = np.zeros(t, dtype=np.int8)    # per slot (provenance stage)
        self._trust = np.zeros((2 * t, _pv.N_TABLE_COLS))
        self._new_threat = np.zeros(t, dtype=np.int8)
        self._g = np.zeros((rows, 3))
        self._h = np.zeros(rows)
        self._row_slot = np.zeros(rows, dtype=np.int64)
        self._row_dir = np.zeros((rows, 3))
        self._row_key = np.zeros(rows, dtype=np.int64)
        self._work3 = np.zeros(3)
        self._bout = np.zeros(_layout.N_OUT)
        self._bcount = np.zeros(_layout.N_BCOUNTERS, dtype=np.int64)
        self._box = np.zeros((2, 3))        # the command's per-axis bounds (volume)
        # projection stage
        self._x0 = np.zeros(3)
        self._x = np.zeros(3)
        self._lam = np.zeros(rows)
        self._lam_store = np.zeros(rows)
        self._gnorm2 = np.zeros(rows)
        self._stats = np.zeros(3)
        self._count = np.zeros(len(_COUNTER_NAMES), dtype=np.int64)
        # inputs copied once per call (sanitised)
        self._ego_pos = np.zeros(3)
        self._ego_vel = np.zeros(3)
        self._a_nom = np.zeros(3)
        self._v_evasive = np.zeros(3)
        self._no_boresight = np.zeros(3)    # no boresight: the side of the miss
        self.command = AvoidanceCommand()
        self.last_status = -1
        self.reset()

    @classmethod
    def from_config(cls, cfg: Config) -> Avoider:
        """The avoider sized for ``cfg.tracker.max_tracks``, t_end from ``cfg.bounds``."""
        return cls(cfg.avoidance, cfg.tracker.max_tracks, t_end_s=cfg.bounds.t_end_s)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every manoeuvre, differentiator and counter."""
        self._obs.fill(0.0)
        self._smd_id.fill(-1)
        self._state.fill(0.0)
        self._mem.fill(0.0)
        self._fired_prev.fill(0)
        _pv.reset_table(self._trust)
        self._lam_store.fill(0.0)
        self._tcount.fill(0)
        self._bcount.fill(0)
        self._count.fill(0)
        cmd = self.command
        cmd.accel_ned_mps2.fill(0.0)
        cmd.active = cmd.triggered = cmd.fallback = False
        cmd.d_t_m = cmd.d_crit_m = cmd.residual = cmd.widening_m = 0.0
        cmd.obstacle_id = -1
        cmd.volume_limited = False
        cmd.escape_ned.fill(0.0)
        cmd.threats = cmd.predicted_threats = 0

    @property
    def counters(self) -> dict[str, int]:
        """Event counts since the last reset (names in the module's counter tuples)."""
        out = {n: int(v) for n, v in zip(_COUNTER_NAMES, self._count, strict=True)}
        out.update({n: int(v) for n, v in zip(_TRIGGER_COUNTER_NAMES, self._tcount,
                                              strict=True)})
        out.update({n: int(v) for n, v in zip(_BARRIER_COUNTER_NAMES, self._bcount,
                                              strict=True)})
        return out

    @property
    def obstacles(self) -> np.ndarray:
        """The last call's per-slot trigger table (read-only view; columns trigger.C_*)."""
        view = self._obs.view()
        view.flags.writeable = False
        return view

    # ------------------------------------------------------------------- step
    def step(self, t_s: float, ego_pos_ned: np.ndarray, ego_vel_ned: np.ndarray,
             a_nominal_ned: np.ndarray, tracks: TracksLike,
             stage_times: StageTimes | None = None, *,
             may_start: bool = True, ego_trusted: bool = True,
             boresight_ned: np.ndarray | None = None) -> AvoidanceCommand:
        """One decision at time ``t_s`` [s]; fills ``stage_times`` (trigger, acbf, projection).

        ``may_start`` False: no new threat and no new manoeuvre from this call (the
        frame waited too long in the receive buffer:
        :class:`~doa_daemon.frame_wait.FrameWait`); a manoeuvre in force goes on.
        ``ego_trusted`` False: the frame's static world disagreed with the ego state;
        the same, and a track updated on such a frame makes no new threat until
        ``trusted_updates`` updates on trusted frames (:mod:`.provenance`).
        ``boresight_ned`` (3,) float64: the radar's boresight in NED, which a manoeuvre's
        side hedges on when the first threat's miss does not decide it
        (``side_hedge_gap``); None (or non-finite, or horizontal length 0): not known,
        the side of the miss.
        """
        cfg = self.cfg
        cmd = self.command
        count = self._count
        count[0] += 1
        a_max = cfg.a_max_mps2
        # ---- stage boundary: sanitise the ego state and the nominal command
        a_nom = self._a_nom
        flags = _sanitise(ego_pos_ned, ego_vel_ned, a_nominal_ned, a_max, self._ego_pos,
                          self._ego_vel, a_nom)
        if flags & 2:
            count[2] += 1
        if flags & 4:
            count[3] += 1
        if flags & 1:
            count[1] += 1
            if not cmd.active:
                cmd.accel_ned_mps2[:] = a_nom
            cmd.triggered = False
            return cmd                  # an active manoeuvre keeps its last command
        n = tracks.status.shape[0]
        if n == self.capacity:
            obs = self._obs
        elif n < self.capacity:
            obs = self._obs[:n]
        else:
            raise ValueError(f"tracks hold {n} slots, the avoider was sized for "
                             f"{self.capacity}")
        t0 = time.perf_counter_ns()
        _t.trigger_kernel(t_s, self._ego_pos, self._ego_vel, a_nom, tracks.status,
                          tracks.track_id, tracks.pos, tracks.vel, tracks.acc, tracks.cov,
                          self._smd_z, self._smd_id, self._smd_t, self._p, obs,
                          self._miss_cov, self._tcount)
        t1 = time.perf_counter_ns()
        miss_cov, fired_prev, new_threat = self._miss_cov, self._fired_prev, self._new_threat
        slot_may_start = self._may_start
        if n < self.capacity:
            miss_cov, fired_prev, new_threat = miss_cov[:n], fired_prev[:n], new_threat[:n]
            slot_may_start = slot_may_start[:n]
        _pv.trusted_slots(t_s, tracks.status, tracks.track_id, tracks.hits, ego_trusted,
                          may_start and ego_trusted, cfg.trusted_updates, self._trust,
                          slot_may_start)
        m = _b.barrier_kernel(t_s, self._ego_pos, self._ego_vel, a_nom, obs, miss_cov,
                              tracks.pos, tracks.vel, tracks.cov, fired_prev, self._q,
                              self._p, self._state, self._mem, self._mem_cov,
                              self._mem_obs, self._mem_mc, self._g, self._h,
                              self._row_slot, self._row_dir, self._row_key,
                              new_threat, self._work3, self._work66, self._v_evasive,
                              self._bout, self._bcount, self._box, slot_may_start,
                              self._no_boresight if boresight_ned is None else boresight_ned)
        t2 = time.perf_counter_ns()
        if self._bout[_layout.O_TRIGGERED] > 0.5:
            self._lam_store.fill(0.0)          # a new threat: a cold start
        status = project_command(a_nom, self._g, self._h, m, self._dim, self._row_slot,
                                 self._row_dir, self._row_key, self._lam_store,
                                 cfg.projection_iterations,
                                 cfg.projection_relaxation, cfg.projection_tolerance,
                                 self._box, self._x0, self._x, self._lam, self._gnorm2,
                                 self._stats, cmd.accel_ned_mps2)
        t3 = time.perf_counter_ns()
        if stage_times is not None:
            stage_times.set("trigger", t1 - t0)
            stage_times.set("acbf", t2 - t1)
            stage_times.set("projection", t3 - t2)
        bout = self._bout
        self.last_status = status
        if status >= 0:
            count[4] += 1
            if status == STATUS_CONVERGED:
                count[5] += 1
            elif status == STATUS_FEASIBLE:
                count[6] += 1
        cmd.fallback = status == STATUS_INFEASIBLE
        if cmd.fallback:
            count[7] += 1
        cmd.residual = float(self._stats[1])
        cmd.active = bool(bout[_layout.O_ACTIVE] > 0.5)
        cmd.triggered = bool(bout[_layout.O_TRIGGERED] > 0.5)
        if cmd.triggered:
            # d_crit = v_rel (t_end + t_evade) at this trigger, t_end the larger of the
            # assumed one and the measured t_det + t_avoid of this frame (eq. 2)
            t_end = self._t_end_s
            if stage_times is not None:
                measured = (stage_times.t_det_ns + (t3 - t0)) * 1e-9
                t_end = max(t_end, measured)
            cmd.d_t_m = float(bout[_layout.O_D_T])
            cmd.d_crit_m = d_crit_m(float(bout[_layout.O_VREL_T]), t_end,
                                    t_evade_s(cfg.r_sum_m, a_max))
        cmd.obstacle_id = int(bout[_layout.O_THREAT_ID]) if cmd.active else -1
        cmd.widening_m = float(bout[_layout.O_WIDEN]) if cmd.active else 0.0
        cmd.escape_ned[:] = bout[_layout.O_ESCAPE:_layout.O_ESCAPE + 3]
        cmd.nominal_ned_mps2[:] = a_nom           # the barrier's: the brake while it brakes
        cmd.threats = int(bout[_layout.O_THREATS])
        cmd.predicted_threats = int(bout[_layout.O_PREDICTED])
        cmd.volume_limited = bool(bout[_layout.O_VOLUME] > 0.5)
        return cmd

    # --------------------------------------------------------------- warm-up
    def warm_up(self) -> None:
        """Compile (or load) every kernel on a head-on throw, then reset."""
        tracks = TrackArrays(self.capacity)
        tracks.status[0] = 2
        tracks.track_id[0] = 1
        tracks.vel[0] = (-8.0, 0.0, 0.0)
        for k in range(6):
            tracks.cov[0, k, k] = 0.01
        pos = np.zeros(3)
        vel = np.zeros(3)
        for k in range(40):
            tracks.pos[0] = (5.0 - 8.0 * 0.01 * k, 0.0, 0.0)
            self.step(0.01 * k, pos, vel, np.zeros(3), tracks, StageTimes())
        self.reset()


class TrackArrays:
    """A minimal holder of the Tracks arrays the avoider reads (warm-up, tests, bench).

    Capacity ``n`` slots, all free; fill ``status``, ``track_id``, ``pos``, ``vel``,
    ``acc``, ``cov`` and ``hits`` per the Tracks contract.
    """

    def __init__(self, n: int) -> None:
        self.status = np.zeros(n, dtype=np.int8)
        self.track_id = np.zeros(n, dtype=np.int64)
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))
        self.cov = np.zeros((n, 6, 6))
        self.hits = np.zeros(n, dtype=np.int32)


@numba.njit(cache=True)
def _sanitise(ego_pos_in: np.ndarray, ego_vel_in: np.ndarray, a_nom_in: np.ndarray,
              a_max: float, ego_pos: np.ndarray, ego_vel: np.ndarray,
              a_nom: np.ndarray) -> int:
    """Copy the inputs; returns bit flags 1: ego non-finite, 2: nominal non-finite
    (replaced by zero), 4: nominal clipped to the box."""
    flags = 0
    for i in range(3):
        ego_pos[i] = ego_pos_in[i]
        ego_vel[i] = ego_vel_in[i]
        if not (math.isfinite(ego_pos[i]) and math.isfinite(ego_vel[i])):
            flags |= 1
    finite = True
    for i in range(3):
        if not math.isfinite(a_nom_in[i]):
            finite = False
    for i in range(3):
        v = a_nom_in[i] if finite else 0.0
        if v > a_max:
            v = a_max
            flags |= 4
        elif v < -a_max:
            v = -a_max
            flags |= 4
        a_nom[i] = v
    if not finite:
        flags |= 2
    return flags
