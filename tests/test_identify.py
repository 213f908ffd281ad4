"""identify: the vehicle's response fitted from recordings, and the keys it prints."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from doa_daemon.cli import main
from doa_daemon.config import Config
from doa_daemon.identify import (
    ManoeuvreWindow,
    avoidance_keys,
    fit_response,
    manoeuvre_windows,
)
from doa_daemon.recording import Recorder
from doa_daemon.sim.campaign import SCENARIOS, run_throw
from doa_daemon.sim.ego_path import PX4_EGO_PATH
from doa_daemon.sim.vehicle import PX4_SITL, Vehicle

TRUE = {"dead_time_s": PX4_SITL.dead_time_s,
        "tilt_time_constant_s": PX4_SITL.tilt_time_constant_s,
        "tilt_rate_max_dps": math.degrees(PX4_SITL.tilt_rate_max_rps),
        "lateral_limit_mps2": PX4_SITL.a_max_mps2,
        "drag_per_s": PX4_SITL.drag_per_s}


@pytest.fixture(scope="module")
def px4_recording(tmp_path_factory):
    """A simulated flight: the px4 model dodging a 5 m/s head-on throw, recorded as the
    service records one."""
    path = tmp_path_factory.mktemp("identify") / "px4-head-on-5.rec"
    out = run_throw(Config(), SCENARIOS["head-on-5"], PX4_SITL, 2026, 0, record_path=path)
    assert out.triggered and not out.collided
    return path


def test_a_simulated_recording_gives_back_the_px4_model_within_15_percent(px4_recording,
                                                                          capsys) -> None:
    """The recording holds what the daemon got: PX4's ego samples, sampled, stamped,
    noisy and late (the one world's PX4 ego path); identify fits from their stamps."""
    windows = manoeuvre_windows(px4_recording)
    assert len(windows) == 1
    fit = fit_response(windows)
    # PX4's velocity arrives 88 times a second: a delay is told to within one sample
    # period, the rest to within 15 %
    sample_period_s = 1.0 / PX4_EGO_PATH.position_rate_hz
    for name, true in TRUE.items():
        if name == "dead_time_s":
            assert abs(fit.dead_time_s - true) <= sample_period_s, name
        else:
            assert getattr(fit, name) == pytest.approx(true, rel=0.15), name
    truth_keys = avoidance_keys(PX4_SITL)
    assert abs(fit.keys.actuation_delay_s - truth_keys.actuation_delay_s) <= sample_period_s
    for name in ("actuation_lag_s", "lateral_accel_mps2"):
        assert getattr(fit.keys, name) == pytest.approx(getattr(truth_keys, name),
                                                        rel=0.15), name
    # and the CLI prints the keys to set
    assert main(["identify", str(px4_recording)]) == 0
    text = capsys.readouterr().out
    assert "actuation_delay_s = " in text and "lateral_accel_mps2 = " in text


def test_the_defaults_are_the_px4_fit() -> None:
    """The shipped avoidance keys describe the PX4 SITL response (derived as identify
    derives them): a vehicle that needs them gets them without tuning."""
    keys = avoidance_keys(PX4_SITL)
    cfg = Config().avoidance
    assert cfg.actuation_delay_s + cfg.actuation_lag_s == pytest.approx(
        keys.actuation_delay_s + keys.actuation_lag_s, abs=0.01)
    assert keys.lateral_accel_mps2 * 0.9 <= cfg.lateral_accel_mps2 <= keys.lateral_accel_mps2


def _step_window(params, seconds: float, noise_mps: float, rng) -> ManoeuvreWindow:
    """A full-authority lateral step flown by ``params``, sampled at 100 Hz with noise."""
    veh = Vehicle(params)
    veh.command((0.0, 15.0, 0.0))
    t = np.arange(0.01, seconds, 0.01)
    vel = np.empty((len(t), 3))
    for i in range(len(t)):
        veh.advance(0.01)
        vel[i] = veh.vel
    vel[:, :2] += rng.normal(0.0, noise_mps, (len(t), 2))
    hover = rng.normal(0.0, noise_mps, (5, 3)).mean(axis=0)    # five samples before
    cmd_t = np.arange(0.0, seconds, 0.01)
    return ManoeuvreWindow("<synthetic>", 0.0, cmd_t,
                           np.tile([0.0, 15.0, 0.0], (len(cmd_t), 1)), t, vel, hover)


def test_velocity_noise_of_px4s_estimator_size_still_fits() -> None:
    rng = np.random.default_rng(3)
    slow = dataclasses.replace(PX4_SITL, dead_time_s=0.09, a_max_mps2=6.0, drag_per_s=0.6)
    fit = fit_response([_step_window(slow, 1.2, 0.03, rng),
                        _step_window(slow, 1.0, 0.03, rng)])
    assert fit.dead_time_s == pytest.approx(0.09, rel=0.15)
    assert fit.lateral_limit_mps2 == pytest.approx(6.0, rel=0.15)
    # with noise, drag trades against the cap along one step direction (the plateau
    # is cap - c v): loosely identified, but what the avoider needs is tight
    assert fit.drag_per_s == pytest.approx(0.6, rel=0.5)
    truth = avoidance_keys(slow)
    for name in ("actuation_delay_s", "actuation_lag_s", "lateral_accel_mps2"):
        assert getattr(fit.keys, name) == pytest.approx(getattr(truth, name), rel=0.15), name
    assert fit.rms_error_mps == pytest.approx(0.03, rel=0.3)   # the noise, nothing more


def test_a_recording_without_a_manoeuvre_is_a_clear_error(tmp_path, capsys) -> None:
    path = tmp_path / "quiet.rec"
    with Recorder(path, "") as rec:
        for k in range(50):
            rec.ego(10_000_000 * k + 1, (0, 0, -1.5), (0, 0, 0), (1, 0, 0, 0))
            rec.decision(10_000_000 * k + 2, k, (0, 0, 0), False, False, 0.0, 0.0, False, -1)
    assert manoeuvre_windows(path) == []
    assert main(["identify", str(path)]) == 2
    assert "no evasive manoeuvre" in capsys.readouterr().err
    assert main(["identify", str(tmp_path / "missing.rec")]) == 2
    assert "no such file" in capsys.readouterr().err
