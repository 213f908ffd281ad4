"""During flight: did the vehicle move as the configured avoidance model promises?

The trigger and the barrier plan with the vehicle's response as configured
(``avoidance.actuation_delay_s``, ``actuation_lag_s``, ``lateral_accel_mps2``; see
:mod:`doa_daemon.pipeline.avoidance.trigger`). A vehicle slower than that is late on every
dodge, so each manoeuvre is checked against the promise, and the service says
(once) when the configuration is optimistic; ``doa-daemon identify``
(:mod:`doa_daemon.identify`) then measures the right values from a recording.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ResponseMonitor"]


class ResponseMonitor:
    """Per manoeuvre: did the vehicle move as the configured avoidance model promises?

    The configured model says the vehicle achieves ``lateral_accel_mps2`` (a_lat) of a
    full-authority command a_max, after t_act = ``actuation_delay_s`` +
    ``actuation_lag_s``. For the manoeuvre's evasive commands c(s) along its first
    command direction, that promises the displacement

        D_promised(T) = (a_lat / a_max) int_0^(T - t_act) (T - t_act - s) c(s) ds

    by T after its start (c piecewise constant between decisions). Fed with PX4's
    ego samples, the monitor integrates the displacement achieved along the same
    direction beyond the initial velocity's (the mean of the samples within the dead
    time, when the command cannot have acted yet; one sample's noise would count over
    the whole check: 0.05 m/s is 0.025 m of a promise of about 0.27 m at 0.5 s, and a
    vehicle that meets the model was flagged on it in the simulator), and at
    ``check_after_s`` into a
    manoeuvre that lasted that long compares the two. ``optimistic`` is set once
    (``report`` holds the figures) when the achieved is below ``tolerance`` of the
    promise. Nothing is allocated per call: the commands of the first
    ``check_after_s`` go into a preallocated buffer.
    """

    def __init__(self, actuation_delay_s: float, actuation_lag_s: float,
                 lateral_accel_mps2: float, a_max_mps2: float, *,
                 check_after_s: float = 0.5, tolerance: float = 0.85,
                 max_commands: int = 256) -> None:
        self.t_act_s = actuation_delay_s + actuation_lag_s
        self.delay_s = actuation_delay_s
        self.a_lat = lateral_accel_mps2
        self.a_max = a_max_mps2
        self.check_after_s = check_after_s
        self.tolerance = tolerance
        self.optimistic = False
        self.report: dict | None = None
        self.manoeuvres_checked = 0
        self._cmd_t = np.zeros(max_commands)
        self._cmd_a = np.zeros(max_commands)
        self._n = 0
        self._active = False
        self._checked = False
        self._t0 = 0.0
        self._d0 = self._d1 = 0.0
        self._disp = 0.0
        self._last_t = 0.0
        self._last_v = math.nan
        self._v0_sum = 0.0
        self._v0_n = 0

    @classmethod
    def from_config(cls, cfg) -> ResponseMonitor:
        a = cfg.avoidance
        return cls(a.actuation_delay_s, a.actuation_lag_s, a.lateral_accel_mps2, a.a_max_mps2)

    def command(self, t_s: float, accel_ned_mps2: np.ndarray, active: bool,
                nominal_ned_mps2: np.ndarray) -> None:
        """A decision: the command, whether a manoeuvre is in force, and the nominal
        acceleration it corrects (the evasive part is their difference)."""
        if not active:
            self._active = False
            return
        c0 = float(accel_ned_mps2[0] - nominal_ned_mps2[0])
        c1 = float(accel_ned_mps2[1] - nominal_ned_mps2[1])
        if not self._active:
            norm = math.hypot(c0, c1)
            if norm <= 0.0:
                return
            self._active = True
            self._checked = False
            self._t0 = t_s
            self._d0, self._d1 = c0 / norm, c1 / norm
            self._n = 0
            self._disp = 0.0
            self._last_v = math.nan
        if self._checked or self._n == self._cmd_t.shape[0]:
            return
        self._cmd_t[self._n] = t_s - self._t0
        self._cmd_a[self._n] = c0 * self._d0 + c1 * self._d1
        self._n += 1

    def ego(self, t_s: float, vel_ned_mps: np.ndarray) -> None:
        """A velocity sample from PX4 (LOCAL_POSITION_NED)."""
        if not self._active or self._checked:
            return
        v = float(vel_ned_mps[0] * self._d0 + vel_ned_mps[1] * self._d1)
        elapsed = t_s - self._t0
        if math.isnan(self._last_v):
            self._v0_sum, self._v0_n = v, 1
        else:
            self._disp += 0.5 * (v + self._last_v) * (t_s - self._last_t)
            if elapsed <= self.delay_s:
                self._v0_sum += v
                self._v0_n += 1
        self._last_t, self._last_v = t_s, v
        if elapsed < self.check_after_s:
            return
        self._checked = True
        self.manoeuvres_checked += 1
        achieved = self._disp - self._v0_sum / self._v0_n * elapsed
        promised = self._promised(elapsed)
        if achieved < self.tolerance * promised and not self.optimistic:
            self.optimistic = True
            self.report = {"after_s": round(elapsed, 3), "achieved_m": round(achieved, 3),
                           "promised_m": round(promised, 3),
                           "t_act_s": round(self.t_act_s, 3),
                           "lateral_accel_mps2": self.a_lat}

    def _promised(self, elapsed: float) -> float:
        horizon = elapsed - self.t_act_s
        total = 0.0
        for i in range(self._n):
            s0 = self._cmd_t[i]
            if s0 >= horizon:
                break
            s1 = min(self._cmd_t[i + 1] if i + 1 < self._n else horizon, horizon)
            # int_s0^s1 (horizon - s) ds, times the constant command
            total += self._cmd_a[i] * ((horizon - s0) ** 2 - (horizon - s1) ** 2) / 2.0
        return self.a_lat / self.a_max * total
