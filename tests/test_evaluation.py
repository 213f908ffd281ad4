"""``evaluate``: the truth CSV, the letter's join and statistics, and a simulated
campaign with injected errors that evaluate must report within 5 %."""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.cli import main
from doa_daemon.config import Config
from doa_daemon.errors import InputError
from doa_daemon.evaluation.campaign import CampaignSpec, InjectedErrors, simulate_campaign
from doa_daemon.evaluation.flight import replay_flight
from doa_daemon.evaluation.metrics import (
    EvalOptions,
    evaluate_flight,
    keep_inliers,
    modified_z,
    nearest_join,
    size_label,
)
from doa_daemon.evaluation.truth import TruthRow, TruthWriter, read_truth, write_truth
from doa_daemon.sim.ego_path import PERFECT_EGO_PATH
from doa_daemon.sim.radar import RadarModelParams


# ------------------------------------------------------------------------- truth CSV
def test_truth_round_trip(tmp_path) -> None:
    path = tmp_path / "truth.csv"
    with TruthWriter(path) as w:
        w.vehicle(1.0, (0.0, 0.0, -1.5), (1.0, 0.0, 0.0, 0.0))
        w.ball(1.2, 3, (4.0, 0.5, -1.6), 0.1)
        w.ball(1.1, 3, (5.0, 0.5, -1.6), 0.1)
        w.vehicle(0.9, (0.0, 0.1, -1.5), (1.0, 0.0, 0.0, 0.0))
    truth = read_truth(path)
    assert truth.vehicle_t_s.tolist() == [0.9, 1.0]          # sorted on reading
    assert truth.ball_t_s.tolist() == [1.1, 1.2] and truth.throws == [3]
    np.testing.assert_array_equal(truth.ball_pos_ned_m[0], [5.0, 0.5, -1.6])
    assert path.read_text().splitlines()[0].startswith("# doa-daemon-truth/1")
    assert write_truth(tmp_path / "b.csv", [TruthRow(0.0, "ball", (1, 2, 3), 0,
                                                     radius_m=0.05)]) == 1


@pytest.mark.parametrize(("line", "message"), [
    ("1.0,drone,,0,0,0,1,0,0,0,", "object is 'drone'"),
    ("1.0,ball,,0,0,0,,,,,0.1", "a ball row needs its throw id"),
    ("1.0,ball,1,0,0,0,,,,,", "a ball row needs radius_m > 0"),
    ("1.0,ball,1.5,0,0,0,,,,,0.1", "throw is '1.5', not an integer"),
    ("1.0,vehicle,,0,0,0,,,,,", "a vehicle row needs its attitude"),
    ("1.0,vehicle,,0,0,0,2,0,0,0,", "not a unit quaternion"),
    ("1.0,vehicle,,0,x,0,1,0,0,0,", "y_m is 'x', not a number"),
    ("1.0,vehicle,,0,nan,0,1,0,0,0,", "a number is not finite"),
    ("1.0,vehicle,,0,0,0,1,0,0,0", "10 cells, expected 11"),
    (",vehicle,,0,0,0,1,0,0,0,", "t_s is empty"),
])
def test_a_bad_truth_line_is_named(tmp_path, line, message) -> None:
    path = tmp_path / "truth.csv"
    path.write_text("# doa-daemon-truth/1\nt_s,object,throw,x_m,y_m,z_m,qw,qx,qy,qz,radius_m\n"
                    "0.5,vehicle,,0,0,-1.5,1,0,0,0,\n" + line + "\n")
    with pytest.raises(InputError) as info:
        read_truth(path)
    assert f"{path}:4" in str(info.value) and message in str(info.value)


def test_a_truth_file_without_its_header_is_named(tmp_path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("t,object\n")
    with pytest.raises(InputError, match=r"t.csv:1: the header must be t_s,object"):
        read_truth(path)
    with pytest.raises(InputError, match="cannot read"):
        read_truth(tmp_path / "absent.csv")


# ------------------------------------------------------------------ the letter's maths
@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 10), min_size=1, max_size=40),
       st.lists(st.floats(0, 10), min_size=1, max_size=40), st.floats(0.001, 0.5))
