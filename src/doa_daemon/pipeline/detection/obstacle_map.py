"""The radar's static returns as the 72 sectors of MAVLink OBSTACLE_DISTANCE.

PX4's Collision Prevention (``src/lib/collision_prevention``, Position mode with
``CP_DIST`` > 0) keeps the pilot short of whatever its obstacle map holds. A companion
feeds that map with OBSTACLE_DISTANCE (common.xml, id 330): ``distances[72]`` in cm,
``UINT16_MAX`` = unknown / not covered, ``max_distance + 1`` = nothing within
``max_distance``, sector j's direction ``angle_offset + j * increment`` clockwise from
the front in ``MAV_FRAME_BODY_FRD``. This module folds each frame's static returns
(the dynamic filter's complement, ``Detector.static_mask``) into per-sector nearest
horizontal distances, and encodes them.

Sector layout: 72 sectors of 5 deg over the full circle, ``angle_offset`` 0, sector k
centred on 5k deg (k = 0 straight ahead, 18 to the right), the sectors the radar does
not see ``UINT16_MAX``. Why, against what PX4 does with a message:

* PX4's own map is 5 deg sectors in the body frame with offset 0 (one per
  ``distances`` entry; some releases 10 deg). Current PX4 copies every message
  sector into each map sector it overlaps, sector j spanning
  ``[j inc + offset - inc/2, j inc + offset + inc/2)``, the last one written winning
  (not the nearest). With ``increment`` 5 and offset 0 each message sector is
  exactly one map sector: nothing is resampled, so nothing near is overwritten by
  something far.
* A finer ``increment_f`` (e.g. the field of view / 72) is not safe: PX4 loops over
  360 / increment message sectors, past the 72 entries of ``distances`` (an
  out-of-bounds read that becomes phantom obstacles; open PX4 fix, 2026), and older
  releases index ``ceil(angle / increment)`` from every map sector round the circle,
  also beyond 72. An offset that is not a multiple of 5 deg makes those releases
  read entry 72 as well. So: 5 deg, offset 0, ``increment`` and ``increment_f`` both 5.
* Older releases take map sector i's value from message entry ``ceil(5 i / 5) = i``
  and steer by ``floor(angle / 5)`` (sector i spanning [5i, 5i + 5)); the 10 deg
  releases read every other entry, ``2 i``, for [10 i, 10 i + 10). The
  ``sector_margin_deg`` widening (below) keeps a return in the entries all of them
  read, within the radar's own azimuth error.
* An uncovered sector reads ``UINT16_MAX``: PX4 then forbids flying that way unless
  ``CP_GO_NO_DATA`` is 1 (and allows it then only where no sensor ever had data).

Each sector k takes the returns whose azimuth lies in
``[5k - 2.5 - m, 5k + 2.5 + m)``, m = ``sector_margin_deg``: a return near an edge
counts in both neighbours. That errs towards "nearer", never "free": the radar's
azimuth error (``detection.angle_std_rad``, a few degrees) moves a wall's point across
an edge, and the releases above read a sector a little off centre.

Geometry: a return's offset from the vehicle in NED is p_L - p_ego = R_Lr p_R + o_L -
p_ego (``pipeline.frames``); it is rotated about the vertical by the vehicle's heading
only (the frame PX4 turns its sectors with: it uses the yaw of the attitude and nothing
else) and measured horizontally: distance sqrt(f^2 + r^2), azimuth atan2(r, f) (f
forward, r right). Its height above the vehicle, -(p_L - p_ego)_D, is along gravity,
so a tilted vehicle does not see the floor rise into the band. Returns more than
``band_above_m`` above or ``band_below_m`` below the vehicle are left out: indoors
the floor makes most of a frame's static returns (and the ceiling some), and as walls
they would stop the pilot everywhere. The band is what the vehicle can collide with
moving horizontally (its own height and the radar's elevation error about it); PX4's
Collision Prevention limits horizontal motion only.

A sector's distance over a publish interval is the nearest of all its returns in the
interval's frames (the radar sees a wall in some frames only); the owner resets it
after each message. Distances are horizontal metres, encoded in whole cm rounded
down (nearer), kept strictly inside (min_distance, max_distance): PX4 takes a reading
at max_distance as "nothing there" and ignores one at min_distance in parts of its
speed limit. A return at max_distance_m or beyond is left out; one nearer than
min_distance_m reads min_distance + 1 cm.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.config import Config, ObstacleDistanceConfig, obstacle_distance_limits_m
from doa_daemon.pipeline import frames

__all__ = [
    "COUNTER_NAMES",
    "SECTORS",
    "SECTOR_DEG",
    "UNKNOWN_CM",
    "ObstacleMap",
    "covered_sectors",
    "encode_sectors",
    "fold_static_returns",
    "sector_window_deg",
]

#: OBSTACLE_DISTANCE's distances[] length, and PX4's map sectors.
SECTORS = 72
#: Width of a sector: 360 / SECTORS.
SECTOR_DEG = 360.0 / SECTORS
#: "Unknown / not covered" in OBSTACLE_DISTANCE (UINT16_MAX).
UNKNOWN_CM = 65535
#: The heading is undefined when the body's x axis is this close to vertical.
_MIN_HEADING_NORM = 1e-6

COUNTER_NAMES = (
    "frames",              # frames folded in
    "bad_pose_frames",     # skipped: attitude not finite, zero, or nose straight up/down
    "static_returns",      # static returns looked at
    "out_of_band",         # left out: above band_above_m or below band_below_m
    "beyond_max",          # left out: at max_distance_m or beyond
    "folded",              # folded into one sector or more
)
(C_FRAMES, C_BAD_POSE, C_STATIC, C_OUT_OF_BAND, C_BEYOND_MAX,
 C_FOLDED) = range(len(COUNTER_NAMES))


def sector_window_deg(k: int, margin_deg: float) -> tuple[float, float]:
    """Sector k's azimuth window [lo, hi) in degrees clockwise from the front (hi - lo =
    5 + 2 margin; not wrapped)."""
    half = 0.5 * SECTOR_DEG + margin_deg
    return k * SECTOR_DEG - half, k * SECTOR_DEG + half


@numba.njit(cache=True)
def fold_static_returns(points: np.ndarray, n: int, static_mask: np.ndarray,
                        rot_ned_from_radar: np.ndarray, origin_ned_m: np.ndarray,
                        ego_pos_ned_m: np.ndarray, q_ned_from_body: np.ndarray,
                        band_above_m: float, band_below_m: float, min_distance_m: float,
                        max_distance_m: float, margin_deg: float, nearest_m: np.ndarray,
                        counters: np.ndarray) -> int:
    """Fold one frame's static returns into ``nearest_m`` (SECTORS,); returns how many
    (-1, nothing folded, when the attitude gives no heading).

    ``points`` (>= n, >= 3) radar-frame x, y, z; ``static_mask[i]`` 1 for a static
    return (only those are used); ``rot_ned_from_radar`` / ``origin_ned_m`` the radar's
    pose this frame (``Detector.rot_ned_from_radar`` / ``origin_ned_m``); the vehicle's
    position and attitude q = (w, x, y, z). ``nearest_m[k]`` becomes the smaller of
    itself and each return's horizontal distance in sector k's window (module doc);
    returns nearer than ``min_distance_m`` count as at it.
    """
    w, x, y, z = q_ned_from_body[0], q_ned_from_body[1], q_ned_from_body[2], q_ned_from_body[3]
    n2 = w * w + x * x + y * y + z * z
    # the body's x axis in NED, (R00, R10) of R(q), projected on the horizontal
    fx = (w * w + x * x - y * y - z * z)
    fy = 2.0 * (x * y + w * z)
    h = math.sqrt(fx * fx + fy * fy)
    if not (math.isfinite(h) and n2 >= frames.QUATERNION_MIN_NORM ** 2
            and h >= _MIN_HEADING_NORM * n2):
        counters[C_BAD_POSE] += 1
        return -1
    c = fx / h
    s = fy / h
    half = 0.5 * SECTOR_DEG + margin_deg
    folded = 0
    for i in range(min(n, static_mask.shape[0])):
        if static_mask[i] == 0:
            continue
        counters[C_STATIC] += 1
        px = float(points[i, 0])
        py = float(points[i, 1])
        pz = float(points[i, 2])
        d0 = (rot_ned_from_radar[0, 0] * px + rot_ned_from_radar[0, 1] * py
              + rot_ned_from_radar[0, 2] * pz + origin_ned_m[0] - ego_pos_ned_m[0])
        d1 = (rot_ned_from_radar[1, 0] * px + rot_ned_from_radar[1, 1] * py
              + rot_ned_from_radar[1, 2] * pz + origin_ned_m[1] - ego_pos_ned_m[1])
        d2 = (rot_ned_from_radar[2, 0] * px + rot_ned_from_radar[2, 1] * py
              + rot_ned_from_radar[2, 2] * pz + origin_ned_m[2] - ego_pos_ned_m[2])
        up = -d2
        if not (up <= band_above_m and up >= -band_below_m):
            counters[C_OUT_OF_BAND] += 1
            continue
        fwd = c * d0 + s * d1
        right = -s * d0 + c * d1
        r = math.sqrt(fwd * fwd + right * right)
        if not r < max_distance_m:
            counters[C_BEYOND_MAX] += 1
            continue
        if r < min_distance_m:
            r = min_distance_m
        az = math.degrees(math.atan2(right, fwd))
        lo = int(math.floor((az - half) / SECTOR_DEG)) + 1
        hi = int(math.floor((az + half) / SECTOR_DEG))
        for k in range(lo, hi + 1):
            kk = k % SECTORS
            if r < nearest_m[kk]:
                nearest_m[kk] = r
        folded += 1
    counters[C_FOLDED] += folded
    counters[C_FRAMES] += 1
    return folded


@numba.njit(cache=True)
def encode_sectors(nearest_m: np.ndarray, covered: np.ndarray, min_cm: int, max_cm: int,
                   out: np.ndarray) -> None:
    """``out`` (SECTORS,) uint16: OBSTACLE_DISTANCE's distances[] from ``nearest_m``.

    Not covered: UNKNOWN_CM; covered without a return (inf): max_cm + 1; else the
    distance in cm rounded down, within [min_cm + 1, max_cm - 1] (module doc).
    """
    for k in range(SECTORS):
        d = nearest_m[k]
        if not covered[k]:
            out[k] = UNKNOWN_CM
        elif not d < math.inf:
            out[k] = max_cm + 1
        else:
            cm = int(math.floor(d * 100.0))
            out[k] = min(max(cm, min_cm + 1), max_cm - 1)


def covered_sectors(boresight_az_deg: float, field_of_view_deg: float) -> np.ndarray:
    """(SECTORS,) bool: the sectors wholly inside the field of view centred on the
    boresight's azimuth (degrees clockwise from the front)."""
    k = np.arange(SECTORS)
    delta = (k * SECTOR_DEG - boresight_az_deg + 180.0) % 360.0 - 180.0
    if field_of_view_deg >= 360.0:
        return np.ones(SECTORS, dtype=np.bool_)
    return np.abs(delta) + 0.5 * SECTOR_DEG <= 0.5 * field_of_view_deg + 1e-9


