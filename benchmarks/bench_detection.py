"""Detection stage timing against scikit-learn's DBSCAN, in the same run.

    python -m benchmarks.bench_detection [--quick]

For frames of 20, 100, 500 and 2,000 points, every point dynamic (the worst
case: DBSCAN sees them all) and a one-frame window (``detection.window_frames =
1``, so the clustered cloud is the frame: the shipped two-frame window clusters
twice as many points), the three stages of the paper's Table IV
(clustering, candidates, boxes) are timed by the detector itself (the
``StageTimes`` it fills, Python call overhead included), next to
``sklearn.cluster.DBSCAN(eps=0.5, min_samples=2).fit`` on the same NED points,
the peer a user would otherwise pick. The frames are radar-like: objects of 2 to
20 returns (0.15 m spread) and scattered single returns, up to 15 m in the
field of view (within the 15 m range gate), a new frame for every call.

Also measured: the brute-force / grid crossover of the neighbour search (the
``detection.brute_force_max_points`` default) and the JIT cost of
``Detector.warm_up()`` in a fresh process, with an empty Numba cache (cold) and
with the cache that run left (warm).

Targets (the brief): at 100 points clustering + candidates + boxes under 50 us
median, and at least 20x less than scikit-learn's fit alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks._harness import time_call, write_result
from doa_daemon.config import Config
from doa_daemon.pipeline.detection.dbscan import DbscanWorkspace
from doa_daemon.pipeline.detection import Detector
from doa_daemon.pipeline.latency import StageTimes

SIZES = (20, 100, 500, 2000)
CROSSOVER_SIZES = (8, 12, 16, 24, 32, 48, 64, 96, 128)
STAGES = ("clustering", "candidates", "boxes")
TARGET_100_US = 50.0
TARGET_RATIO = 20.0
ROOT = Path(__file__).resolve().parents[1]


def radar_frame(rng: np.random.Generator, n: int) -> np.ndarray:
    """n radar-frame points (x, y, z, v_r), float32, all moving faster than 1 m/s."""
    rows: list[np.ndarray] = []
    total = 0
    while total < n:
        r = rng.uniform(1.0, 14.0)
        az = rng.uniform(-1.0, 1.0)
        el = rng.uniform(-0.3, 0.3)
        centre = r * np.array([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])
        k = int(rng.integers(2, 21))
        obj = np.empty((k, 4))
        obj[:, :3] = centre + rng.normal(0.0, 0.15, (k, 3))
        obj[:, 3] = rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 8.0)
        rows.append(obj)
        scatter = np.empty((int(rng.integers(0, 4)), 4))
        rr = rng.uniform(1.0, 14.0, len(scatter))
        aa = rng.uniform(-1.0, 1.0, len(scatter))
        scatter[:, 0] = rr * np.sin(aa)
        scatter[:, 1] = rr * np.cos(aa)
        scatter[:, 2] = rng.uniform(-1.0, 1.0, len(scatter))
        scatter[:, 3] = rng.uniform(1.0, 8.0, len(scatter))
        rows.append(scatter)
        total += k + len(scatter)
    return np.concatenate(rows)[:n].astype(np.float32)


def bench_sizes(quick: bool) -> dict:
    from sklearn.cluster import DBSCAN

    cfg = Config()
    det_cfg = dataclasses.replace(cfg.detection, max_window_points=max(SIZES), window_frames=1)
    det = Detector(det_cfg, cfg.mounting, max(SIZES))
    det.warm_up()
    rng = np.random.default_rng(2024)
    ego = (np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    n_frames = 20 if quick else 100
    passes = 5 if quick else 20
    sk_repeats = 5 if quick else 20
    out = {}
    for n in SIZES:
        frames = [radar_frame(rng, n) for _ in range(n_frames)]
        times = StageTimes()
        samples = {s: [] for s in (*STAGES, "total")}
        for _ in range(passes):
            for pts in frames:
                det.run(pts, None, *ego, 0.0, times)
                for s in STAGES:
                    samples[s].append(times.get(s) / 1e3)
                samples["total"].append(sum(times.get(s) for s in STAGES) / 1e3)
        assert det.window_points == n, "every point should be dynamic"
        # scikit-learn on exactly the points our DBSCAN clustered (NED, float64)
        xyz = [None] * len(frames)
        for i, pts in enumerate(frames):
            det.run(pts, None, *ego, 0.0, times)
            xyz[i] = det.window[:n, :3].copy()
        model = DBSCAN(eps=det_cfg.eps_m, min_samples=det_cfg.min_points)
        clouds = itertools.cycle(xyz)
        sk = time_call(lambda: model.fit(next(clouds)), repeats=sk_repeats, warmup=2)
        row = {s: {"median_us": statistics.median(v),
                   "p99_us": float(np.quantile(v, 0.99))} for s, v in samples.items()}
        row["sklearn_fit"] = sk
        row["clusters_per_frame"] = det.n_clusters
        row["ratio_sklearn_over_total"] = sk["median_us"] / row["total"]["median_us"]
        out[n] = row
    return out


def bench_crossover(quick: bool) -> dict:
    """Median time of the DBSCAN kernel alone, brute force against grid."""
    rng = np.random.default_rng(7)
    ws = DbscanWorkspace(max(CROSSOVER_SIZES))
    cfg = Config().detection
    repeats = 100 if quick else 400
    out = {}
    for n in CROSSOVER_SIZES:
        pts = radar_frame(rng, n)[:, :3].astype(np.float64)
        row = {}
        for method, limit in (("brute", n), ("grid", 0)):
            row[method] = time_call(lambda limit=limit: ws.run(pts, n, cfg.eps_m,
                                                               cfg.min_points, limit),
                                    repeats=repeats, inner=5)["median_us"]
        out[n] = row
    return out


_JIT_PROBE = """
import time
t0 = time.perf_counter()
from doa_daemon.config import Config
from doa_daemon.pipeline.detection import Detector
t1 = time.perf_counter()
Detector.from_config(Config()).warm_up()
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def bench_jit() -> dict:
    """warm_up() in a fresh interpreter: empty cache (compile), then that cache (load)."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache,
                   PYTHONPATH=os.pathsep.join([str(ROOT / "src"),
                                               os.environ.get("PYTHONPATH", "")]))
        for label in ("cold", "warm"):
            t0 = time.perf_counter()
            res = subprocess.run([sys.executable, "-c", _JIT_PROBE], env=env, check=True,
                                 capture_output=True, text=True)
            wall = time.perf_counter() - t0
            import_s, warm_up_s = (float(v) for v in res.stdout.split())
            out[label] = {"import_s": import_s, "warm_up_s": warm_up_s, "process_s": wall}
    return out


def table(sizes: dict, crossover: dict, jit: dict) -> str:
    lines = ["| points | clustering us | candidates us | boxes us | total us (p99) "
             "| sklearn fit us | ratio | clusters |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n, r in sizes.items():
        lines.append(
            f"| {n} | {r['clustering']['median_us']:.1f} | {r['candidates']['median_us']:.1f}"
            f" | {r['boxes']['median_us']:.1f} | {r['total']['median_us']:.1f} "
            f"({r['total']['p99_us']:.1f}) | {r['sklearn_fit']['median_us']:.0f} | "
            f"{r['ratio_sklearn_over_total']:.0f}x | {r['clusters_per_frame']} |")
    r100 = sizes[100]
    ok_t = r100["total"]["median_us"] < TARGET_100_US
    ok_r = r100["ratio_sklearn_over_total"] >= TARGET_RATIO
    lines += ["", f"At 100 points: total {r100['total']['median_us']:.1f} us "
              f"(target < {TARGET_100_US:.0f} us: {'met' if ok_t else 'NOT met'}), "
              f"{r100['ratio_sklearn_over_total']:.0f}x faster than scikit-learn's fit "
              f"(target >= {TARGET_RATIO:.0f}x: {'met' if ok_r else 'NOT met'}).", "",
              "DBSCAN kernel alone, median us (brute force / grid):", "",
              "| points | " + " | ".join(str(n) for n in crossover) + " |",
              "|---|" + "---:|" * len(crossover),
              "| brute | " + " | ".join(f"{r['brute']:.1f}" for r in crossover.values()) + " |",
              "| grid | " + " | ".join(f"{r['grid']:.1f}" for r in crossover.values()) + " |",
              "", "JIT of Detector.warm_up() in a fresh process:", "",
              "| cache | import s | warm_up s | process s |", "|---|---:|---:|---:|"]
    for label, r in jit.items():
        lines.append(f"| {label} | {r['import_s']:.2f} | {r['warm_up_s']:.2f} | "
                     f"{r['process_s']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_detection",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a short run")
    args = parser.parse_args(argv)
    sizes = bench_sizes(args.quick)
    crossover = bench_crossover(args.quick)
    jit = bench_jit()
    result = {"sizes": {str(k): v for k, v in sizes.items()},
              "crossover_us": {str(k): v for k, v in crossover.items()},
              "jit": jit, "quick": args.quick,
              "targets": {"total_100_points_us": TARGET_100_US,
                          "ratio_100_points": TARGET_RATIO}}
    write_result("bench_detection", result, table(sizes, crossover, jit))


if __name__ == "__main__":
    main(sys.argv[1:])