def test_nearest_join_against_brute_force(t_det, t_ref, window) -> None:
    t_ref = sorted(t_ref)
    got = nearest_join(np.array(t_det), np.array(t_ref), window)
    for t, g in zip(t_det, got, strict=True):
        best = min(abs(t - r) for r in t_ref)
        if best <= window:
            assert g >= 0 and abs(t - t_ref[g]) == best
        else:
            assert g == -1


def test_modified_z_is_iglewicz_and_hoaglins() -> None:
    x = np.array([1.0, 2.0, 3.0, 4.0, 100.0])
    # median 3, MAD median(|x - 3|) = median(2, 1, 0, 1, 97) = 1
    np.testing.assert_allclose(modified_z(x), 0.6745 * (x - 3.0))
    assert keep_inliers(x).tolist() == [True, True, True, True, False]
    assert keep_inliers(np.ones(4)).all()        # MAD 0: nothing is an outlier


def test_ball_size_classes_follow_the_letter() -> None:
    assert [size_label(r) for r in (0.033, 0.05, 0.09, 0.1, 0.15)] == [
        "<=0.1", "<=0.1", "<=0.2", "<=0.2", "<=0.3"]


# --------------------------------------------------- a campaign with injected errors
RADAR = RadarModelParams(clutter_scatterers=10)
#: the detection stage told the simulated radar's angle noise (its converted-measurement
#: correction assumes the letter's 0.26 rad otherwise, and scales range by ~7 %), and one
#: frame per candidate: a window of 2 averages the points of two frames, whose centroid
#: lags the frame time by half a frame of relative motion (2 cm across while the
#: vehicle dodges), a bias of the detector, not of evaluate
CFG = dataclasses.replace(Config(), detection=dataclasses.replace(
    Config().detection, angle_std_rad=RADAR.angle_std_rad, window_frames=1))
THROWS = 15
OFFSET = (0.4, 0.5, -0.4)        # radar frame: across, boresight, up [m]
NOISE_M = 0.25
DELAY_S = 0.004
DEAD_TIME_S = 0.06
#: the four campaigns take about a minute here; on a machine as loaded as four spinners
#: on two cores, five: more than pytest-timeout's 300 s for a test
pytestmark = pytest.mark.timeout(900)


def _campaign(tmp_path, name: str, errors: InjectedErrors, throws: int = THROWS) -> tuple:
    # the truth as the ego state, at once: the errors evaluate reports are the injected
    # ones (PX4's own streams add their noise and delay, tested in test_sim_engine.py)
    spec = CampaignSpec(throws=throws, seed=11, radar=RADAR, errors=errors,
                        ego=PERFECT_EGO_PATH)
    result = simulate_campaign(tmp_path / f"{name}.rec", tmp_path / f"{name}.csv", spec, CFG)
    flight = replay_flight(result.recording)
    return result, flight, read_truth(result.truth)


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("campaigns")
    runs = {"base": (InjectedErrors(), THROWS),
            "offset": (InjectedErrors(radar_offset_m=OFFSET), THROWS),
            # the noise alone: a delay or another dead time changes how the vehicle
            # dodges, and with it which bins the errors are sampled in
            "noise": (InjectedErrors(radar_noise_m=NOISE_M), THROWS),
            # (the virtual clock makes t_cm exact and t_r varies little: fewer throws)
            "timing": (InjectedErrors(processing_delay_s=DELAY_S,
                                      vehicle_dead_time_s=DEAD_TIME_S), 6)}
    # each campaign is seeded and on a virtual clock: flown side by side (the suite
    # itself runs on one core), the same as one after another
    with ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context("fork")) as pool:
        futures = {name: pool.submit(_campaign, d, name, errors, throws)
                   for name, (errors, throws) in runs.items()}
        return {name: f.result() for name, f in futures.items()}


def test_the_campaign_is_scored_like_the_letter(campaigns) -> None:
    result, flight, truth = campaigns["base"]
    assert flight.steps == result.frames and truth.throws == list(range(THROWS))
    ev = evaluate_flight(flight, truth)
    assert ev.sizes == ["<=0.1", "<=0.2", "<=0.3"] and sum(ev.throws.values()) == THROWS
    assert [r["bin"] for r in ev.table2] == ["0-1", "1-2", "2-3", "3-5", "all"]
    assert ev.table2[-1]["n"] > 30 * THROWS
    for s in ev.sizes:                                # the far bins see every throw
        assert ev.detection_rate[s][2] == ev.detection_rate[s][3] == 100.0
        assert ev.avoidance_rate[s] == 100.0
    assert ev.table6["t_r_s"]["mean"] == pytest.approx(0.08, rel=0.05)   # the default T_d
    assert all(3.0 < r["d_t_m"] < 5.5 and r["d_s_m"] > 0.3 for r in ev.per_throw)


