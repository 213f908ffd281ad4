"""A flight's channels for Foxglove: one pipeline step as MCAP messages.

One conversion, used twice: by ``doa-daemon export`` (a recording replayed through
the pipeline) and by the live MCAP recording of ``--record FILE.mcap``
(:mod:`doa_daemon.mcap_recorder`), so that both write the same channels with the same
messages. A step is first taken as a :func:`snapshot` of what the pipeline holds
after it (a list of numbers and byte strings: msgpack-ready, so the live recording
sends it to its writer process as it is), then written by :class:`McapChannels` in
Foxglove's well-known schemas with the foxglove-sdk (the optional extra
``foxglove``). Messages are logged on the run's clock shifted to wall time (the first
step at the recording's start time). All positions are in the local NED frame,
``frame_id`` ``ned``:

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

A step holds one message on each of the point clouds (a frame step) and the candidates
(a frame step), one on the pose, transform, tracks, command and manoeuvre channels
(every step, coasts included), one odometry message per confirmed track, and a log
line per trigger or manoeuvre end.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from doa_daemon.pipeline.tracking import STATUS_CONFIRMED

__all__ = ["TOPICS", "McapChannels", "Step", "snapshot"]

TOPICS = ("/radar/points/static", "/radar/points/dynamic", "/detection/candidates",
          "/tracking/tracks", "/tracking/odometry", "/vehicle/pose", "/tf",
          "/avoidance/command", "/avoidance/manoeuvre", "/avoidance/events")
FRAME = "ned"
_SIGMAS = 2.0                  # the ellipsoid's half-axes in standard deviations
_POINT_FIELDS = ("x", "y", "z", "v_comp_mps", "snr_db")
_LIFETIME_FRAMES = 2           # a scene entity outlives its step by this many frame periods
_F8, _F4, _I8 = np.dtype("<f8"), np.dtype("<f4"), np.dtype("<i8")


def snapshot(core: Any, frame: Any, cmd: Any, t_ns: int) -> list[Any]:
    """What the export's channels need of one step, copied out of the pipeline: ints,
    floats and little-endian array bytes (msgpack packs it as it is).

    Per frame that is the frame's points (16 bytes each, 4 more with SNR), the
    candidates' boxes (48 bytes each), the confirmed tracks' id, state and covariance
    (344 bytes each) and some 200 bytes of pose and command."""
    ego = core.frame_ego           # the pose the frame was placed with
    tr = core.chain.tracks
    confirmed = np.flatnonzero(tr.status == STATUS_CONFIRMED)
    accel = cmd.accel_ned_mps2
    head = [int(t_ns), _bytes(ego.pos_ned_m, _F8), _bytes(ego.q_ned_from_body, _F8),
            _bytes(accel, _F8), bool(cmd.active), bool(cmd.triggered), int(cmd.obstacle_id),
            float(cmd.d_t_m), float(cmd.d_crit_m), int(confirmed.size),
            _bytes(tr.track_id[confirmed], _I8), _bytes(tr.pos[confirmed], _F8),
            _bytes(tr.vel[confirmed], _F8), _bytes(tr.cov[confirmed], _F8)]
    if frame is None:
        return head
    n = frame.n_points
    det = core.chain.detector
    c = core.chain.candidates
    return [*head, int(n), _bytes(frame.points[:n], _F4),
            _bytes(frame.snr_db[:n], _F4) if frame.has_side_info else b"",
            _bytes(det.rot_ned_from_radar, _F8), _bytes(det.origin_ned_m, _F8),
            _bytes(det.radar_velocity_ned_mps, _F8), int(c.count),
            _bytes(c.box_min[:c.count], _F8), _bytes(c.box_max[:c.count], _F8)]


def _bytes(a: np.ndarray, dtype: np.dtype) -> bytes:
    return np.ascontiguousarray(a, dtype=dtype).tobytes()


def _array(data: bytes, dtype: np.dtype, shape: tuple[int, ...]) -> np.ndarray:
    return np.frombuffer(data, dtype=dtype).reshape(shape)


@dataclass
class Step:
    """One step as :func:`snapshot` took it (the frame fields empty for a coast)."""

    t_ns: int
    ego_pos_ned_m: np.ndarray
    ego_q_ned_from_body: np.ndarray      # (w, x, y, z)
    accel_ned_mps2: np.ndarray
    active: bool
    triggered: bool
    obstacle_id: int
    d_t_m: float
    d_crit_m: float
    track_id: np.ndarray
    track_pos: np.ndarray
    track_vel: np.ndarray
    track_cov: np.ndarray
    has_frame: bool = False
    points_radar: np.ndarray | None = None   # (n, 4) float32: x, y, z, v_r in the radar frame
    snr_db: np.ndarray | None = None          # (n,) or None: the frame carried no SNR
    rot_ned_from_radar: np.ndarray | None = None
    radar_origin_ned_m: np.ndarray | None = None
    radar_velocity_ned_mps: np.ndarray | None = None
    box_min: np.ndarray | None = None
    box_max: np.ndarray | None = None

    @classmethod
    def from_snapshot(cls, s: list[Any]) -> Step:
        k = s[9]
        step = cls(t_ns=s[0], ego_pos_ned_m=_array(s[1], _F8, (3,)),
                   ego_q_ned_from_body=_array(s[2], _F8, (4,)),
                   accel_ned_mps2=_array(s[3], _F8, (3,)), active=s[4], triggered=s[5],
                   obstacle_id=s[6], d_t_m=s[7], d_crit_m=s[8],
                   track_id=_array(s[10], _I8, (k,)), track_pos=_array(s[11], _F8, (k, 3)),
                   track_vel=_array(s[12], _F8, (k, 3)),
                   track_cov=_array(s[13], _F8, (k, 6, 6)))
        if len(s) > 14:
            n, c = s[14], s[20]
            step.has_frame = True
            step.points_radar = _array(s[15], _F4, (n, 4))
            step.snr_db = _array(s[16], _F4, (n,)) if s[16] else None
            step.rot_ned_from_radar = _array(s[17], _F8, (3, 3))
            step.radar_origin_ned_m = _array(s[18], _F8, (3,))
            step.radar_velocity_ned_mps = _array(s[19], _F8, (3,))
            step.box_min = _array(s[21], _F8, (c, 3))
            step.box_max = _array(s[22], _F8, (c, 3))
        return step


def _sdk(what: str) -> tuple[Any, Any, Any]:
    from doa_daemon.extras import require

    require("foxglove", what)
    import foxglove
    from foxglove import channels
    from foxglove import messages as msg

    return foxglove, channels, msg


class _CheckedFile:
    """The MCAP file as the SDK writes it (write, seek, flush), keeping the first error.

    The SDK reports a failed write only on its own stderr and carries on refusing every
    later one; this keeps the reason (ENOSPC, EFBIG, EIO) for the caller, once."""

    def __init__(self, path: Path) -> None:
        self._file = open(path, "wb")  # noqa: SIM115 - closed by McapChannels.close
        self.failed: str | None = None

    def _guard(self, fn, *args):
        if self.failed is not None:
            raise OSError(self.failed)
        try:
            return fn(*args)
        except (OSError, ValueError) as exc:       # ValueError: a closed file
            self.failed = (f"{exc.strerror} (errno {exc.errno})"
                           if isinstance(exc, OSError) and exc.strerror
                           else str(exc) or type(exc).__name__)
            raise

    def write(self, data: bytes) -> int:
        return self._guard(self._file.write, data)

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._guard(self._file.seek, offset, whence)

    def flush(self) -> None:
        self._guard(self._file.flush)

    def close(self) -> None:
        try:
            self._file.close()
        except (OSError, ValueError) as exc:
            if self.failed is None:
                self.failed = getattr(exc, "strerror", None) or str(exc)


class McapChannels:
    """The channels of one MCAP file, and the per-step conversion.

    ``path`` is created (replaced if it exists: the callers decide whether it may);
    ``OSError`` when it cannot be. After that nothing raises: the first failed write
    stops the file, is kept in :attr:`failed`, and every later message is counted in
    :attr:`dropped`. A file that is not closed (the process was killed) holds every
    chunk completed before; :meth:`flush` completes the chunk in progress.
    """

    def __init__(self, path: str | Path, started_unix_s: float, frame_period_s: float,
                 dynamic_threshold_mps: float, what: str = "an MCAP file") -> None:
        foxglove, ch, msg = _sdk(what)
        self.msg = msg
        self.path = Path(path)
        self.context = foxglove.Context()
        self._file = _CheckedFile(self.path)
        self.mcap = foxglove.open_mcap(self._file, context=self.context)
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
        self.dropped = 0
        self.started_ns = int(started_unix_s * 1e9)
        self.t0_ns: int | None = None
        self.was_active = False
        self.lifetime_ns = int(_LIFETIME_FRAMES * frame_period_s * 1e9)
        self.dynamic_threshold_mps = dynamic_threshold_mps
        self.fields = [msg.PackedElementField(name=n, offset=4 * i,
                                              type=msg.PackedElementFieldNumericType.Float32)
                       for i, n in enumerate(_POINT_FIELDS)]

    @property
    def failed(self) -> str | None:
        """Why the file stopped (the first failed write), or None."""
        return self._file.failed

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def wall_ns(self, t_ns: int) -> int:
        if self.t0_ns is None:
            self.t0_ns = t_ns
        return self.started_ns + (t_ns - self.t0_ns)

    def log(self, topic: str, message: Any, ns: int) -> None:
        if self.failed is not None:
            self.dropped += 1
            return
        self.ch[topic].log(message, log_time=ns)
        if self.failed is not None:
            self.dropped += 1
        else:
            self.counts[topic] += 1

    def _stamp(self, ns: int) -> Any:
        return self.msg.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)

    def _quat(self, q_wxyz: np.ndarray) -> Any:
        return self.msg.Quaternion(x=float(q_wxyz[1]), y=float(q_wxyz[2]),
                                   z=float(q_wxyz[3]), w=float(q_wxyz[0]))

    def _vector(self, v: np.ndarray) -> Any:
        return self.msg.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _pose(self, p: np.ndarray, q_wxyz: np.ndarray | None = None) -> Any:
        m = self.msg
        return m.Pose(position=self._vector(p),
                      orientation=(self._quat(q_wxyz) if q_wxyz is not None
                                   else m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)))

    def _cloud(self, ts: Any, rows: np.ndarray) -> Any:
        data = np.ascontiguousarray(rows, dtype="<f4").tobytes()
        return self.msg.PointCloud(timestamp=ts, frame_id=FRAME, pose=self._pose(np.zeros(3)),
                                   point_stride=4 * len(_POINT_FIELDS), fields=self.fields,
                                   data=data)

    def step(self, s: Step) -> None:
        """Write one step's messages (see the module's table)."""
        m = self.msg
        ns = self.wall_ns(s.t_ns)
        ts = self._stamp(ns)
        life = m.Duration(0, self.lifetime_ns)
        self.log("/vehicle/pose", m.PoseInFrame(
            timestamp=ts, frame_id=FRAME, pose=self._pose(s.ego_pos_ned_m,
                                                          s.ego_q_ned_from_body)), ns)
        self.log("/tf", m.FrameTransform(
            timestamp=ts, parent_frame_id=FRAME, child_frame_id="body",
            translation=self._vector(s.ego_pos_ned_m),
            rotation=self._quat(s.ego_q_ned_from_body)), ns)
        if s.has_frame:
            self._points(s, ts, ns)
            entities = []
            for i in range(len(s.box_min)):
                lo, hi = s.box_min[i], s.box_max[i]
                entities.append(m.SceneEntity(
                    timestamp=ts, frame_id=FRAME, id=f"candidate_{i}", lifetime=life,
                    cubes=[m.CubePrimitive(pose=self._pose((lo + hi) / 2),
                                           size=self._vector(np.maximum(hi - lo, 0.05)),
                                           color=m.Color(r=1.0, g=0.6, b=0.0, a=0.5))]))
            self.log("/detection/candidates", m.SceneUpdate(entities=entities), ns)
        self._tracks(s, ts, ns, life)
        accel = np.asarray(s.accel_ned_mps2, dtype=float) if s.active else np.zeros(3)
        self.log("/avoidance/command", self._vector(accel), ns)
        arrows = []
        norm = float(np.linalg.norm(accel))
        if s.active and norm > 0:
            rot = _rotation_x_to(accel / norm)
            arrows.append(m.ArrowPrimitive(
                pose=self._pose(s.ego_pos_ned_m, _quat_from_rotation(rot)),
                shaft_length=0.05 * norm, shaft_diameter=0.04, head_length=0.1,
                head_diameter=0.1, color=m.Color(r=1.0, g=0.0, b=0.0, a=1.0)))
        self.log("/avoidance/manoeuvre", m.SceneUpdate(entities=[m.SceneEntity(
            timestamp=ts, frame_id=FRAME, id="command", lifetime=life, arrows=arrows)]), ns)
        if s.triggered:
            self.event(ns, m.LogLevel.Warning,
                       f"TRIGGER obstacle #{s.obstacle_id}: d_t {s.d_t_m:.2f} m, "
                       f"d_crit {s.d_crit_m:.2f} m, a = ({accel[0]:.2f}, {accel[1]:.2f}, "
                       f"{accel[2]:.2f}) m/s^2")
        elif self.was_active and not s.active:
            self.event(ns, m.LogLevel.Info, "manoeuvre ended: back to the nominal path")
        self.was_active = bool(s.active)

    def event(self, ns: int, level: Any, text: str) -> None:
        self.log("/avoidance/events", self.msg.Log(timestamp=self._stamp(ns), level=level,
                                                   message=text, name="doa-daemon"), ns)

    def _points(self, s: Step, ts: Any, ns: int) -> None:
        pts = s.points_radar.astype(float)
        n = len(pts)
        origin = s.radar_origin_ned_m
        ned = pts[:, :3] @ s.rot_ned_from_radar.T + origin
        rng = np.linalg.norm(ned - origin, axis=1)
        u = (ned - origin) / np.maximum(rng, 1e-9)[:, None]
        v_comp = pts[:, 3] + u @ s.radar_velocity_ned_mps   # detection's compensation
        snr = s.snr_db if s.snr_db is not None else np.full(n, np.nan)
        rows = np.column_stack([ned, v_comp, snr]) if n else np.zeros((0, 5))
        dynamic = np.abs(v_comp) >= self.dynamic_threshold_mps
        self.log("/radar/points/static", self._cloud(ts, rows[~dynamic]), ns)
        self.log("/radar/points/dynamic", self._cloud(ts, rows[dynamic]), ns)

    def _tracks(self, s: Step, ts: Any, ns: int, life: Any) -> None:
        m = self.msg
        entities = []
        for tid, p, v, cov in zip(s.track_id.tolist(), s.track_pos, s.track_vel,
                                  s.track_cov, strict=True):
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
                                           size=self._vector(size),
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
                pose=self._pose(p), linear_velocity=self._vector(v),
                angular_velocity=m.Vector3(x=0.0, y=0.0, z=0.0),
                pose_covariance=pose_cov.ravel().tolist(),
                velocity_covariance=vel_cov.ravel().tolist(),
                metadata=[m.KeyValuePair(key="cov_pos_vel",
                                         value=json.dumps(np.round(cov, 9).tolist())),
                          m.KeyValuePair(key="track_id", value=str(tid))]), ns)
        self.log("/tracking/tracks", m.SceneUpdate(entities=entities), ns)

    def flush(self) -> None:
        """Complete the chunk in progress: what was logged survives a kill from here."""
        if self.failed is None:
            try:
                self.mcap.flush()
            except RuntimeError:       # the SDK's error for a failed write (kept)
                pass

    def close(self) -> None:
        """Write the summary and footer, and close the file; never raises (a failure
        is kept in :attr:`failed`)."""
        try:
            self.mcap.close()
        except RuntimeError as exc:    # the SDK's error for a failed write
            if self.failed is None:
                self._file.failed = str(exc)
        self._file.close()


def _quat_from_rotation(rot: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a proper rotation matrix."""
    from doa_daemon.pipeline.frames import quaternion_from_rotation

    out = np.zeros(4)
    quaternion_from_rotation(np.ascontiguousarray(rot), out)
    return out


def _rotation_x_to(axis: np.ndarray) -> np.ndarray:
    """A rotation taking the x axis to the unit vector ``axis`` (Foxglove's arrows)."""
    x = np.asarray(axis, dtype=float)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return np.column_stack([x, y, z])
