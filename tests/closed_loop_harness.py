"""Closed-loop throw campaigns for the avoidance tests (test-side code only).

The real tracker is written in parallel. Here a small reference filter,
:func:`ekf_step` (``ReferenceTracker``), stands in for it. It is a
constant-velocity extended Kalman filter on the radar's noisy positions and its
ego-compensated radial velocity, at 100 Hz frames, and it yields tracks in the
Tracks contract with honest covariances. The measurement model follows the
letter: position noise 0.5 m along the line of sight (the radar's y, here NED
north = boresight), 0.2 m cross-range (east), 0.5 m vertical, and a radial
velocity noise ``vr_std_mps`` (the letter gives none; 0.1 m/s is about a third
of its 0.295 m/s Doppler bin). The radial velocity is linearised at the
predicted state, as an EKF does. That carries the range-rate information
(r'' = v_t^2 / r) that a pseudo-measurement linearised at the noisy measured
direction would lose.

The vehicle is :class:`doa_daemon.sim.vehicle.Vehicle`. The nominal controller
is a PD position hold (``hold_kp`` / ``hold_kd``; accel-only setpoints carry no
position feedback, px4-offboard.md). A frame's command reaches the vehicle
``latency_s`` (t_end) after the frame. The closest distance d_s is measured at
the vehicle's 1 ms integration step.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numba
import numpy as np

from doa_daemon.pipeline.avoidance import Avoider, TrackArrays
from doa_daemon.sim.throw import Throw
from doa_daemon.sim.vehicle import Vehicle, VehicleParams

NOISE_STD_NED_M = (0.5, 0.2, 0.5)     # along LOS (N), cross-range (E), vertical (D)


@numba.njit(cache=True)
def ekf_step(x: np.ndarray, P: np.ndarray, dt: float, q: float, z_pos: np.ndarray,
             z_vr: float, ego_pos: np.ndarray, r_pos: np.ndarray, vr_var: float,
             work: np.ndarray) -> None:
    """Predict by dt (CV, white-acceleration q) and update with (position, radial vel).

    x (6,), P (6, 6) updated in place. h(x) = [p, u . v], u = (p - ego)/|p - ego|;
    Joseph-form update. work (6, 6) scratch.
    """
    # predict
    for i in range(3):
        x[i] += dt * x[3 + i]
    F = np.eye(6)
    for i in range(3):
        F[i, 3 + i] = dt
    Pp = F @ P @ F.T
    for i in range(3):
        Pp[i, i] += q * dt ** 3 / 3.0
        Pp[i, 3 + i] += q * dt ** 2 / 2.0
        Pp[3 + i, i] += q * dt ** 2 / 2.0
        Pp[3 + i, 3 + i] += q * dt
    # update
    rel = x[:3] - ego_pos
    rho = math.sqrt(rel[0] ** 2 + rel[1] ** 2 + rel[2] ** 2)
    u = rel / rho
    uv = u[0] * x[3] + u[1] * x[4] + u[2] * x[5]
    H = np.zeros((4, 6))
    for i in range(3):
        H[i, i] = 1.0
        H[3, i] = (x[3 + i] - uv * u[i]) / rho
        H[3, 3 + i] = u[i]
    R = np.zeros((4, 4))
    for i in range(3):
        R[i, i] = r_pos[i]
    R[3, 3] = vr_var
    y = np.empty(4)
    for i in range(3):
        y[i] = z_pos[i] - x[i]
    y[3] = z_vr - uv
    S = H @ Pp @ H.T + R
    K = Pp @ H.T @ np.linalg.inv(S)
    dx = K @ y
    for i in range(6):
        x[i] += dx[i]
    IKH = np.eye(6) - K @ H
    Pn = IKH @ Pp @ IKH.T + K @ R @ K.T
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (Pn[i, j] + Pn[j, i])


@dataclass
class ThrowResult:
    speed_mps: float
    dead_time_s: float
    d_s_m: float                     # closest distance ego-ball
    triggered: bool
    d_t_m: float = math.nan          # at the first trigger
    d_crit_m: float = math.nan
    t_trigger_s: float = math.nan    # after release
    frames: int = 0
    projection_runs: int = 0
    projection_converged: int = 0
    projection_feasible: int = 0
    fallbacks: int = 0
    counters: dict = field(default_factory=dict)


@dataclass
class HarnessConfig:
    frame_s: float = 0.010
    latency_s: float = 0.015
    vr_std_mps: float = 0.1
    cross_range_vel_std_mps: float = 10.0
    q_cv: float = 0.5
    hold_kp: float = 4.0
    hold_kd: float = 4.0
    noise_std_ned_m: tuple = NOISE_STD_NED_M
    tail_s: float = 0.6              # simulate this long past the nominal closest approach


def run_throw(throw: Throw, avoider: Avoider, vehicle: VehicleParams,
              rng: np.random.Generator, hc: HarnessConfig | None = None) -> ThrowResult:
    """Fly one throw against a hovering vehicle at the origin (module docstring)."""
    hc = hc or HarnessConfig()
    avoider.reset()
    veh = Vehicle(vehicle)
    hold = np.zeros(3)
    tracks = TrackArrays(avoider.capacity)
    tracks.track_id[0] = 1
    x = np.zeros(6)
    P = np.zeros((6, 6))
    work = np.zeros((6, 6))
    r_pos = np.array(hc.noise_std_ned_m) ** 2
    noise = np.array(hc.noise_std_ned_m)
    t_ca, _ = throw.closest_approach(np.zeros(3))
    t_stop = t_ca + hc.tail_s
    ball = np.zeros(3)
    ball_v = np.zeros(3)
    a_nom = np.zeros(3)
    d_s = math.inf
    res = ThrowResult(throw.speed_mps, vehicle.dead_time_s, math.inf, False)
    t = throw.t0_s
    t_frame = throw.t0_s + rng.uniform(0.0, hc.frame_s)
    step = vehicle.step_s
    pending: deque[tuple[float, np.ndarray]] = deque()   # (apply time, setpoint)
    t_prev_frame = math.nan
    while t_frame <= t_stop:
        # integrate to the frame, applying a pending command at its time
        while t < t_frame - 1e-12:
            while pending and t >= pending[0][0] - 1e-12:
                veh.command(pending.popleft()[1])
            veh.advance(step)
            t += step
            throw.position(t, ball)
            dist = float(np.linalg.norm(ball - veh.pos))
            if dist < d_s:
                d_s = dist
        # the frame: noisy measurement of the ball
        throw.position(t_frame, ball)
        throw.velocity(t_frame, ball_v)
        z = ball + rng.normal(0.0, 1.0, 3) * noise
        rel = ball - veh.pos
        u = rel / np.linalg.norm(rel)
        z_vr = float(u @ ball_v) + rng.normal(0.0, hc.vr_std_mps)
        if math.isnan(t_prev_frame):
            um = (z - veh.pos) / np.linalg.norm(z - veh.pos)
            x[:3] = z
            x[3:] = z_vr * um
            P[:] = 0.0
            P[:3, :3] = np.diag(r_pos)
            P[3:, 3:] = (hc.vr_std_mps ** 2 * np.outer(um, um)
                         + hc.cross_range_vel_std_mps ** 2 * (np.eye(3) - np.outer(um, um)))
        else:
            ekf_step(x, P, t_frame - t_prev_frame, hc.q_cv, z, z_vr, veh.pos, r_pos,
                     hc.vr_std_mps ** 2, work)
        t_prev_frame = t_frame
        tracks.status[0] = 2
        tracks.pos[0] = x[:3]
        tracks.vel[0] = x[3:]
        tracks.cov[0] = P
        a_nom[:] = -hc.hold_kp * (veh.pos - hold) - hc.hold_kd * veh.vel
        cmd = avoider.step(t_frame, veh.pos, veh.vel, a_nom, tracks)
        res.frames += 1
        if cmd.triggered and not res.triggered:
            res.triggered = True
            res.d_t_m = cmd.d_t_m
            res.d_crit_m = cmd.d_crit_m
            res.t_trigger_s = t_frame - throw.t0_s
        pending.append((t_frame + hc.latency_s, cmd.accel_ned_mps2.copy()))
        t_frame += hc.frame_s
    res.d_s_m = d_s
    c = avoider.counters
    res.counters = c
    res.projection_runs = c["projection_runs"]
    res.projection_converged = c["projection_converged"]
    res.projection_feasible = c["projection_feasible"]
    res.fallbacks = c["fallbacks"]
    return res


def summarise(results: list[ThrowResult], r_sum_m: float) -> dict:
    """Rates and distributions for a campaign's report."""
    n = len(results)
    d_s = np.array([r.d_s_m for r in results])
    trig = [r for r in results if r.triggered]
    d_t = np.array([r.d_t_m for r in trig])
    d_c = np.array([r.d_crit_m for r in trig])
    runs = sum(r.projection_runs for r in results)
    fb = sum(r.fallbacks for r in results)

    def q(a: np.ndarray) -> str:
        if a.size == 0:
            return "-"
        p = np.percentile(a, [0, 5, 50, 95])
        return f"min {p[0]:.2f} p5 {p[1]:.2f} median {p[2]:.2f} p95 {p[3]:.2f}"

    failures = sorted((round(r.speed_mps, 2), round(r.dead_time_s, 3), round(r.d_s_m, 2))
                      for r in results if r.d_s_m <= r_sum_m)
    return {
        "n": n,
        "safe_rate": float(np.mean(d_s > r_sum_m)),
        "trigger_rate": len(trig) / n,
        "d_s": q(d_s),
        "d_t": q(d_t),
        "d_crit": q(d_c),
        "d_t_over_d_crit": q(d_t / d_c) if d_c.size else "-",
        "projection_runs": runs,
        "fallback_rate": fb / runs if runs else 0.0,
        "converged_rate": (sum(r.projection_converged for r in results) / runs
                           if runs else 0.0),
        "failures(speed, dead_time, d_s)": failures[:12],
    }
