"""The letter's evaluation (section V-A, V-C; Tables II, III, IV and VI), on a Flight.

Definitions, as the letter gives them (and where it leaves a choice, ours):

- **Time join** (V-A): every detection at t_d is paired with the ball truth sample t_b
  minimising |t_d - t_b|; pairs with |t_d - t_b| > 20 ms are dropped. A detection is a
  candidate of the detection stage (its state (x, y, z, vx, vy, vz)); in each frame the
  candidate nearest the ball is taken (and only within ``match_gate_m`` of it: the
  letter's throws had one moving object, a real room has ghosts).
- **Rigid offsets**: ``offset_radar_m`` (dx, dy, dz) in the radar frame (x across, y
  boresight, z up; the letter's 17.67, 239.25, 4.83 mm between the antenna phase centre
  and the MOCAP origin) is compensated on every axis: p = p_det - R_Lr d. The letter's
  sign inversion of the radar axes is not needed: the pipeline already reports NED.
- **Ball surface** (V-A): the radar returns from the ball's surface, MOCAP reports a
  marker cap on top. With ``marker_cap_radius_m`` the truth rows are that marker and the
  centre is ``radius + cap`` below it; ``reference`` picks the ball point compared with:
  ``bottom`` (the letter: its z corrected by a full diameter plus the cap radius, i.e.
  centre + r down), ``centre``, or ``near`` (the surface point facing the radar).
- **Errors**: e = p - p_ref, reported in the radar frame's axes (x, y, z) like the
  letter's tables; per ball size the 3-D error norms of all throws are pooled and the
  samples whose modified z-score M = 0.6745 (|e| - median) / MAD exceeds 3.5 in
  absolute value are removed (Iglewicz and Hoaglin) before the statistics. Per distance
  bin (0-1, 1-2, 2-3, 3-5 m of truth distance from the radar): n, mean, MAD (median
  absolute deviation from the median) and std per axis. The mean is the signed bias (the
  letter does not say whether its means are signed; all its values are positive).
- **Detection rate** (Table III): the throws of a ball size with at least one matched
  detection while the ball was in the bin, over all throws of that size. **Avoidance
  rate**: the throws during which the trigger fired, over all throws.
- **Per throw** (Tables IV, VI), at the throw's first trigger t_trig: d_t, the truth
  distance ball centre to vehicle (without truth: the daemon's own d_t); t_cm, the
  recorded last-byte-to-command latency of that frame; t_r, from the command
  (t_trig + t_cm) to the vehicle's first observable avoidance motion: its velocity along
  the commanded acceleration, relative to the velocity at t_trig, reaching
  ``motion_threshold_mps``, back-extrapolated to zero along the line through that sample
  and the one reaching twice the threshold (exact for an acceleration step after a
  dead time); t_ca, from the throw's first detection to the time the ball passes closest
  to where the vehicle was then; d_s, the least ball-to-vehicle distance after t_trig.
- **Without truth**: the rates per confirmed obstacle track (a track stands for a
  throw; its bins by the radar-detected distance, as the letter's smoke condition; a
  track that breaks up counts more than once); per avoidance, a trigger that starts a
  manoeuvre, d_t and t_cm as recorded and t_r from the vehicle's own (PX4) velocity
  samples.

Pure functions of arrays: no clock, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from doa_daemon.evaluation.flight import Flight
from doa_daemon.evaluation.truth import Truth
from doa_daemon.pipeline.frames import mounting_arrays, radar_pose_ned

__all__ = ["EvalOptions", "Evaluation", "axis_stats", "distance_bins", "evaluate_flight",
           "keep_inliers", "modified_z", "nearest_join", "size_label"]

LETTER_BINS_M = (0.0, 1.0, 2.0, 3.0, 5.0)
JOIN_WINDOW_S = 0.020
MODIFIED_Z_LIMIT = 3.5
MODIFIED_Z_SCALE = 0.6745       # Phi^-1(0.75): makes the MAD a std for normal data
LETTER_OFFSET_RADAR_M = (0.01767, 0.23925, 0.00483)


@dataclass(frozen=True)
class EvalOptions:
    """How to evaluate (module docstring)."""

    join_window_s: float = JOIN_WINDOW_S
    bins_m: tuple[float, ...] = LETTER_BINS_M
    offset_radar_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    marker_cap_radius_m: float | None = None
    reference: str = "centre"            # "centre" | "bottom" | "near"
    match_gate_m: float = 1.0
    motion_threshold_mps: float = 0.05
    outlier_z: float = MODIFIED_Z_LIMIT
    truth_time_offset_s: float = 0.0

    def __post_init__(self) -> None:
        if self.reference not in ("centre", "bottom", "near"):
            raise ValueError(f"reference {self.reference!r} is not centre, bottom or near")
        if len(self.bins_m) < 2 or list(self.bins_m) != sorted(self.bins_m):
            raise ValueError("bins_m must be at least two increasing edges")


def nearest_join(t_det: np.ndarray, t_ref: np.ndarray, window_s: float) -> np.ndarray:
    """For each t_det, the index of the nearest t_ref (sorted), or -1 beyond window_s."""
    t_det = np.asarray(t_det, dtype=float)
    t_ref = np.asarray(t_ref, dtype=float)
    out = np.full(len(t_det), -1, dtype=np.int64)
    if len(t_ref) == 0 or len(t_det) == 0:
        return out
    i = np.clip(np.searchsorted(t_ref, t_det), 1, len(t_ref) - 1) if len(t_ref) > 1 else \
        np.zeros(len(t_det), dtype=np.int64)
    if len(t_ref) > 1:
        left = i - 1
        pick = np.where(np.abs(t_det - t_ref[left]) <= np.abs(t_ref[i] - t_det), left, i)
    else:
        pick = i
    ok = np.abs(t_ref[pick] - t_det) <= window_s
    out[ok] = pick[ok]
    return out


def modified_z(x: np.ndarray) -> np.ndarray:
    """M_i = 0.6745 (x_i - median) / MAD; 0 everywhere when the MAD is 0."""
    x = np.asarray(x, dtype=float)
    if len(x) == 0:
        return x
    med = np.median(x)
    mad = np.median(np.abs(x - med))
    if mad == 0:
        return np.zeros_like(x)
    return MODIFIED_Z_SCALE * (x - med) / mad


def keep_inliers(x: np.ndarray, limit: float = MODIFIED_Z_LIMIT) -> np.ndarray:
    """Mask of the samples with |modified z-score| <= limit."""
    return np.abs(modified_z(x)) <= limit


def size_label(radius_m: float) -> str:
    """The letter's ball classes by diameter: <=0.1 (tennis), <=0.2, <=0.3 m, ..."""
    return f"<={math.ceil(round(2 * radius_m, 6) * 10) / 10:.1f}"


