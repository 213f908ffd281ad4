"""Ball throws: start, speed, aim, optional gravity (local NED).

A :class:`Throw` is a point mass released at ``t0_s`` from ``start_ned_m`` with
``velocity_ned_mps``, then accelerated by gravity (``gravity_mps2`` along +D,
0 for a straight throw)::

    p(t) = p0 + v0 (t - t0) + 1/2 g e_D (t - t0)^2        (t >= t0)

Before release it rests at p0.

:func:`throw_at` aims a throw from a start point so that it passes a target at a
chosen miss distance. The aim point is the target offset by ``miss_m`` in the
plane normal to the start-to-target line, at ``miss_angle_rad`` from the
horizontal right-hand side of the throw direction, measured towards up.
Without gravity the line through the aim point then has exactly that closest
distance: its direction makes the angle asin(miss / |start - target|) with the
line of sight. With gravity the release velocity is the low-angle ballistic
solution through that aim point. Solving |d - 1/2 g t^2 e_D| = v t for
T = t^2 gives

    g^2 T^2 / 4 - (v^2 + g d_D) T + |d|^2 = 0,

and an unreachable aim point (negative discriminant) raises ValueError.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Throw", "random_throw", "throw_at"]


@dataclass(frozen=True)
class Throw:
    """A released ball (module docstring)."""

    start_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray
    gravity_mps2: float = 0.0
    t0_s: float = 0.0
    speed_mps: float = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_ned_m", np.asarray(self.start_ned_m, dtype=float))
        object.__setattr__(self, "velocity_ned_mps",
                           np.asarray(self.velocity_ned_mps, dtype=float))
        object.__setattr__(self, "speed_mps", float(np.linalg.norm(self.velocity_ned_mps)))

    def position(self, t_s: float, out: np.ndarray | None = None) -> np.ndarray:
        """p(t) [m]."""
        out = np.empty(3) if out is None else out
        dt = max(0.0, t_s - self.t0_s)
        out[:] = self.start_ned_m + self.velocity_ned_mps * dt
        out[2] += 0.5 * self.gravity_mps2 * dt * dt
        return out

    def velocity(self, t_s: float, out: np.ndarray | None = None) -> np.ndarray:
        """p'(t) [m/s] (zero before release)."""
        out = np.empty(3) if out is None else out
        dt = t_s - self.t0_s
        if dt < 0:
            out[:] = 0.0
            return out
        out[:] = self.velocity_ned_mps
        out[2] += self.gravity_mps2 * dt
        return out

    def closest_approach(self, point_ned_m, t_max_s: float = 10.0) -> tuple[float, float]:
        """(time, distance) of the closest approach to a fixed point after release."""
        d = self.start_ned_m - np.asarray(point_ned_m, dtype=float)
        v = self.velocity_ned_mps
        if self.gravity_mps2 == 0.0:
            vv = float(v @ v)
            t = 0.0 if vv == 0 else max(0.0, -float(d @ v) / vv)
            return self.t0_s + t, float(np.linalg.norm(d + v * t))
        ts = np.linspace(0.0, t_max_s, int(t_max_s * 1000) + 1)
        pts = d[None, :] + v[None, :] * ts[:, None]
        pts[:, 2] += 0.5 * self.gravity_mps2 * ts * ts
        dist = np.linalg.norm(pts, axis=1)
        k = int(np.argmin(dist))
        return self.t0_s + float(ts[k]), float(dist[k])


def _basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit 'right' (horizontal) and 'up' vectors normal to ``direction`` (NED)."""
    down = np.array([0.0, 0.0, 1.0])
    right = np.cross(down, direction)
    if np.linalg.norm(right) < 1e-9:            # vertical throw: pick East
        right = np.array([0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, direction)
    up /= np.linalg.norm(up)
    if up[2] > 0:                                 # NED: up has negative D
        up = -up
    return right, up


def throw_at(target_ned_m, start_ned_m, speed_mps: float, *, miss_m: float = 0.0,
             miss_angle_rad: float = 0.0, gravity_mps2: float = 0.0,
             t0_s: float = 0.0) -> Throw:
    """A throw from ``start`` at ``speed`` passing ``target`` at ``miss_m`` (module doc)."""
    target = np.asarray(target_ned_m, dtype=float)
    start = np.asarray(start_ned_m, dtype=float)
    los = target - start
    dist = float(np.linalg.norm(los))
    if not dist > 0:
        raise ValueError("start and target coincide")
    if not speed_mps > 0:
        raise ValueError("speed must be positive")
    if not 0.0 <= miss_m < dist:
        raise ValueError(f"miss distance {miss_m} must be in [0, {dist:.3f})")
    u = los / dist
    right, up = _basis(u)
    offset_dir = math.cos(miss_angle_rad) * right + math.sin(miss_angle_rad) * up
    if gravity_mps2 == 0.0:
        s = miss_m / dist
        direction = math.sqrt(1.0 - s * s) * u + s * offset_dir
        return Throw(start, speed_mps * direction, 0.0, t0_s)
    # ballistic: pass through the aim point target + miss * offset
    d = target + miss_m * offset_dir - start
    g = gravity_mps2
    b = speed_mps ** 2 + g * d[2]
    disc = b * b - g * g * float(d @ d)
    if disc < 0:
        raise ValueError(f"a ball at {speed_mps} m/s cannot reach the aim point "
                         f"{float(np.linalg.norm(d)):.2f} m away under gravity")
    big_t = (b - math.sqrt(disc)) / (0.5 * g * g)
    t_fl = math.sqrt(big_t)
    v0 = (d - 0.5 * g * np.array([0.0, 0.0, 1.0]) * big_t) / t_fl
    return Throw(start, v0, g, t0_s)


def random_throw(rng: np.random.Generator, target_ned_m, *, distance_m: float = 5.0,
                 speed_range_mps: tuple[float, float] = (3.0, 8.4),
                 azimuth_range_rad: tuple[float, float] = (-0.3, 0.3),
                 elevation_range_rad: tuple[float, float] = (-0.15, 0.15),
                 boresight_ned=(1.0, 0.0, 0.0), miss_m: float = 0.0,
                 gravity_mps2: float = 0.0, t0_s: float = 0.0) -> Throw:
    """A throw from ``distance_m`` in front of ``target`` (around ``boresight_ned``).

    Speed uniform in ``speed_range_mps``; the start's azimuth and elevation
    (radians, about the horizontal boresight) uniform in their ranges; the miss
    direction uniform on the circle normal to the throw.
    """
    target = np.asarray(target_ned_m, dtype=float)
    bs = np.asarray(boresight_ned, dtype=float)
    bs = bs / np.linalg.norm(bs)
    az = rng.uniform(*azimuth_range_rad)
    el = rng.uniform(*elevation_range_rad)
    right, up = _basis(bs)
    direction = (math.cos(el) * (math.cos(az) * bs + math.sin(az) * right)
                 + math.sin(el) * up)
    start = target + distance_m * direction
    speed = rng.uniform(*speed_range_mps)
    return throw_at(target, start, speed, miss_m=miss_m,
                    miss_angle_rad=rng.uniform(0.0, 2.0 * math.pi),
                    gravity_mps2=gravity_mps2, t0_s=t0_s)
