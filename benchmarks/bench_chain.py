"""The whole sensing-to-command chain against the library stack a user would assemble.

Command: ``python -m benchmarks.bench_chain [--quick]``

Ours: ``doa-daemon bench`` (parser -> detection -> SAFE-IMM tracker -> DR-CVaR
trigger -> ACBF -> Gauss-Southwell projection) on simulated throws at a hovering
vehicle. The peer, in the same run and on the *same inputs* of each stage:

- clustering: scikit-learn ``DBSCAN(eps, min_samples).fit`` on the frame's window
  of dynamic points (the fit alone: no transform, no filter, no candidates);
- tracker: filterpy ``IMMEstimator`` per track (CV + CA Kalman filters, gated
  nearest neighbour; ``benchmarks.bench_tracking.FilterpyTracker``) on our
  candidates;
- projection: OSQP (setup + solve: the constraints change every frame) of the same
  QP, on frames where a manoeuvre is in force; the trigger and the barrier rows are
  ours in both columns (no library does those).

The ratio is peer / ours for each stage and for t_end. The letter's Table IV
(7.63 ms laptop, 13.65 ms Pi 4B) is printed for scale: published figures.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time


from benchmarks._harness import write_result
from doa_daemon.bench import PAPER_TABLE_IV_MS, chain_frames, run_chain_bench
from doa_daemon.config import Config
from doa_daemon.pipeline.avoidance import layout as L


class _Cands:
    """A copy of one frame's candidates (filterpy keeps references)."""

    def __init__(self, cands) -> None:
        self.count = int(cands.count)
        self.meas = cands.meas[:self.count].copy()
        self.cov = cands.cov[:self.count].copy()


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_chain",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 throws, 1 repeat")
    args = ap.parse_args(argv)
    from sklearn.cluster import DBSCAN

    from benchmarks.bench_avoidance import _osqp_problem
    from benchmarks.bench_tracking import FilterpyTracker

    cfg = Config()
    throws, repeats = (2, 1) if args.quick else (10, 3)
    frames = chain_frames(throws)
    peer = {"clustering": [], "tracker": [], "projection": []}
    ours_same = {"clustering": [], "tracker": [], "projection": []}
    fp = FilterpyTracker(cfg.tracker)
    dbscan = DBSCAN(eps=cfg.detection.eps_m, min_samples=cfg.detection.min_points)

    def on_frame(chain, frame, t_s) -> None:
        det, av, st = chain.detector, chain.avoider, chain.stage_times
        n = det.window_points
        ours_same["clustering"].append(st.get("clustering") / 1e3)
        if n:
            pts = det.window[:n, :3].copy()
            t0 = time.perf_counter_ns()
            dbscan.fit(pts)
            peer["clustering"].append((time.perf_counter_ns() - t0) / 1e3)
        else:
            peer["clustering"].append(0.0)
        cands = _Cands(det.candidates)
        t0 = time.perf_counter_ns()
        fp.step(t_s, cands)
        peer["tracker"].append((time.perf_counter_ns() - t0) / 1e3)
        ours_same["tracker"].append(st.get("tracker") / 1e3)
        rows = int(av._bout[L.O_ROWS])
        if av.command.active and rows:
            g, h, d = av._g[:rows].copy(), av._h[:rows].copy(), av._dim
            t0 = time.perf_counter_ns()
            m, _ = _osqp_problem(g, h, d)
            m.solve(raise_error=False)
            peer["projection"].append((time.perf_counter_ns() - t0) / 1e3)
            ours_same["projection"].append(st.get("projection") / 1e3)

    result = run_chain_bench(cfg, frames, repeats=repeats, on_frame=on_frame)
    stages = result["stages"]
    rows = []
    comparison = {}
    for name in ("clustering", "tracker", "projection"):
        if not peer[name]:
            continue
        ours_mean = statistics.fmean(ours_same[name])
        peer_mean = statistics.fmean(peer[name])
        comparison[name] = {"ours_mean_us": ours_mean, "peer_mean_us": peer_mean,
                            "frames": len(peer[name]), "ratio": peer_mean / ours_mean}
        rows.append(f"| {name} | {ours_mean:.1f} | {peer_mean:.1f} | "
                    f"{peer_mean / ours_mean:.0f}x | {len(peer[name])} |")
    # t_end of the peer stack: its three stages replace ours; trigger/candidates/boxes/
    # ACBF are ours in both (no library offers them).
    ours_t_end = stages["t_end"]["mean_ms"] * 1e3
    n_frames = len(peer["clustering"])
    replaced = (sum(ours_same["clustering"]) + sum(ours_same["tracker"])
                + sum(ours_same["projection"])) / n_frames
    peer_total = (sum(peer["clustering"]) + sum(peer["tracker"])
                  + sum(peer["projection"])) / n_frames
    peer_t_end = ours_t_end - replaced + peer_total
    comparison["t_end"] = {"ours_mean_us": ours_t_end, "peer_mean_us": peer_t_end,
                           "ratio": peer_t_end / ours_t_end}
    table = ["| stage | ours mean (us) | peer mean (us) | peer / ours | frames |",
             "|---|---|---|---|---|", *rows,
             f"| t_end | {ours_t_end:.1f} | {peer_t_end:.1f} | "
             f"{peer_t_end / ours_t_end:.0f}x | {n_frames} |", "",
             "Ours, every stage (us; all frames of all repeats):", "",
             "| stage | mean | p50 | p99 | max | letter laptop (ms) | letter Pi 4B (ms) |",
             "|---|---|---|---|---|---|---|"]
    for name, v in stages.items():
        lap = PAPER_TABLE_IV_MS["laptop"].get(name, "")
        pi = PAPER_TABLE_IV_MS["pi4b"].get(name, "")
        table.append(f"| {name} | {v['mean_ms'] * 1e3:.1f} | {v['p50_ms'] * 1e3:.1f} | "
                     f"{v['p99_ms'] * 1e3:.1f} | {v['max_ms'] * 1e3:.1f} | {lap} | {pi} |")
    table += ["", f"{result['frames']} frames ({throws} throws) x {repeats} repeats, "
              f"{result['triggers']} triggers in the last repeat. t_end mean "
              f"{ours_t_end:.1f} us = {PAPER_TABLE_IV_MS['laptop']['t_end'] * 1e3 / ours_t_end:.0f}x "
              f"below the letter's laptop figure and "
              f"{PAPER_TABLE_IV_MS['pi4b']['t_end'] * 1e3 / ours_t_end:.0f}x below its Pi 4B "
              "figure (published numbers, other machines)."]
    write_result("bench_chain", {"ours": result, "same_run": comparison,
                                 "throws": throws}, "\n".join(table))


if __name__ == "__main__":
    main(sys.argv[1:])
