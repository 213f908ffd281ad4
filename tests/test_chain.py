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


# ------------------------------------------------------------- nothing outlives an episode
# After any history of inputs (clutter storms from a stale or biased ego state, balls
# that trigger and are lost, radar silences, a frozen ego state), a quiet spell, then a
# ball: the chain must handle that ball exactly as a fresh chain does (same trigger
# frame, same side, the same commands bit for bit). Against real PX4 a stale threat in
# the avoider's memory kept six balls in a row from triggering for 42 s, and the
# tracker's noise scales, learnt from the tracks of static scatterers, widened the next
# ball's covariance (../shared/recordings/README.md).

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from doa_daemon.config import MountingConfig  # noqa: E402
from doa_daemon.sim.radar import RadarModel, RadarModelParams, SimObject  # noqa: E402
from doa_daemon.sim.throw import throw_at  # noqa: E402

_FRAME_S = 0.01
_HOVER = np.array([0.0, 0.0, -1.5])
_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
_G = 9.81


def _tilted(accel_ne) -> np.ndarray:
    """The attitude of a multicopter accelerating horizontally at ``accel_ne`` (yaw 0)."""
    roll = math.atan2(accel_ne[1], _G)
    pitch = -math.atan2(accel_ne[0], _G)
    cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    return np.array([cr * cp, sr * cp, cr * sp, -sr * sp])


class _EpisodeWorld:
    """A room, a vehicle the test moves, balls; frames as the radar model sees them."""

    def __init__(self, seed: int) -> None:
        self.radar = RadarModel(MountingConfig(), RadarModelParams(), seed=seed)
        self.radar.place_clutter(_HOVER, _LEVEL, floor_down_m=0.0)
        self.rng = np.random.default_rng(seed + 1)
        self.t = 0.0

    def frame(self, pos, vel, q, balls) -> tuple:
        objects = [SimObject(b.position(self.t), b.velocity(self.t), 0.1, 0.01)
                   for b in balls if self.t >= b.t0_s]
        points, snr, _ = self.radar.observe(objects, pos, vel, q)
        return points, snr

    def ball(self, pos, speed, distance, miss, side) -> object:
        start = pos + np.array([distance, 0.0, 0.0])
        return throw_at(pos.copy(), start, speed, miss_m=miss,
                        miss_angle_rad=0.0 if side else math.pi, gravity_mps2=0.0,
                        t0_s=self.t + 0.05)


def _feed(chain: Chain, ego: EgoState, t: float, pos, vel, q, points, snr) -> object:
    ego.assign(pos, vel, q, int(t * 1e9) + 1)
    return chain.run_frame(points, snr, ego, np.zeros(3), t)


def _history(world: _EpisodeWorld, chain: Chain, segments) -> None:
    """Fly the generated segments (their kinds in the strategy below) through ``chain``."""
    ego = EgoState()
    for kind, duration, a, b in segments:
        n = max(1, int(round(duration / _FRAME_S)))
        balls = []
        if kind == "throw":          # a ball that triggers, possibly lost before it passes
            balls = [world.ball(_HOVER, 3.0 + 5.0 * a, 4.5, 2.5 * b, a > 0.5)]
            lost_after = int(n * (0.3 + 0.7 * b))
        t0 = world.t
        for k in range(n):
            world.t = t0 + k * _FRAME_S
            t = world.t
            if kind == "silence":
                if a < 0.5:          # frame periods without frames: the chain coasts
                    ego.assign(_HOVER, np.zeros(3), _LEVEL, int(t * 1e9) + 1)
                    chain.run_empty(ego, np.zeros(3), t)
                continue             # else no call at all: a gap in time
            # the vehicle sways sideways (amplitude up to 1.5 m, period 1-3 s)
            w = 2.0 * math.pi / (1.0 + 2.0 * b)
            amp = 1.5 * a if kind in ("lag", "frozen", "bias") else 0.0
            pos = _HOVER + np.array([0.0, amp * math.sin(w * t), 0.0])
            vel = np.array([0.0, amp * w * math.cos(w * t), 0.0])
            acc = np.array([0.0, -amp * w * w * math.sin(w * t), 0.0])
            q = _tilted(acc)
            vis = balls if kind != "throw" or k < lost_after else []
            points, snr = world.frame(pos, vel, q, vis)
            if kind == "lag":        # the ego state is 0.1-1 s old: the room looks as if it moved
                lag = 0.1 + 0.9 * b
                tl = t - lag
                e_pos = _HOVER + np.array([0.0, amp * math.sin(w * tl), 0.0])
                e_vel = np.array([0.0, amp * w * math.cos(w * tl), 0.0])
                e_q = _tilted([0.0, -amp * w * w * math.sin(w * tl)])
            elif kind == "frozen":   # the ego state stopped where the segment began
                e_pos = _HOVER + np.array([0.0, amp * math.sin(w * t0), 0.0])
                e_vel = np.array([0.0, amp * w * math.cos(w * t0), 0.0])
                e_q = _tilted([0.0, -amp * w * w * math.sin(w * t0)])
            elif kind == "bias":     # a velocity bias of up to 2 m/s
                e_pos, e_q = pos, q
                e_vel = vel + np.array([2.0 * (a - 0.5), 2.0 * (b - 0.5), 0.0])
            else:
                e_pos, e_vel, e_q = pos, vel, q
            _feed(chain, ego, t, e_pos, e_vel, e_q, points, snr)
        world.t = t0 + n * _FRAME_S


