"""Tracker quality in the closed loop: identities, consistency and the miss-distance estimate.

The throws are exactly those of ``doa-daemon sim`` (:func:`doa_daemon.sim.campaign.run_throw`,
same seeds, the same loop: radar model -> the real ``Core``/``Chain`` -> PX4 stand-in ->
vehicle). To see every frame, the campaign module's ``RadarModel`` and ``Core`` are
replaced, for this process only, by subclasses that record what they are given and what
the tracker outputs; nothing else changes.

A ball is *seen* in a frame when a candidate lies within 1 m of it (its first detection: the
first such frame). A confirmed track belongs to the ball it was nearest to, within 1 m of its
position (the campaign's own criterion for ``tracks/ball``), in most of its frames (two balls
aimed at the vehicle converge on it, where "nearest" flips); it counts for that ball in the
frames in which it is within 1 m of it. The ball's *primary* track is its track with the most
hits. Per throw and ball:

* tracks per ball: distinct confirmed track ids that ever belonged to the ball;
* id switches: changes of the primary track's id between frames in which it has one;
* duplicate: some frame has two or more confirmed tracks on the ball;
* re-acquisitions: the ball is seen again after frames in which it was not, while a track
  had it before the gap: kept (same id afterwards) or lost (a new id);
* NEES of the primary track's position (3 dof) and velocity (3 dof), from the first
  detection to the closest approach; the position also against the ball's near cap (a
  ball radius nearer the radar: the radar model returns from the near surface, a bias
  of the measurements that no filter can remove). The chain runs on each frame's
  measurement time (``Core.measured_at_ns``: its arrival less its wire time and
  ``radar.measurement_latency_s``, which the closed loop's radar matches), so the estimate
  is compared with the truth at the measurement;
* the miss-distance estimate at 0.1, 0.2 and 0.3 s after the ball's first detection: the
  zero-effort miss m = r + v t_ca, t_ca = max(0, -r.v / |v|^2), r and v the relative
  position and velocity (vehicle minus ball), as ``pipeline/avoidance/trigger.py`` computes it, from
  the primary track and from the truth (both at the frame's stamp, the ball's truth
  extrapolated over the latency). Its error |m_est - m_true|, the error of |m|, and the
  consistency NEES_2 = e^T C^+ e in the plane normal to v (2 dof), with
  C = P (S_pp + t_ca (S_pv + S_vp) + t_ca^2 S_vv) P, P the projector normal to v.

    python -m benchmarks.track_quality [--throws N] [--vehicle px4] [--jobs N] [--tag TEXT]

writes ``benchmarks/results/track_quality[-TAG].{md,json}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from benchmarks._harness import RESULTS, write_result
from doa_daemon.config import Config, load_config
from doa_daemon.core import Core
from doa_daemon.pipeline.chi2 import chi2_quantile
from doa_daemon.pipeline.tracking import STATUS_CONFIRMED, STATUS_FREE
from doa_daemon.sim import campaign
from doa_daemon.sim.radar import RadarModel

#: the scenarios of the tables: head-on at each speed, the pass-bys, two balls
SCENARIOS = ("head-on-3", "head-on-5", "head-on-6.5", "head-on-8.4", "pass-by-2",
             "pass-by-3", "two-balls", "side-45", "forward-1")
CHECKPOINTS_S = (0.1, 0.2, 0.3)
BELONG_M = 1.0


class _RecordingRadar(RadarModel):
    """The campaign's radar model, keeping each frame's truth."""

    last: _RecordingRadar | None = None

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.frames: list[tuple[list[tuple[np.ndarray, np.ndarray]], list[int]]] = []
        _RecordingRadar.last = self

    def observe(self, objects, ego_pos_ned_m, ego_vel_ned_mps, q_ned_from_body):
        out = super().observe(objects, ego_pos_ned_m, ego_vel_ned_mps, q_ned_from_body)
        truth = [(np.array(o.pos_ned_m, float), np.array(o.vel_ned_mps, float))
                 for o in objects]
        self.frames.append((truth, list(self.last_object_points)))
        return out


class _RecordingCore(Core):
    """The campaign's frame path, keeping the tracks after every fed frame."""

    last: _RecordingCore | None = None

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.log: list[dict] = []
        _RecordingCore.last = self

    def feed(self, data: bytes, t_ns: int) -> int:
        n = super().feed(data, t_ns)
        tr = self.chain.tracks
        rows = np.flatnonzero(tr.status != STATUS_FREE)
        nc = self.chain.candidates.count
        self.log.append(dict(
            t_s=t_ns * 1e-9, ego_pos=self.ego.pos_ned_m.copy(), ego_vel=self.ego.vel_ned_mps.copy(),
            status=tr.status[rows].copy(), ids=tr.track_id[rows].copy(),
            pos=tr.pos[rows].copy(), vel=tr.vel[rows].copy(), cov=tr.cov[rows].copy(),
            hits=tr.hits[rows].copy(), cand_pos=self.chain.candidates.meas[:nc, :3].copy(),
            cand_vr=self.chain.candidates.radial_velocity_mps[:nc].copy(),
            cand_full=self.chain.candidates.full_velocity[:nc].copy(),
            cand_n=self.chain.candidates.n_points[:nc].copy(),
            cand_meas=self.chain.candidates.meas[:nc].copy(),
            cand_cov=self.chain.candidates.cov[:nc].copy()))
        return n


