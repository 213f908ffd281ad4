"""Acceleration barrier: the half-space's meaning, lateral mode, latching, hold, risk split."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config
from doa_daemon.pipeline.avoidance import escape as E
from doa_daemon.pipeline.avoidance import layout as L
from doa_daemon.pipeline.avoidance import trigger as T
from doa_daemon.pipeline.avoidance import Avoider, TrackArrays

CFG = Config().avoidance
Z = np.zeros(3)


def _avoider(n: int = 4, **changes) -> Avoider:
    return Avoider(dataclasses.replace(CFG, **changes), n)


def _tracks(n: int = 4) -> TrackArrays:
    tr = TrackArrays(n)
    for i in range(n):
        tr.track_id[i] = i + 1
        tr.cov[i] = np.diag([0.01] * 3 + [0.04] * 3)
    return tr


def _put(tr: TrackArrays, i: int, pos, vel) -> None:
    tr.status[i] = 2
    tr.pos[i] = pos
    tr.vel[i] = vel


def _rows(av: Avoider):
    m = int(av._bout[L.O_ROWS])
    return av._g[:m], av._h[:m], av._row_slot[:m], av._row_dir[:m]


def _trigger(av: Avoider, tr: TrackArrays, t0: float = 0.0, frames: int = 200,
             speed_e: float = 0.0):
    """Step the tracks' straight motion until the trigger fires; return its time."""
    start = tr.pos.copy()
    for k in range(frames):
        t = t0 + 0.01 * k
        tr.pos[:] = start + tr.vel * (t - t0)
        cmd = av.step(t, Z, (0.0, speed_e, 0.0), Z, tr)
        if cmd.triggered:
            return t, cmd
    raise AssertionError("the trigger never fired")


def test_the_half_space_reaches_the_effective_clearance_at_closest_approach() -> None:
    """n . a >= n . a_nom + 2 (R_eff - n . m) / T^2, T = t_ca - t_act (zero-effort miss),
    for a vehicle that achieves its command (a_lat = a_max) and no timing margin."""
    av = _avoider(clearance_offset_m=0.0, actuation_delay_s=0.05, actuation_lag_s=0.0,
                  lateral_accel_mps2=CFG.a_max_mps2, timing_margin=1.0)
    tr = _tracks()
    _put(tr, 0, (6.0, 0.6, 0.0), (-4.0, 0.0, 0.0))
    t, cmd = _trigger(av, tr)
    g, h, slot, direction = _rows(av)
    assert slot[0] == tr.status.shape[0] + 0       # the first threat's row
    n = direction[0]
    demand = h[0]
    row = av.obstacles[0]
    assert demand < CFG.barrier_authority * CFG.a_max_mps2    # not capped in this scene
    # apply exactly the demanded correction along n after the delay
    r = -tr.pos[0].copy()
    v = -tr.vel[0].copy()
    t_ca = row[T.C_TCA]
    t_go = t_ca - 0.05
    m_final = r + v * t_ca + 0.5 * demand * n * t_go ** 2
    sigma = math.sqrt(n @ av._miss_cov[0] @ n)
    c_alpha = T.gaussian_cvar_coefficient(CFG.cvar_alpha)
    widen = max(T.cantelli_kappa(CFG.alpha_total) * sigma,
                c_alpha * sigma + CFG.wasserstein_radius / math.sqrt(CFG.cvar_alpha))
    assert n @ m_final == pytest.approx(CFG.r_sum_m + widen, abs=1e-9)
    assert cmd.widening_m == pytest.approx(widen)
    # and the command is that correction: exactly on the half-space
    assert cmd.accel_ned_mps2 == pytest.approx(demand * n, abs=1e-9)


def test_the_demand_plans_for_the_achievable_acceleration_with_the_margin() -> None:
    """a_req = 2 k_t^2 (R_eff - n . m) / T^2 is asked of a vehicle that achieves a_lat of
    a full-authority command: the command is a_req a_max / a_lat (at most the cap)."""
    ideal = dict(clearance_offset_m=0.0, actuation_delay_s=0.05, actuation_lag_s=0.0,
                 lateral_accel_mps2=CFG.a_max_mps2, timing_margin=1.0)
    demands = {}
    for name, changes in (("ideal", {}), ("slow", dict(lateral_accel_mps2=5.0)),
                          ("margin", dict(timing_margin=1.2))):
        av = _avoider(**{**ideal, **changes})
        tr = _tracks()
        _put(tr, 0, (6.0, 0.6, 0.0), (-4.0, 0.0, 0.0))
        z = np.zeros(3)
        # the same state for all three: step once at a fixed range
        tr.pos[0] = (2.2, 0.6, 0.0)
        av.step(0.0, Z, Z, Z, tr)
        g, h, slot, _ = _rows(av)
        demands[name] = h[0]
        del z
    cap = CFG.barrier_authority * CFG.a_max_mps2
    assert demands["ideal"] < cap
    assert demands["slow"] == pytest.approx(min(cap, demands["ideal"] * CFG.a_max_mps2 / 5.0))
    assert demands["margin"] == pytest.approx(min(cap, demands["ideal"] * 1.2 ** 2))


def _fire_lateral(av: Avoider, tr: TrackArrays, vel: np.ndarray, a_nom: np.ndarray):
    """Fly one track of velocity ``vel`` at the vehicle until the manoeuvre starts;
    returns the command and the line of sight (obstacle minus vehicle) at the trigger."""
    start = tr.pos.copy()
    for k in range(150):
        t = 0.01 * k
        tr.pos[:] = start + tr.vel * t
        cmd = av.step(t, Z, Z, a_nom, tr)
        if cmd.active:
            return cmd, tr.pos[0].copy()
    raise AssertionError("the manoeuvre never started")