def axis_stats(e: np.ndarray) -> dict[str, list[float]]:
    """Per axis of the (n, 3) errors: mean, MAD, std (ddof 1) and mean absolute error."""
    if len(e) == 0:
        return {"mean": [math.nan] * 3, "mad": [math.nan] * 3, "std": [math.nan] * 3,
                "mean_abs": [math.nan] * 3}
    med = np.median(e, axis=0)
    return {"mean": e.mean(axis=0).tolist(),
            "mad": np.median(np.abs(e - med), axis=0).tolist(),
            "std": (e.std(axis=0, ddof=1) if len(e) > 1 else np.zeros(3)).tolist(),
            "mean_abs": np.abs(e).mean(axis=0).tolist()}


def _mean_std(values: Sequence[float]) -> dict[str, float | int]:
    v = np.array([x for x in values if math.isfinite(x)], dtype=float)
    return {"n": int(len(v)), "mean": float(v.mean()) if len(v) else math.nan,
            "std": float(v.std(ddof=1)) if len(v) > 1 else (0.0 if len(v) else math.nan)}


def _interp(t: np.ndarray, y: np.ndarray, at: float | np.ndarray) -> np.ndarray:
    """Linear interpolation of rows of y (n, k) at times ``at`` (clamped at the ends)."""
    at_arr = np.atleast_1d(np.asarray(at, dtype=float))
    out = np.stack([np.interp(at_arr, t, y[:, k]) for k in range(y.shape[1])], axis=1)
    return out if np.ndim(at) else out[0]


