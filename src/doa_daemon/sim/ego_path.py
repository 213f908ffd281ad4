"""The ego state as PX4 delivers it: sampled, stamped, noisy, late, sometimes wrong.

The daemon never sees the vehicle's truth. It gets PX4's estimate in two MAVLink
streams (measured against PX4 SITL, docs/px4-setup.md): LOCAL_POSITION_NED (position
and velocity) with about 88 distinct samples a second, and ATTITUDE_QUATERNION at
about 199 a second, each stamped with PX4's ``time_boot_ms`` and delivered over a link
that adds a delay and a jitter. :class:`EgoPath` turns the simulated vehicle's truth
into those samples:

* sample k of a stream is taken at t_k = t_0 + k / rate (a phase drawn per run);
* its value is the truth of the newest physics step t_i at or before t_k - lag (lag:
  ``estimator_lag_s`` and any lag fault) plus white noise (``position_noise_m``,
  ``velocity_noise_mps`` per axis, ``attitude_noise_rad`` about a random axis), and it
  is stamped t_i + lag: an estimator that lags still says "now";
* it is delivered at t_k + ``link_delay_s`` + U(0, ``link_jitter_s``), never before
  the stream's previous sample (a serial link does not reorder);
* faults (:class:`EgoFault`), each over [start_s, end_s): ``lag`` (the estimate is
  the truth ``lag_s`` ago: a glitching estimator or a stale relay, 0.1-1 s), ``frozen``
  (the values stop at the fault's start while the stamps run on), ``velocity_bias``
  (``bias_mps`` added to the velocity).

The truth comes from the caller (:meth:`EgoPath.record`, once per physics step), kept
in a ring long enough for the longest lag. Nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from doa_daemon.pipeline.frames import quaternion_from_axis_angle, quaternion_multiply

__all__ = ["EgoFault", "EgoPath", "EgoPathParams", "EgoSample", "PERFECT_EGO_PATH",
           "PX4_EGO_PATH"]

LAG, FROZEN, VELOCITY_BIAS = "lag", "frozen", "velocity_bias"


@dataclass(frozen=True)
class EgoFault:
    """A fault of the ego path over [start_s, end_s) (module docstring)."""

    kind: str
    start_s: float
    end_s: float
    lag_s: float = 0.0
    bias_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.kind not in (LAG, FROZEN, VELOCITY_BIAS):
            raise ValueError(f"EgoFault kind {self.kind!r}: one of lag, frozen, "
                             "velocity_bias")
        if not self.end_s > self.start_s:
            raise ValueError("EgoFault: end_s must be after start_s")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


@dataclass(frozen=True)
class EgoPathParams:
    """What PX4's ego streams are like; the defaults are PX4 SITL's (module docstring)."""

    position_rate_hz: float = 88.0       # LOCAL_POSITION_NED, distinct samples
    attitude_rate_hz: float = 199.0      # ATTITUDE_QUATERNION
    estimator_lag_s: float = 0.0         # EKF2's output predictor is delay-compensated
    position_noise_m: float = 0.005
    velocity_noise_mps: float = 0.02
    attitude_noise_rad: float = 0.003
    link_delay_s: float = 0.004          # PX4 echoed a setpoint after 6-25 ms (round trip)
    link_jitter_s: float = 0.006
    faults: tuple[EgoFault, ...] = ()

    def lagging(self, lag_s: float, start_s: float = 0.0,
                end_s: float = math.inf) -> EgoPathParams:
        """The same path with a ``lag`` fault of ``lag_s`` over [start_s, end_s)."""
        from dataclasses import replace
        return replace(self, faults=(*self.faults, EgoFault(LAG, start_s, end_s, lag_s)))

    @property
    def longest_lag_s(self) -> float:
        lags = [f.lag_s for f in self.faults if f.kind == LAG]
        return self.estimator_lag_s + max(lags, default=0.0)


#: PX4 SITL's ego streams (module docstring)
PX4_EGO_PATH = EgoPathParams()
#: the truth at the physics rate, at once: what the simulations had before
PERFECT_EGO_PATH = EgoPathParams(position_rate_hz=1000.0, attitude_rate_hz=1000.0,
                                 position_noise_m=0.0, velocity_noise_mps=0.0,
                                 attitude_noise_rad=0.0, link_delay_s=0.0,
                                 link_jitter_s=0.0)


@dataclass(frozen=True)
class EgoSample:
    """One sample as the daemon receives it: ``kind`` "position" (``pos``, ``vel``) or
    "attitude" (``q``, w x y z), stamped ``t_stamp_s`` (PX4's time_boot), arriving at
    ``t_deliver_s`` (both on the simulation's clock)."""

    kind: str
    t_stamp_s: float
    t_deliver_s: float
    pos: np.ndarray | None = None
    vel: np.ndarray | None = None
    q: np.ndarray | None = None


class EgoPath:
    """PX4's ego streams from a simulated vehicle's truth (module docstring)."""

    def __init__(self, params: EgoPathParams = PX4_EGO_PATH, *, seed: int = 0,
                 step_s: float = 0.001) -> None:
        self.params = params
        self.rng = np.random.default_rng(seed)
        self.step_s = step_s
        n = int(math.ceil((params.longest_lag_s + 0.05) / step_s)) + 2
        self._t = np.full(n, -math.inf)
        self._pos = np.zeros((n, 3))
        self._vel = np.zeros((n, 3))
        self._q = np.zeros((n, 4))
        self._head = -1
        self._count = 0
        self._next = {"position": math.nan, "attitude": math.nan}
        self._last_deliver = {"position": -math.inf, "attitude": -math.inf}
        self._frozen: dict[str, EgoSample | None] = {"position": None, "attitude": None}
        self.pending: list[EgoSample] = []

    def record(self, t_s: float, pos, vel, q) -> None:
        """The truth at ``t_s`` (call at every physics step, times increasing)."""
        self._head = (self._head + 1) % len(self._t)
        self._t[self._head] = t_s
        self._pos[self._head] = pos
        self._vel[self._head] = vel
        self._q[self._head] = q
        self._count = min(self._count + 1, len(self._t))
        if math.isnan(self._next["position"]):
            p = self.params
            self._next["position"] = t_s + self.rng.uniform(0.0, 1.0 / p.position_rate_hz)
            self._next["attitude"] = t_s + self.rng.uniform(0.0, 1.0 / p.attitude_rate_hz)
        self._sample_due(t_s)

    def due(self, t_s: float) -> list[EgoSample]:
        """The samples delivered by ``t_s``, in delivery order (taken from pending)."""
        out = [s for s in self.pending if s.t_deliver_s <= t_s]
        if out:
            self.pending = [s for s in self.pending if s.t_deliver_s > t_s]
            out.sort(key=lambda s: s.t_deliver_s)
        return out

    # ------------------------------------------------------------------ internals
    def _truth_at(self, t_s: float) -> int:
        """The ring index of the newest truth at or before ``t_s`` (the oldest held if
        none is)."""
        k = self._head
        for _ in range(self._count - 1):
            if self._t[k] <= t_s + 1e-12:
                return k
            k = (k - 1) % len(self._t)
        return k

    def _lag_at(self, t_s: float) -> float:
        p = self.params
        return p.estimator_lag_s + sum(f.lag_s for f in p.faults
                                       if f.kind == LAG and f.active(t_s))

    def _sample_due(self, t_s: float) -> None:
        p = self.params
        for kind, rate in (("position", p.position_rate_hz), ("attitude", p.attitude_rate_hz)):
            while self._next[kind] <= t_s + 1e-12:
                t_k = self._next[kind]
                self._next[kind] = t_k + 1.0 / rate
                self.pending.append(self._sample(kind, t_k))

    def _sample(self, kind: str, t_k: float) -> EgoSample:
        p, rng = self.params, self.rng
        deliver = t_k + p.link_delay_s + (rng.uniform(0.0, p.link_jitter_s)
                                          if p.link_jitter_s > 0.0 else 0.0)
        deliver = max(deliver, self._last_deliver[kind])
        self._last_deliver[kind] = deliver
        frozen = any(f.kind == FROZEN and f.active(t_k) for f in p.faults)
        if frozen and self._frozen[kind] is not None:
            old = self._frozen[kind]
            return EgoSample(kind, t_k, deliver, old.pos, old.vel, old.q)
        lag = self._lag_at(t_k)
        i = self._truth_at(t_k - lag)
        stamp = self._t[i] + lag if math.isfinite(self._t[i]) else t_k
        if kind == "position":
            pos = self._pos[i] + rng.normal(0.0, p.position_noise_m, 3)
            vel = self._vel[i] + rng.normal(0.0, p.velocity_noise_mps, 3)
            for f in p.faults:
                if f.kind == VELOCITY_BIAS and f.active(t_k):
                    vel = vel + np.asarray(f.bias_mps)
            sample = EgoSample(kind, stamp, deliver, pos=pos, vel=vel)
        else:
            sample = EgoSample(kind, stamp, deliver, q=_perturbed(self._q[i],
                                                                  p.attitude_noise_rad, rng))
        self._frozen[kind] = sample if frozen else None
        return sample


def _perturbed(q: np.ndarray, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """q turned by a small rotation of N(0, sigma^2) about each body axis."""
    out = q.copy()
    if sigma_rad <= 0.0:
        return out
    d = rng.normal(0.0, sigma_rad, 3)
    angle = float(np.linalg.norm(d))
    if angle < 1e-15:
        return out
    dq = np.zeros(4)
    quaternion_from_axis_angle(d / angle, angle, dq)
    quaternion_multiply(q, dq, out)
    return out / np.linalg.norm(out)