def test_lateral_mode_moves_horizontally_perpendicular_to_the_line_of_sight() -> None:
    # the letter's pure sideways escape, correcting the path's nominal (no brake)
    av = _avoider(max_retreat_deg=0.0, brake_when_clear=False)
    tr = _tracks()
    # coming from the north-east and from above, slightly to the right
    vel = np.array([-4.0, -4.0, 1.0])
    _put(tr, 0, -vel * 1.2 + np.array([0.1, -0.1, 0.3]), vel)
    a_nom = np.array([0.3, -0.2, -0.7])
    cmd, los = _fire_lateral(av, tr, vel, a_nom)
    corr = cmd.accel_ned_mps2 - a_nom
    assert corr[2] == 0.0                                   # vertical keeps the nominal
    assert abs(corr[:2] @ los[:2]) < 1e-9 * np.linalg.norm(corr) * np.linalg.norm(los)
    assert np.linalg.norm(corr) > 1.0


def test_a_young_tracks_cross_range_velocity_does_not_turn_the_escape() -> None:
    """The threat's normal comes from its line of sight, which the radar measures, not
    from the cross-range velocity a young track has barely observed: a 3 m/s error
    across a 6.5 m/s head-on approach (25 deg) leaves the escape where it was."""
    escapes = []
    for cross_mps in (0.0, 3.0, -3.0):
        av = _avoider(max_retreat_deg=0.0)
        tr = _tracks()
        vel = np.array([-6.5, cross_mps, 0.0])
        _put(tr, 0, (4.5, 0.05, 0.0), vel)
        tr.cov[0] = np.diag([0.05] * 3 + [9.0] * 3)
        cmd = av.step(0.0, Z, Z, Z, tr)
        assert cmd.active
        escapes.append(abs(cmd.accel_ned_mps2[:2]) / np.linalg.norm(cmd.accel_ned_mps2[:2]))
    for e in escapes[1:]:
        np.testing.assert_allclose(e, escapes[0], atol=1e-12)
    assert escapes[0][1] > 0.99                          # sideways (east or west)


def test_the_retreat_angle_maximises_the_miss() -> None:
    """_retreat_angle_rad against a brute-force maximisation of
    cos(phi) T(phi)^2 over a fine grid (module docstring, "Which side")."""
    phi_max = math.radians(45.0)
    for range_m, closing, t_act, a_lat in ((4.5, 6.5, 0.09, 5.0), (3.0, 8.4, 0.09, 5.0),
                                           (5.0, 3.0, 0.09, 5.0), (4.0, 6.5, 0.06, 8.0)):
        got = E.retreat_angle_rad(range_m, closing, t_act, a_lat, phi_max)
        r_go = range_m - closing * t_act

        def miss(phi):
            if phi == 0.0:
                return (r_go / closing) ** 2
            a_r = a_lat * math.sin(phi)
            disc = closing ** 2 - 2 * a_r * r_go
            if disc <= 0:
                return -math.inf
            return math.cos(phi) * ((closing - math.sqrt(disc)) / a_r) ** 2

        grid = np.linspace(0.0, phi_max, 901)
        best = max(grid, key=miss)
        step = phi_max / E.RETREAT_STEPS
        assert abs(got - best) <= step / 2 + 1e-9, (range_m, closing, got, best)
        assert miss(got) >= miss(0.0)                 # never worse than sideways
    # an ideal vehicle could outrun the ball by retreating at 25 deg and more (the ball
    # would never arrive): the angle stops short of that, it does not run away
    got = E.retreat_angle_rad(4.0, 6.5, 0.06, 15.0, phi_max)
    r_go = 4.0 - 6.5 * 0.06
    assert 6.5 ** 2 - 2 * 15.0 * math.sin(got) * r_go > 0.0
    assert 6.5 ** 2 - 2 * 15.0 * math.sin(got + phi_max / E.RETREAT_STEPS) * r_go <= 0.0
    assert E.retreat_angle_rad(4.5, -1.0, 0.09, 5.0, phi_max) == 0.0   # receding
    assert E.retreat_angle_rad(4.5, 6.5, 0.09, 5.0, 0.0) == 0.0        # disabled


def test_the_escape_turns_back_from_a_fast_threat() -> None:
    """With the retreat the correction has a component away from the obstacle and
    still none vertically; the angle is the one that maximises the miss."""
    av = _avoider()
    tr = _tracks()
    vel = np.array([-6.5, 0.0, 0.0])
    _put(tr, 0, (4.5, 0.05, 0.0), vel)
    cmd = av.step(0.0, Z, Z, Z, tr)
    assert cmd.active
    corr = cmd.accel_ned_mps2
    assert corr[2] == 0.0
    angle = math.atan2(-corr[0], abs(corr[1]))          # back from the perpendicular
    row = av._mem_obs[0]
    expected = E.retreat_angle_rad(row[T.C_RANGE], -row[T.C_RANGE_RATE],
                                    av._q[L.Q_T_ACT], av._q[L.Q_A_LAT],
                                    math.radians(CFG.max_retreat_deg))
    assert expected > math.radians(10.0)
    assert angle == pytest.approx(expected, abs=0.02)