@dataclass
class _Throw:
    throw: int
    t: np.ndarray
    centre: np.ndarray
    radius_m: float


@dataclass
class Evaluation:
    """The numbers behind the letter's tables (``report.markdown`` prints them)."""

    source: str
    truth_source: str | None
    options: EvalOptions
    bins_m: tuple[float, ...]
    sizes: list[str] = field(default_factory=list)
    throws: dict[str, int] = field(default_factory=dict)        # per size
    samples: dict[str, Any] = field(default_factory=dict)       # matched detections
    table2: list[dict[str, Any]] = field(default_factory=list)  # per bin (+ "all")
    detection_rate: dict[str, list[float]] = field(default_factory=dict)   # size -> per bin
    avoidance_rate: dict[str, float] = field(default_factory=dict)
    per_throw: list[dict[str, Any]] = field(default_factory=list)
    table4: dict[str, dict[str, dict[str, float | int]]] = field(default_factory=dict)
    table6: dict[str, dict[str, float | int]] = field(default_factory=dict)
    outliers_removed: int = 0
    unmatched_frames: int = 0
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in (
            "source", "truth_source", "bins_m", "sizes", "throws", "table2",
            "detection_rate", "avoidance_rate", "per_throw", "table4", "table6",
            "outliers_removed", "unmatched_frames", "notes")}
        d["options"] = self.options.__dict__.copy()
        d["samples"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                        for k, v in self.samples.items()}
        return d


def _radar_poses(flight: Flight, truth: Truth | None) -> tuple[np.ndarray, np.ndarray,
                                                               np.ndarray, np.ndarray]:
    """Per step: vehicle position and attitude (truth when there is one, else the
    flight's ego), and the radar's rotation and origin in NED."""
    n = flight.steps
    if truth is not None and len(truth.vehicle_t_s):
        pos = _interp(truth.vehicle_t_s, truth.vehicle_pos_ned_m, flight.t_s).reshape(n, 3)
        k = nearest_join(flight.t_s, truth.vehicle_t_s, math.inf)
        q = truth.vehicle_q[np.maximum(k, 0)].reshape(n, 4)
    else:
        pos, q = flight.ego_pos_ned_m, flight.ego_q
    r_br, t_b = mounting_arrays(flight.config.mounting)
    rot = np.zeros((n, 3, 3))
    origin = np.zeros((n, 3))
    for i in range(n):
        radar_pose_ned(r_br, t_b, np.ascontiguousarray(q[i], dtype=float),
                       np.ascontiguousarray(pos[i], dtype=float), rot[i], origin[i])
    return pos, q, rot, origin


def _vehicle_velocity(flight: Flight, truth: Truth | None) -> tuple[np.ndarray, np.ndarray]:
    """(t, velocity NED) of the vehicle: truth positions differentiated, else PX4's."""
    if truth is not None and len(truth.vehicle_t_s) > 2:
        t = truth.vehicle_t_s
        return t, np.gradient(truth.vehicle_pos_ned_m, t, axis=0)
    if len(flight.ego_sample_t_s) > 2:
        return flight.ego_sample_t_s, flight.ego_sample_vel
    return flight.t_s, flight.ego_vel_ned_mps


def _motion_onset(t: np.ndarray, vel: np.ndarray, t_trig: float, t_cmd: float,
                  direction: np.ndarray, threshold: float) -> float:
    """First observable motion after t_cmd along ``direction`` (module docstring)."""
    norm = float(np.linalg.norm(direction))
    if not norm > 0 or len(t) < 2:
        return math.nan
    u = direction / norm
    v0 = float(_interp(t, vel, t_trig) @ u)
    after = t >= t_cmd
    ts, dv = t[after], vel[after] @ u - v0
    first = np.flatnonzero(dv >= threshold)
    if len(first) == 0:
        return math.nan
    i = int(first[0])
    onset = float(ts[i])
    if i + 1 < len(ts) and dv[i + 1] > dv[i]:
        # back along the line through this sample and the next (exact for a step in
        # acceleration), never before the sample before it nor before the command
        onset -= float(dv[i] * (ts[i + 1] - ts[i]) / (dv[i + 1] - dv[i]))
        onset = max(onset, float(ts[i - 1]) if i > 0 else t_cmd, t_cmd)
    return min(onset, float(ts[i]))


