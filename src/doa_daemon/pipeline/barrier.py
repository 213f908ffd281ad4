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
A frame whose static world disagrees with the ego state (``pipeline.ego_motion``:
distrusted) makes no new threat: the static world never starts a manoeuvre.

Which side. At the start of a manoeuvre the escape direction e is chosen once:
of the two horizontal perpendiculars of the firing threat's approach, the one
with the larger worst clearance over every risky obstacle (each obstacle's miss
measured along its own perpendicular on that side). Every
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
a_lat sin(phi) (:func:`_retreat_angle_rad`; about 20-30 deg for a 6.5 m/s ball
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

from doa_daemon.pipeline.trigger import (
    C_ENV,
    C_FIRE,
    C_ID,
    C_LOSS,
    C_MISS,
    C_RANGE,
    C_RANGE_RATE,
    C_TCA,
    C_VALID,
    C_VEL,
    C_VREL,
    N_COLS,
    evaluate_obstacle,
)

__all__ = [
    "M_COLS",
    "N_OUT",
    "N_STATE",
    "barrier_kernel",
]

# parameter vector
Q_R_SUM = 0
Q_D_CL = 1
Q_A_MAX = 2
Q_V_MAX = 3
Q_ALPHA_TOTAL = 4
Q_C_ALPHA = 5
Q_W_THETA = 6
Q_H = 7
Q_T_ACT = 8
Q_HOLD_MIN = 9
Q_HOLD_MAX = 10
Q_LATERAL = 11
Q_SPEED_GAIN = 12
Q_AUTHORITY = 13
Q_A_LAT = 14         # achievable lateral acceleration a_lat [m/s^2]
Q_MARGIN = 15        # timing margin k_t
Q_PASS_MARGIN = 16   # a threat is kept this long past its closest approach [s]
Q_MAX_COAST = 17     # longest a threat is predicted without a track [s]
Q_REID_GATE = 18     # re-identification gate around a threat's prediction [m]
Q_RETURN_GAIN = 19   # k_ret of the no-return row n . a >= -k_ret (n . v_ego) [1/s]
Q_RETREAT_MAX = 20   # largest retreat angle of a threat's escape [rad]
Q_BRAKE_GAIN = 21    # k_b of the braking nominal a_nom = -k_b v_e once threats passed [1/s]
Q_REST_SPEED = 22    # a manoeuvre ends only once |v_e| is below this [m/s]
Q_VOLUME = 23        # 1: a flight volume bounds the manoeuvre
Q_VOL_MIN = 24       # the volume's lower corner (N, E, D), 3 entries [m]
Q_VOL_MAX = 27       # its upper corner, 3 entries [m]
Q_VOL_GAIN = 30      # gamma of the face barriers [1/s]
Q_R_EGO = 31         # the vehicle's radius: its centre stays this far inside [m]
N_QPARAMS = 32

# manoeuvre state
S_ACTIVE = 0
S_T_START = 1
S_ESCAPE = 2       # escape direction e, 3 entries
S_D_T = 5          # range at the latest trigger [m]
S_VREL_T = 6       # relative speed at the latest trigger [m/s]
S_THREAT_ID = 7    # track id of the manoeuvre's first threat (reporting)
S_V_START = 8      # the vehicle's velocity when the manoeuvre began, 3 entries [m/s]
N_STATE = 11

# threat memory, one row per threat
M_USED = 0
M_ID = 1           # track id backing it (or last backing it)
M_SLOT = 2         # its track slot, -1 while predicted without a track
M_T = 3            # time of the stored state [s]
M_POS = 4          # position, 3 entries [m]
M_VEL = 7          # velocity, 3 entries [m/s]
M_N = 10           # latched normal, 3 entries
M_T_PASS = 13      # predicted time the threat passes the vehicle (absolute) [s]
M_T_SEEN = 14      # last time a track backed it [s]
M_ENV = 15         # acceleration envelope at the last refresh [m/s^2]
M_COLS = 16

# per-call outputs
O_TRIGGERED = 0
O_ACTIVE = 1
O_ROWS = 2
O_OBSTACLE_ROWS = 3
O_THREAT_ID = 4
O_WIDEN = 5
O_D_T = 6
O_VREL_T = 7
O_THREATS = 8      # threats in memory
O_PREDICTED = 9    # of which predicted without a track
O_ESCAPE = 10      # escape direction, 3 entries (zero when idle)
O_VOLUME = 13      # 1: a face of the volume bounds this step's command
N_OUT = 14

# row kinds in row_slot (>= 0: an obstacle's track slot, or T + k for threat k)
ROW_BOX = -1
ROW_SPEED = -2

# counters
BK_TRIGGERS = 0
BK_MANOEUVRES = 1
BK_ENDED = 2
BK_HOLD_MAX = 3
BK_REIDENTIFIED = 4   # a lost threat taken up again by another track
BK_PREDICTED = 5      # calls with a threat predicted without a track
BK_DUPLICATES = 6     # firing tracks recognised as an existing threat
BK_PASSING_BEHIND = 7  # threat rows left out: it passes beyond R_sum behind the escape
BK_HELD = 8           # fires held back: the frame's static world disagreed with the ego
BK_VOLUME_BOUND = 9   # manoeuvre steps whose command a face of the volume bounded
BK_VOLUME_SIDE = 10   # manoeuvres that took the other side: no room on the first
N_BCOUNTERS = 11

_TINY = 1e-12
#: a re-identified track's velocity may differ from the threat's by this at least [m/s]
_REID_DV_MIN_MPS = 2.0
#: below this horizontal approach speed the approach gives no direction [m/s]
_SLOW_OBSTACLE_MPS = 0.5
#: the retreat angles searched: 0 and _RETREAT_STEPS equal steps up to Q_RETREAT_MAX
_RETREAT_STEPS = 9


@numba.njit(cache=True)
def _perpendicular(vx: float, vy: float, out: np.ndarray) -> bool:
    """out = unit horizontal perpendicular z x v = (-v_E, v_N, 0); False when v_h ~ 0."""
    nn = math.sqrt(vx * vx + vy * vy)
    out[2] = 0.0
    if nn > _TINY:
        out[0] = -vy / nn
        out[1] = vx / nn
        return True
    out[0] = 0.0
    out[1] = 1.0
    return False


@numba.njit(cache=True)
def _sign_to_escape(out: np.ndarray, escape: np.ndarray, row: np.ndarray) -> None:
    """Turn the horizontal normal ``out`` to the escape side: the side of e, or of the
    obstacle's miss when ``out`` lies across e."""
    ref0, ref1 = escape[0], escape[1]
    if abs(out[0] * ref0 + out[1] * ref1) < 0.2:
        ref0, ref1 = row[C_MISS], row[C_MISS + 1]
    if out[0] * ref0 + out[1] * ref1 < 0.0:
        out[0] = -out[0]
        out[1] = -out[1]


@numba.njit(cache=True)
def _retreat_angle_rad(range_m: float, closing_mps: float, t_act_s: float,
                       a_lat_mps2: float, phi_max_rad: float) -> float:
    """The escape's angle back from the perpendicular, away from the obstacle, that
    maximises the miss (module docstring, "Which side").

    Escaping at phi back from the perpendicular with the achievable acceleration a
    after the actuation delay t_act, the obstacle (range R, closing at V) needs
    T(phi) to arrive, V T = R' + 1/2 a sin(phi) T^2 with R' = R - V t_act, and the
    miss grows by 1/2 a cos(phi) T(phi)^2: the retreat buys time, the perpendicular
    distance. The best phi of 0 and ``_RETREAT_STEPS`` equal steps up to
    ``phi_max_rad`` is returned (0 when the obstacle is not closing or already
    within the delay).
    """
    r_go = range_m - closing_mps * t_act_s
    if not (closing_mps > 0.0 and r_go > 0.0 and a_lat_mps2 > 0.0 and phi_max_rad > 0.0):
        return 0.0
    best_phi = 0.0
    t0 = r_go / closing_mps
    best = t0 * t0
    for k in range(1, _RETREAT_STEPS + 1):
        phi = phi_max_rad * k / _RETREAT_STEPS
        a_r = a_lat_mps2 * math.sin(phi)
        disc = closing_mps * closing_mps - 2.0 * a_r * r_go
        if disc <= 0.0:
            break                 # the retreat alone outruns it: no gain in going further
        t = (closing_mps - math.sqrt(disc)) / a_r
        gain = math.cos(phi) * t * t
        if gain > best:
            best, best_phi = gain, phi
    return best_phi


@numba.njit(cache=True)
def _line_of_sight_normal(row: np.ndarray, escape: np.ndarray, q: np.ndarray,
                          out: np.ndarray) -> None:
    """A new threat's normal: the horizontal perpendicular of its line of sight, on the
    escape side, turned back from the obstacle by :func:`_retreat_angle_rad`
    (module docstring, "Which side").

    The line of sight is the relative position p_ego - p_obs = m - v t_ca of the
    table row. For an obstacle on a collision course the relative velocity lies along
    it (constant bearing), and the radar measures it directly, to its angle std,
    from the first frame; the perpendicular of the estimated velocity would turn
    with a young track's cross-range velocity, which only the bearing's drift over
    many frames observes (std ~5 m/s at first sight).
    """
    t_ca = row[C_TCA]
    rx = row[C_MISS] - row[C_VEL] * t_ca
    ry = row[C_MISS + 1] - row[C_VEL + 1] * t_ca
    _perpendicular(rx, ry, out)
    _sign_to_escape(out, escape, row)
    rn = math.sqrt(rx * rx + ry * ry)
    if rn > _TINY:
        phi = _retreat_angle_rad(row[C_RANGE], -row[C_RANGE_RATE], q[Q_T_ACT], q[Q_A_LAT],
                                 q[Q_RETREAT_MAX])
        c, s = math.cos(phi), math.sin(phi)
        out[0] = c * out[0] + s * rx / rn
        out[1] = c * out[1] + s * ry / rn


@numba.njit(cache=True)
def _obstacle_normal(row: np.ndarray, d: int, v_evasive: np.ndarray, escape: np.ndarray,
                     latched: np.ndarray, out: np.ndarray) -> None:
    """The normal of an obstacle that is not a threat (and of the side choice), on the
    manoeuvre's side (in lateral mode a threat's is :func:`_line_of_sight_normal`, latched).

    Lateral mode (d = 2): the horizontal perpendicular of the approach, the
    obstacle's velocity relative to the vehicle's velocity *before* the manoeuvre
    (the relative velocity minus ``v_evasive``, the velocity the manoeuvre itself
    has added). The vehicle's own evasive motion must not turn the normal: the
    perpendicular of the current relative velocity would rotate towards the
    obstacle's direction of travel and steer the vehicle along the ball's path.
    Signed to the escape direction (its miss decides when the perpendicular is
    across e): a threat's latched normal never comes here in lateral mode. Full
    mode: the miss direction, kept on the ``latched`` side when given (non-zero).
    """
    if d == 2:
        vx = row[C_VEL] - v_evasive[0]
        vy = row[C_VEL + 1] - v_evasive[1]
        if vx * vx + vy * vy < _SLOW_OBSTACLE_MPS ** 2:
            vx, vy = row[C_VEL], row[C_VEL + 1]
        _perpendicular(vx, vy, out)
        _sign_to_escape(out, escape, row)
        return
    s = 0.0
    for j in range(3):
        out[j] = row[C_MISS + j]
        s += out[j] * out[j]
    s = math.sqrt(s)
    dot = out[0] * latched[0] + out[1] * latched[1] + out[2] * latched[2]
    if s > _TINY and (dot > 0.0 or latched[0] ** 2 + latched[1] ** 2 + latched[2] ** 2 < 0.25):
        for j in range(3):
            out[j] /= s
        return
    if latched[0] ** 2 + latched[1] ** 2 + latched[2] ** 2 >= 0.25:
        for j in range(3):
            out[j] = latched[j]
        return
    _perpendicular(row[C_VEL], row[C_VEL + 1], out)
    if out[0] * escape[0] + out[1] * escape[1] < 0.0:
        out[0] = -out[0]
        out[1] = -out[1]


@numba.njit(cache=True)
def _side_score(obs: np.ndarray, mem: np.ndarray, mem_obs: np.ndarray,
                v_evasive: np.ndarray, escape: np.ndarray, zero3: np.ndarray,
                work: np.ndarray) -> float:
    """Worst clearance when escaping along ``escape``: over the threats (whatever their
    loss: a threat found to pass on the escape side must count) and the other closing
    obstacles with a positive loss, each one's miss along its own normal on that side."""
    worst = math.inf
    for k in range(mem.shape[0]):
        if mem[k, M_USED] < 0.5:
            continue
        _obstacle_normal(mem_obs[k], 2, v_evasive, escape, zero3, work)
        c = work[0] * mem_obs[k, C_MISS] + work[1] * mem_obs[k, C_MISS + 1]
        if c < worst:
            worst = c
    for i in range(obs.shape[0]):
        if obs[i, C_VALID] < 0.5 or obs[i, C_LOSS] <= 0.0 or obs[i, C_RANGE_RATE] >= 0.0:
            continue
        backs_threat = False
        for k in range(mem.shape[0]):
            if mem[k, M_USED] > 0.5 and int(mem[k, M_SLOT]) == i:
                backs_threat = True
        if backs_threat:
            continue
        _obstacle_normal(obs[i], 2, v_evasive, escape, zero3, work)
        c = work[0] * obs[i, C_MISS] + work[1] * obs[i, C_MISS + 1]
        if c < worst:
            worst = c
    return worst


@numba.njit(cache=True)
def _choose_escape(obs: np.ndarray, first: int, d: int, mem: np.ndarray,
                   mem_obs: np.ndarray, work: np.ndarray, zero3: np.ndarray,
                   escape: np.ndarray) -> None:
    """The escape direction of a new manoeuvre (module docstring, "Which side");
    ``mem`` holds no threat yet."""
    for j in range(3):
        escape[j] = 0.0
    # the first threat's perpendicular, on the side of its miss
    _obstacle_normal(obs[first], 2, zero3, zero3, zero3, work)
    px, py = work[0], work[1]
    if px * obs[first, C_MISS] + py * obs[first, C_MISS + 1] < 0.0:
        px, py = -px, -py
    escape[0], escape[1] = -px, -py
    other = _side_score(obs, mem, mem_obs, zero3, escape, zero3, work)
    escape[0], escape[1] = px, py
    # ties (|m| ~ 0 on a single threat) keep the side of the miss
    if other > _side_score(obs, mem, mem_obs, zero3, escape, zero3, work) + 1e-9:
        escape[0], escape[1] = -px, -py
    if d == 3:
        # full mode: the miss direction of the first threat when it is defined
        mn = math.sqrt(obs[first, C_MISS] ** 2 + obs[first, C_MISS + 1] ** 2
                       + obs[first, C_MISS + 2] ** 2)
        if mn > _TINY:
            for j in range(3):
                escape[j] = obs[first, C_MISS + j] / mn


@numba.njit(cache=True)
def _store_threat(mem: np.ndarray, mem_cov: np.ndarray, mem_obs: np.ndarray,
                  mem_mc: np.ndarray, k: int, slot: int, t_s: float, obs: np.ndarray,
                  miss_cov: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                  cov: np.ndarray) -> None:
    """Refresh threat k from track ``slot``: its state, table row, miss covariance,
    envelope and pass time."""
    mem[k, M_ID] = obs[slot, C_ID]
    mem[k, M_SLOT] = slot
    mem[k, M_T] = t_s
    mem[k, M_T_SEEN] = t_s
    for j in range(3):
        mem[k, M_POS + j] = pos[slot, j]
        mem[k, M_VEL + j] = vel[slot, j]
    for a in range(6):
        for b in range(6):
            mem_cov[k, a, b] = cov[slot, a, b]
    for j in range(N_COLS):
        mem_obs[k, j] = obs[slot, j]
    for a in range(3):
        for b in range(3):
            mem_mc[k, a, b] = miss_cov[slot, a, b]
    mem[k, M_ENV] = obs[slot, C_ENV]
    _update_pass_time(mem, k, t_s, obs[slot], vel[slot])


@numba.njit(cache=True)
def _update_pass_time(mem: np.ndarray, k: int, t_s: float, row: np.ndarray,
                      v_obs: np.ndarray) -> None:
    """Threat k's predicted pass time, while the obstacle is still ahead (once it is
    behind, the last prediction stands and the threat expires pass_margin_s later)."""
    ahead = _time_to_pass(row, v_obs)
    if ahead > 0.0 or mem[k, M_T_PASS] == 0.0:
        mem[k, M_T_PASS] = t_s + ahead


@numba.njit(cache=True)
def _time_to_pass(row: np.ndarray, v_obs: np.ndarray) -> float:
    """Time until the obstacle crosses the plane through the vehicle normal to its own
    velocity: (p_ego - p_obs) . v_obs / |v_obs|^2, with p_ego - p_obs = m - v t_ca
    (whatever the vehicle itself does meanwhile); 0 once it is behind."""
    vv = v_obs[0] ** 2 + v_obs[1] ** 2 + v_obs[2] ** 2
    if not vv > _TINY:
        return 0.0
    t_ca = row[C_TCA]
    s = 0.0
    for j in range(3):
        r_j = row[C_MISS + j] - row[C_VEL + j] * t_ca
        s += r_j * v_obs[j]
    return s / vv if s > 0.0 else 0.0


@numba.njit(cache=True)
def _predict_threat(mem: np.ndarray, mem_cov: np.ndarray, k: int, t_s: float,
                    ego_pos: np.ndarray, ego_vel: np.ndarray, a_nom_norm: float,
                    tp: np.ndarray, row: np.ndarray, mc: np.ndarray,
                    work66: np.ndarray) -> None:
    """Threat k's table row from its stored state predicted to ``t_s`` (constant velocity)."""
    dt = t_s - mem[k, M_T]
    if dt < 0.0:
        dt = 0.0
    c = mem_cov[k]
    # S(dt) of the constant-velocity prediction: [[Spp + dt (Spv + Svp) + dt^2 Svv,
    # Spv + dt Svv], [Svp + dt Svv, Svv]]
    for a in range(3):
        for b in range(3):
            work66[a, b] = (c[a, b] + dt * (c[a, 3 + b] + c[3 + a, b])
                            + dt * dt * c[3 + a, 3 + b])
            work66[a, 3 + b] = c[a, 3 + b] + dt * c[3 + a, 3 + b]
            work66[3 + a, b] = c[3 + a, b] + dt * c[3 + a, 3 + b]
            work66[3 + a, 3 + b] = c[3 + a, 3 + b]
    p0 = mem[k, M_POS] + mem[k, M_VEL] * dt
    p1 = mem[k, M_POS + 1] + mem[k, M_VEL + 1] * dt
    p2 = mem[k, M_POS + 2] + mem[k, M_VEL + 2] * dt
    for j in range(N_COLS):
        row[j] = 0.0
    evaluate_obstacle(ego_pos[0] - p0, ego_pos[1] - p1, ego_pos[2] - p2,
                      ego_vel[0] - mem[k, M_VEL], ego_vel[1] - mem[k, M_VEL + 1],
                      ego_vel[2] - mem[k, M_VEL + 2], work66, mem[k, M_ENV], a_nom_norm,
                      tp, row, mc)
    row[C_VALID] = 1.0
    row[C_ID] = mem[k, M_ID]


@numba.njit(cache=True)
def _near_threat(mem: np.ndarray, mem_cov: np.ndarray, k: int, t_s: float,
                 pos: np.ndarray, vel: np.ndarray, slot: int, gate_m: float) -> float:
    """Distance of track ``slot`` from threat k's prediction, or inf when it is not the
    same ball: outside the gate, moving otherwise, or the threat has already passed.

    The gate is ``gate_m`` plus three standard deviations of the predicted position,
    at most 3 ``gate_m`` (a long prediction must not capture whatever comes along);
    the velocities must agree within the larger of 2 m/s and half the threat's speed.
    """
    if t_s > mem[k, M_T_PASS]:
        return math.inf
    dt = t_s - mem[k, M_T]
    if dt < 0.0:
        dt = 0.0
    c = mem_cov[k]
    var = 0.0
    d2 = 0.0
    dv2 = 0.0
    speed2 = 0.0
    for j in range(3):
        var += c[j, j] + 2.0 * dt * c[j, 3 + j] + dt * dt * c[3 + j, 3 + j]
        e = pos[slot, j] - (mem[k, M_POS + j] + mem[k, M_VEL + j] * dt)
        d2 += e * e
        dv = vel[slot, j] - mem[k, M_VEL + j]
        dv2 += dv * dv
        speed2 += mem[k, M_VEL + j] ** 2
    dv_max = max(_REID_DV_MIN_MPS, 0.5 * math.sqrt(speed2))
    if dv2 > dv_max * dv_max:
        return math.inf
    d = math.sqrt(d2)
    limit = gate_m + min(3.0 * math.sqrt(var if var > 0.0 else 0.0), 2.0 * gate_m)
    return d if d <= limit else math.inf


@numba.njit(cache=True)
def _passes_behind(row: np.ndarray, mc: np.ndarray, n: np.ndarray, r_sum: float,
                   kappa_c: float) -> bool:
    """The miss lies beyond R_sum on the far side of n, by more than kappa_C of its
    stds along n: escaping along n would cross the obstacle's path (module docstring,
    "Which side")."""
    c = 0.0
    s2 = 0.0
    for a in range(3):
        c += n[a] * row[C_MISS + a]
        for b in range(3):
            s2 += n[a] * mc[a, b] * n[b]
    return c < -(r_sum + kappa_c * math.sqrt(s2 if s2 > 0.0 else 0.0))


@numba.njit(cache=True)
def _row_for(row: np.ndarray, mc: np.ndarray, n: np.ndarray, d: int, a_nom: np.ndarray,
             v_evasive: np.ndarray, kappa_c: float, q: np.ndarray, passed: bool,
             g: np.ndarray, h: np.ndarray, row_dir: np.ndarray, m: int) -> float:
    """Write the half-space of one obstacle along ``n`` into row m; returns its widening."""
    r_sum = q[Q_R_SUM]
    a_max = q[Q_A_MAX]
    c = 0.0
    for j in range(3):
        c += n[j] * row[C_MISS + j]
    s2 = 0.0
    for a in range(3):
        for b in range(3):
            s2 += n[a] * mc[a, b] * n[b]
    sig = math.sqrt(s2) if s2 > 0.0 else 0.0
    t_ca = row[C_TCA]
    widen = kappa_c * sig
    dr = q[Q_C_ALPHA] * sig + q[Q_W_THETA]
    if dr > widen:
        widen = dr
    widen += 0.5 * row[C_ENV] * t_ca * t_ca
    r_eff = r_sum + q[Q_D_CL] + widen
    # full authority along n: a_max (the tilt limit bounds |a_h|), inside the box
    cap = a_max
    for j in range(d):
        nj = n[j]
        if nj > _TINY:
            lim = (a_max - a_nom[j]) / nj
        elif nj < -_TINY:
            lim = (-a_max - a_nom[j]) / nj
        else:
            continue
        if lim < cap:
            cap = lim
    if cap < 0.0:
        cap = 0.0
    cap *= q[Q_AUTHORITY]
    # no return towards the obstacle's path before it has passed: the velocity the
    # manoeuvre added along n may fall to zero but not reverse,
    # n . a >= -k_ret (n . v_evasive) (a first-order CBF on h = n . v_evasive; braking is
    # allowed, coming back is not)
    floor = 0.0
    for j in range(d):
        floor -= q[Q_RETURN_GAIN] * n[j] * v_evasive[j] + n[j] * a_nom[j]
    if passed:
        demand = floor
    else:
        t_go = t_ca - q[Q_T_ACT]
        demand = cap
        if t_go > 0.0:
            # the achieved acceleration needed, commanded through the vehicle's
            # command-to-achieved ratio at full authority, a_max / a_lat
            a_req = 2.0 * q[Q_MARGIN] ** 2 * (r_eff - c) / (t_go * t_go)
            scaled = a_req * a_max / q[Q_A_LAT]
            if scaled < demand:
                demand = scaled
        if demand < floor:
            demand = floor
    for j in range(3):
        g[m, j] = n[j] if j < d else 0.0
        row_dir[m, j] = n[j]
    h[m] = demand
    return widen


@numba.njit(cache=True)
def _volume_box(ego_pos: np.ndarray, ego_vel: np.ndarray, q: np.ndarray, d: int,
                box: np.ndarray) -> bool:
    """The command's per-axis bounds box[0, j] <= a_j <= box[1, j]: the actuator box,
    tightened on the d free axes by the flight volume's faces (module docstring,
    "Flight volume"); returns whether a face tightened it."""
    a_max = q[Q_A_MAX]
    for j in range(3):
        box[0, j] = -a_max
        box[1, j] = a_max
    if q[Q_VOLUME] < 0.5:
        return False
    t_act = q[Q_T_ACT]
    a_b = q[Q_A_LAT]
    tightened = False
    for j in range(d):
        for side in range(2):
            sgn = 1.0 if side == 1 else -1.0            # side 1: the upper face
            if side == 1:
                face = q[Q_VOL_MAX + j] - q[Q_R_EGO]
            else:
                face = q[Q_VOL_MIN + j] + q[Q_R_EGO]
            dist = sgn * (face - ego_pos[j])            # inside: positive
            v_w = sgn * ego_vel[j]                      # towards the face: positive
            v_in = v_w if v_w > 0.0 else 0.0
            h_b = dist - v_in * t_act - v_in * v_in / (2.0 * a_b)
            c_w = t_act + v_in / a_b
            if c_w <= _TINY:
                continue
            bound = (q[Q_VOL_GAIN] * h_b - v_w) / c_w  # sgn a_j <= bound
            if bound < -a_max:
                bound = -a_max                          # full braking at most
            if side == 1 and bound < box[1, j]:
                box[1, j] = bound
                tightened = True
            elif side == 0 and -bound > box[0, j]:
                box[0, j] = -bound
                tightened = True
        if box[0, j] > box[1, j]:                       # both faces near: the middle
            mid = 0.5 * (box[0, j] + box[1, j])
            box[0, j] = mid
            box[1, j] = mid
    return tightened


@numba.njit(cache=True)
def _room(ego_pos: np.ndarray, ex: float, ey: float, q: np.ndarray) -> float:
    """How far the vehicle can go along the horizontal unit (ex, ey) inside the volume
    (its radius kept from each face); inf without a volume."""
    if q[Q_VOLUME] < 0.5:
        return math.inf
    room = math.inf
    for j in range(2):
        e = ex if j == 0 else ey
        if e > _TINY:
            r = (q[Q_VOL_MAX + j] - q[Q_R_EGO] - ego_pos[j]) / e
        elif e < -_TINY:
            r = (q[Q_VOL_MIN + j] + q[Q_R_EGO] - ego_pos[j]) / e
        else:
            continue
        if r < room:
            room = r
    return room


@numba.njit(cache=True)
def _brake(v_evasive: np.ndarray, gain: float, a_max: float, a_nom: np.ndarray) -> None:
    """The braking nominal: a_nom,h = -k_b v_e,h, |a_nom,h| <= a_max (horizontal)."""
    bx = -gain * v_evasive[0]
    by = -gain * v_evasive[1]
    norm = math.sqrt(bx * bx + by * by)
    if norm > a_max:
        bx *= a_max / norm
        by *= a_max / norm
    a_nom[0] = bx
    a_nom[1] = by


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
                   box: np.ndarray, may_start: bool = True) -> int:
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
    False: this frame makes no new threat and starts no manoeuvre (its static world
    disagreed with the ego state); a fire then counts as a rising edge in the next
    frame that may. box (2, 3): out, the command's per-axis bounds (the actuator box
    |a_j| <= a_max, tightened by the flight volume's faces while a manoeuvre is in force).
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
    _volume_box(ego_pos, ego_vel, q, 0, box)       # the actuator box (idle)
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
                    dist = _near_threat(mem, mem_cov, k, t_s, pos, vel, i, q[Q_REID_GATE])
                    if dist < best_d:
                        best, best_d = i, dist
                if best >= 0:
                    s = best
                    backed = True
                    counters[BK_REIDENTIFIED] += 1
            if backed:
                _store_threat(mem, mem_cov, mem_obs, mem_mc, k, s, t_s, obs, miss_cov,
                              pos, vel, cov)
            else:
                _predict_threat(mem, mem_cov, k, t_s, ego_pos, ego_vel, a_nom_norm, tp,
                                mem_obs[k], mem_mc[k], work66)
                _update_pass_time(mem, k, t_s, mem_obs[k], mem[k, M_VEL:M_VEL + 3])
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
        fired_prev[i] = 1 if fired and may_start else 0
        new_threat[i] = 0
        if not rising:
            continue
        if not may_start:
            counters[BK_HELD] += 1                 # not on a frame the ego check distrusts
            continue
        known = False
        for k in range(n_mem):
            if mem[k, M_USED] < 0.5:
                continue
            if int(mem[k, M_SLOT]) == i and mem[k, M_ID] == obs[i, C_ID]:
                known = True                       # the track that backs a threat
            elif _near_threat(mem, mem_cov, k, t_s, pos, vel, i, q[Q_REID_GATE]) < math.inf:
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
            _choose_escape(obs, first, d, mem, mem_obs, work66[0], work3, escape)
            # no room on that side inside the volume for the clearance: the other side,
            # if it has more
            need = q[Q_R_SUM] + q[Q_D_CL]
            here = _room(ego_pos, escape[0], escape[1], q)
            if here < need and _room(ego_pos, -escape[0], -escape[1], q) > here:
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
            _store_threat(mem, mem_cov, mem_obs, mem_mc, k_free, i, t_s, obs, miss_cov,
                          pos, vel, cov)
            if lateral:
                _line_of_sight_normal(obs[i], escape, q, work66[1])
            else:
                for j in range(3):
                    work3[j] = 0.0
                _obstacle_normal(obs[i], d, v_evasive, escape, work3, work66[1])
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
    if n_c == 0:
        _brake(v_evasive, q[Q_BRAKE_GAIN], q[Q_A_MAX], a_nom)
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
            _obstacle_normal(row, d, v_evasive, escape, latched, work3)
            for j in range(3):
                latched[j] = work3[j]
        if _passes_behind(row, mem_mc[k], work3, q[Q_R_SUM], kappa_c):
            # it passes beyond R_sum on the far side of our escape: chasing it across
            # its path is the one thing not to do; no row this frame
            counters[BK_PASSING_BEHIND] += 1
            continue
        widen = _row_for(row, mem_mc[k], work3, d, a_nom, v_evasive, kappa_c, q, passed, g,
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
        _obstacle_normal(obs[i], d, v_evasive, escape, zero, work3)
        widen = _row_for(obs[i], miss_cov[i], work3, d, a_nom, v_evasive, kappa_c, q, False,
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
    if _volume_box(ego_pos, ego_vel, q, d, box):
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
    if gg > _TINY:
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
