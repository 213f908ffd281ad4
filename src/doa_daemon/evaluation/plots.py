"""PNG plots of an evaluation (matplotlib, the optional extra ``plots``).

- ``throw_<id>.png``: the ball's and the vehicle's trajectories of one throw, top view
  (north-east) and side view (north-down), the detections and the trigger marked;
- ``distances.png``: the d_t and d_s distributions over the throws;
- ``latency.png``: the t_cm and t_r histograms.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from doa_daemon.evaluation.flight import Flight
from doa_daemon.evaluation.metrics import Evaluation
from doa_daemon.evaluation.truth import Truth

__all__ = ["write_plots"]


def _pyplot():
    from doa_daemon.extras import require

    require("plots", "plots")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_plots(out_dir: str | Path, ev: Evaluation, flight: Flight,
                truth: Truth | None) -> list[Path]:
    """Write the PNGs into ``out_dir``; returns their paths."""
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if truth is not None and len(truth.ball_t_s):
        samples = ev.samples
        for k in truth.throws:
            sel = truth.ball_throw == k
            bt, bp = truth.ball_t_s[sel], truth.ball_pos_ned_m[sel]
            vsel = (truth.vehicle_t_s >= bt.min() - 0.2) & (truth.vehicle_t_s <= bt.max() + 0.5)
            vp = truth.vehicle_pos_ned_m[vsel]
            fig, (top, side) = plt.subplots(1, 2, figsize=(10, 4))
            for ax, (i, j), (xl, yl) in ((top, (1, 0), ("east (m)", "north (m)")),
                                         (side, (0, 2), ("north (m)", "down (m)"))):
                ax.plot(bp[:, i], bp[:, j], "-", color="tab:red", label="ball (truth)")
                ax.plot(vp[:, i], vp[:, j], "-", color="tab:blue", label="vehicle (truth)")
                mine = np.asarray(samples.get("throw", [])) == k
                if mine.any():
                    steps = np.asarray(samples["step"])[mine]
                    det = flight.cand_meas[np.isin(flight.cand_step, steps), :3]
                    ax.plot(det[:, i], det[:, j], ".", color="tab:orange", ms=3,
                            label="detections")
                row = next((r for r in ev.per_throw if r["throw"] == k), None)
                if row and row["triggered"]:
                    t_trig = flight.t_s[flight.triggered & (flight.t_s >= bt.min() - 0.05)
                                        & (flight.t_s <= bt.max() + 0.05)]
                    if len(t_trig):
                        p = np.array([np.interp(t_trig[0], bt, bp[:, c]) for c in range(3)])
                        ax.plot(p[i], p[j], "x", color="k", ms=9, label="trigger")
                ax.set_xlabel(xl)
                ax.set_ylabel(yl)
                ax.set_aspect("equal", adjustable="datalim")
                ax.grid(True, alpha=0.3)
            side.invert_yaxis()
            top.legend(fontsize=7)
            fig.suptitle(f"throw {k}")
            fig.tight_layout()
            path = out / f"throw_{k}.png"
            fig.savefig(path, dpi=100)
            plt.close(fig)
            written.append(path)
    rows = [r for r in ev.per_throw if r["triggered"]]
    for name, keys, unit in (("distances", ("d_t_m", "d_s_m"), "m"),
                             ("latency", ("t_cm_s", "t_r_s"), "s")):
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
        for ax, key in zip(axes, keys, strict=True):
            values = [r[key] for r in rows if math.isfinite(r[key])]
            if values:
                ax.hist(values, bins=min(20, max(5, len(values))), color="tab:gray")
            else:
                ax.text(0.5, 0.5, "not measured", ha="center", transform=ax.transAxes)
            ax.set_xlabel(f"{key.rsplit('_', 1)[0]} ({unit})")
            ax.set_ylabel("throws")
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written