def _first_escape(miss_e_m: float, pos_var: float, vel_var: float,
                  boresight, **changes) -> tuple[np.ndarray, Avoider]:
    """The escape of a ball from 30 deg west of north at 5 m/s, aimed ``miss_e_m`` east
    of the vehicle, its track's position and velocity variances given."""
    av = _avoider(**changes)
    tr = _tracks()
    tr.cov[0] = np.diag([pos_var] * 3 + [vel_var] * 3)
    az = math.radians(-30.0)
    d = np.array([math.cos(az), math.sin(az), 0.0])
    aim = np.array([0.0, miss_e_m, 0.0])
    start = aim + 5.0 * d
    for k in range(100):
        t = 0.01 * k
        _put(tr, 0, start - 5.0 * d * t, -5.0 * d)
        cmd = av.step(t, Z, Z, Z, tr, boresight_ned=boresight)
        if cmd.triggered:
            return cmd.escape_ned.copy(), av
    raise AssertionError("the trigger never fired")


def test_a_side_the_miss_does_not_know_hedges_against_a_ball_not_yet_seen() -> None:
    """A ball from 30 deg west of the boresight (north) passing 5 cm east, its miss well
    within a standard deviation: the miss alone would send the vehicle west (south-west,
    then turned back towards the ball's own path: south-south-west, along the path of a
    second ball from 30 deg east). The hedge takes the side whose escape lies across the
    boresight, east. Known misses, no boresight and side_hedge_gap 1 keep the miss's side."""
    north = np.array([1.0, 0.0, 0.0])
    hedged, av = _first_escape(0.05, 0.01, 0.04, north)
    assert hedged[1] > 0.0 and av.counters["sides_hedged"] == 1
    n = av._mem[0, L.M_N:L.M_N + 3]                      # the escape actually flown
    assert abs(n[0]) < 0.5 and n[1] > 0.8                # across the boresight
    miss_side, av = _first_escape(0.05, 0.01, 0.04, None)
    assert miss_side[1] < 0.0 and av.counters["sides_hedged"] == 0
    n = av._mem[0, L.M_N:L.M_N + 3]
    assert n[0] < -0.8                                   # turned back along the boresight
    off, _ = _first_escape(0.05, 0.01, 0.04, north, side_hedge_gap=1.0)
    assert off[1] < 0.0
    # a miss of 0.5 m east, known to a few centimetres: the side of the miss, west
    known, av = _first_escape(0.5, 1e-4, 1e-4, north)
    assert known[1] < 0.0 and av.counters["sides_hedged"] == 0
    # a boresight that is not finite is no boresight
    nan, _ = _first_escape(0.05, 0.01, 0.04, np.array([math.nan, 0.0, 0.0]))
    assert nan[1] < 0.0


def test_full_mode_uses_all_three_axes() -> None:
    av = _avoider(lateral_only=False)
    tr = _tracks()
    _put(tr, 0, (4.0, 0.0, -0.3), (-6.0, 0.0, 0.0))       # slightly above
    _, cmd = _trigger(av, tr)
    g, h, slot, _ = _rows(av)
    assert g.shape[1] == 3 and np.count_nonzero(slot == L.ROW_BOX) == 6
    assert cmd.accel_ned_mps2[2] > 1.0                      # dodges downwards


def test_the_side_is_latched_when_the_estimate_flips() -> None:
    av = _avoider()
    tr = _tracks()
    _put(tr, 0, (5.0, 0.05, 0.0), (-7.0, 0.0, 0.0))        # passes 5 cm east: go west
    t, cmd = _trigger(av, tr)
    side = np.sign(cmd.accel_ned_mps2[1])
    assert side == -1.0
    # the estimate jumps to 5 cm west of the ego: the manoeuvre keeps its side
    for k in range(1, 10):
        tr.pos[0] = (5.0 - 7.0 * (t + 0.01 * k), -0.05, 0.0)
        cmd = av.step(t + 0.01 * k, Z, Z, Z, tr)
        assert cmd.active and np.sign(cmd.accel_ned_mps2[1]) == side


def test_a_lost_track_is_evaded_on_its_prediction_until_it_has_passed() -> None:
    """The threat, not the track, carries the manoeuvre: losing the ball at close range is
    the normal case. The manoeuvre lasts until the prediction has passed the vehicle by
    pass_margin_s, and no longer."""
    av = _avoider()
    tr = _tracks()
    _put(tr, 0, (9.0, 0.05, 0.0), (-7.0, 0.0, 0.0))
    t0, cmd = _trigger(av, tr)
    side = np.sign(cmd.accel_ned_mps2[1])
    t = t0
    while tr.pos[0, 0] > 2.5:                                 # tracked until 2.5 m away
        t += 0.01
        tr.pos[0, 0] -= 0.07
        cmd = av.step(t, Z, Z, Z, tr)
    t0 = t
    x_lost = float(tr.pos[0, 0])
    tr.status[0] = 0                                          # the track disappears
    t_pass = t0 + x_lost / 7.0                                # the ball reaches N = 0
    t = t0
    while True:
        t += 0.01
        cmd = av.step(t, Z, Z, Z, tr)
        if not cmd.active:
            break
        assert cmd.predicted_threats == 1 and cmd.threats == 1
        if t < t_pass - 0.3:                                  # still pushing the same way
            assert np.sign(cmd.accel_ned_mps2[1]) == side
    assert t == pytest.approx(t_pass + CFG.pass_margin_s, abs=0.021)
    assert t - t0 >= CFG.hold_min_s
    assert av.counters["steps_predicting_a_threat"] > 0


