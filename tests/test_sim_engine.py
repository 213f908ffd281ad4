"""The virtual-clock closed loop: the daemon against the one simulated world (sim/engine.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from doa_daemon.config import Config
from doa_daemon.sim.ego_path import PX4_EGO_PATH, EgoFault, EgoPathParams
from doa_daemon.sim.engine import ClosedLoop, LoopSettings
from doa_daemon.sim.px4 import MODE_OFFBOARD
from doa_daemon.sim.radar import CLEAN_RADAR, LETTER_RADAR, RadarModel, SimObject
from doa_daemon.sim.throw import throw_at
from doa_daemon.sim.vehicle import PX4_SITL

CFG = Config()
HOVER = np.array([0.0, 0.0, -1.5])
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


class _World:
    """A loop over a room, with balls thrown at the hovering vehicle on demand."""

    def __init__(self, ego: EgoPathParams = PX4_EGO_PATH, radar=CLEAN_RADAR, seed: int = 3):
        self.balls = []
        self.radar = RadarModel(CFG.mounting, radar, seed=seed)
        self.radar.place_clutter(HOVER, LEVEL)
        self.triggers: list[tuple[float, int, np.ndarray]] = []
        self.loop = ClosedLoop(CFG, PX4_SITL, self.radar, pos0_ned_m=HOVER,
                               settings=LoopSettings(ego=ego), seed=seed,
                               objects=self._objects, on_frame=self._frame)

    def _objects(self, t_s: float) -> list[SimObject]:
        return [SimObject(b.position(t_s), b.velocity(t_s), 0.1, 0.01)
                for b in self.balls if t_s >= b.t0_s]

    def _frame(self, loop: ClosedLoop) -> None:
        cmd = loop.core.chain.avoider.command
        if cmd.triggered:
            self.triggers.append((loop.t_s, loop.core.frames, cmd.escape_ned[:2].copy()))

    def throw(self, speed_mps: float = 5.0, miss_m: float = 0.2, side: float = 0.0):
        """A ball from 5 m ahead of the vehicle, aimed ``miss_m`` from where it is."""
        t0 = self.loop.t_s + 0.05
        at = self.loop.vehicle.pos.copy()
        ball = throw_at(at, at + (5.0, 0.0, 0.0), speed_mps, miss_m=miss_m,
                        miss_angle_rad=side, gravity_mps2=0.0, t0_s=t0)
        self.balls = [ball]
        return ball


def test_without_a_ball_the_stream_holds_the_vehicle_and_nothing_triggers() -> None:
    w = _World()
    w.loop.run_until(3.0)
    loop = w.loop
    assert loop.px4.custom_mode == MODE_OFFBOARD and loop.px4.failsafes == 0
    assert loop.core.nominal.anchored and loop.core.frames > 250
    assert np.linalg.norm(loop.vehicle.pos - HOVER) < 0.05
    assert not w.triggers and loop.stream.setpoints_sent >= 3.0 * CFG.px4.setpoint_rate_hz - 10
    assert loop.monitor.status.link_up and loop.core.ego.known


def test_a_ball_thrown_at_it_is_dodged_with_px4s_ego_streams() -> None:
    w = _World()
    w.loop.run_until(1.0)
    ball = w.throw(5.0)
    traj = []
    while w.loop.t_s < 3.0:
        traj.append((w.loop.t_s, w.loop.vehicle.pos.copy()))
        w.loop.step()
    assert w.triggers, "no trigger"
    d_s = min(np.linalg.norm(p - ball.position(t)) for t, p in traj)
    assert d_s > CFG.avoidance.r_ego_m + 0.1       # no contact
    assert w.loop.core.chain.detector.counters.ego_distrusted_frames == 0


def _probe(w: _World) -> tuple[int, float, np.ndarray]:
    """A ball at 3 m/s on a path 0.65 m east of the vehicle, parallel to its line of
    sight (inside R_sum: a threat; slow, so the trigger waits until the track's cross-
    range velocity shows the side, rather than a first sight's coin flip), from the
    same seeds: the frames from its release to the trigger, the side (sign of the
    escape's east component), and where the vehicle was."""
    w.radar.rng = np.random.default_rng(101)
    w.loop.ego_path.rng = np.random.default_rng(102)
    frames0 = w.loop.core.frames
    n0 = len(w.triggers)
    at = w.loop.vehicle.pos.copy()
    off = np.array([0.0, 0.65, 0.0])
    w.balls = [throw_at(at + off, at + off + (5.0, 0.0, 0.0), 3.0, gravity_mps2=0.0,
                        t0_s=w.loop.t_s + 0.05)]
    w.loop.run_until(w.loop.t_s + 1.5)
    assert len(w.triggers) > n0, "the probe ball never triggered"
    _, frames, escape = w.triggers[n0]
    return frames - frames0, math.copysign(1.0, escape[1]), at


def test_after_a_20_s_lagging_pose_the_next_ball_is_handled_as_without_it() -> None:
    """20 s of a pose 0.5 s old while balls make the vehicle dodge back and forth (the
    static room seems to move), then 20 s of quiet, then a ball: its trigger frame and
    its side are a clean run's."""
    clean = _World()
    clean.loop.run_until(40.0)
    expected = _probe(clean)
    lagging = _World(ego=PX4_EGO_PATH.lagging(0.5, start_s=0.5, end_s=20.5))
    loop = lagging.loop
    loop.run_until(1.0)
    while loop.t_s < 20.0:
        lagging.throw(5.0, miss_m=0.2, side=float(loop.t_s))
        loop.run_until(loop.t_s + 2.0)
    lagging.balls = []
    loop.run_until(40.0)
    # back where the daemon holds it (PX4's velocity integrator, wound up by the dodges,
    # unwinds over some 15 s at MPC_XY_VEL_I_ACC 0.4)
    assert np.linalg.norm(loop.vehicle.vel) < 0.01
    assert np.linalg.norm(loop.vehicle.pos - loop.core.nominal.pos_sp_ned_m) < 0.03
    assert _probe(lagging)[:2] == expected[:2]


def test_a_lagging_ego_state_makes_no_manoeuvre_of_the_static_room() -> None:
    """The vehicle dodges a ball while its ego state lags 0.3 s: the static room, seen
    from a moving vehicle compensated with a stale velocity, makes no trigger but the
    ball's (the ego check corrects the velocity from the room's own Doppler)."""
    w = _World(ego=PX4_EGO_PATH.lagging(0.3))
    w.loop.run_until(1.0)
    w.throw(5.0)
    w.loop.run_until(4.0)
    assert len(w.triggers) == 1, w.triggers
    det = w.loop.core.chain.detector.counters
    assert det.ego_corrected_frames > 0


def test_the_letter_radar_sees_a_ball_in_a_few_frames_only() -> None:
    w = _World(radar=LETTER_RADAR)
    w.loop.run_until(0.5)
    w.throw(3.0, miss_m=0.0)
    seen = 0
    made = w.loop.frames_made
    while w.loop.t_s < 2.0:
        before = w.loop.frames_made
        w.loop.step()
        if w.loop.frames_made > before and any(w.loop.last_object_points):
            seen += 1
    frames = w.loop.frames_made - made
    assert 0.01 < seen / frames < 0.15


def test_the_loop_is_reproducible_from_its_seed() -> None:
    runs = []
    for _ in range(2):
        w = _World(seed=9)
        w.loop.run_until(0.5)
        w.throw(6.5)
        w.loop.run_until(2.0)
        runs.append((w.loop.vehicle.pos.tobytes(), len(w.triggers),
                     w.loop.stream.setpoints_sent))
    assert runs[0] == runs[1]


def test_frame_loss_and_a_frozen_pose_are_survived() -> None:
    """A fifth of the frames lost, and the pose frozen for 0.6 s (past the ego timeout:
    the stream holds, no evasive command on a stale state) while a ball comes."""
    w = _World(ego=EgoPathParams(faults=(EgoFault("frozen", 1.0, 1.6),)),
               radar=dataclasses.replace(LETTER_RADAR, frame_loss_probability=0.2))
    w.loop.run_until(1.0)
    w.throw(5.0)
    w.loop.run_until(3.0)
    loop = w.loop
    assert loop.frames_lost > 0
    assert np.all(np.isfinite(loop.vehicle.pos))
    assert loop.px4.custom_mode == MODE_OFFBOARD
