"""Know the vehicle: fit its lateral response to evasive commands from a recording.

``doa-daemon identify RECORDING...`` reads the recordings the service writes
(``--record``): the evasive acceleration commands (the ``decision`` records of a
manoeuvre; a command stays in force until the next one, as the 200 Hz stream
re-sends it) and PX4's own velocity (the ``ego`` records: LOCAL_POSITION_NED).
An evasive manoeuvre is a full-authority lateral step, which is all a fit needs;
any recording with manoeuvres serves (a flight, or a deliberate dodge of a ball
on a rope).

The model is :class:`~doa_daemon.sim.vehicle.VehicleParams`: a dead time T_d, a
tilt that follows the command as a first-order lag T_tilt limited to omega_max,
a tilt-equivalent acceleration capped at a_max and linear drag c,

    a_h = min(g tan|theta|, a_max) theta / |theta| - c v_h.

For each manoeuvre window (from its first evasive command to ``tail_s`` after the
last, at most ``max_window_s``), the model is flown on the recorded commands from
the velocity measured just before (the mean over 50 ms: one sample's noise would
bias the whole window), and the horizontal velocity it predicts at the ego sample
times is compared with the measured one. The parameters minimise the sum of the
squared errors over every window, by Nelder-Mead (Lagarias et al., SIAM J. Optim.
9(1), 1998) on log-scaled parameters from several starts.

What the avoider needs follows from the fitted model, exactly as the defaults
were derived from the PX4 SITL fit: the time from a full-authority lateral
command to the first response (tilt-equivalent 0.5 m/s^2) is
``avoidance.actuation_delay_s``; the time to move D, t(D), fitted as
t_act + sqrt(2 D / a_lat) over D = 0.5 .. 2 m, gives ``avoidance.actuation_lag_s``
= t_act - delay and ``avoidance.lateral_accel_mps2`` = a_lat.

The fit is not run during flight. During flight,
:class:`~doa_daemon.vehicle_response.ResponseMonitor` compares each manoeuvre's
achieved displacement with what the configured avoidance model promises, and says
when the model is optimistic.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from doa_daemon.errors import InputError

__all__ = [
    "AvoidanceKeys",
    "IdentifyResult",
    "ManoeuvreWindow",
    "avoidance_keys",
    "fit_response",
    "manoeuvre_windows",
]

#: the first response, as notes/px4-offboard.md measures it: tilt-equivalent 0.5 m/s^2
FIRST_RESPONSE_MPS2 = 0.5
#: the displacements over which t(D) = t_act + sqrt(2 D / a_lat) is fitted [m]
DISPLACEMENTS_M = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
#: the velocity a window starts from is PX4's mean over this long before it [s]
PRE_WINDOW_S = 0.05
#: the full-authority command of the step the keys are derived from [m/s^2]
STEP_COMMAND_MPS2 = 15.0


@dataclass(frozen=True)
class ManoeuvreWindow:
    """One manoeuvre of a recording: its commands and PX4's velocity samples."""

    source: str
    t0_s: float                      # first evasive command
    command_t_s: np.ndarray          # (n,) command times, from t0
    command_ned_mps2: np.ndarray     # (n, 3) the commands (held until the next)
    sample_t_s: np.ndarray           # (m,) ego sample times, from t0
    sample_vel_ned_mps: np.ndarray   # (m, 3) PX4's velocity at those times
    initial_vel_ned_mps: np.ndarray  # (3,) the mean velocity over PRE_WINDOW_S before t0


@dataclass(frozen=True)
class AvoidanceKeys:
    actuation_delay_s: float
    actuation_lag_s: float
    lateral_accel_mps2: float


@dataclass(frozen=True)
class IdentifyResult:
    dead_time_s: float
    tilt_time_constant_s: float
    tilt_rate_max_dps: float
    lateral_limit_mps2: float         # the tilt-equivalent cap a_max of the model
    drag_per_s: float
    rms_error_mps: float              # of the horizontal velocity over all windows
    windows: int
    samples: int
    keys: AvoidanceKeys

    def params(self):
        from doa_daemon.sim.vehicle import VehicleParams

        return VehicleParams(a_max_mps2=self.lateral_limit_mps2,
                             dead_time_s=self.dead_time_s,
                             tilt_time_constant_s=self.tilt_time_constant_s,
                             tilt_rate_max_rps=math.radians(self.tilt_rate_max_dps),
                             drag_per_s=self.drag_per_s)