def _quiet_s(cfg: Config) -> float:
    """How long the chain may remember anything: its longest memory, plus a margin."""
    return max(cfg.tracker.noise_memory_s, cfg.tracker.reidentify_s, cfg.avoidance.hold_max_s,
               cfg.avoidance.max_prediction_s) + 0.5


def _quiet(world: _EpisodeWorld, chain: Chain, duration_s: float) -> None:
    """The quiet spell: the room, seen right, and nothing that moves (from here on the
    radar makes no ghost points either: a ghost is a moving object, which a chain may
    rightly still be dodging when the probe is thrown)."""
    world.radar.params = dataclasses.replace(world.radar.params, ghost_points_per_frame=0.0)
    ego = EgoState()
    n = int(round(duration_s / _FRAME_S))
    for k in range(n):
        world.t += _FRAME_S
        points, snr = world.frame(_HOVER, np.zeros(3), _LEVEL, [])
        _feed(chain, ego, world.t, _HOVER, np.zeros(3), _LEVEL, points, snr)


def _probe(world: _EpisodeWorld, speed: float, distance: float, miss: float,
           side: bool) -> list[tuple]:
    """The frames of a ball thrown at the hovering vehicle, fed alike to both chains."""
    ball = world.ball(_HOVER, speed, distance, miss, side)
    frames = []
    t0 = world.t
    for k in range(int(round((distance / speed + 0.4) / _FRAME_S))):
        world.t = t0 + (k + 1) * _FRAME_S
        frames.append((world.t, *world.frame(_HOVER, np.zeros(3), _LEVEL, [ball])))
    return frames


def _decisions(chain: Chain, frames) -> list[tuple]:
    ego = EgoState()
    out = []
    for t, points, snr in frames:
        cmd = _feed(chain, ego, t, _HOVER, np.zeros(3), _LEVEL, points, snr)
        out.append((bool(cmd.triggered), bool(cmd.active), cmd.accel_ned_mps2.tobytes(),
                    cmd.escape_ned.tobytes()))
    return out


_SEGMENTS = st.lists(
    st.tuples(st.sampled_from(["lag", "frozen", "bias", "throw", "silence"]),
              st.floats(0.2, 2.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
    min_size=1, max_size=4)
_PROBES = st.tuples(st.floats(3.0, 8.0), st.floats(4.0, 6.0), st.floats(0.0, 0.3),
                    st.booleans())

_EPISODE_CFG = Config()
_EPISODE_CHAINS: dict[str, Chain] = {}


def _chains() -> tuple[Chain, Chain]:
    """Two warmed chains, reset before each example (the warm-up is the cost)."""
    if not _EPISODE_CHAINS:
        for name in ("history", "fresh"):
            chain = Chain(_EPISODE_CFG)
            chain.warm_up()
            _EPISODE_CHAINS[name] = chain
    out = []
    for name in ("history", "fresh"):
        chain = _EPISODE_CHAINS[name]
        chain.detector.reset()
        chain.tracker.reset()
        chain.tracker._noise[:] = (1.0, 1.0, 1.0, 1.0, math.nan)
        chain.avoider.reset()
        out.append(chain)
    return out[0], out[1]


def _check_fresh_after(seed: int, segments, probe) -> None:
    history, fresh = _chains()
    world = _EpisodeWorld(seed)
    _history(world, history, segments)
    _quiet(world, history, _quiet_s(_EPISODE_CFG))
    frames = _probe(world, *probe)
    expected = _decisions(fresh, frames)
    got = _decisions(history, frames)
    assert any(d[0] for d in expected), "the fresh chain never triggered on the probe ball"
    first = [k for k, d in enumerate(expected) if d[0]][0]
    first_got = next((k for k, d in enumerate(got) if d[0]), None)
    assert first_got == first, f"trigger frame {first_got}, a fresh chain's {first}"
    assert got == expected, "the commands differ from a fresh chain's"


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(seed=st.integers(0, 2**31 - 1), segments=_SEGMENTS, probe=_PROBES)
def test_a_ball_after_any_history_is_handled_as_by_a_fresh_chain(seed, segments, probe) -> None:
    _check_fresh_after(seed, segments, probe)


@pytest.mark.soak
@settings(max_examples=1000, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(seed=st.integers(0, 2**31 - 1), segments=_SEGMENTS, probe=_PROBES)
def test_a_ball_after_any_history_is_handled_as_by_a_fresh_chain_soak(seed, segments,
                                                                      probe) -> None:
    _check_fresh_after(seed, segments, probe)


def test_a_pass_by_leaves_no_threat_behind() -> None:
    """The shrunk example of the property above, before the fix: a ball that triggered
    and then passed 2.5 m away ended its manoeuvre with its threat still in memory (its
    row was left out as passing behind), and the next ball, tracked in the same slot,
    was taken for that threat and never triggered."""
    _check_fresh_after(0, [("throw", 1.0, 1.0, 1.0)], (3.0, 4.0, 0.0, False))