class ObstacleMap:
    """The per-sector nearest static return over a publish interval.

    ``ObstacleMap(od_cfg, rotation_body_from_radar, min_distance_m, max_distance_m)``;
    :meth:`from_config` resolves the limits. :meth:`add_frame` folds a frame in (no
    allocation, no clock); :meth:`take` encodes the interval's sectors into
    :attr:`distances_cm` and starts a new interval, or returns None when no frame came
    in it (the radar delivered nothing: nothing is to be sent).
    """

    def __init__(self, od_cfg: ObstacleDistanceConfig, rotation_body_from_radar: np.ndarray,
                 min_distance_m: float, max_distance_m: float) -> None:
        if not 0.0 <= min_distance_m < max_distance_m:
            raise ValueError("need 0 <= min_distance_m < max_distance_m")
        self.cfg = od_cfg
        self.min_cm = int(math.floor(min_distance_m * 100.0))
        self.max_cm = int(math.floor(max_distance_m * 100.0))
        if self.max_cm + 1 >= UNKNOWN_CM or self.max_cm - self.min_cm < 2:
            raise ValueError("max_distance_m must stay below 655.34 m and 2 cm past the minimum")
        self.min_distance_m = float(min_distance_m)
        self.max_distance_m = float(max_distance_m)
        bore = np.asarray(rotation_body_from_radar, dtype=float).reshape(3, 3)[:, 1]
        self.boresight_az_deg = math.degrees(math.atan2(bore[1], bore[0]))
        self.covered = covered_sectors(self.boresight_az_deg, od_cfg.field_of_view_deg)
        self.nearest_m = np.full(SECTORS, np.inf)
        self.distances_cm = np.zeros(SECTORS, dtype=np.uint16)
        self.counters = np.zeros(len(COUNTER_NAMES), dtype=np.int64)
        self.frames = 0        # frames folded in since the last take()

    @classmethod
    def from_config(cls, cfg: Config) -> ObstacleMap:
        lo, hi = obstacle_distance_limits_m(cfg)
        rot, _ = frames.mounting_arrays(cfg.mounting)
        return cls(cfg.obstacle_distance, rot, lo, hi)

    def counts(self) -> dict[str, int]:
        return {name: int(v) for name, v in zip(COUNTER_NAMES, self.counters, strict=True)}

    def add_frame(self, points: np.ndarray, n: int, static_mask: np.ndarray,
                  rot_ned_from_radar: np.ndarray, origin_ned_m: np.ndarray,
                  ego_pos_ned_m: np.ndarray, q_ned_from_body: np.ndarray) -> int:
        """Fold a frame's static returns in (rows ``[:n]``); returns how many went in,
        -1 when the attitude gave no heading (the frame does not count)."""
        c = self.cfg
        folded = fold_static_returns(points, int(n), static_mask, rot_ned_from_radar,
                                     origin_ned_m, ego_pos_ned_m, q_ned_from_body,
                                     c.band_above_m, c.band_below_m, self.min_distance_m,
                                     self.max_distance_m, c.sector_margin_deg,
                                     self.nearest_m, self.counters)
        if folded >= 0:   # a frame without a heading says nothing of the sectors
            self.frames += 1
        return folded

    def take(self) -> np.ndarray | None:
        """The interval's OBSTACLE_DISTANCE distances[] (a view, valid until the next
        take), then a new interval; None when no frame was folded in since the last."""
        if self.frames == 0:
            return None
        encode_sectors(self.nearest_m, self.covered, self.min_cm, self.max_cm,
                       self.distances_cm)
        self.reset()
        return self.distances_cm

    def reset(self) -> None:
        self.nearest_m.fill(np.inf)
        self.frames = 0

    def warm_up(self) -> None:
        """Compile (or load from the cache) and run both kernels once; no trace left."""
        pts = np.zeros((2, 4), dtype=np.float32)
        pts[:, 1] = (2.0, 3.0)
        mask = np.ones(2, dtype=np.uint8)
        saved = self.counters.copy()
        self.add_frame(pts, 2, mask, np.eye(3), np.zeros(3), np.zeros(3),
                       np.array([1.0, 0.0, 0.0, 0.0]))
        self.take()
        self.counters[:] = saved
        self.reset()
