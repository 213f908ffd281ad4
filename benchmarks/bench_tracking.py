"""The paper's "tracker" stage: SAFE-IMM + GNN against filterpy's IMMEstimator.

Both trackers get the same 100 Hz candidate stream of N targets (1, 5, 10) and
do the same work per frame: predict every track to the frame time (F and Q
rebuilt from dt), associate, update, start tracks for unassigned candidates and
delete tracks after 5 misses. The peer is what a user would otherwise write:
one filterpy ``IMMEstimator`` per track over two 9-D ``KalmanFilter`` objects
(CV with zero acceleration rows, CA), fused Mahalanobis gating and a greedy
nearest-neighbour loop in Python. Times are per frame, once the tracks exist.

    python -m benchmarks.bench_tracking [--quick]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from benchmarks._harness import time_call, write_result
from doa_daemon.config import TrackerConfig
from doa_daemon.pipeline.chi2 import chi2_quantile
from doa_daemon.pipeline.tracking.kalman import (
    MODEL_CA,
    MODEL_CV,
    N_MEAS,
    N_STATE,
    process_noise,
    transition_matrix,
)
from doa_daemon.pipeline.tracking import Tracker

DT_S = 0.01
TARGET_COUNTS = (1, 5, 10)
R_BENCH = np.diag([0.1, 0.1, 0.15, 0.3, 0.3, 0.4]) ** 2


class _Candidates:
    def __init__(self, capacity: int) -> None:
        self.meas = np.zeros((capacity, N_MEAS))
        self.cov = np.zeros((capacity, N_MEAS, N_MEAS))
        self.count = 0


def candidate_stream(n_targets: int, frames: int, seed: int = 0) -> list[_Candidates]:
    """Frames of candidates: targets 3 m apart, 3-5 m/s, some accelerating, noisy."""
    rng = np.random.default_rng(seed)
    p0 = np.array([[6.0 + 0.5 * i, -15.0 + 3.0 * i, -1.5] for i in range(n_targets)])
    v0 = np.column_stack([rng.uniform(-5, -3, n_targets), rng.uniform(-0.5, 0.5, n_targets),
                          np.zeros(n_targets)])
    a0 = np.column_stack([np.zeros(n_targets), np.zeros(n_targets),
                          np.where(np.arange(n_targets) % 2 == 1, 2.0, 0.0)])
    stream = []
    for k in range(frames):
        t = k * DT_S
        cands = _Candidates(max(n_targets, 1))
        cands.count = n_targets
        for i in range(n_targets):
            x = np.concatenate([p0[i] + v0[i] * t + 0.5 * a0[i] * t * t, v0[i] + a0[i] * t])
            cands.meas[i] = x + rng.multivariate_normal(np.zeros(N_MEAS), R_BENCH)
            cands.cov[i] = R_BENCH
        stream.append(cands)
    return stream


class FilterpyTracker:
    """The peer: filterpy IMMEstimator per track, gated greedy nearest neighbour."""

    def __init__(self, cfg: TrackerConfig) -> None:
        from filterpy.kalman import IMMEstimator, KalmanFilter   # test-only dependency
        self._imm_cls, self._kf_cls = IMMEstimator, KalmanFilter
        self.cfg = cfg
        self.gate = chi2_quantile(cfg.association_gate_probability, N_MEAS)
        self.H = np.hstack([np.eye(N_MEAS), np.zeros((N_MEAS, N_STATE - N_MEAS))])
        self.trans = np.array(cfg.transition)
        self.tracks: list[dict] = []
        self.last_t = math.nan

    def _new_track(self, z: np.ndarray, R: np.ndarray) -> dict:
        filters = []
        for model in (MODEL_CV, MODEL_CA):
            kf = self._kf_cls(dim_x=N_STATE, dim_z=N_MEAS)
            kf.x = np.zeros(N_STATE)
            kf.x[:N_MEAS] = z
            kf.P = np.zeros((N_STATE, N_STATE))
            kf.P[:N_MEAS, :N_MEAS] = R
            if model == MODEL_CA:
                kf.P[N_MEAS:, N_MEAS:] = np.diag(self.cfg.init_acc_var_m2ps4)
            kf.H = self.H
            filters.append(kf)
        imm = self._imm_cls(filters, np.array(self.cfg.initial_mode_prob), self.trans)
        return {"imm": imm, "misses": 0}

    def step(self, t_s: float, cands: _Candidates) -> None:
        dt = t_s - self.last_t if math.isfinite(self.last_t) else 0.0
        self.last_t = t_s
        for track in self.tracks:
            for model, kf in zip((MODEL_CV, MODEL_CA), track["imm"].filters):
                transition_matrix(model, dt, kf.F)
                process_noise(model, dt, self.cfg.q_cv if model == MODEL_CV else self.cfg.q_ca,
                              kf.Q)
            track["imm"].predict()
        free = list(range(cands.count))
        for track in self.tracks:
            imm = track["imm"]
            x6, P6 = imm.x[:N_MEAS], imm.P[:N_MEAS, :N_MEAS]
            best, best_d2 = -1, self.gate
            for j in free:
                nu = cands.meas[j] - x6
                d2 = float(nu @ np.linalg.solve(P6 + cands.cov[j], nu))
                if d2 <= best_d2:
                    best, best_d2 = j, d2
            if best >= 0:
                for kf in imm.filters:
                    kf.R = cands.cov[best]
                imm.update(cands.meas[best])
                free.remove(best)
                track["misses"] = 0
            else:
                track["misses"] += 1
        self.tracks = [tr for tr in self.tracks if tr["misses"] < self.cfg.delete_misses]
        for j in free:
            if len(self.tracks) < self.cfg.max_tracks:
                self.tracks.append(self._new_track(cands.meas[j], cands.cov[j]))


def _timed(step, stream: list[_Candidates], *, warmup: int, repeats: int) -> dict[str, float]:
    """Per-frame time of ``step(t_s, cands)`` over the stream, after ``warmup`` frames."""
    frame = iter(range(len(stream)))

    def one() -> None:
        k = next(frame)
        step(k * DT_S, stream[k])

    return time_call(one, repeats=repeats, warmup=warmup)


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_tracking")
    parser.add_argument("--quick", action="store_true", help="a short run")
    args = parser.parse_args(argv)
    repeats = 200 if args.quick else 2000
    warmup = 20
    cfg = TrackerConfig()
    rows, result = [], {"frame_period_s": DT_S, "repeats": repeats, "targets": {}}
    for n in TARGET_COUNTS:
        stream = candidate_stream(n, warmup + repeats)
        ours = Tracker(cfg, max_candidates=max(TARGET_COUNTS))
        ours.warm_up()
        t_ours = _timed(ours.step, stream, warmup=warmup, repeats=repeats)
        n_tracks = int((ours.tracks.status != 0).sum())
        peer = FilterpyTracker(cfg)
        peer_repeats = max(50, repeats // 10)
        t_peer = _timed(peer.step, stream, warmup=warmup, repeats=peer_repeats)
        ratio = t_peer["median_us"] / t_ours["median_us"]
        result["targets"][str(n)] = {"doa_daemon": t_ours, "filterpy": t_peer,
                                     "ratio_median": ratio, "tracks_at_end": n_tracks,
                                     "created": ours.counters.tracks_created}
        rows.append(f"| {n} | {n_tracks} | {t_ours['median_us']:.1f} | {t_ours['p99_us']:.1f} "
                    f"| {t_peer['median_us']:.0f} | {ratio:.0f}x |")
    table = ("Per-frame time of the tracker stage (predict, associate, update, initiate, "
             "delete), microseconds.\n\n"
             "| targets | tracks | SAFE-IMM median | p99 | filterpy IMM + NN median "
             "| filterpy / ours |\n|---|---|---|---|---|---|\n" + "\n".join(rows))
    write_result("bench_tracking", result, table)


if __name__ == "__main__":
    main(sys.argv[1:])