def test_a_predicted_threat_keeps_the_manoeuvres_own_velocity() -> None:
    """While a threat is predicted without a track, the velocity the manoeuvre has added
    (the no-return row's v_evasive) is still the vehicle's velocity minus its velocity
    at the start: predicting a threat must not overwrite it (it once shared scratch
    with the prediction's covariance). Once the threat has passed, the row allows
    braking down to k_ret times that velocity, never less (the row on the path's
    nominal: the coasting escape, brake_when_clear off)."""
    av = _avoider(brake_when_clear=False)
    tr = _tracks()
    _put(tr, 0, (5.0, 0.05, 0.0), (-7.0, 0.0, 0.0))
    t0, cmd = _trigger(av, tr)
    side = np.sign(cmd.escape_ned[1])
    v_e = np.array([0.0, 2.0 * side, 0.0])                  # moving out along the escape
    tr.status[0] = 0                                          # the track is lost
    t = t0
    passed_rows = []
    for _ in range(120):
        t += 0.01
        a_nom = np.array([0.0, -3.0 * side, 0.0])             # the hold pulls back
        cmd = av.step(t, Z, v_e, a_nom, tr)
        if not cmd.threats:
            break                                             # (then it settles)
        assert cmd.active and cmd.predicted_threats == 1
        np.testing.assert_allclose(av._v_evasive, v_e, atol=1e-12)
        g, h, slot, _ = _rows(av)
        k = int(np.flatnonzero(slot >= 0)[0])
        n = g[k, :2].copy()                                   # (g is reused)
        if t > t0 + 5.0 / 7.0 + 0.05:                         # the prediction has passed
            passed_rows.append(float(h[k] + n @ a_nom[:2]))    # the bound on n . a
    assert passed_rows
    k_ret = CFG.no_return_gain_per_s
    for bound in passed_rows:
        assert bound == pytest.approx(-k_ret * abs(v_e[1]) * abs(n[1]), rel=1e-9)


def test_a_new_track_on_the_lost_threat_is_the_same_threat() -> None:
    """A new track id inside the re-identification gate of the prediction takes the lost
    threat's place: no new trigger, the same side."""
    av = _avoider()
    tr = _tracks()
    _put(tr, 0, (9.0, 0.05, 0.0), (-7.0, 0.0, 0.0))
    t0, cmd = _trigger(av, tr)
    side = np.sign(cmd.accel_ned_mps2[1])
    start = tr.pos[0].copy()
    tr.status[0] = 0
    for k in range(1, 6):                                     # lost for 5 frames
        av.step(t0 + 0.01 * k, Z, Z, Z, tr)
    # a new track (new id, another slot) where the ball is, slightly noisy
    t = t0 + 0.06
    _put(tr, 2, start + np.array([-7.0 * 0.06, -0.1, 0.05]), (-7.0, 0.2, 0.0))
    cmd = av.step(t, Z, Z, Z, tr)
    assert not cmd.triggered and cmd.active and cmd.predicted_threats == 0
    assert np.sign(cmd.accel_ned_mps2[1]) == side
    assert av.counters["threats_reidentified"] == 1 and av.counters["triggers"] == 1


def test_a_duplicate_track_of_a_threat_does_not_trigger() -> None:
    av = _avoider()
    tr = _tracks()
    _put(tr, 0, (9.0, 0.05, 0.0), (-7.0, 0.0, 0.0))
    t0, cmd = _trigger(av, tr)
    side = np.sign(cmd.accel_ned_mps2[1])
    # the tracker starts a second track on the same ball
    _put(tr, 1, tr.pos[0] + np.array([-0.2, -0.1, 0.0]), (-7.0, 0.0, 0.0))
    cmd = av.step(t0 + 0.01, Z, Z, Z, tr)
    assert not cmd.triggered and cmd.threats == 1
    assert np.sign(cmd.accel_ned_mps2[1]) == side
    assert av.counters["duplicate_tracks_of_a_threat"] == 1


def test_no_return_towards_the_path_before_the_threat_has_passed() -> None:
    """Once the clearance is met the vehicle may brake, never come back: with the nominal
    pulling back hard, n . a >= -k_ret (n . v_evasive) holds until the threat passed."""
    av = _avoider()
    tr = _tracks()
    _put(tr, 0, (9.0, 0.0, 0.0), (-5.0, 0.0, 0.0))
    t0, cmd = _trigger(av, tr)
    n = np.array([0.0, np.sign(cmd.accel_ned_mps2[1]), 0.0])
    pull_back = -5.0 * n                                      # the nominal hold's pull
    v_e = 1.5 * n                                             # the dodge has built speed
    x = float(tr.pos[0, 0])
    t = t0
    while x > -1.0:
        t += 0.01
        x -= 0.05
        tr.pos[0] = (x, 0.0, 0.0)
        ego = 3.0 * n                                         # 3 m to the side already
        cmd = av.step(t, ego, v_e, pull_back, tr)
        a_n = float(cmd.accel_ned_mps2 @ n)
        if x > 0.0:                                           # not passed yet
            assert cmd.active
            assert a_n >= -CFG.no_return_gain_per_s * float(v_e @ n) - 1e-9
    # well after the pass, once the vehicle has come to rest, the nominal pull is the
    # command again
    for _ in range(60):
        t += 0.01
        x -= 0.05
        tr.pos[0] = (x, 0.0, 0.0)
        cmd = av.step(t, 3.0 * n, Z, pull_back, tr)
    assert not cmd.active and cmd.accel_ned_mps2 == pytest.approx(pull_back)