def _ball_throws(truth: Truth, opts: EvalOptions) -> list[_Throw]:
    throws = []
    for k in truth.throws:
        sel = truth.ball_throw == k
        t = truth.ball_t_s[sel]
        order = np.argsort(t)
        centre = truth.ball_pos_ned_m[sel][order].copy()
        radius = float(np.median(truth.ball_radius_m[sel]))
        if opts.marker_cap_radius_m is not None:  # the rows are the marker on top
            centre[:, 2] += radius + opts.marker_cap_radius_m
        throws.append(_Throw(k, t[order], centre, radius))
    return throws


def evaluate_flight(flight: Flight, truth: Truth | None = None,
                    options: EvalOptions | None = None) -> Evaluation:
    """The letter's metrics of ``flight`` against ``truth`` (None: what needs none)."""
    opts = options or EvalOptions()
    if truth is not None and opts.truth_time_offset_s:
        truth = truth.shifted(opts.truth_time_offset_s)
    ev = Evaluation(flight.source, truth.source if truth is not None else None, opts,
                    tuple(opts.bins_m))
    if truth is not None and len(truth.ball_t_s):
        _with_truth(flight, truth, opts, ev)
    else:
        if truth is not None:
            ev.notes.append("the truth file has no ball rows: only what needs no truth")
        _without_truth(flight, opts, ev)
    return ev


def distance_bins(d: np.ndarray, bins: Sequence[float]) -> np.ndarray:
    """The bin of each distance (edges ``bins``), -1 outside them."""
    idx = np.searchsorted(np.asarray(bins), d, side="right") - 1
    idx[(d < bins[0]) | (d >= bins[-1])] = -1
    return idx


def _table2(ev: Evaluation, err: np.ndarray, dist: np.ndarray) -> None:
    bins = ev.bins_m
    b = distance_bins(dist, bins)
    for k in range(len(bins) - 1):
        sel = b == k
        ev.table2.append({"bin": f"{bins[k]:g}-{bins[k + 1]:g}", "n": int(sel.sum()),
                          **axis_stats(err[sel])})
    ev.table2.append({"bin": "all", "n": int(len(err)), **axis_stats(err)})


