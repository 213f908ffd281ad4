"""The Avoider owner: contract, stage boundary, timing, and its QP against OSQP.

The closed-loop campaigns are in test_avoidance_closed_loop.py.
"""

from __future__ import annotations

import dataclasses

import math

import numpy as np
import pytest
import scipy.sparse as sp

from doa_daemon.config import Config
from doa_daemon.pipeline.avoidance import layout as L
from doa_daemon.pipeline.avoidance import AvoidanceCommand, Avoider, TrackArrays
from doa_daemon.pipeline.latency import StageTimes
from doa_daemon.pipeline.avoidance.projection import STATUS_CONVERGED

osqp = pytest.importorskip("osqp")

CFG = Config().avoidance
Z = np.zeros(3)


def _head_on(n: int = 4) -> TrackArrays:
    tr = TrackArrays(n)
    tr.status[0] = 2
    tr.track_id[0] = 42
    tr.pos[0] = (4.0, 0.1, 0.0)
    tr.vel[0] = (-8.0, 0.0, 0.0)
    tr.cov[0] = np.diag([0.01] * 3 + [0.04] * 3)
    return tr


def test_without_a_threat_the_command_is_the_nominal() -> None:
    av = Avoider.from_config(Config())
    assert av.capacity == Config().tracker.max_tracks
    tr = TrackArrays(av.capacity)
    a_nom = np.array([1.0, -2.0, 0.5])
    cmd = av.step(0.0, Z, Z, a_nom, tr)
    assert isinstance(cmd, AvoidanceCommand)
    assert np.array_equal(cmd.accel_ned_mps2, a_nom)
    assert not cmd.active and not cmd.triggered and cmd.obstacle_id == -1
    # the nominal is clipped to the box, and counted
    cmd = av.step(0.01, Z, Z, np.array([20.0, 0.0, -30.0]), tr)
    assert np.array_equal(cmd.accel_ned_mps2, [15.0, 0.0, -15.0])
    assert av.counters["nominal_clipped"] == 1


def test_command_object_is_preallocated_and_reused() -> None:
    av = Avoider(CFG, 4)
    tr = _head_on()
    a = av.step(0.0, Z, Z, Z, tr)
    arr = a.accel_ned_mps2
    b = av.step(0.01, Z, Z, Z, tr)
    assert a is b and b.accel_ned_mps2 is arr


def test_threat_gives_an_evasive_command_with_the_contract_fields() -> None:
    av = Avoider(CFG, 4)
    st = StageTimes()
    cmd = av.step(0.0, Z, Z, Z, _head_on(), st)
    assert cmd.active and cmd.triggered and cmd.obstacle_id == 42
    # full authority, west (away from the ball's side), turned back from the ball by
    # at most max_retreat_deg
    a = cmd.accel_ned_mps2
    assert np.linalg.norm(a) == pytest.approx(CFG.a_max_mps2 * CFG.barrier_authority)
    assert a[1] < 0.0 and a[0] <= 0.0 and a[2] == 0.0
    assert math.degrees(math.atan2(-a[0], -a[1])) <= CFG.max_retreat_deg + 1e-9
    assert cmd.d_t_m == pytest.approx(np.hypot(4.0, 0.1))
    assert cmd.d_crit_m > 0 and not cmd.fallback and cmd.residual <= CFG.projection_tolerance
    for stage in ("trigger", "acbf", "projection"):
        assert st.get(stage) > 0
    assert av.counters["triggers"] == 1 and av.counters["projection_converged"] == 1


def test_a_frame_that_may_not_start_holds_the_fire_for_the_next_one() -> None:
    """may_start False (the frame waited too long, say): no threat, no manoeuvre,
    counted; the next frame that may starts it (the fire counts as a rising edge
    there). A manoeuvre in force is not stopped by such a frame."""
    av = Avoider(CFG, 4)
    tr = _head_on()
    cmd = av.step(0.0, Z, Z, Z, tr, may_start=False)
    assert not cmd.active and not cmd.triggered
    assert av.counters["fires_held_distrusted"] == 1 and av.counters["triggers"] == 0
    cmd = av.step(0.01, Z, Z, Z, tr)
    assert cmd.active and cmd.triggered and cmd.obstacle_id == 42
    cmd = av.step(0.02, Z, Z, Z, tr, may_start=False, ego_trusted=False)
    assert cmd.active and not cmd.triggered