def _install() -> None:
    from doa_daemon.sim import engine

    campaign.RadarModel = _RecordingRadar
    campaign.Core = _RecordingCore
    engine.Core = _RecordingCore      # the closed loop builds the frame path


def miss_vector(r: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float]:
    """m = r + v t_ca with t_ca = max(0, -r.v / |v|^2) (pipeline/avoidance/trigger.py, untruncated)."""
    vv = float(v @ v)
    t_ca = max(0.0, -float(r @ v) / vv) if vv > 1e-12 else 0.0
    return r + v * t_ca, t_ca


def miss_nees(err: np.ndarray, cov6: np.ndarray, v: np.ndarray, t_ca: float) -> float:
    """e^T C^+ e in the plane normal to v (2 dof), C the miss vector's covariance."""
    s = (cov6[:3, :3] + t_ca * (cov6[:3, 3:] + cov6[3:, :3]) + t_ca * t_ca * cov6[3:, 3:])
    n = v / np.linalg.norm(v)
    a = np.cross(n, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(n, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    basis = np.stack([a, b])
    c2 = basis @ s @ basis.T
    e2 = basis @ err
    return float(e2 @ np.linalg.solve(c2, e2))


def analyse(core_log: list[dict], radar_frames: list, latency_s: float,
            gravity: bool, radius_m: float) -> dict:
    """Per-ball metrics of one throw (module docstring)."""
    n_frames = len(core_log)
    n_balls = max((len(f[0]) for f in radar_frames[:n_frames]), default=0)
    balls = []
    for b in range(n_balls):
        balls.append(dict(ids=set(), primary=[], duplicate_frames=0, visible=[],
                          nees_pos=[], nees_surface=[], nees_vel=[], miss={}, reacq_kept=0, reacq_lost=0,
                          first=-1, tracked_frames=0, frames_to_pass=0))
    g = np.array([0.0, 0.0, campaign.GRAVITY_MPS2 if gravity else 0.0])
    # each track id belongs to the ball it was nearest to (within 1 m) in most frames
    votes: dict[int, np.ndarray] = {}
    for k in range(n_frames):
        rec, truth = core_log[k], radar_frames[k][0]
        for i in np.flatnonzero(rec["status"] == STATUS_CONFIRMED):
            d = [np.linalg.norm(rec["pos"][i] - p) for p, _ in truth]
            if d and min(d) < BELONG_M:
                votes.setdefault(int(rec["ids"][i]), np.zeros(n_balls, int))[int(np.argmin(d))] += 1
    ball_of = {tid: int(np.argmax(v)) for tid, v in votes.items()}
    for k in range(n_frames):
        rec = core_log[k]
        truth = radar_frames[k][0]
        t_s = rec["t_s"]
        conf = np.flatnonzero(rec["status"] == STATUS_CONFIRMED)
        owner = np.full(len(conf), -1)
        for j, i in enumerate(conf):
            b = ball_of.get(int(rec["ids"][i]), -1)
            if b >= 0 and b < len(truth) and np.linalg.norm(rec["pos"][i] - truth[b][0]) < BELONG_M:
                owner[j] = b
        for b, ball in enumerate(balls):
            if b >= len(truth):
                ball["primary"].append(-1)
                ball["visible"].append(False)
                continue
            p_meas, v_meas = truth[b]
            visible = bool(len(rec["cand_pos"])) and bool(
                np.min(np.linalg.norm(rec["cand_pos"] - p_meas, axis=1)) < BELONG_M)
            ball["visible"].append(visible)
            if visible and ball["first"] < 0:
                ball["first"] = k
            mine = [conf[j] for j in range(len(conf)) if owner[j] == b]
            for i in mine:
                ball["ids"].add(int(rec["ids"][i]))
            if len(mine) > 1:
                ball["duplicate_frames"] += 1
            prim = max(mine, key=lambda i: rec["hits"][i]) if mine else -1
            ball["primary"].append(int(rec["ids"][prim]) if prim >= 0 else -1)
            if ball["first"] < 0:
                continue
            # truth at the stamp (for the miss vector) and before the closing test
            p_now = p_meas + v_meas * latency_s + 0.5 * g * latency_s ** 2
            v_now = v_meas + g * latency_s
            r_true = rec["ego_pos"] - p_now
            v_true = rec["ego_vel"] - v_now
            closing = float(r_true @ v_true) < 0.0
            if closing:
                ball["frames_to_pass"] += 1
            if prim < 0:
                continue
            if closing:
                ball["tracked_frames"] += 1
                e_p = rec["pos"][prim] - p_meas
                e_v = rec["vel"][prim] - v_meas
                cov = rec["cov"][prim]
                ball["nees_pos"].append(float(e_p @ np.linalg.solve(cov[:3, :3], e_p)))
                # the radar sees the near cap: the point a ball radius nearer the radar
                los = p_meas - rec["ego_pos"]
                e_s = e_p + radius_m * los / np.linalg.norm(los)
                ball["nees_surface"].append(float(e_s @ np.linalg.solve(cov[:3, :3], e_s)))
                ball["nees_vel"].append(float(e_v @ np.linalg.solve(cov[3:, 3:], e_v)))
            dt_first = t_s - core_log[ball["first"]]["t_s"]
            for c in CHECKPOINTS_S:
                if c in ball["miss"] or dt_first < c - 1e-9:
                    continue
                r_est = rec["ego_pos"] - rec["pos"][prim]
                v_est = rec["ego_vel"] - rec["vel"][prim]
                m_est, t_ca = miss_vector(r_est, v_est)
                m_true, _ = miss_vector(r_true, v_true)
                err = m_est - m_true
                ball["miss"][c] = dict(
                    err_m=float(np.linalg.norm(err)),
                    miss_est_m=float(np.linalg.norm(m_est)),
                    miss_true_m=float(np.linalg.norm(m_true)),
                    nees2=miss_nees(err, rec["cov"][prim], v_est, t_ca))
    out = []
    for ball in balls:
        prim = ball["primary"]
        seen = [p for p in prim if p >= 0]
        switches = sum(1 for a, b in zip(seen, seen[1:]) if a != b)
        # re-acquisitions: a gap of frames without points, tracked before, seen after
        vis = ball["visible"]
        k = 0
        while k < len(vis):
            if not vis[k] and k > 0 and vis[k - 1]:
                before = prim[k - 1]
                j = k
                while j < len(vis) and not vis[j]:
                    j += 1
                if j < len(vis) and before >= 0:
                    after = next((p for p in prim[j:j + 3] if p >= 0), -1)
                    if after == before:
                        ball["reacq_kept"] += 1
                    else:
                        ball["reacq_lost"] += 1
                k = j
            else:
                k += 1
        out.append(dict(detected=ball["first"] >= 0, tracks=len(ball["ids"]),
                        switches=switches, duplicate=ball["duplicate_frames"] > 0,
                        duplicate_frames=ball["duplicate_frames"],
                        reacq_kept=ball["reacq_kept"], reacq_lost=ball["reacq_lost"],
                        tracked_frames=ball["tracked_frames"],
                        frames_to_pass=ball["frames_to_pass"],
                        nees_pos=ball["nees_pos"], nees_surface=ball["nees_surface"],
                        nees_vel=ball["nees_vel"],
                        miss={str(c): v for c, v in ball["miss"].items()}))
    return dict(balls=out)


_CFG: dict = {}


def _init(cfg: Config) -> None:
    _install()
    core = Core(cfg, live_clock=False)
    core.warm_up()
    _CFG["cfg"] = cfg


def _one(task: tuple) -> dict:
    name, vehicle, seed, index, settings = task
    sc = campaign.SCENARIOS[name]
    params = campaign.VEHICLE_MODELS[vehicle]
    dead = campaign.IDEAL_DEAD_TIME_S if vehicle == "ideal" else None
    outcome = campaign.run_throw(_CFG["cfg"], sc, params, seed, index, campaign.BALLS["tennis"],
                                 settings, dead)
    res = analyse(_RecordingCore.last.log, _RecordingRadar.last.frames,
                  0.0, sc.lob, campaign.BALLS["tennis"].radius_m)   # at the measurement
    res.update(scenario=name, vehicle=vehicle, index=index, collided=outcome.collided,
               triggered=outcome.triggered, ball_track_ids=outcome.ball_track_ids,
               counters=_RecordingCore.last.chain.tracker.counters.as_dict())
    return res


def run(cfg: Config, scenarios, vehicles, throws: int, seed: int, jobs: int,
        settings: campaign.SimSettings | None = None) -> list[dict]:
    settings = settings or campaign.SimSettings()
    tasks = [(sc, v, seed, i, settings) for v in vehicles for sc in scenarios
             for i in range(throws)]
    if jobs <= 1:
        _init(cfg)
        return [_one(t) for t in tasks]
    with ProcessPoolExecutor(jobs, initializer=_init, initargs=(cfg,)) as pool:
        return list(pool.map(_one, tasks, chunksize=2))


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.0f} %" if n else "-"


def summarise(results: list[dict]) -> tuple[dict, str]:
    """Rows per (vehicle, scenario): identity table, NEES and miss-distance tables."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((r["vehicle"], r["scenario"]), []).append(r)
    id_head = ("| vehicle | scenario | balls | one track | tracks/ball mean | id switches "
               "(per ball) | duplicates | re-acquired, same id | tracked (closing frames) |")
    nees_head = ("| vehicle | scenario | samples | pos NEES mean (3) | pos > chi2 95 % | "
                 "pos NEES near cap (3) | vel NEES mean (3) | vel > chi2 95 % |")
    miss_head = ("| vehicle | scenario | after (s) | tracked | miss error median (m) | "
                 "miss error p90 (m) | abs error of abs(m) median (m) | NEES_2 mean (2) | "
                 "NEES_2 median (1.39) | NEES_2 > 5.99 |")
    lines_id = [id_head, "|" + "---|" * (id_head.count("|") - 1)]
    lines_nees = [nees_head, "|" + "---|" * (nees_head.count("|") - 1)]
    lines_miss = [miss_head, "|" + "---|" * (miss_head.count("|") - 1)]
    c3 = chi2_quantile(0.95, 3)
    c2 = chi2_quantile(0.95, 2)
    summary: dict = {}
    for (vehicle, name), rs in groups.items():
        balls = [b for r in rs for b in r["balls"] if b["detected"]]
        n = len(balls)
        one = sum(b["tracks"] == 1 for b in balls)
        switches = sum(b["switches"] for b in balls)
        dup = sum(b["duplicate"] for b in balls)
        kept = sum(b["reacq_kept"] for b in balls)
        lost = sum(b["reacq_lost"] for b in balls)
        tracked = sum(b["tracked_frames"] for b in balls)
        to_pass = sum(b["frames_to_pass"] for b in balls)
        tpb = float(np.mean([b["tracks"] for b in balls])) if balls else math.nan
        lines_id.append(
            f"| {vehicle} | {name} | {n} | {one} ({_pct(one, n)}) | {tpb:.2f} | "
            f"{switches / n if n else math.nan:.2f} | {dup} ({_pct(dup, n)}) | "
            f"{kept}/{kept + lost} | {_pct(tracked, to_pass)} |")
        npos = np.array([x for b in balls for x in b["nees_pos"]])
        nsurf = np.array([x for b in balls for x in b["nees_surface"]])
        nvel = np.array([x for b in balls for x in b["nees_vel"]])
        if npos.size:
            lines_nees.append(
                f"| {vehicle} | {name} | {npos.size} | {npos.mean():.2f} | "
                f"{np.mean(npos > c3) * 100:.1f} % | {nsurf.mean():.2f} | {nvel.mean():.2f} | "
                f"{np.mean(nvel > c3) * 100:.1f} % |")
        row = dict(balls=n, one_track=one, tracks_per_ball=tpb, id_switches=switches,
                   duplicates=dup, reacquired_kept=kept, reacquired_lost=lost,
                   tracked_closing_frames=tracked, closing_frames=to_pass,
                   nees_pos_mean=float(npos.mean()) if npos.size else math.nan,
                   nees_pos_near_cap_mean=float(nsurf.mean()) if nsurf.size else math.nan,
                   nees_vel_mean=float(nvel.mean()) if nvel.size else math.nan,
                   nees_pos_above95=float(np.mean(npos > c3)) if npos.size else math.nan,
                   nees_vel_above95=float(np.mean(nvel > c3)) if nvel.size else math.nan,
                   miss={})
        for c in CHECKPOINTS_S:
            ms = [b["miss"][str(c)] for b in balls if str(c) in b["miss"]]
            if not ms:
                lines_miss.append(f"| {vehicle} | {name} | {c} | 0/{n} | - | - | - | - | - | - |")
                continue
            err = np.array([m["err_m"] for m in ms])
            derr = np.array([abs(m["miss_est_m"] - m["miss_true_m"]) for m in ms])
            nees2 = np.array([m["nees2"] for m in ms])
            lines_miss.append(
                f"| {vehicle} | {name} | {c} | {len(ms)}/{n} | {np.median(err):.2f} | "
                f"{np.quantile(err, 0.9):.2f} | {np.median(derr):.2f} | {nees2.mean():.2f} | "
                f"{np.median(nees2):.2f} | {np.mean(nees2 > c2) * 100:.0f} % |")
            row["miss"][str(c)] = dict(tracked=len(ms), err_median_m=float(np.median(err)),
                                       err_p90_m=float(np.quantile(err, 0.9)),
                                       abs_err_median_m=float(np.median(derr)),
                                       nees2_mean=float(nees2.mean()),
                                       nees2_median=float(np.median(nees2)),
                                       nees2_above95=float(np.mean(nees2 > c2)))
        summary[f"{vehicle}/{name}"] = row
    table = ("## Identities\n\n" + "\n".join(lines_id)
             + "\n\n## Track NEES (primary track, first detection to closest approach)\n\n"
             + "\n".join(lines_nees)
             + "\n\n## Miss-distance estimate after first detection\n\n"
             + "\n".join(lines_miss))
    return summary, table


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.track_quality")
    parser.add_argument("--throws", type=int, default=50)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--vehicle", action="append", choices=sorted(campaign.VEHICLE_MODELS))
    parser.add_argument("--scenario", action="append", choices=list(campaign.SCENARIOS))
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--config", default=None, help="TOML configuration")
    parser.add_argument("--radar-angle-std", type=float, default=None, metavar="RAD",
                        help="the sim radar model's per-point angle std (default: its own)")
    parser.add_argument("--radar", choices=list(campaign.RADAR_PROFILES), default=None,
                        help="the radar profile and PX4's ego path of `doa-daemon sim` "
                             "(default: the campaign's own settings, the clean radar)")
    parser.add_argument("--tag", default="", help="suffix of the result files")
    args = parser.parse_args(argv)
    cfg = load_config(args.config)
    settings = (campaign.SimSettings() if args.radar is None
                else campaign.sim_settings(args.radar, "px4"))
    if args.radar_angle_std is not None:
        settings = dataclasses.replace(settings, radar=dataclasses.replace(
            settings.radar, angle_std_rad=args.radar_angle_std))
    vehicles = args.vehicle or ["px4", "ideal"]
    scenarios = args.scenario or list(SCENARIOS)
    results = run(cfg, scenarios, vehicles, args.throws, args.seed, args.jobs, settings)
    summary, table = summarise(results)
    # write_result names the files after the module; a tagged run keeps them apart
    # (the command in them names the tag) and leaves an untagged run's files alone
    exts = ("json", "md")
    held = {ext: RESULTS / f".track_quality.{ext}.held" for ext in exts}
    if args.tag:
        for ext in exts:
            if (RESULTS / f"track_quality.{ext}").exists():
                (RESULTS / f"track_quality.{ext}").replace(held[ext])
    write_result("track_quality", {"throws": args.throws, "seed": args.seed,
                                   "vehicles": vehicles, "scenarios": scenarios,
                                   "config": args.config, "radar": args.radar,
                                   "radar_angle_std_rad": settings.radar.angle_std_rad,
                                   "rows": summary}, table)
    if args.tag:
        for ext in exts:
            (RESULTS / f"track_quality.{ext}").replace(RESULTS / f"track_quality-{args.tag}.{ext}")
            if held[ext].exists():
                held[ext].replace(RESULTS / f"track_quality.{ext}")


if __name__ == "__main__":
    main(sys.argv[1:])