# ------------------------------------------------------------------- the data
def manoeuvre_windows(path: str | Path, *, tail_s: float = 0.05,
                      max_window_s: float = 1.5) -> list[ManoeuvreWindow]:
    """The manoeuvres of one recording (module docstring); [] when it has none."""
    from doa_daemon.recording import read_recording

    source = str(path)
    commands: list[tuple[float, list[float], bool]] = []
    ego: list[tuple[float, list[float]]] = []
    for record in read_recording(path):
        kind = record[0]
        if kind == "decision":
            commands.append((record[1] * 1e-9, record[3], bool(record[4])))
        elif kind == "ego":
            # the sample's own validity time where recorded: a velocity measured 10 ms
            # before it arrived tells the response 10 ms earlier, not the link's delay
            t_ns = record[5][0] if len(record) > 5 else record[1]
            ego.append((t_ns * 1e-9, record[3]))
    if not ego:
        return []
    ego_t = np.array([t for t, _ in ego])
    ego_v = np.array([v for _, v in ego], dtype=float)
    windows = []
    i = 0
    while i < len(commands):
        if not commands[i][2]:
            i += 1
            continue
        j = i
        while j + 1 < len(commands) and commands[j + 1][2]:
            j += 1
        t0 = commands[i][0]
        t_end = min(commands[j][0] + tail_s, t0 + max_window_s)
        cmd = [(t - t0, a) for t, a, _ in commands[i:j + 1] if t - t0 <= t_end - t0]
        sel = (ego_t > t0) & (ego_t <= t_end)
        before = (ego_t <= t0) & (ego_t >= t0 - PRE_WINDOW_S)
        if len(cmd) >= 2 and sel.sum() >= 5 and before.any():
            windows.append(ManoeuvreWindow(source, t0, np.array([c[0] for c in cmd]),
                                           np.array([c[1] for c in cmd], dtype=float),
                                           ego_t[sel] - t0, ego_v[sel],
                                           ego_v[before].mean(axis=0)))
        i = j + 1
    return windows


# ------------------------------------------------------------------ the model
def _simulate(params, window: ManoeuvreWindow) -> np.ndarray:
    """Horizontal velocity the model predicts at the window's sample times."""
    from doa_daemon.sim.vehicle import Vehicle

    veh = Vehicle(params, vel_ned_mps=window.initial_vel_ned_mps)
    step = params.step_s
    events = sorted({*map(float, window.command_t_s), *map(float, window.sample_t_s)})
    out = np.empty((len(window.sample_t_s), 2))
    ci = si = 0
    t = 0.0
    for te in events:
        n = int(round((te - t) / step))
        if n > 0:
            veh.advance(n * step)
            t += n * step
        while ci < len(window.command_t_s) and window.command_t_s[ci] <= te + 1e-12:
            veh.command(window.command_ned_mps2[ci])
            ci += 1
        while si < len(window.sample_t_s) and window.sample_t_s[si] <= te + 1e-12:
            out[si] = veh.vel[:2]
            si += 1
    return out


# Parameters as fitted: (dead time, tilt time constant, tilt rate, cap, drag), in
# u-space: u = log(value) (drag: log(0.05 + c)), so every trial is admissible.
_NAMES = ("dead_time_s", "tilt_time_constant_s", "tilt_rate_max_dps",
          "lateral_limit_mps2", "drag_per_s")
_LOWER = np.array([0.0, 0.005, 10.0, 1.0, 0.0])
_UPPER = np.array([0.4, 1.0, 1000.0, 30.0, 5.0])
_DRAG_SHIFT = 0.05


def _from_u(u: np.ndarray) -> np.ndarray:
    x = np.exp(u)
    x[4] -= _DRAG_SHIFT
    return np.clip(x, _LOWER, _UPPER)


def _to_u(x: Sequence[float]) -> np.ndarray:
    y = np.array(x, dtype=float)
    y[4] += _DRAG_SHIFT
    y[0] = max(y[0], 1e-3)
    return np.log(y)


def _params_of(x: np.ndarray):
    from doa_daemon.sim.vehicle import VehicleParams

    return VehicleParams(a_max_mps2=float(x[3]), dead_time_s=float(x[0]),
                         tilt_time_constant_s=float(x[1]),
                         tilt_rate_max_rps=math.radians(float(x[2])),
                         drag_per_s=float(x[4]))


def _cost(x: np.ndarray, windows: Sequence[ManoeuvreWindow]) -> float:
    params = _params_of(x)
    total = 0.0
    for w in windows:
        e = _simulate(params, w) - w.sample_vel_ned_mps[:, :2]
        total += float(np.sum(e * e))
    return total


