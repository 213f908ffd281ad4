"""The escape's geometry: the side, the escape direction and each obstacle's normal.

The side is chosen once per manoeuvre (:func:`choose_escape`), scored over every
obstacle at risk and every remembered threat (:func:`_side_score`); when the first
threat's miss does not know it, by the hedge against a ball not yet seen (the escape
the more across the radar's boresight, :func:`_across_gain`) and, with a flight
volume, by the room each side leaves (:func:`room_ahead_m`). A head-on obstacle's normal
leans back from the line of sight by the retreat angle (:func:`retreat_angle_rad`)
when a lateral escape alone cannot make the clearance in time.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.pipeline.avoidance.layout import (
    M_SLOT,
    M_USED,
    Q_A_LAT,
    Q_RETREAT_MAX,
    Q_R_EGO,
    Q_SIDE_GAP,
    Q_SIDE_SIGMA,
    Q_T_ACT,
    Q_VOLUME,
    Q_VOL_MAX,
    Q_VOL_MIN,
    TINY,
)
from doa_daemon.pipeline.avoidance.rows import std_along
from doa_daemon.pipeline.avoidance.trigger import (
    C_LOSS,
    C_MISS,
    C_RANGE,
    C_RANGE_RATE,
    C_TCA,
    C_VALID,
    C_VEL,
)

__all__ = ["choose_escape", "line_of_sight_normal", "obstacle_normal", "room_ahead_m"]

#: below this horizontal approach speed the approach gives no direction [m/s]
_SLOW_OBSTACLE_MPS = 0.5
#: the retreat angles searched: 0 and RETREAT_STEPS equal steps up to Q_RETREAT_MAX
RETREAT_STEPS = 9


@numba.njit(cache=True)
def _perpendicular(vx: float, vy: float, out: np.ndarray) -> bool:
    """out = unit horizontal perpendicular z x v = (-v_E, v_N, 0); False when v_h ~ 0."""
    nn = math.sqrt(vx * vx + vy * vy)
    out[2] = 0.0
    if nn > TINY:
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
def retreat_angle_rad(range_m: float, closing_mps: float, t_act_s: float,
                       a_lat_mps2: float, phi_max_rad: float) -> float:
    """The escape's angle back from the perpendicular, away from the obstacle, that
    maximises the miss (module docstring, "Which side").

    Escaping at phi back from the perpendicular with the achievable acceleration a
    after the actuation delay t_act, the obstacle (range R, closing at V) needs
    T(phi) to arrive, V T = R' + 1/2 a sin(phi) T^2 with R' = R - V t_act, and the
    miss grows by 1/2 a cos(phi) T(phi)^2: the retreat buys time, the perpendicular
    distance. The best phi of 0 and ``RETREAT_STEPS`` equal steps up to
    ``phi_max_rad`` is returned (0 when the obstacle is not closing or already
    within the delay).
    """
    r_go = range_m - closing_mps * t_act_s
    if not (closing_mps > 0.0 and r_go > 0.0 and a_lat_mps2 > 0.0 and phi_max_rad > 0.0):
        return 0.0
    best_phi = 0.0
    t0 = r_go / closing_mps
    best = t0 * t0
    for k in range(1, RETREAT_STEPS + 1):
        phi = phi_max_rad * k / RETREAT_STEPS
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
def line_of_sight_normal(row: np.ndarray, escape: np.ndarray, q: np.ndarray,
                          out: np.ndarray) -> None:
    """A new threat's normal: the horizontal perpendicular of its line of sight, on the
    escape side, turned back from the obstacle by :func:`retreat_angle_rad`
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
    if rn > TINY:
        phi = retreat_angle_rad(row[C_RANGE], -row[C_RANGE_RATE], q[Q_T_ACT], q[Q_A_LAT],
                                 q[Q_RETREAT_MAX])
        c, s = math.cos(phi), math.sin(phi)
        out[0] = c * out[0] + s * rx / rn
        out[1] = c * out[1] + s * ry / rn