def test_brake_when_clear_brakes_once_the_clearance_is_met_and_never_returns() -> None:
    """avoidance.brake_when_clear: while the threat still comes, the nominal is the
    brake, so the command brakes the velocity the manoeuvre added as far as the
    threat's clearance allows and the no-return floor holds; off (the default), the
    vehicle coasts. At the trigger, where the clearance is not met, both command the
    same escape."""
    commands = {}
    for on in (False, True):
        av = _avoider(brake_when_clear=on)
        tr = _tracks()
        _put(tr, 0, (9.0, 0.0, 0.0), (-5.0, 0.0, 0.0))
        t, cmd = _trigger(av, tr)
        commands[on] = cmd.accel_ned_mps2.copy()
        n = np.array([0.0, np.sign(cmd.accel_ned_mps2[1]), 0.0])
        v_e = 1.5 * n                                  # the dodge has built speed ...
        a_n = []
        # ... and is 3 m to the side, until the ball is within the actuation delay
        # (from there on the demand is full authority in either mode)
        while tr.pos[0, 0] > 2.5:
            t += 0.01
            tr.pos[0, 0] -= 0.05
            cmd = av.step(t, 3.0 * n, v_e, Z, tr)
            assert cmd.active and cmd.threats == 1
            a_n.append(float(cmd.accel_ned_mps2 @ n))
        floor = -CFG.no_return_gain_per_s * 1.5
        assert min(a_n) >= floor - 1e-9
        if on:
            want = max(-CFG.brake_gain_per_s * 1.5, floor)
            assert a_n == pytest.approx([want] * len(a_n))
        else:
            assert a_n == pytest.approx([0.0] * len(a_n), abs=1e-9)
    np.testing.assert_allclose(commands[True], commands[False])


def _pass_a_threat(av: Avoider, tr: TrackArrays, v_e) -> tuple[float, np.ndarray]:
    """Trigger on a head-on ball and fly it past the vehicle (its track lost at 1 m);
    the ego moves at ``v_e`` throughout. Returns the time the threat was dropped and
    the escape direction."""
    _put(tr, 0, (9.0, 0.0, 0.0), (-7.0, 0.0, 0.0))
    t, cmd = _trigger(av, tr)
    n = np.array([0.0, np.sign(cmd.accel_ned_mps2[1]), 0.0])
    while tr.pos[0, 0] > 1.0:
        t += 0.01
        tr.pos[0, 0] -= 0.07
        av.step(t, Z, v_e(n), Z, tr)
    tr.status[0] = 0
    while av.command.threats:
        t += 0.01
        av.step(t, Z, v_e(n), Z, tr)
    return t, n


def test_when_the_threats_have_passed_the_vehicle_brakes_to_rest_then_the_manoeuvre_ends():
    """The settling: no coast on acceleration setpoints. Once no threat is left the
    command is a brake on the velocity the manoeuvre added, -k_b v_e (at most a_max),
    and the manoeuvre goes on until that velocity is below rest_speed_mps."""
    av = _avoider()
    tr = _tracks()
    t, n = _pass_a_threat(av, tr, lambda n: 2.0 * n)
    moving = 2.0 * n
    for speed in (2.0, 1.0, 0.5, 0.3):
        t += 0.01
        cmd = av.step(t, Z, speed * n, Z, tr)
        assert cmd.active and cmd.threats == 0
        want = -min(CFG.brake_gain_per_s * speed, CFG.a_max_mps2) * n
        np.testing.assert_allclose(cmd.accel_ned_mps2[:2], want[:2], atol=1e-6)
    assert float(cmd.accel_ned_mps2 @ moving) < 0.0
    t += 0.01
    cmd = av.step(t, Z, 0.5 * CFG.rest_speed_mps * n, Z, tr)
    assert not cmd.active
    np.testing.assert_allclose(cmd.accel_ned_mps2, 0.0, atol=1e-12)   # the nominal's
    assert av.counters["manoeuvres_ended"] == 1


def test_the_settling_ends_at_t_max_if_the_vehicle_never_comes_to_rest() -> None:
    av = _avoider(hold_max_s=1.5)
    tr = _tracks()
    t, n = _pass_a_threat(av, tr, lambda n: 2.0 * n)
    while av.step(t, Z, 2.0 * n, Z, tr).active:
        t += 0.01
        assert t < 5.0
    assert av.counters["hold_max_reached"] == 1


def test_a_fire_while_settling_starts_a_new_manoeuvre_with_a_side_of_its_own() -> None:
    """Settling is not a manoeuvre a new ball joins: it gets its own side, chosen on its
    own approach (the first ball's side was chosen for the first ball)."""
    av = _avoider()
    tr = _tracks()
    t, n = _pass_a_threat(av, tr, lambda n: 0.3 * n)
    assert av.step(t + 0.01, Z, 0.3 * n, Z, tr).active           # settling
    # a second ball, passing 0.5 m on the side the vehicle escaped to: its side is the
    # other one
    _put(tr, 1, (6.0, 0.5 * n[1], 0.0), (-7.0, 0.0, 0.0))
    t0, cmd = _trigger(av, tr, t0=t + 0.02, speed_e=float(0.3 * n[1]))
    assert av.counters["manoeuvres"] == 2
    assert float(cmd.escape_ned @ n) < 0.0


def test_hold_lasts_at_most_t_max() -> None:
    av = _avoider(hold_max_s=0.5)
    tr = _tracks()
    # near and slow: t_hit = 0.1 s, closest approach 0.9 s ahead (inside H); it is
    # held in place, so it keeps closing
    _put(tr, 0, (0.9, 0.0, 0.0), (-1.0, 0.0, 0.0))
    t0, _ = _trigger(av, tr, frames=1)
    t = t0
    while av.step(t, Z, Z, Z, tr).active and t < t0 + 2.0:
        t += 0.01
    assert t - t0 == pytest.approx(0.5, abs=0.011)
    assert av.counters["hold_max_reached"] == 1


