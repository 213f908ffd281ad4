"""``doa-daemon export RECORDING --mcap OUT.mcap``: a flight for Foxglove.

The recording is replayed through the pipeline (:func:`~.flight.replay_flight`) and
every step is written, on the recording's clock (shifted to wall time by the header's
start time), in Foxglove's well-known schemas with the foxglove-sdk (the optional extra
``foxglove``). All positions are in the local NED frame, ``frame_id`` ``ned``:

=========================  =================  ==========================================
topic                      schema             what
=========================  =================  ==========================================
/radar/points/static       PointCloud         the frame's points the dynamic filter keeps
/radar/points/dynamic      PointCloud         out, and those it passes (|v_r + u_L . v_ego|
                                              >= detection.dynamic_threshold_mps, the
                                              detection stage's rule); fields x, y, z,
                                              v_comp_mps (ego-compensated), snr_db
/detection/candidates      SceneUpdate        each candidate's box (CubePrimitive)
/tracking/tracks           SceneUpdate        each confirmed track: its 2-sigma position
                                              ellipsoid (SpherePrimitive from the
                                              covariance's eigenvectors), velocity arrow,
                                              id label
/tracking/odometry         Odometry           each track's state with its covariance
                                              (position and velocity blocks; the full 6x6
                                              in the metadata key ``cov_pos_vel``)
/vehicle/pose              PoseInFrame        the ego state used by the pipeline
/tf                        FrameTransform     ned -> body (the vehicle), for the 3D panel
/avoidance/command         Vector3            the commanded acceleration [m/s^2] (zero
                                              while no manoeuvre is in force)
/avoidance/manoeuvre       SceneUpdate        that acceleration as an arrow at the vehicle
/avoidance/events          Log                triggers (d_t, d_crit), manoeuvre ends, and
                                              the recording's own events
=========================  =================  ==========================================
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from doa_daemon.errors import DoaError, InputError

__all__ = ["TOPICS", "export_mcap"]

TOPICS = ("/radar/points/static", "/radar/points/dynamic", "/detection/candidates",
          "/tracking/tracks", "/tracking/odometry", "/vehicle/pose", "/tf",
          "/avoidance/command", "/avoidance/manoeuvre", "/avoidance/events")
FRAME = "ned"
_SIGMAS = 2.0                  # the ellipsoid's half-axes in standard deviations
_POINT_FIELDS = ("x", "y", "z", "v_comp_mps", "snr_db")


def _sdk() -> tuple[Any, Any, Any]:
    try:
        import foxglove
        from foxglove import channels
        from foxglove import messages as msg
    except ImportError:
        raise DoaError("export needs the foxglove-sdk: pip install 'doa-daemon[foxglove]'"
                       ) from None
    return foxglove, channels, msg


def _stamp(msg: Any, ns: int) -> Any:
    return msg.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _quat(msg: Any, q_wxyz: np.ndarray) -> Any:
    return msg.Quaternion(x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]),
                          w=float(q_wxyz[0]))


def _quat_from_rotation(rot: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a proper rotation matrix."""
    from doa_daemon.pipeline.frames import quaternion_from_rotation

    out = np.zeros(4)
    quaternion_from_rotation(np.ascontiguousarray(rot), out)
    return out


