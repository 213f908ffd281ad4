"""Closed loop with the real chain: the campaign's pieces, and avoidance judged on it.

The default suite runs a bounded version of the acceptance (20 throws on the rows
that decide it); ``make test-campaign`` runs the acceptance at 100 throws a row
(``-m campaign``), the figures of the README's table
(``benchmarks/results/sim_acceptance.md``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from doa_daemon.cli import main
from doa_daemon.config import Config
from doa_daemon.evaluation.truth import read_truth
from doa_daemon.sim.campaign import (
    BALLS,
    SCENARIOS,
    VEHICLE_MODELS,
    Scenario,
    SimSettings,
    _make_throws,
    _settling,
    corridor,
    run_campaign,
    run_throw,
    sim_settings,
    slower,
)
from doa_daemon.sim.vehicle import PX4_SITL

CFG = Config()
#: the clean radar (a ball in range seen in every frame) with PX4's ego streams
CLEAN = sim_settings("clean")


# -------------------------------------------------------------------- the pieces
def test_slower_scales_every_lag_up_and_every_limit_down() -> None:
    p = slower(PX4_SITL, 1.3)
    assert p.dead_time_s == pytest.approx(1.3 * PX4_SITL.dead_time_s)
    assert p.tilt_time_constant_s == pytest.approx(1.3 * PX4_SITL.tilt_time_constant_s)
    assert p.tilt_rate_max_rps == pytest.approx(PX4_SITL.tilt_rate_max_rps / 1.3)
    assert p.a_max_mps2 == pytest.approx(PX4_SITL.a_max_mps2 / 1.3)
    with pytest.raises(ValueError):
        slower(PX4_SITL, 0.9)


@pytest.mark.parametrize("name", ["head-on-5", "side-45", "pass-by-2", "pass-by-3",
                                  "two-balls", "two-balls-opposite", "forward-1"])
def test_throws_go_where_their_scenario_says(name) -> None:
    sc = SCENARIOS[name]
    settings = SimSettings()
    pos0 = np.asarray(settings.hover_ned_m)
    vel0 = np.array([sc.forward_mps, 0.0, 0.0])
    for i in range(20):
        rng = np.random.default_rng([7, i])
        throws = _make_throws(sc, rng, settings, pos0, vel0)
        assert len(throws) == sc.balls
        for th in throws:
            # the miss against the vehicle flying its nominal path (constant velocity)
            t = np.linspace(th.t0_s, th.t0_s + 3.0, 3001)
            ball = th.start_ned_m + np.outer(t - th.t0_s, th.velocity_ned_mps)
            miss = np.min(np.linalg.norm(ball - (pos0 + np.outer(t, vel0)), axis=1))
            if sc.threat:
                assert miss <= sc.aim_error_m + 1e-3
            else:
                assert miss == pytest.approx(sc.miss_m, abs=1e-3)   # a 1 ms grid
            start_range = np.linalg.norm(th.start_ned_m - (pos0 + vel0 * th.t0_s))
            assert sc.start_distance_m[0] - 0.1 <= start_range <= sc.start_distance_m[1] + 1.0


def test_the_opposite_pair_comes_from_both_sides_at_unequal_speeds_and_gaps() -> None:
    sc = SCENARIOS["two-balls-opposite"]
    settings = SimSettings()
    pos0 = np.asarray(settings.hover_ned_m)
    sides, gaps, speed_gaps = set(), [], []
    for i in range(40):
        first, second = _make_throws(sc, np.random.default_rng([3, i]), settings, pos0,
                                     np.zeros(3))
        for th, sign in ((first, -1), (second, 1)):
            az = math.degrees(math.atan2(*(th.start_ned_m - pos0)[1::-1]))
            assert 17.0 <= sign * az <= 43.0           # (the aim error: 0.15 m at 4-6 m)
            sides.add(sign)
        gaps.append(second.t0_s - first.t0_s)
        speed_gaps.append(abs(second.speed_mps - first.speed_mps))
    assert sides == {-1, 1}
    assert 0.0 <= min(gaps) and max(gaps) <= 0.3 and max(gaps) > 0.2
    assert max(speed_gaps) > 1.5


def test_a_throw_is_the_same_for_the_same_seed_and_differs_for_another() -> None:
    a = run_throw(CFG, SCENARIOS["head-on-5"], PX4_SITL, 11, 3)
    b = run_throw(CFG, SCENARIOS["head-on-5"], PX4_SITL, 11, 3)
    c = run_throw(CFG, SCENARIOS["head-on-5"], PX4_SITL, 12, 3)
    # d_crit uses the measured t_end (the simulating machine's stage times): not repeatable
    a.d_crit_m = b.d_crit_m = 0.0
    assert dataclasses.asdict(a) == dataclasses.asdict(b)
    assert a.d_s_m != c.d_s_m


def test_without_evasion_every_threat_hits_and_the_oracle_saves_the_slow_ones() -> None:
    """The loop is judged against something: the same throws flown without evasion
    (the vehicle holds its position) hit; a perfect step at first detection (the
    oracle) saves a 3 m/s throw by far and an 8.4 m/s one barely or not."""
    for name in ("head-on-3", "head-on-5", "side-45"):
        for i in range(3):
            out = run_throw(CFG, SCENARIOS[name], PX4_SITL, 5, i, evade=False, settings=CLEAN)
            assert out.collided and out.saveable and not out.triggered
            assert run_throw(CFG, SCENARIOS[name], PX4_SITL, 5, i,
                             settings=CLEAN).d_s_m > out.d_s_m + 0.5
    slow = run_throw(CFG, SCENARIOS["head-on-3"], PX4_SITL, 5, 0, settings=CLEAN)
    fast = run_throw(CFG, SCENARIOS["head-on-8.4"], PX4_SITL, 5, 0, settings=CLEAN)
    assert slow.oracle_d_s_m > 2.0 > fast.oracle_d_s_m


def test_a_recorded_throw_replays_and_its_truth_reads_back(tmp_path, capsys) -> None:
    path = tmp_path / "throw.rec"
    out = run_throw(CFG, SCENARIOS["head-on-5"], PX4_SITL, 2026, 1, record_path=path)
    truth = read_truth(path.with_name(path.name + ".truth.csv"))
    assert truth.throws == [0] and len(truth.vehicle_t_s) > 100
    assert main(["--replay", str(path), "--quiet"]) == 0      # bit for bit
    assert "identical, bit for bit" in capsys.readouterr().out
    assert out.frames > 50


def test_sim_cli_prints_the_table_and_json(capsys) -> None:
    assert main(["sim", "--throws", "2", "--scenario", "head-on-5", "--vehicle", "px4",
                 "--jobs", "1"]) == 0
    text = capsys.readouterr().out
    assert "| head-on-5 | px4 | 2 |" in text
    assert main(["sim", "--throws", "1", "--scenario", "pass-by-3", "--vehicle", "ideal",
                 "--jobs", "1", "--json"]) == 0
    import json

    data = json.loads(capsys.readouterr().out)
    assert data["rows"][0]["scenario"] == "pass-by-3" and len(data["throws_detail"]) == 1
    assert main(["sim", "--throws", "1", "--scenario", "head-on-5", "--vehicle", "px4",
                 "--jobs", "1", "--corridor", "4", "--tail", "2"]) == 0
    text = capsys.readouterr().out
    assert "farthest outside the volume (m)" in text and "at rest / back" in text
    with pytest.raises(SystemExit) as info:
        main(["sim", "--throws", "0"])
    assert info.value.code == 2
    assert "must be at least 1" in capsys.readouterr().err


def test_rest_and_back_are_timed_from_the_pass() -> None:
    """A dodge out to 1 m and back, sampled at 1 ms: at rest once the speed has stayed
    below rest_speed_mps for rest_dwell_s, back once it stays within back_radius_m."""
    settings = SimSettings()
    step = 0.001
    t = np.arange(0.0, 6.0, step)
    # out at 2 m/s until 1.5 s (past at 1.0 s), brake to rest at 2.0 s, hold until 2.5 s,
    # back at 1 m/s until 3.5 s, then still
    y = np.interp(t, [0.0, 1.0, 1.5, 2.0, 2.5, 3.5, 6.0],
                  [0.0, 0.0, 0.5, 1.0, 1.0, 0.0, 0.0])
    traj = np.stack([np.zeros_like(t), y, np.full_like(t, -1.5)], axis=1)
    rest_s, back_s = _settling(traj, np.abs(y), step, 1.0, settings)
    assert rest_s == pytest.approx(1.0, abs=0.002)        # still from 2.0 s
    assert back_s == pytest.approx(2.3, abs=0.002)        # within 0.2 m from 3.3 s
    never = _settling(traj[:2500], np.abs(y[:2500]), step, 1.0, settings)
    assert never[0] == pytest.approx(1.0, abs=0.002) and math.isnan(never[1])


def test_the_excursion_covers_its_window_however_short_the_tail() -> None:
    """A pass-by passes about a second after its release and its escape goes on: the run
    lasts the whole excursion window (3 s after the release) whatever tail_s says, so the
    excursion is the same as flown with a long tail (before, it stopped tail_s after the
    pass and reported what the vehicle had reached by then)."""
    long_tail = dataclasses.replace(CLEAN, tail_s=4.0)
    triggered = 0
    for index in range(3):
        short = run_throw(CFG, SCENARIOS["pass-by-3"], PX4_SITL, 2026, index, settings=CLEAN)
        full = run_throw(CFG, SCENARIOS["pass-by-3"], PX4_SITL, 2026, index,
                         settings=long_tail)
        assert short.excursion_m == pytest.approx(full.excursion_m, abs=1e-9), index
        triggered += short.triggered
    assert triggered >= 1


# ------------------------------------------------- avoidance judged in closed loop
def _rows(vehicle: str, names: list[str], throws: int, settings: SimSettings = CLEAN,
          **kw) -> dict[str, object]:
    rows, _ = run_campaign(CFG, [SCENARIOS[n] for n in names], vehicle, throws, 2026,
                           settings=settings, **kw)
    return {r.scenario: r for r in rows}


def test_bounded_acceptance_letter() -> None:
    """20 throws a row with the letter's radar and PX4's ego streams, the ego state also
    lagging 100 ms: at least 90 % of the throws a perfect controller could still save
    from the first detection are saved, none is touched at 3 m/s, and the static world
    makes at most one manoeuvre a row and, lagging, half a track a throw. (At 3 m/s the
    letter's radar loses the ball for half a second in a few throws; the trigger plans
    for the next look, avoidance.look_gap_s: 0 of 100 touch in the campaign tier.)"""
    rows = _rows("px4", ["head-on-3", "head-on-5", "side-45"], 20, sim_settings())
    for r in rows.values():
        assert r.saveable_avoided_rate >= 0.9, r
        assert r.spurious_triggers <= 1, r
    assert rows["head-on-3"].collisions == 0
    lag = _rows("px4", ["head-on-5"], 20, sim_settings(ego_lag_s=0.1))["head-on-5"]
    assert lag.other_tracks_per_throw <= 0.5 and lag.spurious_triggers <= 1, lag


def test_bounded_acceptance_px4() -> None:
    """20 throws a row against the PX4-like vehicle with the clean radar (the rows of
    the clean world; 100 throws in the campaign tier). Deterministic: seeded throws on a
    virtual clock."""
    rows = _rows("px4", ["head-on-5", "head-on-6.5", "side-45", "forward-1", "two-balls"], 20)
    assert rows["head-on-5"].collisions == 0
    for name in ("side-45", "forward-1", "two-balls"):
        assert rows[name].saveable_avoided_rate >= 0.9, rows[name]
    # 6.5 m/s: the 100-throw figure is 88 %, its losses mostly the side chosen before the
    # ball's cross-range velocity is observable
    fast = rows["head-on-6.5"]
    assert fast.saveable_avoided_rate >= 0.8, fast
    assert fast.side_saveable >= fast.saveable_avoided
    for r in rows.values():
        assert r.triggers == r.n and r.ended_before_pass == 0, r


def test_bounded_acceptance_ideal_and_slower() -> None:
    rows = _rows("ideal", ["head-on-6.5", "head-on-8.4", "two-balls"], 20)
    for r in rows.values():
        assert r.collisions == 0, r
    base = _rows("px4", ["side-45", "two-balls"], 20)
    slow = _rows("px4", ["side-45", "two-balls"], 20, slower_factor=1.3)
    for name in ("side-45", "two-balls"):
        assert (base[name].saveable_avoided_rate - slow[name].saveable_avoided_rate
                <= 0.10), (base[name], slow[name])
        assert slow[name].model_warnings == slow[name].triggers   # told it is slower
        assert base[name].model_warnings == 0


@pytest.fixture(scope="module")
def acceptance():
    from doa_daemon.sim.acceptance import run_acceptance

    verdicts, _ = run_acceptance(CFG, 100, 2026)
    return {(v.criterion.vehicle, v.criterion.scenario, v.criterion.metric): v
            for v in verdicts}


def _criterion_params():
    from doa_daemon.sim.acceptance import CRITERIA

    # Criteria the shipped avoider does not meet, each with the reason measured; strict:
    # a change that meets one fails here until the README and this list are updated.
    letter = ("the letter's radar sees a ball in a few frames only and places it 0.2-0.5 m "
              "off: from its first detection {saveable} of 100 throws were saveable by any "
              "controller at all, and {lost} of those were lost")
    open_ = {
        ("px4 letter", "head-on-5"): letter.format(saveable=94, lost=1),
        ("px4 letter", "side-45"): letter.format(saveable=92, lost=1),
        ("px4 clean", "pass-by-3"): "a ball faster than ~5 m/s first seen at 4-6 m must be "
        "evaded before its miss is observable: 96 % triggers, 90 % below 5 m/s",
        ("px4 clean", "pass-by-2"): "2 m is inside the letter's risk zone (R_sum + "
        "theta/sqrt(alpha) + c_alpha sigma = 1.3 m + 2.7 sigma) with the radar's "
        "cross-range sigma",
    }
    for c in CRITERIA:
        reason = open_.get((c.vehicle, c.scenario))
        marks = [pytest.mark.xfail(reason=reason, strict=True)] if reason else []
        yield pytest.param(c, marks=marks, id=f"{c.vehicle}-{c.scenario}-{c.metric}")


@pytest.mark.campaign
@pytest.mark.parametrize("criterion", list(_criterion_params()))
def test_the_acceptance_criteria(acceptance, criterion) -> None:
    v = acceptance[(criterion.vehicle, criterion.scenario, criterion.metric)]
    assert v.passed, (criterion, v.value, v.detail)


def test_in_a_corridor_the_vehicle_never_leaves_it() -> None:
    """A corridor 4 m wide (+-2 m across, open along and up/down), the letter's radar, the
    px4 vehicle 30 % slower than configured and the ideal one (whose escape otherwise
    runs to 9 m): no throw takes the vehicle's centre outside it, and a dodge of 2.8 m
    median without it stays within 2 m."""
    cfg = corridor(CFG, 4.0)
    for vehicle, factor, names in (("px4", 1.3, ["head-on-5", "side-45", "two-balls"]),
                                   ("ideal", 1.0, ["head-on-6.5", "two-balls"])):
        rows, outcomes = run_campaign(cfg, [SCENARIOS[n] for n in names], vehicle, 8, 2026,
                                      slower_factor=factor,
                                      settings=dataclasses.replace(sim_settings(),
                                                                   tail_s=1.5))
        for r in rows:
            assert r.outside_volume_max_m == 0.0, r
            assert r.triggers == r.n, r
        assert all(abs(o.outside_volume_m) == 0.0 for o in outcomes)
    free = _rows("px4", ["head-on-3"], 8, sim_settings())["head-on-3"]
    held = run_campaign(cfg, [SCENARIOS["head-on-3"]], "px4", 8, 2026,
                        settings=sim_settings())[0][0]
    assert math.isnan(free.outside_volume_max_m) and held.outside_volume_max_m == 0.0
    # across it, at most 1.5 m (the centre r_ego inside the wall); along it the retreat
    assert held.excursion_median_m <= 2.0 < free.excursion_median_m


def test_after_the_pass_the_vehicle_comes_to_rest_and_back() -> None:
    """Flown 8 s past the pass (px4 vehicle, clean radar): braked to rest within 2 s of
    the pass (1.4-1.5 s measured), then back on its path, no faster than the cruise speed
    allows: the hold where it stopped, then the ~3 m of the dodge at 1 m/s."""
    rows, outcomes = run_campaign(CFG, [SCENARIOS["head-on-5"]], "px4", 6, 2026,
                                  settings=dataclasses.replace(CLEAN, tail_s=8.0))
    r = rows[0]
    assert r.collisions == 0 and r.rest_p95_s <= 2.0, r
    px4 = CFG.px4
    for o in outcomes:
        assert math.isfinite(o.back_s) and o.back_s <= 8.0, o
        shortest = (o.rest_s + px4.resume_hold_s
                    + (o.excursion_m - 0.2 - 0.3) / px4.cruise_speed_mps)   # 0.3 m: stopping
        assert o.back_s >= shortest, o


def test_brake_when_clear_holds_a_smaller_dodge_in_closed_loop() -> None:
    """avoidance.brake_when_clear (the default), the letter's radar and the px4 vehicle,
    10 head-on throws at 3 and 5 m/s: no more contact than the coasting escape, and a
    smaller excursion (at 100 throws a row 2.7-2.8 / 4.2-5.2 m against 3.5-3.8 /
    7.1 m, median / max)."""
    names = ["head-on-3", "head-on-5"]
    rows = list(_rows("px4", names, 10, sim_settings()).values())
    cfg = dataclasses.replace(CFG, avoidance=dataclasses.replace(CFG.avoidance,
                                                                 brake_when_clear=False))
    coast = {r.scenario: r for r in run_campaign(cfg, [SCENARIOS[n] for n in names], "px4",
                                                  10, 2026, settings=sim_settings())[0]}
    for r in rows:
        c = coast[r.scenario]
        assert r.collisions <= c.collisions, (r, c)
        assert r.excursion_median_m < c.excursion_median_m, (r, c)
        assert r.excursion_max_m < c.excursion_max_m, (r, c)


def test_the_side_hedges_against_the_second_ball_in_closed_loop() -> None:
    """Two balls from opposite sides (letter radar, ideal vehicle, 20 throws): the side
    chosen on the first ball alone (side_hedge_gap 1) sends the vehicle, turned back by
    the retreat, along the second ball's path in 5 of them, and the second ball catches
    it up; across the boresight (the default) it keeps clear of both (100 throws: 10 % ->
    2 % contact)."""
    cfg = Config()
    miss_side = dataclasses.replace(cfg, avoidance=dataclasses.replace(cfg.avoidance,
                                                                       side_hedge_gap=1.0))
    names = [SCENARIOS["two-balls-opposite"]]
    hedged = run_campaign(cfg, names, "ideal", 20, 2026, settings=sim_settings())[0][0]
    plain = run_campaign(miss_side, names, "ideal", 20, 2026, settings=sim_settings())[0][0]
    assert plain.collisions >= 3, plain
    assert hedged.collisions <= 1, hedged
    assert hedged.inside_r_sum < plain.inside_r_sum, (hedged, plain)


def test_pass_bys_are_reported_by_speed_band() -> None:
    from doa_daemon.sim.acceptance import format_speed_bands
    from doa_daemon.sim.campaign import ThrowOutcome

    def out(speed: float, triggered: bool, threat: bool = False) -> ThrowOutcome:
        return ThrowOutcome("pass-by-3", 0, speed, 0.06, threat, False, 3.0, True, 3.0,
                            True, triggered)

    setup = "px4 letter"
    outcomes = [(setup, out(3.0, False)), (setup, out(4.9, True)), (setup, out(5.0, True)),
                (setup, out(8.4, True)), (setup, out(6.0, True, threat=True))]
    table = format_speed_bands(outcomes).splitlines()
    assert table[0] == "| setup | row | 3-5 m/s | 5-6.5 m/s | 6.5-8.4 m/s |"
    # threats are not pass-bys; 5.0 opens the second band, 8.4 closes the last
    assert table[2:] == ["| px4 letter | pass-by-3 | 1/2 triggers | 1/1 triggers "
                         "| 1/1 triggers |"]