def _nelder_mead(f, u0: np.ndarray, step: np.ndarray, iterations: int,
                 tol: float = 1e-10) -> tuple[np.ndarray, float]:
    """Nelder-Mead with the standard coefficients (1, 2, 1/2, 1/2)."""
    n = len(u0)
    simplex = [u0.copy()] + [u0 + step[i] * np.eye(n)[i] for i in range(n)]
    values = [f(u) for u in simplex]
    for _ in range(iterations):
        order = np.argsort(values)
        simplex = [simplex[i] for i in order]
        values = [values[i] for i in order]
        if abs(values[-1] - values[0]) <= tol * (abs(values[0]) + tol):
            break
        centroid = np.mean(simplex[:-1], axis=0)
        reflected = centroid + (centroid - simplex[-1])
        fr = f(reflected)
        if fr < values[0]:
            expanded = centroid + 2.0 * (centroid - simplex[-1])
            fe = f(expanded)
            simplex[-1], values[-1] = (expanded, fe) if fe < fr else (reflected, fr)
        elif fr < values[-2]:
            simplex[-1], values[-1] = reflected, fr
        else:
            inside = fr >= values[-1]
            contracted = (centroid + 0.5 * (simplex[-1] - centroid) if inside
                          else centroid + 0.5 * (reflected - centroid))
            fc = f(contracted)
            if fc < min(fr, values[-1]):
                simplex[-1], values[-1] = contracted, fc
            else:
                best = simplex[0]
                simplex = [best] + [best + 0.5 * (s - best) for s in simplex[1:]]
                values = [values[0]] + [f(s) for s in simplex[1:]]
    k = int(np.argmin(values))
    return simplex[k], values[k]


#: starting points of the fit: a quick and a slow vehicle, in the order of _NAMES
_STARTS = ((0.05, 0.05, 300.0, 12.0, 0.2), (0.1, 0.2, 90.0, 6.0, 1.0),
           (0.08, 0.1, 150.0, 9.0, 0.5))


def fit_response(windows: Sequence[ManoeuvreWindow], iterations: int = 400
                 ) -> IdentifyResult:
    """Fit the response model to the windows (module docstring)."""
    if not windows:
        raise InputError("<recordings>", "no evasive manoeuvre to fit: the recordings "
                         "hold no active decision with ego samples around it")

    def f(u: np.ndarray) -> float:
        return _cost(_from_u(u), windows)

    best_u, best_f = None, math.inf
    for start in _STARTS:
        u, val = _nelder_mead(f, _to_u(start), np.full(5, 0.4), iterations)
        u, val = _nelder_mead(f, u, np.full(5, 0.08), iterations)     # restart, finer
        if val < best_f:
            best_u, best_f = u, val
    x = _from_u(best_u)
    samples = sum(len(w.sample_t_s) for w in windows)
    params = _params_of(x)
    return IdentifyResult(float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]),
                          math.sqrt(best_f / max(1, 2 * samples)), len(windows), samples,
                          avoidance_keys(params))


def avoidance_keys(params) -> AvoidanceKeys:
    """The avoider's response keys of a vehicle model (module docstring)."""
    from doa_daemon.sim.vehicle import GRAVITY_MPS2, Vehicle

    veh = Vehicle(params)
    veh.command((0.0, STEP_COMMAND_MPS2, 0.0))
    step = params.step_s
    delay = math.nan
    times: dict[float, float] = {}
    t = 0.0
    while t < 5.0 and len(times) < len(DISPLACEMENTS_M):
        veh.advance(step)
        t += step
        if math.isnan(delay) and GRAVITY_MPS2 * math.tan(veh.tilt_rad) >= FIRST_RESPONSE_MPS2:
            delay = t
        for d in DISPLACEMENTS_M:
            if d not in times and veh.pos[1] >= d:
                times[d] = t
    if len(times) < len(DISPLACEMENTS_M) or math.isnan(delay):
        raise InputError("<fit>", "the fitted vehicle never moves 2 m on a full-authority "
                         "command: the recording cannot be fitted")
    d = np.array(sorted(times))
    tt = np.array([times[k] for k in sorted(times)])
    # t = t_act + sqrt(2 D / a): linear in (t_act, 1 / sqrt(a)) on sqrt(2 D)
    design = np.column_stack([np.ones_like(d), np.sqrt(2.0 * d)])
    (t_act, inv_sqrt_a), *_ = np.linalg.lstsq(design, tt, rcond=None)
    a_lat = 1.0 / inv_sqrt_a ** 2
    return AvoidanceKeys(round(delay, 3), round(max(0.0, t_act - delay), 3),
                         round(float(a_lat), 2))


def format_result(result: IdentifyResult, sources: Iterable[str]) -> str:
    k = result.keys
    lines = [f"identify: {result.windows} manoeuvre(s), {result.samples} velocity samples "
             f"from {', '.join(sources)}",
             f"  dead time            {result.dead_time_s * 1e3:7.1f} ms",
             f"  tilt time constant   {result.tilt_time_constant_s * 1e3:7.1f} ms",
             f"  tilt rate limit      {result.tilt_rate_max_dps:7.1f} deg/s",
             f"  lateral limit        {result.lateral_limit_mps2:7.2f} m/s^2 "
             "(tilt-equivalent)",
             f"  drag                 {result.drag_per_s:7.2f} 1/s",
             f"  velocity rms error   {result.rms_error_mps:7.3f} m/s",
             "",
             "Set these in the [avoidance] section of the configuration:",
             f"  actuation_delay_s = {k.actuation_delay_s}",
             f"  actuation_lag_s = {k.actuation_lag_s}",
             f"  lateral_accel_mps2 = {k.lateral_accel_mps2}"]
    return "\n".join(lines)
