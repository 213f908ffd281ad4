"""``doa-daemon demo``: the real service against the simulators, told in words."""

from __future__ import annotations

import io

import numpy as np
from conftest import hover_truth

from doa_daemon.cli import main
from doa_daemon.config import Config
from doa_daemon.sim.demo import DemoThrow, ThrowOutcome, run_demo, top_view, verdict_text
from doa_daemon.sim.throw import throw_at


def test_the_demo_runs_the_service_and_reports_a_throw_from_ground_truth() -> None:
    out = io.StringIO()
    (outcome,) = run_demo(Config(), [DemoThrow(8.0)], out=out)
    text = out.getvalue()
    # the service's own lines, in words, and the simulator's account
    for words in ("daemon: ready", "pilot: switches PX4 to OFFBOARD", "ball released",
                  "daemon: track #", "daemon: TRIGGER on obstacle", "d_crit",
                  "closest approach", "top view", "last setpoint was a position hold",
                  "What this measured: d_s from the simulator's ground truth",
                  "load average", "the same throws can end differently"):
        assert words in text, words
    assert f"=> {verdict_text(outcome)}" in text
    assert outcome.trigger is not None
    assert outcome.trigger["d_t_m"] > outcome.trigger["d_crit_m"] > 0
    assert outcome.closest_m is not None and 0.0 <= outcome.closest_m < 2.0
    assert outcome.verdict in ("HIT", "too close", "dodged")
    assert outcome.aimed_miss_m < outcome.contact_m        # it was a threat
    # the vehicle did move by the closest approach (which way is the avoider's choice)
    assert np.hypot(outcome.evasion_m[0], outcome.evasion_m[1]) > 0.02


def test_the_top_view_marks_ball_vehicle_and_r_sum() -> None:
    target = np.array([0.0, 0.0, -1.5])
    throw = throw_at(target, target + (5.0, 0.0, 0.0), 8.0, miss_m=0.3, gravity_mps2=9.81,
                     t0_s=0.5)
    truth = hover_truth(target)
    t = truth[:, 0]
    truth[:, 2] = np.where(t > 0.8, 0.5 * (t - 0.8), 0.0)    # dodging east
    rows = top_view(throw, truth, 0.8)
    body = "".join(rows[1:-2])
    for mark in "BVH+.o":
        assert mark in body, mark
    head_on = throw_at(target, target + (5.0, 0.0, 0.0), 8.0, gravity_mps2=9.81, t0_s=0.5)
    assert "X" in "".join(top_view(head_on, hover_truth(target), 0.8)[1:-2])   # a hit
    assert len({len(r) for r in rows[1:-2]}) == 1              # a rectangle
    walled = top_view(throw, truth, 0.8, walls_e_m=(-2.0, 2.0))
    assert sum(set(r.strip("|")) == {"#"} for r in walled[1:-2]) == 2
    assert "walls" in walled[-1] and "walls" not in rows[-1]


def test_an_impossible_throw_is_refused_naming_it(capsys) -> None:
    assert main(["demo", "--speed", "3", "--distance", "6"]) == 2
    err = capsys.readouterr().err
    assert "--speed 3" in err and "cannot reach" in err and "Traceback" not in err


def test_the_real_service_dodges_a_5_mps_throw_on_the_px4_vehicle_model() -> None:
    """Issue 9, done-when: the real daemon process, the px4 response model (sim/sitl:
    PX4_SITL, ~85 ms to the first motion, lateral acceleration saturating near 6 m/s^2),
    the shipped configuration: a 0.1 m ball swung at 5 m/s from 4.5 m straight at the
    vehicle's centre line (0.1 m off) does not touch it."""
    out = io.StringIO()
    (outcome,) = run_demo(Config(), [DemoThrow(5.0, miss_m=0.1, distance_m=4.5,
                                               gravity_mps2=0.0)], out=out)
    text = out.getvalue()
    assert outcome.aimed_miss_m < outcome.contact_m, text      # a hit if it did not move
    assert outcome.trigger is not None, text
    assert outcome.closest_m is not None and outcome.closest_m > outcome.contact_m, text
    assert outcome.verdict in ("dodged", "too close"), text


def test_the_verdicts_use_the_glossary_s_contact_and_r_sum() -> None:
    """Issue 21 item 3: contact is the vehicle's radius plus the ball's, R_sum the
    vehicle's plus the obstacle radius the avoider assumes; a distance that prints
    equal to the radius it is compared with gets a third decimal."""
    def outcome(d_s: float, verdict: str) -> ThrowOutcome:
        return ThrowOutcome(1, 8.0, 0.0, 0.0, closest_m=d_s, contact_m=0.6, r_sum_m=0.8,
                            verdict=verdict)

    assert verdict_text(outcome(0.55, "HIT")) == (
        "HIT: d_s 0.55 m < contact 0.60 m (the vehicle's radius plus the ball's)")
    assert verdict_text(outcome(0.798, "too close")) == (
        "too close: d_s 0.798 m: no contact (>= 0.60 m) but inside R_sum 0.80 m (the "
        "vehicle's radius plus the obstacle radius the avoider assumes)")
    assert verdict_text(outcome(0.5996, "HIT")).startswith("HIT: d_s 0.5996 m < contact")
    assert verdict_text(outcome(0.81, "dodged")) == "DODGED: d_s 0.81 m >= R_sum 0.80 m"
    assert verdict_text(outcome(0.8, "dodged")) == "DODGED: d_s 0.80 m >= R_sum 0.80 m"
