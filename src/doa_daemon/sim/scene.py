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

__all__ = ["ThrowScene", "scene_frames"]

#: AWR2944 MCU+ SDK demo header words used for synthetic frames (see ti-uart-format.md).
AWR2944_PLATFORM = 0x2944
MCUPLUS_SDK_VERSION = 0x04070000
GRAVITY_MPS2 = 9.81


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
    model.place_clutter(pos0, q, floor_down_m=0.0)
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
