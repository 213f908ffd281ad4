"""Closed-loop throw campaigns: the avoider against a hovering vehicle (done-when).

Vehicle: a double integrator with a_max 15 m/s^2 and a dead time drawn in 60-100
ms (:mod:`doa_daemon.sim.vehicle`). Throws from 5 m at 3-8.4 m/s (uniform), from
within +-17 deg azimuth and +-9 deg elevation of the radar's boresight
(:func:`doa_daemon.sim.throw.random_throw`). Tracks come from the test-side
reference EKF on positions with the letter's noise (0.2 m cross-range, 0.5 m
along the line of sight, 0.5 m vertical) and on the radial velocity
(tests/closed_loop_harness.py). Seeded; the summaries are printed and carried in
the assertion messages.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from closed_loop_harness import run_throw, summarise

from doa_daemon.config import Config
from doa_daemon.pipeline.avoidance import Avoider
from doa_daemon.sim.throw import random_throw
from doa_daemon.sim.vehicle import (
    DOUBLE_INTEGRATOR,
    PX4_SITL,
    effective_lag_s,
    time_to_displace_s,
)

CFG = Config()
R_SUM = CFG.avoidance.r_sum_m
DEAD_TIME_S = (0.06, 0.10)


@pytest.fixture(scope="module")
def avoider() -> Avoider:
    av = Avoider.from_config(CFG)
    av.warm_up()
    return av


def campaign(av: Avoider, n: int, seed: int, *, miss_m: float = 0.0,
             vehicle=DOUBLE_INTEGRATOR, speed_range=(3.0, 8.4), gravity: float = 0.0):
    results = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        throw = random_throw(rng, np.zeros(3), miss_m=miss_m, speed_range_mps=speed_range,
                             gravity_mps2=gravity)
        veh = vehicle.with_dead_time(rng.uniform(*DEAD_TIME_S))
        results.append(run_throw(throw, av, veh, rng))
    return results


def _report(title: str, summary: dict) -> str:
    text = title + "\n" + "\n".join(f"  {k}: {v}" for k, v in summary.items())
    print("\n" + text)
    return text


def _run_head_on(av: Avoider, n: int, seed: int) -> None:
    results = campaign(av, n, seed)
    s = summarise(results, R_SUM)
    text = _report(f"head-on throws ({n}), double integrator, dead time 60-100 ms", s)
    assert s["safe_rate"] >= 0.98, text
    assert s["trigger_rate"] == 1.0, text
    trig = [r for r in results if r.triggered]
    assert all(r.d_t_m > r.d_crit_m for r in trig), text      # d_t > d_crit (section III)


def _run_pass_by(av: Avoider, n: int, seed: int) -> None:
    results = campaign(av, n, seed, miss_m=3.0)
    s = summarise(results, R_SUM)
    text = _report(f"3 m pass-by throws ({n})", s)
    assert 1.0 - s["trigger_rate"] >= 0.95, text


def test_head_on_throws_are_avoided_in_98_percent(avoider) -> None:
    _run_head_on(avoider, 500, seed=2026)


def test_three_metre_pass_bys_trigger_nothing_in_95_percent(avoider) -> None:
    _run_pass_by(avoider, 500, seed=3026)


def test_ballistic_throws_are_avoided(avoider) -> None:
    """Gravity on (a ball needs >= 7 m/s to reach 5 m); the EKF is still CV."""
    results = campaign(avoider, 100, seed=4026, speed_range=(7.5, 8.4), gravity=9.80665)
    s = summarise(results, R_SUM)
    text = _report("ballistic head-on throws (100), 7.5-8.4 m/s", s)
    assert s["safe_rate"] >= 0.95, text


def test_with_the_px4_sitl_lag_the_feasible_throws_are_avoided() -> None:
    """The SITL-fitted tilt lag (px4-offboard.md) makes fast throws physically unavoidable.

    An oracle that commands full lateral authority at release dodges a throw iff the
    vehicle can move R_sum before the closest approach. The avoider (told the
    vehicle's effective lag) must save most of the throws the oracle can.
    """
    lag = effective_lag_s(PX4_SITL, CFG.avoidance.a_max_mps2, R_SUM)
    av = Avoider(dataclasses.replace(CFG.avoidance, actuation_lag_s=lag),
                 CFG.tracker.max_tracks)
    results = campaign(av, 200, seed=5026, vehicle=PX4_SITL)
    feasible = []
    for i, r in enumerate(results):
        rng = np.random.default_rng([5026, i])
        throw = random_throw(rng, np.zeros(3))
        veh = PX4_SITL.with_dead_time(rng.uniform(*DEAD_TIME_S))
        t_ca, _ = throw.closest_approach(np.zeros(3))
        feasible.append(time_to_displace_s(veh, CFG.avoidance.a_max_mps2, R_SUM) < t_ca)
    feasible = np.array(feasible)
    safe = np.array([r.d_s_m > R_SUM for r in results])
    fastest_feasible = max(r.speed_mps for r, f in zip(results, feasible, strict=True) if f)
    s = summarise(results, R_SUM)
    s["oracle_feasible_rate"] = float(feasible.mean())
    s["safe_rate_among_feasible"] = float(safe[feasible].mean())
    s["fastest_feasible_speed_mps"] = round(fastest_feasible, 2)
    s["actuation_lag_s"] = round(lag, 3)
    text = _report("head-on throws (200), PX4 SITL tilt lag", s)
    assert s["safe_rate_among_feasible"] >= 0.85, text
    assert math.isclose(s["trigger_rate"], 1.0), text


@pytest.mark.soak
def test_soak_head_on_and_pass_by(avoider) -> None:
    _run_head_on(avoider, 5000, seed=6026)
    _run_pass_by(avoider, 5000, seed=7026)
