"""Simulator: radar point model, throw scene, and the bundled sample capture."""

from __future__ import annotations

import math

import numpy as np
import pytest

from doa_daemon.config import Config, MountingConfig
from doa_daemon.radar_tlv import StreamParser
from doa_daemon.sim.radar import RadarModel, RadarModelParams, SimObject
from doa_daemon.sim.sample import SAMPLE_PATH, sample_bytes
from doa_daemon.sim.scene import ThrowScene, scene_frames

Q_NORTH = np.array([1.0, 0.0, 0.0, 0.0])


def test_bundled_sample_is_what_the_generator_writes() -> None:
    assert SAMPLE_PATH.read_bytes() == sample_bytes(), (
        "src/doa_daemon/data/sample-throw.tlv is stale: regenerate it with "
        "`python -m doa_daemon.sim.sample` (or numpy changed its random streams)")


def test_sample_parses_into_its_frames() -> None:
    parser = StreamParser.from_config(Config().radar)
    frames = [f.copy() for f in parser.feed(SAMPLE_PATH.read_bytes())]
    assert len(frames) == 200
    assert [f.frame_number for f in frames] == list(range(200))
    assert all(f.has_side_info and f.platform == 0x2944 for f in frames)
    c = parser.counters
    assert c.bytes_skipped == 0 and not c.dropped


def test_ball_points_sit_on_its_near_surface_with_true_radial_velocity() -> None:
    params = RadarModelParams(clutter_scatterers=0, ghost_points_per_frame=0.0)
    model = RadarModel(MountingConfig(), params, seed=3)
    ball = SimObject(np.array([4.0, 0.0, -1.5]), np.array([-5.0, 0.0, 0.0]), 0.1, 0.01)
    frames = [model.observe([ball], np.array([0.0, 0.0, -1.5]), np.zeros(3), Q_NORTH)
              for _ in range(20)]
    assert np.mean([len(f[0]) for f in frames]) >= 2.0  # DBSCAN minPts 2 is reachable
    pts = np.concatenate([f[0] for f in frames])
    snr = np.concatenate([f[1] for f in frames])
    rng = np.linalg.norm(pts[:, :3], axis=1)
    assert abs(np.median(rng) - 3.9) < 0.2            # near surface, not the centre
    assert abs(np.median(pts[:, 3]) + 5.0) < 0.3       # closing: negative radial velocity
    assert np.all(np.abs(pts[:, 0]) < 1.0)             # on boresight (radar y = north)
    assert np.all(snr > params.cfar_threshold_db)


def test_static_clutter_seen_from_a_moving_vehicle_has_minus_u_dot_v() -> None:
    params = RadarModelParams(clutter_detect_prob=1.0, ghost_points_per_frame=0.0,
                              velocity_std_mps=1e-9, range_std_m=1e-9, angle_std_rad=1e-9)
    model = RadarModel(MountingConfig(), params, seed=4)
    ego = np.array([0.0, 0.0, -1.5])
    model.place_clutter(ego, Q_NORTH)
    v = np.array([3.0, 1.0, 0.0])
    pts, _, _ = model.observe([], ego, v, Q_NORTH)
    assert len(pts) > 10
    # radar frame: x right = east, y boresight = north, z up = -down
    u_ned = np.stack([pts[:, 1], pts[:, 0], -pts[:, 2]], axis=1)
    u_ned /= np.linalg.norm(u_ned, axis=1, keepdims=True)
    np.testing.assert_allclose(pts[:, 3], -(u_ned @ v), atol=1e-3)


def test_far_small_ball_is_not_seen_and_fov_is_respected() -> None:
    params = RadarModelParams(clutter_scatterers=0, ghost_points_per_frame=0.0)
    model = RadarModel(MountingConfig(), params, seed=5)
    ego = np.array([0.0, 0.0, -1.5])
    tennis_far = SimObject(np.array([9.0, 0.0, -1.5]), np.zeros(3), 0.033, 0.001)
    behind = SimObject(np.array([-3.0, 0.0, -1.5]), np.zeros(3), 0.1, 0.01)
    above = SimObject(np.array([2.0, 0.0, -1.5 - 2.0 * math.tan(math.radians(35))]),
                      np.zeros(3), 0.1, 0.01)
    for obj in (tennis_far, behind, above):
        pts, _, _ = model.observe([obj], ego, np.zeros(3), Q_NORTH)
        assert len(pts) == 0


def test_scene_is_deterministic() -> None:
    scene = ThrowScene(duration_s=0.5, seed=11)
    a = [f for _, f in scene_frames(scene)]
    b = [f for _, f in scene_frames(scene)]
    assert a == b and len(a) == 50


def test_the_sample_writer_has_a_help_and_writes_where_it_is_told(tmp_path, monkeypatch,
                                                                  capsys) -> None:
    """Issue 21 item 9: `python -m doa_daemon.sim.sample --help` wrote a file named
    --help."""
    from doa_daemon.sim.sample import main

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        main(["--help"])
    assert stop.value.code == 0 and "PATH" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []
    assert main([str(tmp_path / "s.tlv")]) == 0
    assert (tmp_path / "s.tlv").read_bytes() == SAMPLE_PATH.read_bytes()