def test_evaluate_reports_the_injected_errors_within_5_percent(campaigns) -> None:
    base = evaluate_flight(*campaigns["base"][1:])
    offset = evaluate_flight(*campaigns["offset"][1:])
    noise = evaluate_flight(*campaigns["noise"][1:])
    timing = evaluate_flight(*campaigns["timing"][1:])
    bias = np.array(offset.table2[-1]["mean"]) - np.array(base.table2[-1]["mean"])
    for axis in range(3):
        assert bias[axis] == pytest.approx(OFFSET[axis], rel=0.05), (axis, bias)
    var_b = np.array(base.table2[-1]["std"]) ** 2
    var_n = np.array(noise.table2[-1]["std"]) ** 2
    sigma = math.sqrt(float((var_n - var_b).mean()))      # pooled over the three axes
    assert sigma == pytest.approx(NOISE_M, rel=0.05)
    assert timing.table6["t_cm_s"]["mean"] == pytest.approx(DELAY_S, rel=0.05)
    assert timing.table6["t_r_s"]["mean"] == pytest.approx(DEAD_TIME_S, rel=0.05)
    # and the letter's rigid-offset compensation takes the offset back out
    fixed = evaluate_flight(*campaigns["offset"][1:], EvalOptions(offset_radar_m=OFFSET))
    np.testing.assert_allclose(fixed.table2[-1]["mean"], base.table2[-1]["mean"], atol=0.02)


def test_without_truth_it_reports_what_needs_none(campaigns) -> None:
    _, flight, _ = campaigns["timing"]
    ev = evaluate_flight(flight, None)
    assert ev.truth_source is None and ev.table2 == [] and ev.sizes == ["tracks"]
    assert ev.avoidance_rate["tracks"] > 0 and ev.throws["tracks"] >= 1
    assert ev.table6["t_cm_s"]["mean"] == pytest.approx(DELAY_S, rel=0.05)
    assert 2.0 < ev.table6["d_t_m"]["mean"] < 6.0
    assert ev.table6["t_r_s"]["mean"] == pytest.approx(DEAD_TIME_S, rel=0.1)  # from PX4's vel
    assert all(math.isnan(r["d_s_m"]) for r in ev.per_throw)


def test_the_evaluate_command(campaigns, tmp_path, capsys) -> None:
    result, _, _ = campaigns["base"]
    plots = tmp_path / "plots"
    assert main(["evaluate", str(result.recording), "--truth", str(result.truth),
                 "--plots", str(plots), "--out", str(tmp_path / "e.md")]) == 0
    text = capsys.readouterr().out
    for heading in ("Table II", "Table III", "Table IV", "Table VI"):
        assert f"### {heading}" in text
    assert "| **all** |" in text and "| **avoidance** |" in text
    assert (tmp_path / "e.md").read_text() == text
    assert {p.name for p in plots.iterdir()} >= {"throw_0.png", "distances.png",
                                                 "latency.png"}
    assert (plots / "latency.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["evaluate", str(result.recording), "--json"]) == 0
    assert '"truth_source": null' in capsys.readouterr().out
    assert main(["evaluate", str(result.recording), "--truth", str(tmp_path / "no.csv")]) == 2
    assert "no.csv: cannot read" in capsys.readouterr().err


def test_a_recording_without_t_cm_is_evaluated_without_a_numpy_warning(campaigns) -> None:
    """Issue 21 item 5: `evaluate` printed numpy's "All-NaN" RuntimeWarning when no
    t_cm was recorded (a replay's recording); it says so in words instead."""
    import warnings

    # (the campaign with a processing delay: on a virtual clock t_cm is that delay)
    _, flight, truth = campaigns["timing"]
    assert np.isfinite(flight.t_cm_s).any()
    without = dataclasses.replace(flight, t_cm_s=np.full_like(flight.t_cm_s, np.nan))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ev = evaluate_flight(without, truth)
    assert any("t_cm is not in this recording" in n for n in ev.notes)
    assert not any("t_cm is not" in n for n in evaluate_flight(flight, truth).notes)