def test_demand_never_exceeds_full_authority() -> None:
    av = _avoider()
    tr = _tracks()
    _put(tr, 0, (2.5, 0.0, 0.0), (-8.0, 0.0, 0.0))          # far too late to clear
    cmd = av.step(0.0, Z, Z, np.array([1.0, 2.0, 0.0]), tr)
    assert cmd.active
    g, h, slot, _ = _rows(av)
    assert h[0] <= CFG.barrier_authority * CFG.a_max_mps2 + 1e-12
    assert np.all(np.abs(cmd.accel_ned_mps2) <= CFG.a_max_mps2)
    assert not cmd.fallback


def test_risk_is_split_over_the_constrained_obstacles() -> None:
    # two obstacles: eps_i = alpha_total / 2; with a large sigma Cantelli dominates
    av = _avoider(cvar_alpha=0.4, wasserstein_radius=0.0)
    tr = _tracks()
    _put(tr, 0, (5.0, 0.0, 0.0), (-8.0, 0.0, 0.0))
    _put(tr, 1, (0.0, 5.0, 0.0), (0.0, -8.0, 0.0))
    _trigger(av, tr)
    g, h, slot, direction = _rows(av)
    n_slots = tr.status.shape[0]
    assert sorted(slot[slot >= 0]) == [n_slots + 0, n_slots + 1]   # both are threats
    kappa2 = T.cantelli_kappa(CFG.alpha_total / 2)
    n = direction[0]
    sigma = math.sqrt(n @ av._miss_cov[0] @ n)
    c_alpha = T.gaussian_cvar_coefficient(0.4)
    assert kappa2 * sigma > c_alpha * sigma                  # Cantelli is the larger
    assert av.command.widening_m == pytest.approx(kappa2 * sigma)


def test_two_threats_get_one_consistent_escape() -> None:
    """Balls from 25 deg either side: both rows' normals agree with one escape side,
    and the side does not change while both close in."""
    av = _avoider()
    tr = _tracks()
    for i, az in enumerate((-0.44, 0.44)):
        d = np.array([math.cos(az), math.sin(az), 0.0])
        _put(tr, i, 6.0 * d + np.array([0.0, 0.02 * (i - 0.5), 0.0]), -5.0 * d)
    start = tr.pos.copy()
    escape = None
    for k in range(60):
        t = 0.01 * k
        tr.pos[:] = start + tr.vel * t
        cmd = av.step(t, Z, Z, Z, tr)
        if not cmd.active:
            continue
        if escape is None:
            escape = cmd.escape_ned.copy()
        assert cmd.escape_ned == pytest.approx(escape)
        g, h, slot, direction = _rows(av)
        for j in np.flatnonzero(slot >= 0):
            assert direction[j] @ escape > 0.0
    assert escape is not None and av.counters["triggers"] <= 2


def test_speed_barrier_row_and_its_priority() -> None:
    """v . a <= k_v (v_max^2 - |v|^2) / 2 is a row; it yields to an obstacle barrier
    (written on the path's nominal: brake_when_clear off)."""
    av = _avoider(max_retreat_deg=0.0, brake_when_clear=False)   # the normal: due east
    tr = _tracks()
    v_e = np.array([0.0, 6.9, 0.0])                          # almost v_max, moving east
    a_nom = np.array([0.5, -1.0, 0.2])
    # head-on relative to the ego, passing 5 cm west of it: the dodge is eastwards
    _put(tr, 0, (4.0, -0.05, 0.0), (-8.0, 6.9, 0.0))
    cmd = av.step(0.0, Z, v_e, a_nom, tr)
    assert cmd.active
    g, h, slot, _ = _rows(av)
    k = int(np.flatnonzero(slot == L.ROW_SPEED)[0])
    bound = 0.5 * CFG.speed_barrier_gain * (CFG.v_max_mps ** 2 - v_e @ v_e)
    assert g[k, :2] == pytest.approx(-v_e[:2]) and h[k] == pytest.approx(v_e @ a_nom - bound)
    # the dodge needs more than the speed barrier allows: collision avoidance wins,
    # the fallback is full authority along the obstacle normal
    assert cmd.fallback
    assert cmd.accel_ned_mps2 == pytest.approx([a_nom[0], CFG.a_max_mps2, a_nom[2]], abs=0.5)
    assert cmd.accel_ned_mps2[1] == pytest.approx(CFG.a_max_mps2)


def test_the_threat_firing_again_does_not_re_latch_the_side() -> None:
    """Regression: a noisy first frame fires, the flag drops, then rises again with the
    estimate on the other side; the manoeuvre keeps its side and counts one trigger."""
    av = _avoider()
    tr = _tracks()
    _put(tr, 0, (3.6, 0.0, 0.0), (-7.0, 0.0, 0.0))         # first frame: fires
    cmd = av.step(0.0, Z, Z, Z, tr)
    assert cmd.triggered
    side = np.sign(cmd.accel_ned_mps2[1])
    tr.pos[0] = (9.9, 0.05 * side, 0.0)                      # the range is corrected: no fire
    cmd = av.step(0.01, Z, Z, Z, tr)
    assert av.obstacles[0, T.C_FIRE] == 0.0 and cmd.active
    tr.pos[0] = (3.9, 0.05 * side, 0.0)                      # fires again, other side
    cmd = av.step(0.02, Z, Z, Z, tr)
    assert av.obstacles[0, T.C_FIRE] == 1.0
    assert not cmd.triggered and np.sign(cmd.accel_ned_mps2[1]) == side
    assert av.counters["triggers"] == 1