@numba.njit(cache=True)
def obstacle_normal(row: np.ndarray, d: int, v_evasive: np.ndarray, escape: np.ndarray,
                     latched: np.ndarray, out: np.ndarray) -> None:
    """The normal of an obstacle that is not a threat (and of the side choice), on the
    manoeuvre's side (in lateral mode a threat's is :func:`line_of_sight_normal`, latched).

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
    if s > TINY and (dot > 0.0 or latched[0] ** 2 + latched[1] ** 2 + latched[2] ** 2 < 0.25):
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
        obstacle_normal(mem_obs[k], 2, v_evasive, escape, zero3, work)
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
        obstacle_normal(obs[i], 2, v_evasive, escape, zero3, work)
        c = work[0] * obs[i, C_MISS] + work[1] * obs[i, C_MISS + 1]
        if c < worst:
            worst = c
    return worst


@numba.njit(cache=True)
def _across_gain(row: np.ndarray, q: np.ndarray, boresight: np.ndarray, px: float,
                 py: float, work: np.ndarray, escape: np.ndarray) -> float:
    """How much more across the horizontal boresight b the escape on the side -(px, py)
    lies than on +(px, py): |n+ . b| - |n- . b|, n the latched normal of each side
    (:func:`line_of_sight_normal`, the retreat included); 0 without a boresight (zero,
    vertical or not finite). Overwrites ``escape`` and ``work``."""
    bx, by = boresight[0], boresight[1]
    bn = math.sqrt(bx * bx + by * by)
    if not (bn > TINY and math.isfinite(bn)):
        return 0.0
    escape[0], escape[1] = px, py
    line_of_sight_normal(row, escape, q, work)
    along_this = abs(work[0] * bx + work[1] * by)
    escape[0], escape[1] = -px, -py
    line_of_sight_normal(row, escape, q, work)
    along_other = abs(work[0] * bx + work[1] * by)
    return (along_this - along_other) / bn


@numba.njit(cache=True)
def choose_escape(obs: np.ndarray, first: int, d: int, mem: np.ndarray,
                   mem_obs: np.ndarray, miss_cov: np.ndarray, q: np.ndarray,
                   boresight: np.ndarray, work: np.ndarray, zero3: np.ndarray,
                   escape: np.ndarray) -> bool:
    """The escape direction of a new manoeuvre (module docstring, "Which side");
    ``mem`` holds no threat yet, ``miss_cov`` (T, 3, 3) is the trigger's miss
    covariance and ``boresight`` (3,) the radar's boresight in NED (zero: not known).
    Returns whether the hedge against a ball not yet seen chose the side."""
    for j in range(3):
        escape[j] = 0.0
    # the first threat's perpendicular, on the side of its miss
    obstacle_normal(obs[first], 2, zero3, zero3, zero3, work)
    px, py = work[0], work[1]
    if px * obs[first, C_MISS] + py * obs[first, C_MISS + 1] < 0.0:
        px, py = -px, -py
    escape[0], escape[1] = -px, -py
    other = _side_score(obs, mem, mem_obs, zero3, escape, zero3, work)
    escape[0], escape[1] = px, py
    this = _side_score(obs, mem, mem_obs, zero3, escape, zero3, work)
    # the std of the first threat's miss along its perpendicular
    work[0], work[1], work[2] = px, py, 0.0
    sigma = std_along(miss_cov[first], work)
    gain = 0.0
    if d == 2 and abs(other - this) < 2.0 * q[Q_SIDE_SIGMA] * sigma:
        # the side is not known: hedge against a ball not yet seen (lateral mode; the full
        # mode escapes along the miss)
        gain = _across_gain(obs[first], q, boresight, px, py, work, escape)
    hedged = abs(gain) > q[Q_SIDE_GAP]
    if gain > q[Q_SIDE_GAP] or (not hedged and other > this + 1e-9):
        escape[0], escape[1] = -px, -py
    else:
        escape[0], escape[1] = px, py    # ties (|m| ~ 0) keep the side of the miss
    if d == 3:
        # full mode: the miss direction of the first threat when it is defined
        mn = math.sqrt(obs[first, C_MISS] ** 2 + obs[first, C_MISS + 1] ** 2
                       + obs[first, C_MISS + 2] ** 2)
        if mn > TINY:
            for j in range(3):
                escape[j] = obs[first, C_MISS + j] / mn
    return hedged


@numba.njit(cache=True)
def room_ahead_m(ego_pos: np.ndarray, ex: float, ey: float, q: np.ndarray) -> float:
    """How far the vehicle can go along the horizontal unit (ex, ey) inside the volume
    (its radius kept from each face); inf without a volume."""
    if q[Q_VOLUME] < 0.5:
        return math.inf
    room = math.inf
    for j in range(2):
        e = ex if j == 0 else ey
        if e > TINY:
            r = (q[Q_VOL_MAX + j] - q[Q_R_EGO] - ego_pos[j]) / e
        elif e < -TINY:
            r = (q[Q_VOL_MIN + j] + q[Q_R_EGO] - ego_pos[j]) / e
        else:
            continue
        if r < room:
            room = r
    return room