class _Writer:
    """The channels of one export, and the per-step conversion."""

    def __init__(self, path: Path, started_unix_s: float) -> None:
        foxglove, ch, msg = _sdk()
        self.msg = msg
        self.context = foxglove.Context()
        self.mcap = foxglove.open_mcap(path, allow_overwrite=True, context=self.context)
        c = self.context
        self.ch = {
            "/radar/points/static": ch.PointCloudChannel("/radar/points/static", context=c),
            "/radar/points/dynamic": ch.PointCloudChannel("/radar/points/dynamic", context=c),
            "/detection/candidates": ch.SceneUpdateChannel("/detection/candidates", context=c),
            "/tracking/tracks": ch.SceneUpdateChannel("/tracking/tracks", context=c),
            "/tracking/odometry": ch.OdometryChannel("/tracking/odometry", context=c),
            "/vehicle/pose": ch.PoseInFrameChannel("/vehicle/pose", context=c),
            "/tf": ch.FrameTransformChannel("/tf", context=c),
            "/avoidance/command": ch.Vector3Channel("/avoidance/command", context=c),
            "/avoidance/manoeuvre": ch.SceneUpdateChannel("/avoidance/manoeuvre", context=c),
            "/avoidance/events": ch.LogChannel("/avoidance/events", context=c),
        }
        self.counts = dict.fromkeys(TOPICS, 0)
        self.started_ns = int(started_unix_s * 1e9)
        self.t0_ns: int | None = None
        self.was_active = False
        self.fields = [msg.PackedElementField(name=n, offset=4 * i,
                                              type=msg.PackedElementFieldNumericType.Float32)
                       for i, n in enumerate(_POINT_FIELDS)]

    def wall_ns(self, t_ns: int) -> int:
        if self.t0_ns is None:
            self.t0_ns = t_ns
        return self.started_ns + (t_ns - self.t0_ns)

    def log(self, topic: str, message: Any, ns: int) -> None:
        self.ch[topic].log(message, log_time=ns)
        self.counts[topic] += 1

    def _cloud(self, ts: Any, rows: np.ndarray) -> Any:
        data = np.ascontiguousarray(rows, dtype="<f4").tobytes()
        return self.msg.PointCloud(timestamp=ts, frame_id=FRAME, pose=self._pose0(),
                                   point_stride=4 * len(_POINT_FIELDS), fields=self.fields,
                                   data=data)

    def _pose0(self) -> Any:
        m = self.msg
        return m.Pose(position=m.Vector3(x=0.0, y=0.0, z=0.0),
                      orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))

    def _vector(self, v: np.ndarray) -> Any:
        return self.msg.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _pose(self, p: np.ndarray, q_wxyz: np.ndarray | None = None) -> Any:
        m = self.msg
        return m.Pose(position=m.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                      orientation=(_quat(m, q_wxyz) if q_wxyz is not None
                                   else m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)))

    def step(self, core: Any, frame: Any, cmd: Any, t_ns: int) -> None:
        m = self.msg
        ns = self.wall_ns(t_ns)
        ts = _stamp(m, ns)
        life = m.Duration(0, int(2 * core.cfg.radar.frame_period_s * 1e9))
        ego = core.frame_ego           # the pose the frame was placed with
        self.log("/vehicle/pose", m.PoseInFrame(timestamp=ts, frame_id=FRAME,
                                                pose=self._pose(ego.pos_ned_m,
                                                                ego.q_ned_from_body)), ns)
        self.log("/tf", m.FrameTransform(
            timestamp=ts, parent_frame_id=FRAME, child_frame_id="body",
            translation=m.Vector3(x=float(ego.pos_ned_m[0]), y=float(ego.pos_ned_m[1]),
                                  z=float(ego.pos_ned_m[2])),
            rotation=_quat(m, ego.q_ned_from_body)), ns)
        if frame is not None:
            self._points(core, frame, ts, ns)
            c = core.chain.candidates
            entities = []
            for i in range(c.count):
                lo, hi = c.box_min[i], c.box_max[i]
                entities.append(m.SceneEntity(
                    timestamp=ts, frame_id=FRAME, id=f"candidate_{i}", lifetime=life,
                    cubes=[m.CubePrimitive(pose=self._pose((lo + hi) / 2),
                                           size=self._vector(np.maximum(hi - lo, 0.05)),
                                           color=m.Color(r=1.0, g=0.6, b=0.0, a=0.5))]))
            self.log("/detection/candidates", m.SceneUpdate(entities=entities), ns)
        self._tracks(core, ts, ns, life)
        accel = np.asarray(cmd.accel_ned_mps2, dtype=float) if cmd.active else np.zeros(3)
        self.log("/avoidance/command", m.Vector3(x=float(accel[0]), y=float(accel[1]),
                                                 z=float(accel[2])), ns)
        arrows = []
        norm = float(np.linalg.norm(accel))
        if cmd.active and norm > 0:
            axis = accel / norm
            rot = _rotation_x_to(axis)
            arrows.append(m.ArrowPrimitive(
                pose=self._pose(ego.pos_ned_m, _quat_from_rotation(rot)),
                shaft_length=0.05 * norm, shaft_diameter=0.04, head_length=0.1,
                head_diameter=0.1, color=m.Color(r=1.0, g=0.0, b=0.0, a=1.0)))
        self.log("/avoidance/manoeuvre", m.SceneUpdate(entities=[m.SceneEntity(
            timestamp=ts, frame_id=FRAME, id="command", lifetime=life, arrows=arrows)]), ns)
        if cmd.triggered:
            self.event(ns, m.LogLevel.Warning,
                       f"TRIGGER obstacle #{cmd.obstacle_id}: d_t {cmd.d_t_m:.2f} m, "
                       f"d_crit {cmd.d_crit_m:.2f} m, a = ({accel[0]:.2f}, {accel[1]:.2f}, "
                       f"{accel[2]:.2f}) m/s^2")
        elif self.was_active and not cmd.active:
            self.event(ns, m.LogLevel.Info, "manoeuvre ended: back to the nominal path")
        self.was_active = bool(cmd.active)

    def event(self, ns: int, level: Any, text: str) -> None:
        self.log("/avoidance/events", self.msg.Log(timestamp=_stamp(self.msg, ns),
                                                   level=level, message=text,
                                                   name="doa-daemon"), ns)

    def _points(self, core: Any, frame: Any, ts: Any, ns: int) -> None:
        n = frame.n_points
        det = core.chain.detector
        pts = frame.points[:n].astype(float)
        ned = pts[:, :3] @ det.rot_ned_from_radar.T + det.origin_ned_m
        rng = np.linalg.norm(ned - det.origin_ned_m, axis=1)
        u = (ned - det.origin_ned_m) / np.maximum(rng, 1e-9)[:, None]
        v_comp = pts[:, 3] + u @ det.radar_velocity_ned_mps   # detection's compensation
        snr = frame.snr_db[:n] if frame.has_side_info else np.full(n, np.nan)
        rows = np.column_stack([ned, v_comp, snr]) if n else np.zeros((0, 5))
        dynamic = np.abs(v_comp) >= core.cfg.detection.dynamic_threshold_mps
        self.log("/radar/points/static", self._cloud(ts, rows[~dynamic]), ns)
        self.log("/radar/points/dynamic", self._cloud(ts, rows[dynamic]), ns)

    def _tracks(self, core: Any, ts: Any, ns: int, life: Any) -> None:
        from doa_daemon.pipeline.tracking import STATUS_CONFIRMED

        m = self.msg
        tr = core.chain.tracks
        entities = []
        for i in np.flatnonzero(tr.status == STATUS_CONFIRMED):
            tid = int(tr.track_id[i])
            p, v, cov = tr.pos[i], tr.vel[i], tr.cov[i]
            w, vecs = np.linalg.eigh(0.5 * (cov[:3, :3] + cov[:3, :3].T))
            if np.linalg.det(vecs) < 0:
                vecs[:, 0] *= -1
            size = 2 * _SIGMAS * np.sqrt(np.maximum(w, 0.0))
            speed = float(np.linalg.norm(v))
            arrows = ([m.ArrowPrimitive(
                pose=self._pose(p, _quat_from_rotation(_rotation_x_to(v / speed))),
                shaft_length=0.2 * speed, shaft_diameter=0.03, head_length=0.08,
                head_diameter=0.08, color=m.Color(r=0.1, g=0.4, b=1.0, a=1.0))]
                if speed > 1e-6 else [])
            entities.append(m.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"track_{tid}", lifetime=life,
                spheres=[m.SpherePrimitive(pose=self._pose(p, _quat_from_rotation(vecs)),
                                           size=m.Vector3(x=float(size[0]),
                                                          y=float(size[1]),
                                                          z=float(size[2])),
                                           color=m.Color(r=0.1, g=0.4, b=1.0, a=0.35))],
                arrows=arrows,
                texts=[m.TextPrimitive(pose=self._pose(p), billboard=True, font_size=14.0,
                                       scale_invariant=True, text=f"#{tid}",
                                       color=m.Color(r=1.0, g=1.0, b=1.0, a=1.0))]))
            pose_cov = np.zeros((6, 6))
            pose_cov[:3, :3] = cov[:3, :3]
            vel_cov = np.zeros((6, 6))
            vel_cov[:3, :3] = cov[3:, 3:]
            self.log("/tracking/odometry", m.Odometry(
                timestamp=ts, frame_id=FRAME, body_frame_id=f"track_{tid}",
                pose=self._pose(p), linear_velocity=m.Vector3(x=float(v[0]), y=float(v[1]),
                                                              z=float(v[2])),
                angular_velocity=m.Vector3(x=0.0, y=0.0, z=0.0),
                pose_covariance=pose_cov.ravel().tolist(),
                velocity_covariance=vel_cov.ravel().tolist(),
                metadata=[m.KeyValuePair(key="cov_pos_vel",
                                         value=json.dumps(np.round(cov, 9).tolist())),
                          m.KeyValuePair(key="track_id", value=str(tid))]), ns)
        self.log("/tracking/tracks", m.SceneUpdate(entities=entities), ns)

    def close(self) -> None:
        self.mcap.close()


def _rotation_x_to(axis: np.ndarray) -> np.ndarray:
    """A rotation taking the x axis to the unit vector ``axis`` (Foxglove's arrows)."""
    x = np.asarray(axis, dtype=float)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return np.column_stack([x, y, z])


def export_mcap(recording: str | Path, out: str | Path) -> dict[str, int]:
    """Write ``recording`` as MCAP to ``out``; returns the messages per topic."""
    from doa_daemon.evaluation.flight import replay_flight
    from doa_daemon.recording import RecordingInfo, is_recording, read_recording

    path = Path(recording)
    if not path.is_file():
        raise InputError(str(path), "no such file" if not path.exists() else "not a file")
    started = 0.0
    if is_recording(path):
        info = RecordingInfo()
        next(read_recording(path, info), None)  # the header: checked, and its start time
        started = float(info.started_unix_s) if math.isfinite(info.started_unix_s) else 0.0
    writer = _Writer(Path(out), started)
    try:
        flight = replay_flight(path, writer.step)
        for t_s, name, detail in flight.events:
            writer.event(writer.wall_ns(int(round(t_s * 1e9))), writer.msg.LogLevel.Info,
                         f"{name}: {detail}" if detail else name)
    finally:
        writer.close()
    return writer.counts