def test_a_noisy_estimate_never_reverses_the_side() -> None:
    av = _avoider()
    tr = _tracks()
    _put(tr, 0, (6.0, 0.02, 0.0), (-6.0, 0.0, 0.0))         # nearly dead centre
    t0, cmd = _trigger(av, tr)
    side = np.sign(cmd.escape_ned[1])
    for k in range(1, 30):                                   # +-0.3 m about the centre
        tr.pos[0] = (tr.pos[0, 0] - 0.06, 0.3 * (-1) ** k, 0.0)
        cmd = av.step(t0 + 0.01 * k, Z, Z, Z, tr)
        assert np.sign(cmd.escape_ned[1]) == side
        assert np.sign(cmd.accel_ned_mps2[1]) in (side, 0.0)
    assert av.counters["threat_rows_passing_behind"] == 0


def test_a_threat_found_passing_behind_the_escape_is_not_chased() -> None:
    """A 2 m pass-by first seen on the wrong side: once its miss lies beyond R_sum on
    the far side of the escape (by more than its std), its row would have the vehicle
    race the ball across its own path. It gets no row: no push towards it."""
    av = _avoider(max_retreat_deg=0.0)          # the normal: across the line of sight
    tr = _tracks()
    _put(tr, 0, (6.0, 0.02, 0.0), (-6.0, 0.0, 0.0))
    t0, cmd = _trigger(av, tr)
    side = np.sign(cmd.escape_ned[1])
    assert cmd.accel_ned_mps2[1] * side > 10.0               # the push, before
    v_e = np.array([0.0, 0.5 * side, 0.0])                   # moving to the escape side
    # the estimate converges: the ball drifts onto the escape side, 2 m away at CA
    tr.vel[0] = (-6.0, 4.0 * side, 0.0)
    tr.pos[0] = (4.0, 0.0, 0.0)
    cmd = av.step(t0 + 0.01, Z, v_e, Z, tr)
    assert av.counters["threat_rows_passing_behind"] == 1
    assert cmd.active and cmd.threats == 1                   # still remembered
    assert cmd.accel_ned_mps2[1] * side <= 1e-9               # but no longer chased


def test_a_threat_passing_behind_holds_the_manoeuvre_and_its_side() -> None:
    """The row left out is no end of the manoeuvre: while the threat has not passed it
    stays, and when the estimate swings back to a collision course (a young track's
    cross-range velocity, turned by one wrong position) the push resumes on the side
    chosen first, with no new trigger (letter radar, head-on-3 throw 11: the manoeuvre
    ended at t_min and the next fire chose the side across the ball's path)."""
    av = _avoider(max_retreat_deg=0.0)
    tr = _tracks()
    _put(tr, 0, (6.0, 0.02, 0.0), (-3.0, 0.0, 0.0))
    t0, cmd = _trigger(av, tr)
    side = np.sign(cmd.escape_ned[1])
    v_e = np.array([0.0, 0.5 * side, 0.0])
    tr.vel[0] = (-3.0, 4.0 * side, 0.0)                    # swung: passing behind
    t = t0
    for k in range(1, int(round(1.5 * CFG.hold_min_s / 0.01))):
        t = t0 + 0.01 * k
        tr.pos[0] = (6.0 - 3.0 * (t - t0), 0.0, 0.0)
        cmd = av.step(t, Z, v_e, Z, tr)
        assert cmd.active and cmd.threats == 1
        assert cmd.accel_ned_mps2[1] * side <= 1e-9
    assert t - t0 > CFG.hold_min_s
    tr.vel[0] = (-3.0, 0.0, 0.0)                           # back on a collision course
    cmd = av.step(t + 0.01, Z, v_e, Z, tr)
    assert not cmd.triggered and av.counters["triggers"] == 1
    assert cmd.accel_ned_mps2[1] * side > 1.0


def test_a_decision_that_may_not_start_takes_no_threat_and_starts_nothing() -> None:
    """Issue 19 item 5: a frame that waited too long in the receive buffer updates the
    tracks, but on it the barrier neither starts a manoeuvre nor takes a new threat
    (nor restarts the hold); the firing edge is kept for the next call that may."""
    av = _avoider()
    tr = _tracks()
    _put(tr, 0, (9.0, 0.05, 0.0), (-7.0, 0.0, 0.0))
    t_fire, _ = _trigger(_avoider(), _copy(tr))         # when it would fire
    start = tr.pos.copy()
    t = 0.0
    while t <= t_fire + 0.05:                            # past the firing time, stale
        tr.pos[:] = start + tr.vel * t
        cmd = av.step(t, Z, Z, Z, tr, may_start=False)
        assert not cmd.active and not cmd.triggered and cmd.threats == 0
        t += 0.01
    assert av.counters["triggers"] == 0 and av.counters["obstacles_firing"] > 0
    tr.pos[:] = start + tr.vel * t
    cmd = av.step(t, Z, Z, Z, tr)                        # the next fresh frame starts it
    assert cmd.active and cmd.triggered and cmd.threats == 1
    t_start = t
    # in the manoeuvre, a second ball fires on stale frames: no threat, no new hold
    _put(tr, 1, (8.0, -3.0, 0.0), (-6.0, 2.4, 0.0))
    second = tr.pos[1].copy()
    for _ in range(40):
        t += 0.01
        tr.pos[:] = start + tr.vel * t
        tr.pos[1] = second + tr.vel[1] * (t - t_start)
        cmd = av.step(t, Z, Z, Z, tr, may_start=False)
        assert not cmd.triggered and cmd.threats <= 1
    assert av.counters["triggers"] == 1
    assert av._state[L.S_T_START] == t_start             # the hold was not restarted
    firing = av.obstacles[1, T.C_FIRE] > 0.5
    t += 0.01
    tr.pos[:] = start + tr.vel * t
    tr.pos[1] = second + tr.vel[1] * (t - t_start)
    cmd = av.step(t, Z, Z, Z, tr)                        # fresh again: it becomes a threat
    assert firing and av.obstacles[1, T.C_FIRE] > 0.5
    assert cmd.triggered and cmd.threats == 2 and av._state[L.S_T_START] == t


