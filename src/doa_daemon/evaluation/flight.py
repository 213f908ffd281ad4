"""What a run did, frame by frame: the recording replayed through the pipeline.

``evaluate`` and ``export`` need more than a recording stores (the candidates of the
detection stage, the tracks' covariances): the pipeline is deterministic, so replaying
the recording's inputs under its recorded configuration reproduces every stage's output
bit for bit (``--replay`` checks the commands). :func:`replay_flight` does that and hands
each step to a visitor, and collects a compact :class:`Flight` (no points: a visitor
that wants them, like the MCAP exporter, reads them from the frame it is given).

The recorded ``latency`` records carry t_cm (last byte to command, measured live) and
the ``ego`` records the vehicle's own estimate of its motion; both are kept. A raw
capture can be replayed too (the configured hover as the ego state, frames spaced by
their derived period, as ``--replay`` does).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from doa_daemon.config import Config
from doa_daemon.errors import InputError
from doa_daemon.pipeline.tracking import STATUS_CONFIRMED

__all__ = ["Flight", "StepVisitor", "replay_flight"]

#: visitor(core, frame or None (a coast step), command, t_ns), after every step
StepVisitor = Callable[[Any, Any, Any, int], None]


@dataclass
class Flight:
    """Per-step outputs of a replayed run (``t_s`` on the recording's clock)."""

    source: str
    config: Config
    kind: str                                   # "recording" | "capture"
    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frame_number: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    n_points: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    ego_pos_ned_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ego_vel_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ego_q: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    triggered: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    active: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    accel_ned_mps2: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    d_t_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    d_crit_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    obstacle_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    t_cm_s: np.ndarray = field(default_factory=lambda: np.zeros(0))   # NaN: not measured
    # candidates of the detection stage, one row each, with the step they belong to
    cand_step: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    cand_meas: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    cand_box_min: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cand_box_max: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    # confirmed tracks, one row each, with their step
    track_step: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    track_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    track_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    track_vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    track_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 6, 6)))
    # every recorded ego sample (the vehicle's own motion estimate)
    ego_sample_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ego_sample_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ego_sample_vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    events: list[tuple[float, str, str]] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return len(self.t_s)


class _Collector:
    """The core's observer: copies what evaluate needs at every step."""

    def __init__(self, visit: StepVisitor | None) -> None:
        self.visit = visit
        self.rows: dict[str, list] = {k: [] for k in (
            "t_s", "frame_number", "n_points", "ego_pos", "ego_vel", "ego_q", "triggered",
            "active", "accel", "d_t", "d_crit", "obstacle", "t_ns",
            "cand_step", "cand_meas", "cand_min", "cand_max",
            "track_step", "track_id", "track_pos", "track_vel", "track_cov")}

    def on_decision(self, core: Any, frame: Any, cmd: Any, t_ns: int) -> None:
        r = self.rows
        step = len(r["t_s"])
        r["t_s"].append(t_ns * 1e-9)
        r["t_ns"].append(t_ns)
        r["frame_number"].append(frame.frame_number if frame is not None else -1)
        r["n_points"].append(frame.n_points if frame is not None else 0)
        ego = core.frame_ego           # the pose the frame was placed with
        r["ego_pos"].append(ego.pos_ned_m.copy())
        r["ego_vel"].append(ego.vel_ned_mps.copy())
        r["ego_q"].append(ego.q_ned_from_body.copy())
        r["triggered"].append(bool(cmd.triggered))
        r["active"].append(bool(cmd.active))
        r["accel"].append(np.array(cmd.accel_ned_mps2, dtype=float))
        r["d_t"].append(float(cmd.d_t_m))
        r["d_crit"].append(float(cmd.d_crit_m))
        r["obstacle"].append(int(cmd.obstacle_id))
        if frame is not None:
            c = core.chain.candidates
            for i in range(c.count):
                r["cand_step"].append(step)
                r["cand_meas"].append(c.meas[i].copy())
                r["cand_min"].append(c.box_min[i].copy())
                r["cand_max"].append(c.box_max[i].copy())
        tr = core.chain.tracks
        for i in np.flatnonzero(tr.status == STATUS_CONFIRMED):
            r["track_step"].append(step)
            r["track_id"].append(int(tr.track_id[i]))
            r["track_pos"].append(tr.pos[i].copy())
            r["track_vel"].append(tr.vel[i].copy())
            r["track_cov"].append(tr.cov[i].copy())
        if self.visit is not None:
            self.visit(core, frame, cmd, t_ns)