def _with_truth(flight: Flight, truth: Truth, opts: EvalOptions, ev: Evaluation) -> None:
    throws = _ball_throws(truth, opts)
    veh_pos, veh_q, rot, origin = _radar_poses(flight, truth)
    # every ball sample, time-sorted, with its throw's index
    t_all = np.concatenate([th.t for th in throws])
    which = np.concatenate([np.full(len(th.t), j) for j, th in enumerate(throws)])
    row = np.concatenate([np.arange(len(th.t)) for th in throws])
    order = np.argsort(t_all, kind="stable")
    t_all, which, row = t_all[order], which[order], row[order]
    offset = np.asarray(opts.offset_radar_m, dtype=float)
    # candidates grouped by step
    cand_by_step: dict[int, list[int]] = {}
    for i, s in enumerate(flight.cand_step):
        cand_by_step.setdefault(int(s), []).append(i)
    steps = np.array(sorted(cand_by_step), dtype=np.int64)
    match = nearest_join(flight.t_s[steps], t_all, opts.join_window_s) if len(steps) else \
        np.zeros(0, dtype=np.int64)
    s_t, s_throw, s_err, s_dist, s_radius, s_step = [], [], [], [], [], []
    for step, m in zip(steps, match, strict=True):
        if m < 0:
            continue
        th = throws[int(which[m])]
        centre = th.centre[int(row[m])]
        r_lr, o_l = rot[step], origin[step]
        if opts.reference == "bottom":
            ref = centre + np.array([0.0, 0.0, th.radius_m])
        elif opts.reference == "near":
            los = centre - o_l
            ref = centre - th.radius_m * los / max(float(np.linalg.norm(los)), 1e-9)
        else:
            ref = centre
        dets = flight.cand_meas[cand_by_step[int(step)], :3] - r_lr @ offset
        gaps = np.linalg.norm(dets - ref, axis=1)
        best = int(np.argmin(gaps))
        if gaps[best] > opts.match_gate_m:
            ev.unmatched_frames += 1
            continue
        s_t.append(flight.t_s[step])
        s_throw.append(th.throw)
        s_err.append(r_lr.T @ (dets[best] - ref))
        s_dist.append(float(np.linalg.norm(ref - o_l)))
        s_radius.append(th.radius_m)
        s_step.append(int(step))
    err = np.array(s_err).reshape(-1, 3)
    dist = np.array(s_dist)
    t_s = np.array(s_t)
    throw_of = np.array(s_throw, dtype=np.int64)
    radius_of = np.array(s_radius)
    labels = np.array([size_label(r) for r in radius_of])
    keep = np.ones(len(err), dtype=bool)
    for label in set(labels.tolist()):
        sel = labels == label
        keep[sel] = keep_inliers(np.linalg.norm(err[sel], axis=1), opts.outlier_z)
    ev.outliers_removed = int((~keep).sum())
    ev.samples = {"t_s": t_s[keep], "throw": throw_of[keep], "error_radar_m": err[keep],
                  "distance_m": dist[keep], "size": labels[keep].tolist(),
                  "step": np.array(s_step, dtype=np.int64)[keep]}
    _table2(ev, err[keep], dist[keep])
    # detection and avoidance rates, per size
    size_of_throw = {th.throw: size_label(th.radius_m) for th in throws}
    ev.sizes = sorted(set(size_of_throw.values()))
    ev.throws = {s: sum(1 for v in size_of_throw.values() if v == s) for s in ev.sizes}
    b = distance_bins(dist[keep], ev.bins_m)
    kept_throw = throw_of[keep]
    for s in ev.sizes:
        members = [k for k, v in size_of_throw.items() if v == s]
        rates = []
        for k in range(len(ev.bins_m) - 1):
            seen = {int(t) for t in kept_throw[b == k]}
            rates.append(100.0 * sum(1 for m in members if m in seen) / len(members))
        ev.detection_rate[s] = rates
    # per throw, at the first trigger
    t_vel, vel = _vehicle_velocity(flight, truth)
    veh_t = truth.vehicle_t_s if len(truth.vehicle_t_s) else flight.t_s
    veh_p = truth.vehicle_pos_ned_m if len(truth.vehicle_t_s) else flight.ego_pos_ned_m
    trig_steps = np.flatnonzero(flight.triggered)
    for th in throws:
        lo, hi = th.t[0] - opts.join_window_s, th.t[-1] + opts.join_window_s
        row_ = {"throw": th.throw, "size": size_label(th.radius_m),
                "ball_speed_mean_mps": math.nan, "ball_speed_max_mps": math.nan,
                "triggered": False, "d_t_m": math.nan, "t_cm_s": math.nan,
                "t_r_s": math.nan, "t_ca_s": math.nan, "d_s_m": math.nan}
        if len(th.t) > 2:
            speed = np.linalg.norm(np.gradient(th.centre, th.t, axis=0), axis=1)
            moving = speed > 0.5
            if moving.any():
                row_["ball_speed_mean_mps"] = float(speed[moving].mean())
                row_["ball_speed_max_mps"] = float(speed.max())
        mine = kept_throw == th.throw
        if mine.any():
            t_first = float(t_s[keep][mine].min())
            p_then = _interp(veh_t, veh_p, t_first)
            gaps = np.linalg.norm(th.centre - p_then, axis=1)
            row_["t_ca_s"] = float(th.t[int(np.argmin(gaps))] - t_first)
        trig = [int(i) for i in trig_steps if lo <= flight.t_s[i] <= hi]
        if trig:
            i = trig[0]
            t_trig = float(flight.t_s[i])
            row_["triggered"] = True
            ball = _interp(th.t, th.centre, t_trig)
            row_["d_t_m"] = float(np.linalg.norm(ball - _interp(veh_t, veh_p, t_trig)))
            t_cm = float(flight.t_cm_s[i])
            row_["t_cm_s"] = t_cm
            t_cmd = t_trig + (t_cm if math.isfinite(t_cm) else 0.0)
            onset = _motion_onset(t_vel, vel, t_trig, t_cmd, flight.accel_ned_mps2[i],
                                  opts.motion_threshold_mps)
            row_["t_r_s"] = onset - t_cmd if math.isfinite(onset) else math.nan
            after = th.t >= t_trig
            if after.any():
                vp = _interp(veh_t, veh_p, th.t[after])
                row_["d_s_m"] = float(np.linalg.norm(th.centre[after] - vp, axis=1).min())
        ev.per_throw.append(row_)
    for s in ev.sizes:
        rows = [r for r in ev.per_throw if r["size"] == s]
        ev.avoidance_rate[s] = 100.0 * sum(r["triggered"] for r in rows) / len(rows)
        ev.table4[s] = {m: _mean_std([r[m] for r in rows if r["triggered"]])
                        for m in ("d_t_m", "t_r_s", "t_cm_s", "t_ca_s", "d_s_m")}
    trig_rows = [r for r in ev.per_throw if r["triggered"]]
    ev.table6 = {m: _mean_std([r[m] for r in trig_rows])
                 for m in ("t_r_s", "t_cm_s", "d_t_m", "d_s_m")}
    if not any(math.isfinite(r["t_cm_s"]) for r in trig_rows):
        ev.notes.append("t_cm is not in this recording (it is measured only in a live "
                        "run, and recorded by --record)")