@pytest.mark.parametrize("trusted_updates", [1, 2, 3])
def test_a_track_updated_on_distrusted_frames_needs_trusted_updates_to_start(
        trusted_updates) -> None:
    """A track whose velocity the untrusted frames made (updated while the ego check
    distrusted them) starts a manoeuvre only after ``trusted_updates`` updates on frames that
    may; frames without an update do not count, and a new untrusted update starts the
    count again. Its id carries the debt: a re-identified track (another slot) owes it
    still."""
    cfg = dataclasses.replace(CFG, trusted_updates=trusted_updates)
    av = Avoider(cfg, 4)
    tr = _head_on()
    tr.pos[0] = (20.0, 0.1, 0.0)
    t = 0.0
    for h in (1, 2, 3):                  # born and updated while distrusted
        tr.hits[0] = h
        assert not av.step(t, Z, Z, Z, tr, ego_trusted=False).active
        t += 0.01
    tr.pos[0] = (4.0, 0.1, 0.0)          # now it would fire
    cmd = av.step(t, Z, Z, Z, tr)        # trusted, but not updated: still owes all
    assert not cmd.active
    # the track moves to another slot, as a re-identified one does, keeping its id
    tr.status[2], tr.track_id[2], tr.hits[2] = tr.status[0], tr.track_id[0], tr.hits[0]
    tr.pos[2], tr.vel[2], tr.cov[2] = tr.pos[0], tr.vel[0], tr.cov[0]
    tr.status[0] = 0
    for k in range(1, trusted_updates):
        t += 0.01
        tr.hits[2] += 1
        assert not av.step(t, Z, Z, Z, tr).active, k
    t += 0.01
    tr.hits[2] += 1
    cmd = av.step(t, Z, Z, Z, tr)
    assert cmd.active and cmd.triggered and cmd.obstacle_id == 42
    assert av.counters["fires_held_distrusted"] == trusted_updates


def test_a_track_of_trusted_frames_is_never_held() -> None:
    """A ball tracked on trusted frames fires at once, even on the first frame after
    frames that were distrusted but did not update it."""
    av = Avoider(CFG, 4)
    other = _head_on()
    other.pos[0] = (20.0, 0.1, 0.0)
    other.hits[0] = 1
    av.step(0.0, Z, Z, Z, other, ego_trusted=False)   # another track, distrusted
    tr = _head_on()
    tr.track_id[0] = 43
    tr.hits[0] = 1
    cmd = av.step(0.01, Z, Z, Z, tr)
    assert cmd.active and cmd.triggered and cmd.obstacle_id == 43
    assert av.counters["fires_held_distrusted"] == 0


def test_an_obstacle_slower_than_the_least_speed_is_no_threat() -> None:
    """Moving like the static world (0.8 m/s over the ground, under
    min_obstacle_speed_mps): its loss and timing would fire, it does not."""
    av = Avoider(CFG, 4)
    tr = _head_on()
    tr.pos[0] = (1.5, 0.1, 0.0)
    tr.vel[0] = (-0.8, 0.0, 0.0)
    cmd = av.step(0.0, Z, Z, Z, tr)
    assert not cmd.active and av.counters["obstacles_too_slow"] == 1
    tr.vel[0] = (-1.2, 0.0, 0.0)
    assert av.step(0.01, Z, Z, Z, tr).triggered


def test_non_finite_inputs_are_counted_and_never_leave_the_stage() -> None:
    av = Avoider(CFG, 4)
    tr = _head_on()
    cmd = av.step(0.0, Z, Z, np.array([np.nan, 0.0, 0.0]), tr)
    assert av.counters["nonfinite_nominal"] == 1 and np.all(np.isfinite(cmd.accel_ned_mps2))
    held = cmd.accel_ned_mps2.copy()
    assert cmd.active
    # a bad ego sample during a manoeuvre keeps the last evasive command
    cmd = av.step(0.01, np.array([np.inf, 0, 0]), Z, Z, tr)
    assert av.counters["nonfinite_ego"] == 1
    assert np.array_equal(cmd.accel_ned_mps2, held) and not cmd.triggered
    # and when idle it passes the (sanitised) nominal
    av.reset()
    cmd = av.step(0.0, Z, np.array([0, np.nan, 0]), np.array([1.0, 0, 0]), TrackArrays(4))
    assert np.array_equal(cmd.accel_ned_mps2, [1.0, 0.0, 0.0])


