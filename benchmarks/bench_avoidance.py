"""Avoidance stages (trigger, ACBF, projection) for 1, 5 and 10 obstacles vs OSQP.

Each scene has k obstacles closing on a hovering UAV (:func:`scene`): one threat
that triggers and k - 1 risky balls, all constrained, with a feasible QP. The
avoider is triggered once and then stepped repeatedly on the same scene.
Reported per stage:

* ``owner``: the stage time the daemon sees, i.e. the Avoider's
  perf_counter_ns around each kernel call (dispatch included), median over steps;
* ``kernel``: the kernel alone via benchmarks._harness.time_call.

``kernel`` includes the projection from a cold start (zero multipliers, as at
a new trigger), bounded by the 15-iteration budget.

The peer is OSQP solving the same projection QP (the rows the ACBF built) in the
same run. ``osqp setup+solve`` is a fresh problem per frame; ``osqp update+solve``
updates q, l, u and the matrix values of a problem set up once, then solves
(eps_abs = eps_rel = 1e-6, no polishing). Ratios are OSQP / ours.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import numpy as np
import scipy.sparse as sp

from benchmarks._harness import time_call, write_result
from doa_daemon.config import Config
from doa_daemon.pipeline.avoidance import barrier as B
from doa_daemon.pipeline.avoidance import layout as L
from doa_daemon.pipeline.avoidance import trigger as T
from doa_daemon.pipeline.avoidance import Avoider, TrackArrays
from doa_daemon.pipeline.latency import StageTimes
from doa_daemon.pipeline.avoidance.projection import project_command

STAGES = ("trigger", "acbf", "projection")


def scene(k: int, capacity: int) -> TrackArrays:
    """One threat 3 m ahead at 8 m/s (it triggers) and k - 1 risky balls further out.

    The others come from bearings within +-25 deg at 4.5-6 m and 6 m/s, all passing
    0.4 m west of the UAV: each is constrained (closest approach within H) with a
    demand below full authority, and the QP stays feasible (escape to the east).
    """
    tr = TrackArrays(capacity)
    west = np.array([0.0, -1.0, 0.0])
    for i in range(k):
        if i == 0:
            bearing, rng_m, speed, offset = 0.0, 3.0, 8.0, 0.1
        else:
            bearing = math.radians(-25.0 + 50.0 * (i - 0.5) / max(k - 1, 1))
            rng_m, speed, offset = 4.5 + 1.5 * i / k, 6.0, 0.4
        u = np.array([math.cos(bearing), math.sin(bearing), 0.0])
        tr.status[i] = 2
        tr.track_id[i] = i + 1
        tr.pos[i] = rng_m * u + offset * west
        tr.vel[i] = -speed * u
        tr.cov[i] = np.diag([0.02] * 3 + [0.1] * 3)
    return tr


def _osqp_problem(g: np.ndarray, h: np.ndarray, d: int):
    import osqp

    m = osqp.OSQP()
    a = sp.csc_matrix(g[:, :d])
    m.setup(sp.identity(d, format="csc"), np.zeros(d), a, h, np.full(len(h), np.inf),
            eps_abs=1e-6, eps_rel=1e-6, polishing=False, verbose=False)
    return m, a


def bench_scene(k: int, repeats: int) -> dict:
    cfg = Config()
    av = Avoider.from_config(cfg)
    av.warm_up()
    tr = scene(k, av.capacity)
    z = np.zeros(3)
    st = StageTimes()
    t = 0.0
    cmd = av.step(t, z, z, z, tr, st)
    assert cmd.active, "the benchmark scene must trigger"
    owner = {s: [] for s in STAGES}
    total = []
    for i in range(repeats):
        t0 = time.perf_counter_ns()
        av.step(t + 1e-6 * i, z, z, z, tr, st)
        total.append((time.perf_counter_ns() - t0) / 1e3)
        for s in STAGES:
            owner[s].append(st.get(s) / 1e3)
    rows = int(av._bout[L.O_ROWS])
    obstacle_rows = int(av._bout[L.O_OBSTACLE_ROWS])
    status = av.last_status
    # kernels alone, on the avoider's own arrays
    a = av
    n = tr.status.shape[0]

    def k_trigger():
        T.trigger_kernel(t, a._ego_pos, a._ego_vel, a._a_nom, tr.status, tr.track_id, tr.pos,
                         tr.vel, tr.acc, tr.cov, a._smd_z, a._smd_id, a._smd_t, a._p,
                         a._obs[:n], a._miss_cov, a._tcount)

    def k_acbf():
        B.barrier_kernel(t, a._ego_pos, a._ego_vel, a._a_nom, a._obs[:n], a._miss_cov[:n],
                         tr.pos, tr.vel, tr.cov, a._fired_prev[:n], a._q, a._p, a._state,
                         a._mem, a._mem_cov, a._mem_obs, a._mem_mc, a._g, a._h,
                         a._row_slot, a._row_dir, a._row_key, a._new_threat[:n], a._work3,
                         a._work66, a._v_evasive, a._bout, a._bcount, a._box,
                         a._may_start[:n], a._no_boresight)

    out = np.zeros(3)

    def k_projection():
        project_command(a._a_nom, a._g, a._h, rows, a._dim, a._row_slot, a._row_dir,
                        a._row_key, a._lam_store, cfg.avoidance.projection_iterations,
                        cfg.avoidance.projection_relaxation,
                        cfg.avoidance.projection_tolerance, a._box,
                        a._x0, a._x, a._lam, a._gnorm2, a._stats, out)

    cold_store = np.zeros_like(a._lam_store)

    def k_projection_cold():            # a fresh threat: no warm start, full budget
        cold_store.fill(0.0)
        project_command(a._a_nom, a._g, a._h, rows, a._dim, a._row_slot, a._row_dir,
                        a._row_key, cold_store, cfg.avoidance.projection_iterations,
                        cfg.avoidance.projection_relaxation,
                        cfg.avoidance.projection_tolerance, a._box,
                        a._x0, a._x, a._lam, a._gnorm2, a._stats, out)

    inner = max(1, repeats // 200)
    kern = {"trigger": time_call(k_trigger, repeats=200, inner=inner),
            "acbf": time_call(k_acbf, repeats=200, inner=inner),
            "projection": time_call(k_projection, repeats=200, inner=inner),
            "projection_cold": time_call(k_projection_cold, repeats=200, inner=inner)}
    k_projection_cold()
    cold_status = {0: "converged", 1: "feasible", 2: "fallback"}[int(
        project_command(a._a_nom, a._g, a._h, rows, a._dim, a._row_slot, a._row_dir,
                        a._row_key, np.zeros_like(cold_store),
                        cfg.avoidance.projection_iterations,
                        cfg.avoidance.projection_relaxation,
                        cfg.avoidance.projection_tolerance, a._box,
                        a._x0, a._x, a._lam, a._gnorm2, a._stats, out))]
    cold_iterations = int(a._stats[0])
    # the peer: OSQP on the same QP
    g = av._g[:rows].copy()
    h = av._h[:rows].copy()
    d = av._dim

    def osqp_fresh():
        m, _ = _osqp_problem(g, h, d)
        m.solve(raise_error=False)

    warm, a_mat = _osqp_problem(g, h, d)

    def osqp_update():
        warm.update(q=np.zeros(d), l=h, u=np.full(len(h), np.inf), Ax=a_mat.data)
        warm.solve(raise_error=False)

    osqp_reps = max(20, repeats // 20)
    fresh = time_call(osqp_fresh, repeats=osqp_reps)
    upd = time_call(osqp_update, repeats=osqp_reps)
    res = warm.solve(raise_error=False)
    ours = np.array(av.command.accel_ned_mps2[:d])
    agree = (float(np.abs(res.x - ours).max()) if res.info.status == "solved"
             and status == 0 else math.nan)
    med = {s: statistics.median(v) for s, v in owner.items()}
    three = sum(med.values())
    return {
        "obstacles": k, "qp_rows": rows, "obstacle_rows": obstacle_rows,
        "projection_status": int(status), "fallback": bool(av.command.fallback),
        "owner_median_us": med, "owner_p99_us": {s: float(np.percentile(v, 99))
                                                  for s, v in owner.items()},
        "three_stages_median_us": three,
        "step_median_us": statistics.median(total),
        "kernel_median_us": {s: v["median_us"] for s, v in kern.items()},
        "cold_start_status": cold_status,
        "cold_start_iterations": cold_iterations,
        "osqp_setup_solve_median_us": fresh["median_us"],
        "osqp_update_solve_median_us": upd["median_us"],
        "ratio_osqp_setup_solve_to_projection": fresh["median_us"] / med["projection"],
        "ratio_osqp_update_solve_to_projection": upd["median_us"] / med["projection"],
        "ratio_osqp_update_solve_to_three_stages": upd["median_us"] / three,
        "osqp_vs_ours_max_abs_diff_mps2": agree,
    }


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_avoidance",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (fewer repeats)")
    args = ap.parse_args(argv)
    repeats = 500 if args.quick else 5000
    results = [bench_scene(k, repeats) for k in (1, 5, 10)]
    lines = ["| obstacles | rows | trigger us | ACBF us | projection us | three stages us "
             "| step us | OSQP setup+solve us | OSQP update+solve us | OSQP upd / projection "
             "| OSQP upd / three | status | cold projection us (iterations, status) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        m = r["owner_median_us"]
        status = {0: "converged", 1: "feasible", 2: "fallback"}.get(r["projection_status"],
                                                                   "-")
        lines.append(
            f"| {r['obstacles']} | {r['qp_rows']} | {m['trigger']:.2f} | {m['acbf']:.2f} | "
            f"{m['projection']:.2f} | {r['three_stages_median_us']:.2f} | "
            f"{r['step_median_us']:.2f} | {r['osqp_setup_solve_median_us']:.1f} | "
            f"{r['osqp_update_solve_median_us']:.1f} | "
            f"{r['ratio_osqp_update_solve_to_projection']:.1f}x | "
            f"{r['ratio_osqp_update_solve_to_three_stages']:.1f}x | {status} | "
            f"{r['kernel_median_us']['projection_cold']:.2f} ({r['cold_start_iterations']}, "
            f"{r['cold_start_status']}) |")
    lines.append("")
    lines.append("Stage times are the owner's perf_counter_ns around each kernel (as the "
                 "daemon reports them), medians over repeated steps of a triggered scene, "
                 "so the projection is warm-started from the previous frame; 'cold "
                 "projection' is the kernel from zero multipliers (a new threat), "
                 "capped at the 15-iteration budget. Kernel-only medians: " +
                 "; ".join(f"{r['obstacles']} obstacles: " + ", ".join(
                     f"{s} {v:.2f}" for s, v in r["kernel_median_us"].items())
                     for r in results) + " us.")
    write_result("bench_avoidance", {"repeats": repeats, "scenes": results}, "\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1:])