def _without_truth(flight: Flight, opts: EvalOptions, ev: Evaluation) -> None:
    """Rates per confirmed obstacle track, d_t and t_cm as recorded, t_r from PX4."""
    ev.notes.append("no truth: rates per confirmed obstacle track (a track stands for a "
                    "throw), distance bins by the radar-detected distance, d_t as the "
                    "daemon computed it")
    _, _, _, origin = _radar_poses(flight, None)
    ids = sorted(set(int(i) for i in flight.track_id))
    label = "tracks"
    ev.sizes = [label]
    ev.throws = {label: len(ids)}
    dist = (np.linalg.norm(flight.track_pos - origin[flight.track_step], axis=1)
            if len(flight.track_step) else np.zeros(0))
    b = distance_bins(dist, ev.bins_m)
    rates = []
    for k in range(len(ev.bins_m) - 1):
        seen = {int(t) for t in flight.track_id[b == k]}
        rates.append(100.0 * len(seen) / len(ids) if ids else math.nan)
    ev.detection_rate[label] = rates
    t_vel, vel = _vehicle_velocity(flight, None)
    triggered_ids = {int(flight.obstacle_id[i]) for i in np.flatnonzero(flight.triggered)}
    # an avoidance is a trigger that starts a manoeuvre (none was in force a step before):
    # a track that breaks up re-triggers during the manoeuvre its first part started
    was_active = np.concatenate([[False], flight.active[:-1]])
    for i in np.flatnonzero(flight.triggered & ~was_active):
        oid = int(flight.obstacle_id[i])
        t_trig = float(flight.t_s[i])
        t_cm = float(flight.t_cm_s[i])
        t_cmd = t_trig + (t_cm if math.isfinite(t_cm) else 0.0)
        onset = _motion_onset(t_vel, vel, t_trig, t_cmd, flight.accel_ned_mps2[i],
                              opts.motion_threshold_mps)
        ev.per_throw.append({"throw": oid, "size": label, "triggered": True,
                             "d_t_m": float(flight.d_t_m[i]), "t_cm_s": t_cm,
                             "t_r_s": onset - t_cmd if math.isfinite(onset) else math.nan,
                             "t_ca_s": math.nan, "d_s_m": math.nan})
    ev.avoidance_rate[label] = (100.0 * len(triggered_ids & set(ids)) / len(ids)
                                if ids else math.nan)
    ev.table4[label] = {m: _mean_std([r[m] for r in ev.per_throw])
                        for m in ("d_t_m", "t_r_s", "t_cm_s", "t_ca_s", "d_s_m")}
    ev.table6 = {m: _mean_std([r[m] for r in ev.per_throw])
                 for m in ("t_r_s", "t_cm_s", "d_t_m", "d_s_m")}
