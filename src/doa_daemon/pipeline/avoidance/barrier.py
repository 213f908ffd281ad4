"""Acceleration control barrier (ACBF) with a committed manoeuvre: threats, side, rows.

Given the trigger's per-obstacle table (:mod:`.trigger`), this stage runs the
manoeuvre: which obstacles are threats, which way the vehicle escapes, how long
it keeps escaping, and one linear constraint on the commanded acceleration a per
obstacle. The projection (:mod:`.projection`) then finds the closest admissible
a to the nominal one.

Barrier on the closest approach. A second-order distance barrier
h = |r|^2 - R^2 cannot steer a lateral-only evasion of a head-on obstacle: its
half-space normal r is along the line of sight, which the lateral plane is
perpendicular to. So the barrier is placed on the miss vector m (the zero-effort
miss, :mod:`.trigger`) along a unit normal n in the plane the UAV may accelerate
in. A constant correction Delta a = a - a_nom, starting after the actuation
delay and lag t_act and held until the closest approach t_ca, grows the miss by
1/2 T^2 Delta a with T = t_ca - t_act (Zarchan, "Tactical and Strategic Missile
Guidance", ch. 2). Requiring the clearance along n to reach the effective
clearance R_eff within T / k_t (the trigger's timing margin k_t: the barrier
keeps the same reserve for a slower vehicle) gives the achieved acceleration the
vehicle needs, a_req = 2 k_t^2 (R_eff - n . m) / T^2. A real vehicle achieves
only a_lat of a full-authority command (PX4: about 5.3 m/s^2 of 15), so the
command asks for a_req through that ratio:

    n . a >= n . a_nom + min(cap, a_req a_max / a_lat),   cap = full authority along n

(a_lat = a_max for an ideal vehicle: the half-space n . Delta a >= a_req of the
discrete-time CBF condition h(t_ca) >= 0 of the constant-acceleration
prediction; Agrawal and Sreenath, RSS 2017, with gamma = 1 evaluated at the
closest approach). The cap is ``barrier_authority`` times full authority along
n, min(a_max, s_box) with s_box the largest step from a_nom along n inside the
box. A single barrier is therefore always feasible. For T <= 0 the demand is the
cap. Once the clearance is met the vehicle may brake, but not come back: until
the threat has passed, the row is at least n . a >= -k_ret (n . v_evasive), a
first-order barrier on the velocity along n (h = n . v_evasive >= 0), so the speed
away from the ball's path may fall to zero and never reverse (no return towards
the ball's path before it has gone by; an acceleration-only setpoint has no
velocity feedback of its own). v_evasive is the velocity the manoeuvre has added,
the vehicle's velocity minus its velocity when the manoeuvre began.

Effective clearance (latency in T above, actuator limit in the cap, obstacle
acceleration in the envelope term):

    R_eff = R_sum + d_cl + max(kappa_C sigma_n, c_alpha sigma_n + theta / sqrt(alpha))
            + 1/2 abar t_ca^2,

where sigma_n^2 = n^T S(t_ca) n. kappa_C = sqrt((1 - eps_i) / eps_i) is
Cantelli's tightening for the per-obstacle risk eps_i = alpha_total / N_c, with
N_c the number of constrained obstacles (Boole's inequality keeps the joint
risk at or below alpha_total). This makes n . m >= R_eff hold with
probability >= 1 - eps_i for *any* distribution with the tracker's mean and
covariance (Calafiore and El Ghaoui, JOTA 130(1), 2006, thm. 3.1). The DR-CVaR
term is the trigger's widening; the larger of the two is used, so both
guarantees hold.

Threats and commitment. An obstacle whose trigger fires becomes a *threat*, kept
in a small memory (``max_threats`` rows) with its last state (position,
velocity, covariance, acceleration envelope), its latched normal and its
predicted time of closest approach. The memory, not the track, carries the
manoeuvre (losing the ball at close range, or while the vehicle tilts away, is
the normal case):

* each call the threat is refreshed from its track (same slot and id);
* a lost track is looked for again: a confirmed, closing track within
  ``reidentify_gate_m`` plus three standard deviations of the threat's predicted
  position (at most three times the gate), moving alike (velocities within the
  larger of 2 m/s and half the threat's speed), before the threat has passed,
  takes its place (a new track id is the same ball, not a new trigger);
* otherwise the threat is predicted at constant velocity from its last state,
  S(t) growing as in :mod:`.trigger`, and constrained on that prediction;
* a threat is dropped ``pass_margin_s`` after it has passed the vehicle (it has
  crossed the plane through the vehicle normal to its own velocity, whatever the
  vehicle does meanwhile), or when it has gone ``max_prediction_s`` without a track;
* the memory lives only as long as the manoeuvre: when it ends (no rows left after
  t_min, or t_max) every threat goes with it, so nothing carries over to the next
  one. A firing track is a known threat only when both its slot and its id match.

A track that fires within the gate of a threat that another track already
backs is the same ball (a duplicate track) and does not become a second threat.
A frame whose static world disagrees with the ego state (``pipeline.detection.ego_motion``:
distrusted) makes no new threat: the static world never starts a manoeuvre.

Which side. At the start of a manoeuvre the escape direction e is chosen once:
of the two horizontal perpendiculars of the firing threat's approach, the one
with the larger worst clearance over every risky obstacle (each obstacle's miss
measured along its own perpendicular on that side). When the two differ by less
than 2 k_s sigma (``side_known_sigma`` k_s, sigma the std of the firing threat's
miss along its perpendicular; with the letter's radar, nearly every first look) the
miss does not know the side, and the choice hedges against a ball not yet seen
(:func:`~.escape.choose_escape`). A ball thrown from within the radar's field of
view travels away from its boresight b, so the side taken is the one whose latched
normal (the retreat included) lies the more across b, |n . b| smaller by more than
``side_hedge_gap``. Across b, the escape leaves the path of any ball from the field
of view at |sin| of their angle per metre, at least cos of the half field of view;
turned back along b, it runs down the path of a second ball from the other half (two
balls from +-30 deg: the retreat from the first turns the escape on one side to
within a few degrees of the second's path, and the second catches the vehicle up
from behind). The radar's horizontal boresight comes with each frame (detection's
pose); without one the miss keeps the side. Every
obstacle row then takes the sign that agrees with e, so several obstacles give
one consistent escape and a noisy estimate that flips sides never reverses a
manoeuvre in progress. A threat's normal is latched when it becomes a threat:
the horizontal perpendicular of its line of sight (for a collision course the
relative velocity lies along the line of sight, which the radar measures from
the first frame, while a young track's cross-range velocity is still a prior of
~5 m/s std and would turn the normal by tens of degrees, towards the ball as
often as not), turned back away from the obstacle by the retreat angle phi
(``max_retreat_deg`` at most) that maximises the miss 1/2 a_lat cos(phi) T(phi)^2,
T(phi) the time the obstacle needs to arrive while the vehicle also retreats at
a_lat sin(phi) (:func:`retreat_angle_rad`; about 20-30 deg for a 6.5 m/s ball
first seen at 4-5 m by a PX4-like vehicle, where the best full step of the
closed-loop oracle lies too). In full 3-D mode the normal follows the miss
direction instead, latched to its side. (Revisiting the side on newer estimates was tried: a
reversal lets the old commands still in the actuation pipe act first, the new
side then looks worse and a reversal back follows, an oscillation through the
vehicle's own delay; in the reference-EKF campaign it turned 0 of 500 unsafe
throws into 11.) One exception: a threat whose miss lies beyond R_sum on the
far side of its normal, by more than kappa_C standard deviations of the miss
along it (the confidence each row holds its clearance to), gets no row for as
long as that holds, and stays a threat. That is a 2 m pass-by first seen on the
wrong side: its row would have the vehicle race the ball across its own path to
clear it. Without the row the nominal hold takes the vehicle back, away from
where the ball will pass (turning the row round instead made two threats'
rows contradict each other). A ball aimed at the vehicle never meets the
condition (its miss is within R_sum); a young track whose cross-range velocity
the letter's radar has turned by metres per second meets it only once its
covariance says so (at one standard deviation, as first written, such a track
dropped its row, the manoeuvre ended and the ball's next fire chose a side
afresh, across the ball's path). In lateral-only mode (the letter's space constraint) the correction is
horizontal, n is the horizontal perpendicular of the approach and the vertical
keeps the nominal altitude hold. In full 3-D mode n is the miss direction,
latched to its side.

Other obstacles (not threats) are constrained while their DR-CVaR loss is
positive and 0 < t_ca <= H. A manoeuvre lasts at least t_min; when no threat is
left and no obstacle is constrained (a threat without a row, passing behind,
still holds it and its side) it settles, and it ends at t_max at the latest.

Just enough (``brake_when_clear``, on by default). The brake below is the manoeuvre's
nominal from its start, and a threat's row asks n . a >= a_req itself rather than a_req
on top of the nominal (``rows.row_for``), so the vehicle brakes as far as the clearance of
its threats allows and its escape ends once the predicted miss is reached. Off, it
coasts at the escape's speed until the threats have passed (the letter's formulation:
the rows correct the path's nominal). Braking once clear used to stop the vehicle on a
second ball's path, down which the retreat had turned the escape; the side hedge above
keeps the escape across the boresight instead (README, "A dodge a room can hold").

Settling. An acceleration setpoint carries no velocity feedback: a manoeuvre that
simply ended would leave the vehicle coasting at the speed of its escape until
PX4's position control caught it, then flying back to the hold point as fast as
its position gain asks. So once no threat is left the manoeuvre's nominal is a
brake on the velocity it added, a_nom,h = -k_b v_e,h with |a_nom,h| <= a_max
(``brake_gain_per_s``; the vertical keeps the altitude hold), and the manoeuvre
ends only when |v_e,h| <= ``rest_speed_mps``; the daemon then holds where the
vehicle came to rest and returns to its path at the cruise speed
(:meth:`doa_daemon.px4.nominal.NominalController.resume`). A settling manoeuvre is
idle to the trigger: a new fire starts a new manoeuvre, with a side chosen on its
own approach.

Flight volume. With ``avoidance.volume_min_ned_m`` / ``volume_max_ned_m`` set, an
axis-aligned box in local NED that the manoeuvre never leaves (the vehicle's centre
r_ego inside each face). Each face, at distance D with the vehicle moving towards it
at v, is a braking barrier h = D - v t_act - v^2 / (2 a_lat) >= 0 (what is left once
the vehicle has stopped: its actuation delay and lag, then its achievable
deceleration), and dh/dt >= -gamma h (``volume_gain_per_s``) bounds the acceleration
towards the face, a_w <= (gamma h - v) / (t_act + v / a_lat) (Ames et al., IEEE TAC
62(8), 2017, for a velocity-dependent barrier). The faces are axis-aligned, so the
bounds tighten the actuator box per axis, box[0] <= a <= box[1]: in the projection's
rows, its final clip and its fallback (full authority along the obstacle normal,
inside that box), so no command, feasible or not, leaves it: a threat that cannot be
escaped inside the volume gets the best escape that stays in (``volume_limited``, and
``frames_bounded_by_volume`` in the log). The side: when the chosen one has less room
to the volume's faces than R_sum + d_cl and the other more, the manoeuvre takes the
other (``sides_taken_for_room``); along the approach the retreat still applies.

Rows are written in the coordinates u of the admissible subspace: (Delta a_N,
Delta a_E) in lateral mode, Delta a in full 3-D mode. So the QP of the
projection is min 1/2 |u|^2 subject to g . u >= h, with the obstacle rows, the
actuator box |a_j| <= a_max (two rows per free axis), and the speed barrier
v . a <= k_v (v_max^2 - |v|^2) / 2 (a first-order CBF on h_v = v_max^2 - |v|^2;
Ames et al., IEEE TAC 62(8), 2017). The speed barrier yields to the obstacle
barriers: when they conflict the projection fails, and the fallback is full
authority along the obstacle normal.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.pipeline.avoidance.escape import (
    choose_escape,
    line_of_sight_normal,
    obstacle_normal,
    room_ahead_m,
)
from doa_daemon.pipeline.avoidance.layout import (
    BK_DUPLICATES,
    BK_ENDED,
    BK_HELD,
    BK_HOLD_MAX,
    BK_MANOEUVRES,
    BK_PASSING_BEHIND,
    BK_PREDICTED,
    BK_REIDENTIFIED,
    BK_SIDE_HEDGED,
    BK_TRIGGERS,
    BK_VOLUME_BOUND,
    BK_VOLUME_SIDE,
    M_ID,
    M_N,
    M_SLOT,
    M_T_PASS,
    M_T_SEEN,
    M_USED,
    M_VEL,
    N_OUT,
    O_ACTIVE,
    O_D_T,
    O_ESCAPE,
    O_OBSTACLE_ROWS,
    O_PREDICTED,
    O_ROWS,
    O_THREATS,
    O_THREAT_ID,
    O_TRIGGERED,
    O_VOLUME,
    O_VREL_T,
    O_WIDEN,
    Q_ALPHA_TOTAL,
    Q_A_MAX,
    Q_BRAKE_GAIN,
    Q_BRAKE_WHEN_CLEAR,
    Q_D_CL,
    Q_H,
    Q_HOLD_MAX,
    Q_HOLD_MIN,
    Q_LATERAL,
    Q_MAX_COAST,
    Q_PASS_MARGIN,
    Q_REID_GATE,
    Q_REST_SPEED,
    Q_R_SUM,
    Q_SPEED_GAIN,
    Q_V_MAX,
    ROW_BOX,
    ROW_SPEED,
    S_ACTIVE,
    S_D_T,
    S_ESCAPE,
    S_THREAT_ID,
    S_T_START,
    S_VREL_T,
    S_V_START,
    TINY,
)
from doa_daemon.pipeline.avoidance.rows import brake, passes_behind, row_for, volume_box
from doa_daemon.pipeline.avoidance.threats import (
    near_threat,
    predict_threat,
    store_threat,
    update_pass_time,
)
from doa_daemon.pipeline.avoidance.trigger import (
    C_FIRE,
    C_ID,
    C_LOSS,
    C_RANGE,
    C_RANGE_RATE,
    C_TCA,
    C_VALID,
    C_VREL,
)

__all__ = ["barrier_kernel"]


@numba.njit(cache=True)
def _end_manoeuvre(state: np.ndarray, mem: np.ndarray) -> None:
    """The manoeuvre is over: no threat outlives it.

    The threat memory exists only while a manoeuvre is in force (module docstring,
    "Threats and commitment"). A threat left behind would be matched, by its track
    slot, to whatever track takes that slot next, and a ball there would never become
    a threat: after a clutter episode against real PX4 a stale threat in slot 0 kept
    six balls in a row from triggering for 42 s.
    """
    state[S_ACTIVE] = 0.0
    for k in range(mem.shape[0]):
        mem[k, M_USED] = 0.0


@numba.njit(cache=True)
def barrier_kernel(t_s: float, ego_pos: np.ndarray, ego_vel: np.ndarray, a_nom: np.ndarray,
                   obs: np.ndarray, miss_cov: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                   cov: np.ndarray, fired_prev: np.ndarray, q: np.ndarray, tp: np.ndarray,
                   state: np.ndarray, mem: np.ndarray, mem_cov: np.ndarray,
                   mem_obs: np.ndarray, mem_mc: np.ndarray, g: np.ndarray, h: np.ndarray,
                   row_slot: np.ndarray, row_dir: np.ndarray, row_key: np.ndarray,
                   new_threat: np.ndarray, work3: np.ndarray, work66: np.ndarray,
                   v_evasive: np.ndarray, out: np.ndarray, counters: np.ndarray,
                   box: np.ndarray, may_start: np.ndarray, boresight: np.ndarray) -> int:
    """Threats, side, hold and the projection's rows (module docstring); returns the rows.

    ``obs``/``miss_cov``: the trigger's table for the T track slots; ``pos``, ``vel``,
    ``cov``: the tracks (to remember threats); ``tp``: the trigger's parameters (to
    predict a threat without a track). ``a_nom`` must be finite and inside the box.
    g (M, 3), h (M,), row_slot (M,), row_dir (M, 3): the rows, in the subspace
    coordinates (first d columns of g), with the a-space direction of each
    obstacle row in row_dir. row_key (M,): a stable identity per row for warm
    starts (obstacle slot i: i; box face j, side s: T + 2 j + s; speed barrier:
    T + 6; threat k: T + 7 + k). new_threat (T,) int8, work3 (3,), work66 (6, 6):
    scratch. v_evasive (3,): out, the velocity the manoeuvre has added (its own
    array: a threat predicted without a track uses all of work66). ``may_start``
    (T,) int8, 0: slot i's track makes no new threat and starts no manoeuvre in this
    frame (the frame's static world disagreed with the ego state, or the track's
    evidence came from such frames: :mod:`.provenance`); its fire then counts as a
    rising edge in the next frame that may. box (2, 3): out, the command's per-axis bounds (the actuator box
    |a_j| <= a_max, tightened by the flight volume's faces while a manoeuvre is in force).
    boresight (3,): the radar's boresight in NED (zero: not known), which a side the
    first threat's miss does not decide hedges on (module docstring, "Which side").
    """
    n_slots = obs.shape[0]
    n_mem = mem.shape[0]
    lateral = q[Q_LATERAL] > 0.5
    d = 2 if lateral else 3
    active = state[S_ACTIVE] > 0.5
    a_nom_norm = math.sqrt(a_nom[0] ** 2 + a_nom[1] ** 2 + a_nom[2] ** 2)
    escape = state[S_ESCAPE:S_ESCAPE + 3]
    for j in range(3):
        v_evasive[j] = ego_vel[j] - state[S_V_START + j] if active else 0.0
    for k in range(N_OUT):
        out[k] = 0.0
    volume_box(ego_pos, ego_vel, q, 0, box)       # the actuator box (idle)
    # ---- 1. the threats of a manoeuvre in progress: refresh, re-identify, predict
    if active:
        for k in range(n_mem):
            if mem[k, M_USED] < 0.5:
                continue
            s = int(mem[k, M_SLOT])
            backed = (s >= 0 and obs[s, C_VALID] > 0.5 and obs[s, C_ID] == mem[k, M_ID])
            if not backed:
                mem[k, M_SLOT] = -1.0
                best, best_d = -1, math.inf
                for i in range(n_slots):
                    if obs[i, C_VALID] < 0.5 or obs[i, C_RANGE_RATE] >= 0.0:
                        continue
                    taken = False
                    for k2 in range(n_mem):
                        if mem[k2, M_USED] > 0.5 and int(mem[k2, M_SLOT]) == i:
                            taken = True
                    if taken:
                        continue
                    dist = near_threat(mem, mem_cov, k, t_s, pos, vel, i, q[Q_REID_GATE])
                    if dist < best_d:
                        best, best_d = i, dist
                if best >= 0:
                    s = best
                    backed = True
                    counters[BK_REIDENTIFIED] += 1
            if backed:
                store_threat(mem, mem_cov, mem_obs, mem_mc, k, s, t_s, obs, miss_cov,
                              pos, vel, cov)
            else:
                predict_threat(mem, mem_cov, k, t_s, ego_pos, ego_vel, a_nom_norm, tp,
                                mem_obs[k], mem_mc[k], work66)
                update_pass_time(mem, k, t_s, mem_obs[k], mem[k, M_VEL:M_VEL + 3])
            if (t_s > mem[k, M_T_PASS] + q[Q_PASS_MARGIN]
                    or t_s - mem[k, M_T_SEEN] > q[Q_MAX_COAST]):
                mem[k, M_USED] = 0.0
    # ---- 2. new threats: a rising edge of the fire flag, or any fire while idle;
    # the one with the largest loss decides the side of a new manoeuvre. A manoeuvre
    # that is only settling (no threat left) is idle in this: a new fire starts a new
    # manoeuvre, with its own side
    settling = active
    for k in range(n_mem):
        if mem[k, M_USED] > 0.5:
            settling = False
    if settling:
        active = False
    first = -1
    first_loss = -math.inf
    n_new = 0
    for i in range(n_slots):
        fired = obs[i, C_VALID] > 0.5 and obs[i, C_FIRE] > 0.5
        rising = fired and (fired_prev[i] == 0 or not active)
        fired_prev[i] = 1 if fired and may_start[i] > 0 else 0
        new_threat[i] = 0
        if not rising:
            continue
        if may_start[i] == 0:
            counters[BK_HELD] += 1                 # not from frames the ego check distrusts
            continue
        known = False
        for k in range(n_mem):
            if mem[k, M_USED] < 0.5:
                continue
            if int(mem[k, M_SLOT]) == i and mem[k, M_ID] == obs[i, C_ID]:
                known = True                       # the track that backs a threat
            elif near_threat(mem, mem_cov, k, t_s, pos, vel, i, q[Q_REID_GATE]) < math.inf:
                known = True                       # a duplicate track of a threat
                counters[BK_DUPLICATES] += 1
        if known:
            continue
        new_threat[i] = 1
        n_new += 1
        if obs[i, C_LOSS] > first_loss:
            first_loss = obs[i, C_LOSS]
            first = i
    if first >= 0:
        counters[BK_TRIGGERS] += 1
        if not active:
            counters[BK_MANOEUVRES] += 1
            for j in range(3):
                work3[j] = 0.0
            if choose_escape(obs, first, d, mem, mem_obs, miss_cov, q, boresight,
                             work66[0], work3, escape):
                counters[BK_SIDE_HEDGED] += 1
            # no room on that side inside the volume for the clearance: the other side,
            # if it has more
            need = q[Q_R_SUM] + q[Q_D_CL]
            here = room_ahead_m(ego_pos, escape[0], escape[1], q)
            if here < need and room_ahead_m(ego_pos, -escape[0], -escape[1], q) > here:
                for j in range(3):
                    escape[j] = -escape[j]
                counters[BK_VOLUME_SIDE] += 1
            for j in range(3):
                state[S_V_START + j] = ego_vel[j]
                v_evasive[j] = 0.0
            state[S_ACTIVE] = 1.0
            state[S_THREAT_ID] = obs[first, C_ID]
            active = True
        state[S_T_START] = t_s                     # a new threat (re)starts the hold
        for i in range(n_slots):
            if new_threat[i] == 0:
                continue
            k_free = -1
            for k in range(n_mem):
                if mem[k, M_USED] < 0.5:
                    k_free = k
                    break
            if k_free < 0:                         # full: replace the one passing first
                k_free = 0
                for k in range(1, n_mem):
                    if mem[k, M_T_PASS] < mem[k_free, M_T_PASS]:
                        k_free = k
            mem[k_free, M_USED] = 1.0
            mem[k_free, M_T_PASS] = 0.0
            store_threat(mem, mem_cov, mem_obs, mem_mc, k_free, i, t_s, obs, miss_cov,
                          pos, vel, cov)
            if lateral:
                line_of_sight_normal(obs[i], escape, q, work66[1])
            else:
                for j in range(3):
                    work3[j] = 0.0
                obstacle_normal(obs[i], d, v_evasive, escape, work3, work66[1])
            for j in range(3):
                mem[k_free, M_N + j] = work66[1, j]
        state[S_D_T] = obs[first, C_RANGE]
        state[S_VREL_T] = obs[first, C_VREL]
        out[O_TRIGGERED] = 1.0
    if settling and not active:
        active = True                              # no new fire: the settling goes on
    if active and t_s - state[S_T_START] >= q[Q_HOLD_MAX]:
        counters[BK_HOLD_MAX] += 1
        active = False
        _end_manoeuvre(state, mem)
    out[O_D_T] = state[S_D_T]
    out[O_VREL_T] = state[S_VREL_T]
    out[O_THREAT_ID] = -1.0
    if not active:
        return 0
    # ---- 3. the settling: once no threat is left (each has passed, or gone unseen for
    # too long) and nothing else is constrained, the manoeuvre's nominal is a brake on the
    # velocity it added, until the vehicle is at rest where it is (then the daemon holds
    # there and returns at the cruise speed: not back across the room at once); the
    # vertical keeps the altitude hold. N_c, the constrained obstacles (the threats and
    # the other risky ones), also splits the risk of the rows below
    n_c = 0
    for k in range(n_mem):
        if mem[k, M_USED] > 0.5:
            n_c += 1
    for i in range(n_slots):
        if _other_constrained(obs, i, q[Q_H], mem, n_mem):
            n_c += 1
    hold_x, hold_y = a_nom[0], a_nom[1]
    if n_c == 0 or q[Q_BRAKE_WHEN_CLEAR] > 0.5:
        brake(v_evasive, q[Q_BRAKE_GAIN], q[Q_A_MAX], a_nom)
    # ---- 4. obstacle rows: the threats, then the other risky obstacles
    eps = q[Q_ALPHA_TOTAL] / (n_c if n_c > 0 else 1)
    kappa_c = math.sqrt((1.0 - eps) / eps)
    m = 0
    for k in range(n_mem):
        if mem[k, M_USED] < 0.5:
            continue
        out[O_THREATS] += 1.0
        if mem[k, M_SLOT] < 0.0:
            out[O_PREDICTED] += 1.0
        row = mem_obs[k]
        passed = not (row[C_TCA] > 0.0) or t_s >= mem[k, M_T_PASS]
        latched = mem[k, M_N:M_N + 3]
        if lateral:
            for j in range(3):
                work3[j] = latched[j]      # the threat's line-of-sight normal, kept
        else:
            obstacle_normal(row, d, v_evasive, escape, latched, work3)
            for j in range(3):
                latched[j] = work3[j]
        if passes_behind(row, mem_mc[k], work3, q[Q_R_SUM], kappa_c):
            # it passes beyond R_sum on the far side of our escape: chasing it across
            # its path is the one thing not to do; no row this frame
            counters[BK_PASSING_BEHIND] += 1
            continue
        widen = row_for(row, mem_mc[k], work3, d, a_nom, v_evasive, kappa_c, q, passed, g,
                         h, row_dir, m)
        row_slot[m] = n_slots + k
        row_key[m] = n_slots + 7 + k
        if out[O_THREAT_ID] < 0.0:
            out[O_THREAT_ID] = mem[k, M_ID]
            out[O_WIDEN] = widen
        m += 1
    if out[O_PREDICTED] > 0.0:
        counters[BK_PREDICTED] += 1
    zero = work66[2, :3]
    for j in range(3):
        zero[j] = 0.0
    for i in range(n_slots):
        if not _other_constrained(obs, i, q[Q_H], mem, n_mem):
            continue
        obstacle_normal(obs[i], d, v_evasive, escape, zero, work3)
        widen = row_for(obs[i], miss_cov[i], work3, d, a_nom, v_evasive, kappa_c, q, False,
                         g, h, row_dir, m)
        row_slot[m] = i
        row_key[m] = i
        if out[O_THREAT_ID] < 0.0:
            out[O_THREAT_ID] = obs[i, C_ID]
            out[O_WIDEN] = widen
        m += 1
    out[O_OBSTACLE_ROWS] = m
    at_rest = math.sqrt(v_evasive[0] ** 2 + v_evasive[1] ** 2) <= q[Q_REST_SPEED]
    if (m == 0 and out[O_THREATS] == 0.0 and at_rest
            and t_s - state[S_T_START] >= q[Q_HOLD_MIN]):
        counters[BK_ENDED] += 1
        a_nom[0] = hold_x                  # the nominal path's again
        a_nom[1] = hold_y
        _end_manoeuvre(state, mem)
        return 0
    out[O_ACTIVE] = 1.0
    for j in range(3):
        out[O_ESCAPE + j] = escape[j]
    # ---- 5. actuator box, tightened by the volume's faces, two rows per free axis:
    # box[0, j] <= a_nom_j + u_j <= box[1, j]
    if volume_box(ego_pos, ego_vel, q, d, box):
        counters[BK_VOLUME_BOUND] += 1
        out[O_VOLUME] = 1.0
    for j in range(d):
        for side in range(2):
            sgn = 1.0 if side == 0 else -1.0
            for k in range(3):
                g[m, k] = sgn if k == j else 0.0
                row_dir[m, k] = 0.0
            h[m] = box[0, j] - a_nom[j] if side == 0 else a_nom[j] - box[1, j]
            row_slot[m] = ROW_BOX
            row_key[m] = n_slots + 2 * j + side
            m += 1
    # ---- 6. speed barrier: -v[:d] . u >= v . a_nom - k_v (v_max^2 - |v|^2) / 2
    vv = ego_vel[0] ** 2 + ego_vel[1] ** 2 + ego_vel[2] ** 2
    gg = 0.0
    for j in range(d):
        gg += ego_vel[j] * ego_vel[j]
    if gg > TINY:
        va = ego_vel[0] * a_nom[0] + ego_vel[1] * a_nom[1] + ego_vel[2] * a_nom[2]
        for k in range(3):
            g[m, k] = -ego_vel[k] if k < d else 0.0
            row_dir[m, k] = 0.0
        h[m] = va - 0.5 * q[Q_SPEED_GAIN] * (q[Q_V_MAX] ** 2 - vv)
        row_slot[m] = ROW_SPEED
        row_key[m] = n_slots + 6
        m += 1
    out[O_ROWS] = m
    return m


@numba.njit(cache=True)
def _other_constrained(obs: np.ndarray, i: int, horizon: float, mem: np.ndarray,
                       n_mem: int) -> bool:
    """A risky obstacle that is not a threat: DR-CVaR loss positive, 0 < t_ca <= H."""
    if obs[i, C_VALID] < 0.5 or not (obs[i, C_LOSS] > 0.0):
        return False
    t_ca = obs[i, C_TCA]
    if not (t_ca > 0.0 and t_ca <= horizon):
        return False
    for k in range(n_mem):
        if mem[k, M_USED] > 0.5 and int(mem[k, M_SLOT]) == i:
            return False
    return True
