"""A throw scene: a vehicle, a ball thrown at it, a static room, seen by the radar.

The scene is deterministic (seeded): the same arguments give the same frames,
byte for byte. It is what the bundled sample capture, the daemon's end-to-end
test and the latency benchmark feed to the daemon.

Defaults: the vehicle hovers 1.5 m above the floor facing north (the letter's
flight experiments, V-D); a handball-sized ball (letter: <= 0.2 m; radius 0.1 m,
RCS 0.01 m^2) is released 0.3 s in, 5 m ahead, at 8 m/s under gravity, aimed to
pass 0.3 m to the vehicle's right (within R_sum = 0.8 m: a threat).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from doa_daemon.config import MountingConfig
from doa_daemon.radar_tlv import encode_frame
from doa_daemon.sim.radar import RadarModel, RadarModelParams, SimObject
from doa_daemon.sim.throw import Throw, throw_at

__all__ = ["Room", "ThrowScene", "scene_frames"]

#: AWR2944 MCU+ SDK demo header words used for synthetic frames (see ti-uart-format.md).
AWR2944_PLATFORM = 0x2944
MCUPLUS_SDK_VERSION = 0x04070000
GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class Room:
    """A box room about the vehicle's start, level, its walls along N and E, seen as
    point scatterers: walls at ``north_m`` / ``east_m`` / ``south_m`` / ``west_m`` from
    the vehicle, columns every ``spacing_m``, one row at the vehicle's height and one
    ``off_height_m`` above and below it; the floor ``floor_below_m`` under the vehicle
    as rows across the room every ``spacing_m`` along N."""

    north_m: float = 5.0
    east_m: float = 3.0
    south_m: float = 3.0
    west_m: float = 3.0
    floor_below_m: float = 1.5
    off_height_m: float = 1.0
    spacing_m: float = 0.3

    def scatterers_ned_m(self, vehicle_ned_m) -> np.ndarray:
        """(n, 3) NED positions of the room's scatterers."""
        n0, e0, d0 = (float(c) for c in vehicle_ned_m)
        h = self.spacing_m
        heights = (0.0, self.off_height_m, -self.off_height_m)       # up from the vehicle
        along_e = np.arange(-self.west_m, self.east_m + 1e-9, h)
        along_n = np.arange(-self.south_m, self.north_m + 1e-9, h)
        rows = []
        for up in heights:
            for e in along_e:
                rows.append((n0 + self.north_m, e0 + e, d0 - up))
                rows.append((n0 - self.south_m, e0 + e, d0 - up))
            for n in along_n:
                rows.append((n0 + n, e0 + self.east_m, d0 - up))
                rows.append((n0 + n, e0 - self.west_m, d0 - up))
        for n in along_n:
            for e in along_e[::4]:
                rows.append((n0 + n, e0 + e, d0 + self.floor_below_m))
        return np.array(rows, dtype=float)

    def horizontal_distance_m(self, azimuth_rad: np.ndarray) -> np.ndarray:
        """Distance from the vehicle to the walls along a horizontal ray at
        ``azimuth_rad`` from north (clockwise, NED)."""
        c, s = np.cos(azimuth_rad), np.sin(azimuth_rad)
        with np.errstate(divide="ignore"):
            dn = np.where(c > 0, self.north_m / c, np.where(c < 0, -self.south_m / c, np.inf))
            de = np.where(s > 0, self.east_m / s, np.where(s < 0, -self.west_m / s, np.inf))
        return np.minimum(dn, de)

    def nearest_within_m(self, lo_deg: float, hi_deg: float) -> float:
        """The nearest wall point over the azimuths [lo, hi] (degrees from north,
        clockwise), sampled every 0.05 deg; inf for an empty interval."""
        if not lo_deg < hi_deg:
            return math.inf
        grid = np.linspace(lo_deg, hi_deg, max(2, int((hi_deg - lo_deg) / 0.05) + 1))
        return float(self.horizontal_distance_m(np.radians(grid)).min())


@dataclass(frozen=True)
class ThrowScene:
    vehicle_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.5)
    vehicle_vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    ball: bool = True
    start_distance_m: float = 5.0
    start_height_m: float = 0.0        # above the vehicle
    speed_mps: float = 8.0
    miss_m: float = 0.3
    miss_angle_rad: float = 0.0        # 0: to the vehicle's right of the throw line
    gravity_mps2: float = GRAVITY_MPS2
    ball_radius_m: float = 0.1
    ball_rcs_m2: float = 0.01
    release_s: float = 0.3
    duration_s: float = 2.0
    frame_period_s: float = 0.010
    seed: int = 1
    room: Room | None = None           # None: the radar model's random clutter

    def quaternion(self) -> np.ndarray:
        return np.array([math.cos(self.yaw_rad / 2), 0.0, 0.0, math.sin(self.yaw_rad / 2)])

    def throw(self) -> Throw:
        target = np.asarray(self.vehicle_ned_m, float)
        ahead = np.array([math.cos(self.yaw_rad), math.sin(self.yaw_rad), 0.0])
        start = target + self.start_distance_m * ahead + np.array([0, 0, -self.start_height_m])
        return throw_at(target, start, self.speed_mps, miss_m=self.miss_m,
                        miss_angle_rad=self.miss_angle_rad, gravity_mps2=self.gravity_mps2,
                        t0_s=self.release_s)


def scene_frames(scene: ThrowScene, mounting: MountingConfig | None = None,
                 params: RadarModelParams | None = None,
                 dialect: str = "sdk3") -> Iterator[tuple[float, bytes]]:
    """Yield (t_s, frame bytes) every frame period for the scene's duration.

    The vehicle moves at its constant velocity (hover by default); frame k is the
    radar's view at t_k = k T_f.
    """
    model = RadarModel(mounting or MountingConfig(), params, seed=scene.seed)
    q = scene.quaternion()
    pos0 = np.asarray(scene.vehicle_ned_m, float)
    vel = np.asarray(scene.vehicle_vel_ned_mps, float)
    if scene.room is None:
        model.place_clutter(pos0, q, floor_down_m=0.0)
    else:
        model.clutter_ned_m = scene.room.scatterers_ned_m(pos0)
    throw = scene.throw() if scene.ball else None
    n_frames = int(round(scene.duration_s / scene.frame_period_s))
    cycles_per_frame = int(300e6 * scene.frame_period_s)   # R5F at 300 MHz
    for k in range(n_frames):
        t = k * scene.frame_period_s
        ego = pos0 + vel * t
        objects = []
        if throw is not None and t >= scene.release_s:
            objects.append(SimObject(throw.position(t), throw.velocity(t),
                                     scene.ball_radius_m, scene.ball_rcs_m2))
        points, snr, noise = model.observe(objects, ego, vel, q)
        yield t, encode_frame(dialect, k, points, snr_db=snr, noise_db=noise,
                              platform=AWR2944_PLATFORM, version=MCUPLUS_SDK_VERSION,
                              time_cpu_cycles=(k * cycles_per_frame) & 0xFFFFFFFF)
