"""The obstacle map: static returns -> OBSTACLE_DISTANCE sectors (pipeline/detection/obstacle_map)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.config import Config, MountingConfig, ObstacleDistanceConfig
from doa_daemon.pipeline import frames
from doa_daemon.pipeline.detection import obstacle_map as om
from doa_daemon.pipeline.detection.obstacle_map import SECTORS, UNKNOWN_CM, ObstacleMap

MOUNT = MountingConfig()
ROT_BR, OFFSET_B = frames.mounting_arrays(MOUNT)


def yaw_q(yaw_rad: float, pitch_rad: float = 0.0) -> np.ndarray:
    """q = yaw about D, then pitch about the body's y (nose up for > 0)."""
    qy = np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])
    qp = np.array([math.cos(pitch_rad / 2), 0.0, math.sin(pitch_rad / 2), 0.0])
    out = np.zeros(4)
    frames.quaternion_multiply(qy, qp, out)
    return out


def radar_points(ned_points, ego_pos, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NED points as the radar would report them: (points (n, 4) float32, rot, origin)."""
    rot, origin = np.zeros((3, 3)), np.zeros(3)
    assert frames.radar_pose_ned(ROT_BR, OFFSET_B, q, np.asarray(ego_pos, float), rot, origin)
    ned = np.asarray(ned_points, float).reshape(-1, 3)
    radar = (ned - origin) @ rot      # R^T (p - o)
    pts = np.zeros((len(ned), 4), dtype=np.float32)
    pts[:, :3] = radar
    return pts, rot, origin


def fold(ned_points, ego_pos=(0.0, 0.0, -1.5), q=None, margin_deg=0.0, band=(0.5, 0.5),
         limits=(0.2, 15.0), mask=None):
    q = yaw_q(0.0) if q is None else q
    pts, rot, origin = radar_points(ned_points, ego_pos, q)
    mask = np.ones(len(pts), dtype=np.uint8) if mask is None else mask
    nearest = np.full(SECTORS, np.inf)
    counters = np.zeros(len(om.COUNTER_NAMES), dtype=np.int64)
    n = om.fold_static_returns(pts, len(pts), mask, rot, origin, np.asarray(ego_pos, float),
                               q, band[0], band[1], limits[0], limits[1], margin_deg,
                               nearest, counters)
    return n, nearest, dict(zip(om.COUNTER_NAMES, counters.tolist(), strict=True))


def at(distance_m: float, bearing_deg: float, up_m: float = 0.0, ego=(0.0, 0.0, -1.5)):
    """A NED point ``distance_m`` away horizontally at ``bearing_deg`` from north."""
    b = math.radians(bearing_deg)
    return (ego[0] + distance_m * math.cos(b), ego[1] + distance_m * math.sin(b),
            ego[2] - up_m)


# ------------------------------------------------------------------ hand geometry
def test_a_return_lands_in_the_sector_of_its_bearing_at_its_horizontal_distance() -> None:
    n, nearest, c = fold([at(3.0, 0.0), at(2.0, 30.0), at(4.0, -90.0), at(2.5, 181.0)])
    assert n == 4 and c["folded"] == 4
    assert nearest[0] == pytest.approx(3.0)
    assert nearest[6] == pytest.approx(2.0)          # 30 deg right: sector 6
    assert nearest[54] == pytest.approx(4.0)         # 90 deg left: sector 54 (270 deg)
    assert nearest[36] == pytest.approx(2.5)         # behind: 181 deg is sector 36
    assert np.isinf(np.delete(nearest, [0, 6, 54, 36])).all()


def test_sector_edges_are_half_open_and_the_nearest_return_wins() -> None:
    # sector 1 spans [2.5, 7.5): 2.4 deg is sector 0, 2.6 deg and 7.4 deg sector 1
    _, nearest, _ = fold([at(5.0, 2.4), at(4.0, 2.6), at(3.0, 7.4), at(6.0, 7.6)])
    assert nearest[0] == pytest.approx(5.0)
    assert nearest[1] == pytest.approx(3.0)
    assert nearest[2] == pytest.approx(6.0)


def test_the_margin_puts_a_return_into_its_neighbours() -> None:
    _, nearest, _ = fold([at(3.0, 1.0)], margin_deg=5.0)
    # window of sector k: [5k - 7.5, 5k + 7.5): 1 deg is in sectors 71, 0 and 1
    assert set(np.flatnonzero(np.isfinite(nearest))) == {71, 0, 1}
    _, nearest, _ = fold([at(3.0, 1.0)], margin_deg=1.0)
    assert set(np.flatnonzero(np.isfinite(nearest))) == {0}


def test_sectors_turn_with_the_heading_only() -> None:
    east = 0.5 * math.pi
    # facing east: a point east of the vehicle is straight ahead, one north on the left
    _, nearest, _ = fold([at(3.0, 90.0), at(2.0, 0.0)], q=yaw_q(east))
    assert nearest[0] == pytest.approx(3.0) and nearest[54] == pytest.approx(2.0)
    # pitched 20 deg nose down: the same (PX4 turns its sectors by the yaw alone), and
    # the height band is along gravity: a point at the vehicle's height stays in it
    _, tilted, c = fold([at(3.0, 90.0), at(2.0, 0.0)], q=yaw_q(east, math.radians(-20)))
    assert tilted[0] == pytest.approx(3.0) and tilted[54] == pytest.approx(2.0)
    assert c["out_of_band"] == 0


def test_floor_and_ceiling_are_not_walls() -> None:
    pts = [at(3.0, 0.0, up_m=-1.5),     # the floor under a vehicle hovering at 1.5 m
           at(2.0, 10.0, up_m=1.2),     # the ceiling
           at(4.0, 20.0, up_m=-0.45),   # a table's edge, within the band
           at(3.5, 30.0, up_m=0.49)]
    _, nearest, c = fold(pts)
    assert c["out_of_band"] == 2 and c["folded"] == 2
    assert np.isinf(nearest[0]) and np.isinf(nearest[2])
    assert nearest[4] == pytest.approx(4.0) and nearest[6] == pytest.approx(3.5)
    _, wide, _ = fold(pts, band=(1.5, 2.0))
    assert wide[0] == pytest.approx(3.0) and wide[2] == pytest.approx(2.0)


def test_the_distance_limits() -> None:
    _, nearest, c = fold([at(0.1, 0.0, up_m=0.3), at(15.0, 30.0), at(14.9, 60.0)])
    assert nearest[0] == pytest.approx(0.2)      # nearer than min_distance: at it
    assert np.isinf(nearest[6]) and c["beyond_max"] == 1
    assert nearest[12] == pytest.approx(14.9)


def test_only_masked_returns_count() -> None:
    _, nearest, c = fold([at(3.0, 0.0), at(2.0, 30.0)], mask=np.array([0, 1], np.uint8))
    assert np.isinf(nearest[0]) and nearest[6] == pytest.approx(2.0)
    assert c["static_returns"] == 1


@pytest.mark.parametrize("q", [np.zeros(4), np.array([np.nan, 0, 0, 1.0]),
                               yaw_q(0.0, 0.5 * math.pi)])
def test_an_attitude_without_a_heading_folds_nothing(q) -> None:
    pts = np.array([[0.0, 3.0, 0.0, 0.0]], dtype=np.float32)
    nearest = np.full(SECTORS, np.inf)
    counters = np.zeros(len(om.COUNTER_NAMES), dtype=np.int64)
    assert om.fold_static_returns(pts, 1, np.ones(1, np.uint8), np.eye(3), np.zeros(3),
                                  np.zeros(3), q, 0.5, 0.5, 0.2, 15.0, 0.0, nearest,
                                  counters) == -1
    assert np.isinf(nearest).all() and counters[om.COUNTER_NAMES.index("bad_pose_frames")] == 1


def test_the_encoding() -> None:
    nearest = np.full(SECTORS, np.inf)
    nearest[:4] = (0.05, 3.4567, 14.999, 2.0)
    covered = np.zeros(SECTORS, dtype=np.bool_)
    covered[:5] = True
    out = np.zeros(SECTORS, dtype=np.uint16)
    om.encode_sectors(nearest, covered, 20, 1500, out)
    assert out[:5].tolist() == [21, 345, 1499, 200, 1501]   # rounded down, inside (min, max)
    assert (out[5:] == UNKNOWN_CM).all()


def test_the_letter_radar_covers_31_sectors_ahead() -> None:
    m = ObstacleMap.from_config(Config())
    assert m.boresight_az_deg == pytest.approx(0.0)
    assert set(np.flatnonzero(m.covered)) == set(range(0, 16)) | set(range(57, 72))
    assert (m.min_cm, m.max_cm) == (20, 1500)
    # a radar looking right (boresight along the body's y): the sectors about 90 deg
    right = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0))
    cfg = Config(mounting=MountingConfig(rotation_body_from_radar=right))
    assert set(np.flatnonzero(ObstacleMap.from_config(cfg).covered)) == set(range(3, 34))
    full = om.covered_sectors(0.0, 360.0)
    assert full.all()


# --------------------------------------------------------------- against numpy
def reference(pts, mask, rot, origin, ego, q, band, limits, margin):
    """Plain numpy: heading from the yaw of q, sector membership by angle difference."""
    w, x, y, z = q / np.linalg.norm(q)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    d = pts[:, :3].astype(float) @ rot.T + origin - ego
    fwd = math.cos(yaw) * d[:, 0] + math.sin(yaw) * d[:, 1]
    right = -math.sin(yaw) * d[:, 0] + math.cos(yaw) * d[:, 1]
    r = np.hypot(fwd, right)
    up = -d[:, 2]
    keep = (mask == 1) & (up <= band[0]) & (up >= -band[1]) & (r < limits[1])
    r = np.maximum(r, limits[0])
    az = np.degrees(np.arctan2(right, fwd))
    out = np.full(SECTORS, np.inf)
    for k in range(SECTORS):
        delta = (az - 5.0 * k + 180.0) % 360.0 - 180.0
        inside = keep & (delta >= -2.5 - margin) & (delta < 2.5 + margin)
        if inside.any():
            out[k] = r[inside].min()
    return out, az


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), yaw=st.floats(-math.pi, math.pi),
       pitch=st.floats(-0.5, 0.5), roll=st.floats(-0.5, 0.5),
       margin=st.floats(0.0, 10.0), above=st.floats(0.1, 2.0), below=st.floats(0.1, 2.0))
def test_the_kernel_matches_a_numpy_reference(seed, yaw, pitch, roll, margin, above,
                                              below) -> None:
    rng = np.random.default_rng(seed)
    q = yaw_q(yaw, pitch)
    qr = np.array([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
    frames.quaternion_multiply(q.copy(), qr, q)
    ego = rng.uniform(-5, 5, 3)
    ned = ego + rng.uniform(-12, 12, (60, 3)) * np.array([1.0, 1.0, 0.2])
    pts, rot, origin = radar_points(ned, ego, q)
    mask = (rng.random(len(pts)) < 0.8).astype(np.uint8)
    band, limits = (above, below), (0.3, 10.0)
    expected, az = reference(pts, mask, rot, origin, ego, q, band, limits, margin)
    # a return within a hair of a window's edge may fall either way in float32 maths
    edge = (np.abs(((az + 2.5 + margin) % 5.0 + 2.5) % 5.0 - 2.5) < 1e-6)
    mask[edge] = 0
    expected, _ = reference(pts, mask, rot, origin, ego, q, band, limits, margin)
    nearest = np.full(SECTORS, np.inf)
    counters = np.zeros(len(om.COUNTER_NAMES), dtype=np.int64)
    om.fold_static_returns(pts, len(pts), mask, rot, origin, ego, q, above, below,
                           limits[0], limits[1], margin, nearest, counters)
    np.testing.assert_allclose(nearest, expected, rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------- the owner
def test_the_owner_keeps_the_nearest_over_an_interval_then_starts_afresh() -> None:
    m = ObstacleMap.from_config(Config())
    assert m.take() is None                          # no frame: nothing to send
    q = yaw_q(0.0)
    ego = np.array([0.0, 0.0, -1.5])
    for distance in (4.0, 3.0, 5.0):
        pts, rot, origin = radar_points([at(distance, 0.0)], ego, q)
        assert m.add_frame(pts, 1, np.ones(1, np.uint8), rot, origin, ego, q) == 1
    out = m.take()
    assert out is not None and all(299 <= out[k] <= 300 for k in (71, 0, 1))
    assert out[3] == m.max_cm + 1 and out[40] == UNKNOWN_CM
    assert m.take() is None
    pts, rot, origin = radar_points([at(6.0, 0.0)], ego, q)
    m.add_frame(pts, 1, np.ones(1, np.uint8), rot, origin, ego, q)
    assert 599 <= m.take()[0] <= 600
    # a frame without a heading does not count as a look at the sectors
    assert m.add_frame(pts, 1, np.ones(1, np.uint8), rot, origin, ego, np.zeros(4)) == -1
    assert m.take() is None


def test_warm_up_leaves_no_trace() -> None:
    m = ObstacleMap.from_config(Config())
    m.warm_up()
    assert m.frames == 0 and not m.counters.any() and np.isinf(m.nearest_m).all()


def test_limits_come_from_the_detection_gate_unless_set() -> None:
    cfg = Config(obstacle_distance=ObstacleDistanceConfig(min_distance_m=0.5,
                                                          max_distance_m=8.0))
    m = ObstacleMap.from_config(cfg)
    assert (m.min_cm, m.max_cm) == (50, 800)
    det = dataclasses.replace(Config().detection, max_range_m=9.0)
    assert ObstacleMap.from_config(Config(detection=det)).max_cm == 900


def test_the_kernel_allocates_nothing_per_frame() -> None:
    """Numba's runtime may only wrap each array argument (one record each, freed)."""
    import inspect

    from numba.core.runtime import _nrt_python, rtsys

    wrapped = sum(p.annotation == "np.ndarray"
                  for p in inspect.signature(om.fold_static_returns.py_func).parameters.values())
    rng = np.random.default_rng(3)
    m = ObstacleMap.from_config(Config())
    q, ego = yaw_q(0.3), np.zeros(3)
    frames_ = [radar_points(rng.uniform(-8, 8, (k, 3)) * (1, 1, 0.05), ego, q)
               for k in (5, 40, 150)]
    m.add_frame(frames_[0][0], 5, np.ones(150, np.uint8), frames_[0][1], frames_[0][2], ego, q)
    was_enabled = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    per_frame = []
    try:
        for pts, rot, origin in frames_:
            before = rtsys.get_allocation_stats().alloc
            m.add_frame(pts, len(pts), np.ones(150, np.uint8), rot, origin, ego, q)
            per_frame.append(rtsys.get_allocation_stats().alloc - before)
    finally:
        if not was_enabled:
            _nrt_python.memsys_disable_stats()
    assert per_frame == [wrapped] * len(frames_)
