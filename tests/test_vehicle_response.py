"""The in-flight check of the configured response model against what the vehicle does."""

from __future__ import annotations

import numpy as np

from doa_daemon.config import Config
from doa_daemon.sim.campaign import slower
from doa_daemon.sim.vehicle import DOUBLE_INTEGRATOR, PX4_SITL, Vehicle
from doa_daemon.vehicle_response import ResponseMonitor


def _fly(params, command=15.0, seconds=0.8, first_sample_error_mps=0.0) -> ResponseMonitor:
    """A full-authority lateral dodge with the shipped configuration's monitor (the first
    ego velocity sample off by ``first_sample_error_mps`` along it)."""
    mon = ResponseMonitor.from_config(Config())
    veh = Vehicle(params)
    nominal = np.zeros(3)
    a = np.array([0.0, command, 0.0])
    for k in range(int(seconds / 0.01)):
        t = 0.01 * k
        mon.command(t, a, True, nominal)
        veh.command(a)
        error = np.array([0.0, first_sample_error_mps if k == 0 else 0.0, 0.0])
        mon.ego(t + 0.005, veh.vel + error)
        veh.advance(0.01)
    mon.command(seconds, nominal, False, nominal)
    return mon


def test_the_px4_vehicle_meets_the_shipped_model() -> None:
    mon = _fly(PX4_SITL)
    assert mon.manoeuvres_checked == 1 and not mon.optimistic


def test_one_noisy_velocity_sample_does_not_make_the_vehicle_slow() -> None:
    """The initial velocity is the mean of the samples within the dead time: a first
    sample 0.1 m/s off (the simulator's PX4 ego noise is 0.02 m/s a sample) no longer
    takes 0.05 m off the 0.26 m promised (it flagged a vehicle that meets the model:
    0.216 m achieved), and a slower vehicle is still flagged."""
    assert not _fly(PX4_SITL, first_sample_error_mps=0.1).optimistic
    assert _fly(slower(PX4_SITL, 1.3), first_sample_error_mps=-0.1).optimistic


def test_a_faster_vehicle_is_not_flagged() -> None:
    assert not _fly(DOUBLE_INTEGRATOR).optimistic


def test_a_vehicle_30_percent_slower_is_flagged_once_with_the_figures() -> None:
    mon = _fly(slower(PX4_SITL, 1.3))
    assert mon.optimistic
    assert mon.report["achieved_m"] < 0.85 * mon.report["promised_m"]
    report = dict(mon.report)
    _ = _fly  # a second manoeuvre on the same monitor keeps the first report
    veh = Vehicle(slower(PX4_SITL, 1.3))
    a = np.array([0.0, 15.0, 0.0])
    for k in range(80):
        mon.command(10.0 + 0.01 * k, a, True, np.zeros(3))
        mon.ego(10.005 + 0.01 * k, veh.vel)
        veh.advance(0.01)
    assert mon.manoeuvres_checked == 2 and mon.report == report


def test_a_short_manoeuvre_is_not_judged() -> None:
    mon = _fly(slower(PX4_SITL, 2.0), seconds=0.3)
    assert mon.manoeuvres_checked == 0 and not mon.optimistic
