"""The whole per-frame chain on simulated throws: trigger when it must, not otherwise."""

from __future__ import annotations

import dataclasses

import math

import numpy as np
import pytest

from doa_daemon.config import Config
from doa_daemon.pipeline.chain import Chain
from doa_daemon.pipeline.ego import EgoState
from doa_daemon.radar_tlv import StreamParser
from doa_daemon.sim.scene import ThrowScene, scene_frames


def _run(scene: ThrowScene, cfg: Config | None = None) -> dict:
    cfg = cfg or Config()
    parser = StreamParser.from_config(cfg.radar)
    chain = Chain(cfg)
    chain.warm_up()         # as the service does: no compile time inside a stage time
    ego = EgoState()
    a_nom = np.zeros(3)
    out = {"triggers": [], "active": 0, "accel": [], "confirmed_max": 0, "finite": True}
    q = scene.quaternion()
    for t, data in scene_frames(scene):
        pos = np.asarray(scene.vehicle_ned_m) + np.asarray(scene.vehicle_vel_ned_mps) * t
        ego.assign(pos, scene.vehicle_vel_ned_mps, q, int(t * 1e9) + 1)
        for frame in parser.feed(data, int(t * 1e9) + 1):
            snr = frame.snr_db if frame.has_side_info else None
            cmd = chain.run_frame(frame.points, snr, ego, a_nom, t, n_points=frame.n_points)
            tr = chain.tracks
            out["confirmed_max"] = max(out["confirmed_max"], int((tr.status == 2).sum()))
            out["finite"] &= bool(np.isfinite(tr.pos).all() and np.isfinite(tr.cov).all()
                                  and np.isfinite(cmd.accel_ned_mps2).all())
            if cmd.triggered:
                out["triggers"].append((t, cmd.d_t_m, cmd.d_crit_m))
            if cmd.active:
                out["active"] += 1
                out["accel"].append(cmd.accel_ned_mps2.copy())
    return out


@pytest.mark.parametrize("speed,seed", [(6.0, 1), (8.0, 2), (8.4, 3)])
def test_ball_thrown_at_a_hovering_vehicle_triggers_in_time(speed, seed) -> None:
    scene = ThrowScene(speed_mps=speed, start_distance_m=5.0 if speed > 7 else 3.5,
                       seed=seed)
    r = _run(scene)
    assert r["finite"]
    assert r["triggers"], "no trigger for a ball thrown at the vehicle"
    t, d_t, d_crit = r["triggers"][0]
    t_ca, _ = scene.throw().closest_approach(np.asarray(scene.vehicle_ned_m))
    assert d_t > d_crit, f"first trigger at d_t {d_t:.2f} m inside d_crit {d_crit:.2f} m"
    accel = np.array(r["accel"])
    a_max = Config().avoidance.a_max_mps2
    assert np.all(np.abs(accel) <= a_max + 1e-9)           # the actuator box, per axis
    # the ball passes 0.3 m to the vehicle's west. The trigger fires on the first
    # estimates, whose side is a coin flip at that miss, and the side is latched: the
    # evasion is a full-authority push, east or west (turned back from the ball by at
    # most max_retreat_deg), never both while the ball comes in (this vehicle does not
    # move: the ball then flies through it, and what the radar makes of that
    # afterwards is not this test's business)
    coming = accel[:int(0.9 * (t_ca - t) / 0.01)]
    pushes = coming[np.abs(coming[:, 1]) > 1.0]
    retreat = math.radians(Config().avoidance.max_retreat_deg)
    assert np.linalg.norm(pushes[0][:2]) > 0.9 * a_max
    assert np.abs(pushes[0][1]) > 0.9 * a_max * math.cos(retreat)
    assert pushes[0][0] <= 0.0                               # never towards the ball
    assert len(set(np.sign(pushes[:, 1]))) == 1


def test_ball_passing_three_metres_away_triggers_nothing() -> None:
    """At 3 m/s there is time to see the miss before the default (PX4-like) vehicle must
    start moving. (At 8 m/s a tennis ball first seen at 5 m arrives within the ~0.9 s
    that vehicle needs: it is evaded before its miss can be known.)"""
    scene = ThrowScene(speed_mps=3.0, start_distance_m=5.0, miss_m=3.0, seed=4,
                       gravity_mps2=0.0)
    r = _run(scene)
    assert r["finite"] and r["confirmed_max"] >= 1  # it was seen...
    assert not r["triggers"]                         # ...and judged harmless


@pytest.mark.parametrize("vel", [(3.0, 0.0, 0.0), (0.0, 5.0, 0.0), (2.0, -2.0, 0.5)])
def test_flying_through_a_static_room_triggers_nothing(vel) -> None:
    scene = ThrowScene(ball=False, vehicle_vel_ned_mps=vel, duration_s=1.0, seed=5)
    r = _run(scene)
    assert r["finite"] and not r["triggers"] and r["active"] == 0


def test_chain_coasts_without_frames() -> None:
    cfg = dataclasses.replace(Config())
    chain = Chain(cfg)
    ego = EgoState()
    ego.assign((0, 0, -1.5), (0, 0, 0), (1, 0, 0, 0), 1)
    for k in range(10):
        cmd = chain.run_empty(ego, np.zeros(3), 0.01 * (k + 1))
        assert not cmd.active and np.isfinite(cmd.accel_ned_mps2).all()
    assert chain.stage_times.get("clustering") >= 0 and chain.stage_times.get("tracker") >= 0