def _copy(tr: TrackArrays) -> TrackArrays:
    out = TrackArrays(tr.status.shape[0])
    for name in ("status", "track_id", "pos", "vel", "acc", "cov"):
        getattr(out, name)[:] = getattr(tr, name)
    return out


# ----------------------------------------------------------------- the flight volume
CORRIDOR = dict(volume_min_ned_m=(-1000.0, -2.0, -1000.0),
                volume_max_ned_m=(1000.0, 2.0, 1000.0))


def test_a_face_of_the_volume_bounds_the_acceleration_towards_it() -> None:
    """h = D - v t_act - v^2 / (2 a_lat), dh/dt >= -gamma h: near the face and moving
    towards it the command brakes, whatever the escape wants; far from it the actuator
    box is all there is."""
    av = _avoider(**CORRIDOR)
    tr = _tracks()
    _put(tr, 0, (9.0, -0.1, 0.0), (-7.0, 0.0, 0.0))      # aimed a little left: escape right
    t, cmd = _trigger(av, tr)
    assert cmd.escape_ned[1] > 0.0 and not cmd.volume_limited
    face = 2.0 - CFG.r_ego_m
    t_act = CFG.actuation_delay_s + CFG.actuation_lag_s
    for e, v in ((0.5, 1.0), (1.0, 2.5), (1.3, 1.0), (1.45, 0.5)):
        t += 0.01
        tr.pos[0, 0] -= 0.07
        cmd = av.step(t, (0.0, e, 0.0), (0.0, v, 0.0), Z, tr)
        h_b = (face - e) - v * t_act - v * v / (2.0 * CFG.lateral_accel_mps2)
        bound = (CFG.volume_gain_per_s * h_b - v) / (t_act + v / CFG.lateral_accel_mps2)
        bound = max(bound, -CFG.a_max_mps2)
        assert cmd.accel_ned_mps2[1] <= min(bound, CFG.a_max_mps2) + 1e-9
        if bound < CFG.a_max_mps2:
            assert cmd.volume_limited
    assert cmd.accel_ned_mps2[1] < 0.0                    # braking before the face
    assert av.counters["steps_bounded_by_the_volume"] >= 1


def test_with_no_room_on_its_side_the_escape_takes_the_other() -> None:
    """0.3 m from the right face, a ball that would send the vehicle right: it goes left."""
    av = _avoider(**CORRIDOR)
    tr = _tracks()
    ego = np.array([0.0, 1.2, 0.0])
    _put(tr, 0, (9.0, 1.1, 0.0), (-7.0, 0.0, 0.0))       # 0.1 m left of the vehicle
    free = _avoider()                                      # the same throw, no volume
    tr_free = _tracks()
    _put(tr_free, 0, (9.0, 1.1, 0.0), (-7.0, 0.0, 0.0))
    for a, trk in ((av, tr), (free, tr_free)):
        start = trk.pos.copy()
        for k in range(200):
            trk.pos[:] = start + trk.vel * 0.01 * k
            if a.step(0.01 * k, ego, Z, Z, trk).triggered:
                break
    assert free.command.escape_ned[1] > 0.0                # towards the face
    assert av.command.escape_ned[1] < 0.0                  # away from it
    assert av.counters["sides_taken_for_room"] == 1


@settings(max_examples=300, deadline=None)
@given(e=st.floats(-1.9, 1.9), v=st.floats(-6.0, 6.0), miss=st.floats(-1.0, 1.0),
       speed=st.floats(3.0, 9.0), a_nom=st.floats(-5.0, 5.0))
def test_property_no_command_of_a_manoeuvre_leaves_the_volumes_box(e, v, miss, speed,
                                                                    a_nom) -> None:
    """Feasible, unconverged or fallback: the command is finite, within the actuator
    box, and within the faces' bounds of its own step."""
    av = _avoider(**CORRIDOR)
    tr = _tracks()
    _put(tr, 0, (4.0, e + miss, 0.0), (-speed, 0.0, 0.0))
    for k in range(5):
        tr.pos[0, 0] -= speed * 0.01
        cmd = av.step(0.01 * k, (0.0, e, 0.0), (0.0, v, 0.0), (0.0, a_nom, 0.0), tr)
        assert np.all(np.isfinite(cmd.accel_ned_mps2))
        assert np.all(np.abs(cmd.accel_ned_mps2) <= CFG.a_max_mps2 + 1e-9)
        if cmd.active:
            lo, hi = av._box
            assert np.all(cmd.accel_ned_mps2 >= lo - 1e-9)
            assert np.all(cmd.accel_ned_mps2 <= hi + 1e-9)


def test_the_volume_needs_both_corners_and_room_for_the_vehicle() -> None:
    from doa_daemon.config import ConfigError, config_from_mapping

    with pytest.raises(ConfigError, match="volume_max_ned_m"):
        config_from_mapping({"avoidance": {"volume_min_ned_m": [-1, -2, -3]}})
    with pytest.raises(ConfigError, match="E: 2.5"):
        config_from_mapping({"avoidance": {"volume_min_ned_m": [-10, 2, -10],
                                           "volume_max_ned_m": [10, 2.5, 10]}})
    ok = config_from_mapping({"avoidance": CORRIDOR}).avoidance
    assert ok.volume and not Config().avoidance.volume
