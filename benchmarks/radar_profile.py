"""The simulated radar against the letter's measured one: ``python -m benchmarks.radar_profile``.

Flies a simulated copy of the letter's stationary experiment (V-B, light: the three
balls thrown 50 times each from 5 m at the UAV held still;
:func:`doa_daemon.evaluation.campaign.letter_stationary_spec`) with the ``letter``
radar profile (:data:`doa_daemon.sim.radar.LETTER_RADAR`) and PX4's ego streams,
scores the recording with ``evaluate``'s own code, and holds each ball size against
the letter's Table II (error std per axis and bin, within 30 %) and Table III
(detection rate per bin, within 10 points). ``--calibrate`` prints, beside each
figure, the profile value that would move it onto the letter's (per-frame detection
probabilities from 1 - (1 - p)^N, stds scaled by the ratio): the profile in
``sim/radar.py`` was calibrated with it. The reference is the letter itself; the
figures are behaviour, not speed (a seeded campaign on a virtual clock).

    python -m benchmarks.radar_profile [--throws 50] [--seed 1] [--calibrate] [--clean]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks._harness import write_result
from doa_daemon.argtypes import positive_int
from doa_daemon.evaluation import letter
from doa_daemon.evaluation.campaign import letter_stationary_spec, simulate_campaign
from doa_daemon.evaluation.flight import replay_flight
from doa_daemon.evaluation.metrics import evaluate_flight
from doa_daemon.evaluation.truth import read_truth
from doa_daemon.sim.radar import CLEAN_RADAR, LETTER_RADAR


def run(throws_per_size: int, seed: int, clean: bool = False):
    """The campaign, evaluated: (Evaluation, comparisons, frames)."""
    spec = letter_stationary_spec(throws_per_size, seed, CLEAN_RADAR if clean else None)
    with tempfile.TemporaryDirectory() as tmp:
        rec, csv = Path(tmp) / "letter.rec", Path(tmp) / "letter.csv"
        result = simulate_campaign(rec, csv, spec)
        ev = evaluate_flight(replay_flight(result.recording), read_truth(result.truth))
    return ev, letter.compare(ev), result.frames


def _fmt3(v) -> str:
    return "(" + ", ".join("-" if not math.isfinite(x) else f"{x:.2f}" for x in v) + ")"


def report(comparisons, ev, calibrate: bool) -> str:
    lines = ["| ball | bin | n | std (across, boresight, up) m | letter | ratio | detection % "
             "| letter % |"
             + (" profile p -> | std -> |" if calibrate else ""),
             "|---|---|---|---|---|---|---|---|" + ("---|---|" if calibrate else "")]
    bins = [f"{a:g}-{b:g}" for a, b in zip(ev.bins_m[:-1], ev.bins_m[1:], strict=True)]
    size_index = {"<=0.1": 0, "<=0.2": 1, "<=0.3": 2}
    for c in comparisons:
        for k, name in enumerate(bins):
            row = (f"| {c.size} | {name} | {c.samples[k]} | {_fmt3(c.std_m[k])} | "
                   f"{_fmt3(letter.TABLE2_LIGHT_STD_RADAR_M[k])} | {_fmt3(c.std_ratio[k])} | "
                   f"{c.detection[k]:.0f} | {letter.TABLE3_LIGHT_DETECTION[c.size][k]:.0f} |")
            if calibrate:
                p_old = LETTER_RADAR.detection_probability[size_index[c.size]][k]
                r_now = min(c.detection[k], 99.0) / 100.0
                r_want = letter.TABLE3_LIGHT_DETECTION[c.size][k] / 100.0
                n_eff = math.log(1.0 - r_now) / math.log(1.0 - p_old) if r_now > 0 else math.nan
                p_new = 1.0 - (1.0 - r_want) ** (1.0 / n_eff) if n_eff > 0 else math.nan
                sig = np.asarray(LETTER_RADAR.cluster_error_std_m[k]) / np.asarray(c.std_ratio[k])
                row += f" {p_old:.3f} -> {p_new:.3f} | {_fmt3(sig)} |"
            lines.append(row)
    verdict = all(c.passed for c in comparisons)
    lines.append("")
    lines.append(f"every ball size within 30 % (std) and 10 points (detection) of the "
                 f"letter: {'yes' if verdict else 'NO'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.radar_profile")
    ap.add_argument("--throws", type=positive_int, default=50, help="throws per ball size")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--calibrate", action="store_true")
    ap.add_argument("--clean", action="store_true", help="the clean profile instead")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    ev, comparisons, frames = run(args.throws, args.seed, args.clean)
    table = (f"{3 * args.throws} throws ({args.throws} a ball size, seed {args.seed}), the "
             f"{'clean' if args.clean else 'letter'} radar profile, PX4's ego streams, "
             f"{frames} frames, {time.monotonic() - t0:.0f} s.\n\n"
             + report(comparisons, ev, args.calibrate))
    if args.calibrate or args.clean:
        print(table)          # a calibration step, or the clean profile: not the result
    else:
        write_result("radar_profile", {
            "throws_per_size": args.throws, "seed": args.seed,
            "sizes": [c.__dict__ | {"passed": c.passed} for c in comparisons]}, table)
    return 0 if all(c.passed for c in comparisons) else 1


if __name__ == "__main__":
    raise SystemExit(main())
