"""Markdown tables shaped like the letter's Tables II, III, IV and VI."""

from __future__ import annotations

import math

from doa_daemon.evaluation.metrics import Evaluation

__all__ = ["markdown"]


def _f(v: float, digits: int = 2) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def _triple(values: list[float], digits: int = 2) -> str:
    return "(" + ",".join(_f(v, digits) for v in values) + ")"


def _table2(ev: Evaluation) -> list[str]:
    truth = ev.truth_source is not None and ev.samples
    kept = ev.table2[-1]["n"] if ev.table2 else 0
    out = ["### Table II: position error against the truth, per distance bin",
           "",
           "Errors of the detection stage's candidates in the radar frame's axes (x across,"
           " y boresight, z up) [m]; Mean is the signed bias; samples with |modified "
           f"z-score| > {ev.options.outlier_z:g} removed per ball size "
           f"({ev.outliers_removed} of {ev.outliers_removed + kept}).",
           "",
           "| Dist. (m) | n | Mean (m) (x,y,z) | MAD (m) (x,y,z) | Std (m) (x,y,z) |",
           "|---|---|---|---|---|"]
    if not truth:
        return out[:1] + ["", "No truth: position errors need one (--truth MOCAP.csv).", ""]
    for row in ev.table2:
        name = "**all**" if row["bin"] == "all" else row["bin"]
        out.append(f"| {name} | {row['n']} | {_triple(row['mean'])} | {_triple(row['mad'])} "
                   f"| {_triple(row['std'])} |")
    return [*out, ""]


def _table3(ev: Evaluation) -> list[str]:
    sizes = ev.sizes
    head = " | ".join(f"{s} (N={ev.throws.get(s, 0)})" for s in sizes)
    out = ["### Table III: detection rate per distance bin and avoidance rate [%]", "",
           ("Per throw of each ball size (diameter, m): detected in a bin when at least one "
            "matched detection fell in it." if ev.truth_source else
            "No truth: per confirmed obstacle track, bins by the radar-detected distance."),
           "", f"| Dist. (m) | {head} |", "|---|" + "---|" * len(sizes)]
    bins = ev.bins_m
    for k in range(len(bins) - 1):
        cells = " | ".join(_f(ev.detection_rate[s][k], 1) for s in sizes)
        out.append(f"| {bins[k]:g}-{bins[k + 1]:g} | {cells} |")
    cells = " | ".join(_f(ev.avoidance_rate.get(s, math.nan), 1) for s in sizes)
    out.append(f"| **avoidance** | {cells} |")
    return [*out, ""]


METRICS = (("d_t_m", "d_t (m)"), ("t_r_s", "t_r (s)"), ("t_cm_s", "t_cm (s)"),
           ("t_ca_s", "t_ca (s)"), ("d_s_m", "d_s (m)"))


def _table4(ev: Evaluation) -> list[str]:
    sizes = ev.sizes
    out = ["### Table IV: avoidance performance per ball size (triggered throws)", "",
           "| Metric | " + " | ".join(f"{s} Mean | {s} Std" for s in sizes) + " |",
           "|---|" + "---|---|" * len(sizes)]
    for key, name in METRICS:
        cells = []
        for s in sizes:
            m = ev.table4.get(s, {}).get(key, {"mean": math.nan, "std": math.nan})
            cells += [_f(m["mean"]), _f(m["std"])]
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return [*out, ""]


def _table6(ev: Evaluation) -> list[str]:
    keys = (("t_r_s", "t_r (s)"), ("t_cm_s", "t_cm (s)"), ("d_t_m", "d_t (m)"),
            ("d_s_m", "d_s (m)"))
    out = ["### Table VI: the flight's avoidance, all triggered throws", "",
           "| | " + " | ".join(n for _, n in keys) + " |", "|---|" + "---|" * len(keys)]
    for stat in ("mean", "std"):
        out.append(f"| {stat} | " + " | ".join(
            _f(ev.table6.get(k, {}).get(stat, math.nan), 3 if k.endswith("_s") else 2)
            for k, _ in keys) + " |")
    n = ev.table6.get("d_t_m", {}).get("n", 0)
    return [*out, "", f"{n} triggered throw(s).", ""]


def markdown(ev: Evaluation, title: str | None = None) -> str:
    """The evaluation as Markdown: the letter's Tables II, III, IV and VI."""
    lines = [f"## {title or 'Evaluation of ' + ev.source}", ""]
    lines.append(f"Recording: `{ev.source}`; truth: "
                 + (f"`{ev.truth_source}`" if ev.truth_source else "none") + ".")
    o = ev.options
    lines.append(f"Time join: nearest truth sample within {o.join_window_s * 1e3:g} ms; "
                 f"rigid offset (radar frame) {tuple(o.offset_radar_m)} m; reference point "
                 f"of the ball: {o.reference}"
                 + (f", truth rows are a marker cap of {o.marker_cap_radius_m:g} m radius on "
                    "top" if o.marker_cap_radius_m is not None else "") + ".")
    if ev.unmatched_frames:
        lines.append(f"{ev.unmatched_frames} frame(s) had candidates but none within "
                     f"{o.match_gate_m:g} m of the ball.")
    lines += [f"Note: {n}" for n in ev.notes]
    lines.append("")
    for part in (_table2, _table3, _table4, _table6):
        lines += part(ev)
    if ev.per_throw:
        lines += ["### Per throw", "",
                  "| throw | size | triggered | d_t (m) | t_r (s) | t_cm (s) | t_ca (s) | "
                  "d_s (m) |", "|---|---|---|---|---|---|---|---|"]
        for r in ev.per_throw:
            lines.append(f"| {r['throw']} | {r['size']} | {'yes' if r['triggered'] else 'no'}"
                         f" | {_f(r['d_t_m'])} | {_f(r['t_r_s'], 3)} | {_f(r['t_cm_s'], 3)} | "
                         f"{_f(r['t_ca_s'], 3)} | {_f(r['d_s_m'])} |")
        lines.append("")
    return "\n".join(lines)