def test_too_many_track_slots_is_a_programming_error() -> None:
    with pytest.raises(ValueError, match="sized for 4"):
        Avoider(CFG, 4).step(0.0, Z, Z, Z, TrackArrays(5))


def test_warm_up_leaves_a_clean_state() -> None:
    av = Avoider(CFG, 4)
    av.warm_up()
    assert all(v == 0 for v in av.counters.values())
    assert not av.command.active and av.command.d_t_m == 0.0


def _osqp_a_space(a_nom, rows_g, rows_h, v_e, lateral: bool):
    """min |a - a_nom|^2 over the QP the avoider builds, written in a itself."""
    d = 2 if lateral else 3
    A, lo, hi = [], [], []
    for g, h in zip(rows_g, rows_h, strict=True):       # rows in u = a[:d] - a_nom[:d]
        row = np.zeros(3)
        row[:d] = g[:d]
        A.append(row)
        lo.append(h + row @ a_nom)
        hi.append(np.inf)
    if lateral:                                           # a_D = a_nom_D
        A.append(np.array([0.0, 0.0, 1.0]))
        lo.append(a_nom[2])
        hi.append(a_nom[2])
    m = osqp.OSQP()
    m.setup(sp.identity(3, format="csc"), -a_nom, sp.csc_matrix(np.array(A)),
            np.array(lo), np.array(hi), eps_abs=1e-10, eps_rel=1e-10, polishing=True,
            verbose=False, max_iter=200000)
    r = m.solve(raise_error=False)
    return r.x, r.info.status


@pytest.mark.parametrize("lateral", [True, False])
def test_avoider_command_equals_osqp_on_random_scenes(lateral: bool) -> None:
    cfg = dataclasses.replace(CFG, lateral_only=lateral)
    rng = np.random.default_rng(5 if lateral else 6)
    compared = runs = infeasible = budget = 0
    for _ in range(400):
        av = Avoider(cfg, 8)
        tr = TrackArrays(8)
        k = int(rng.integers(1, 6))
        for i in range(k):
            tr.status[i] = 2
            tr.track_id[i] = i + 1
            direction = rng.normal(size=3)
            direction[2] *= 0.3
            direction /= np.linalg.norm(direction)
            tr.pos[i] = direction * rng.uniform(1.5, 6.0)
            tr.vel[i] = -direction * rng.uniform(3.0, 9.0) + rng.normal(0, 0.5, 3)
            tr.cov[i] = np.diag(np.r_[rng.uniform(0.001, 0.1, 3), rng.uniform(0.01, 1, 3)])
        v_e = rng.normal(0, 2.0, 3)
        a_nom = rng.uniform(-5, 5, 3)
        cmd = av.step(0.0, Z, v_e, a_nom, tr)
        if not cmd.active:
            continue
        runs += 1
        m = int(av._bout[L.O_ROWS])
        # the QP corrects the manoeuvre's own nominal (the brake, with brake_when_clear)
        ref, status = _osqp_a_space(cmd.nominal_ned_mps2.copy(), av._g[:m], av._h[:m], v_e,
                                    lateral)
        assert np.all(np.abs(cmd.accel_ned_mps2) <= CFG.a_max_mps2)
        if status == "primal infeasible":
            # several threats each need full authority in different directions
            assert cmd.fallback
            infeasible += 1
            continue
        assert status == "solved"
        if cmd.fallback:
            budget += 1
        elif av.last_status == STATUS_CONVERGED:
            assert np.abs(cmd.accel_ned_mps2 - ref).max() <= 1e-6
            compared += 1
    print(f"\navoider QPs (lateral={lateral}): {runs} active random scenes with 1-5 "
          f"obstacles; {infeasible} infeasible (fallback by necessity), {compared} "
          f"converged and equal to OSQP, {budget} feasible but over the 15-iteration "
          f"budget ({budget / max(runs - infeasible, 1):.1%} of the feasible ones)")
    assert compared >= 50