def _array(rows: list, shape: tuple[int, ...], dtype: Any = float) -> np.ndarray:
    return np.array(rows, dtype=dtype).reshape(-1, *shape) if rows else np.zeros((0, *shape),
                                                                               dtype=dtype)


def replay_flight(path: str | Path, visit: StepVisitor | None = None, *,
                  cfg: Config | None = None, frame_period_s: float | None = None) -> Flight:
    """Replay ``path`` (a recording, or a raw capture) and collect its :class:`Flight`.

    ``visit`` is called after every step, while the frame is still valid. A recording
    runs under its recorded configuration; ``cfg`` (default: the paper's) serves a
    capture. Bad files raise :class:`InputError`.
    """
    from doa_daemon.core import Core
    from doa_daemon.recording import RecordingInfo, is_recording, read_recording
    from doa_daemon.replay import (
        INPUT_KINDS,
        apply_input,
        capture_period,
        iter_frame_chunks,
        recorded_config,
    )

    source = str(path)
    if not Path(path).is_file():
        raise InputError(source, "no such file" if not Path(path).exists() else "not a file")
    collector = _Collector(visit)
    latency: dict[int, int] = {}
    ego_t: list[float] = []
    ego_pos: list[list[float]] = []
    ego_vel: list[list[float]] = []
    events: list[tuple[float, str, str]] = []
    if is_recording(path):
        kind = "recording"
        info = RecordingInfo()
        records = read_recording(path, info)
        first = next(records, None)
        cfg = recorded_config(source, info.config_toml) if info.config_toml else (
            cfg or Config())
        core = Core(cfg, observer=collector, live_clock=False)
        core.warm_up()
        for record in (itertools.chain([first], records) if first is not None else ()):
            rkind = record[0]
            if rkind in INPUT_KINDS:
                apply_input(core, record)
                if rkind == "ego":
                    ego_t.append(record[1] * 1e-9)
                    ego_pos.append(record[2])
                    ego_vel.append(record[3])
            elif rkind == "latency":
                latency[record[1]] = record[3]
            elif rkind == "event":
                events.append((record[1] * 1e-9, record[2], record[3]))
    else:
        kind = "capture"
        cfg = cfg or Config()
        core = Core(cfg, observer=collector, live_clock=False)
        core.warm_up()
        period, _ = capture_period(cfg, path, frame_period_s)
        d = cfg.daemon
        yaw = math.radians(d.replay_hover_yaw_deg)
        t0_ns = 1_000_000_000
        core.set_ego(t0_ns, d.replay_hover_ned_m, (0.0, 0.0, 0.0),
                     (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
        t_ns = t0_ns
        for k, chunk in enumerate(iter_frame_chunks(path)):
            t_ns = t0_ns + int(round((k + 1) * period * 1e9))
            core.feed(chunk, t_ns)
        core.flush(t_ns)
    r = collector.rows
    t_cm = [latency.get(t, -1) for t in r["t_ns"]]
    return Flight(
        source=source, config=cfg, kind=kind, t_s=np.array(r["t_s"]),
        frame_number=np.array(r["frame_number"], dtype=np.int64),
        n_points=np.array(r["n_points"], dtype=np.int64),
        ego_pos_ned_m=_array(r["ego_pos"], (3,)), ego_vel_ned_mps=_array(r["ego_vel"], (3,)),
        ego_q=_array(r["ego_q"], (4,)), triggered=np.array(r["triggered"], dtype=bool),
        active=np.array(r["active"], dtype=bool), accel_ned_mps2=_array(r["accel"], (3,)),
        d_t_m=np.array(r["d_t"]), d_crit_m=np.array(r["d_crit"]),
        obstacle_id=np.array(r["obstacle"], dtype=np.int64),
        t_cm_s=np.array([v * 1e-9 if v >= 0 else np.nan for v in t_cm]),
        cand_step=np.array(r["cand_step"], dtype=np.int64),
        cand_meas=_array(r["cand_meas"], (6,)), cand_box_min=_array(r["cand_min"], (3,)),
        cand_box_max=_array(r["cand_max"], (3,)),
        track_step=np.array(r["track_step"], dtype=np.int64),
        track_id=np.array(r["track_id"], dtype=np.int64),
        track_pos=_array(r["track_pos"], (3,)), track_vel=_array(r["track_vel"], (3,)),
        track_cov=_array(r["track_cov"], (6, 6)),
        ego_sample_t_s=np.array(ego_t), ego_sample_pos=_array(ego_pos, (3,)),
        ego_sample_vel=_array(ego_vel, (3,)), events=events)
