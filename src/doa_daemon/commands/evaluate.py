"""``doa-daemon evaluate`` and ``doa-daemon export``: their command-line parts."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from doa_daemon.argtypes import mcap_file, output_file, plot_dir
from doa_daemon.errors import InputError

__all__ = ["add_parser", "run_evaluate", "run_export"]


def _triple(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not three numbers dx,dy,dz") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} is not three finite numbers dx,dy,dz")
    return values  # type: ignore[return-value]


def _bins(text: str) -> tuple[float, ...]:
    try:
        edges = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of bin edges") from None
    if len(edges) < 2 or list(edges) != sorted(edges):
        raise argparse.ArgumentTypeError(f"{text!r}: at least two increasing edges")
    return edges


def _clean(value: Any) -> Any:
    """NaN and infinity as null, for strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def run_evaluate(args: argparse.Namespace) -> int:
    from doa_daemon.evaluation.flight import replay_flight
    from doa_daemon.evaluation.metrics import LETTER_OFFSET_RADAR_M, EvalOptions, evaluate_flight
    from doa_daemon.evaluation.report import markdown
    from doa_daemon.evaluation.truth import read_truth

    truth = read_truth(args.truth) if args.truth else None
    offset = LETTER_OFFSET_RADAR_M if args.letter_offset else args.offset
    options = EvalOptions(join_window_s=args.join_window, bins_m=args.bins,
                          offset_radar_m=offset, marker_cap_radius_m=args.marker_cap_radius,
                          reference=args.reference, match_gate_m=args.match_gate,
                          motion_threshold_mps=args.motion_threshold,
                          truth_time_offset_s=args.truth_time_offset)
    flight = replay_flight(args.recording)
    ev = evaluate_flight(flight, truth, options)
    if args.json:
        sys.stdout.write(json.dumps(_clean(ev.as_dict()), indent=2) + "\n")
    else:
        text = markdown(ev)
        if args.out:
            try:
                Path(args.out).write_text(text)
            except OSError as exc:
                raise InputError(args.out, f"cannot write: {exc.strerror or exc}") from None
        sys.stdout.write(text)
    if args.plots:
        from doa_daemon.evaluation.plots import write_plots

        for path in write_plots(args.plots, ev, flight, truth):
            print(f"plot: {path}", file=sys.stderr)
    return 0


def run_export(args: argparse.Namespace) -> int:
    from doa_daemon.evaluation.export import export_mcap

    out = Path(args.mcap)
    if out.exists() and not args.force:
        raise InputError(str(out), "exists (use --force to overwrite)")
    summary = export_mcap(args.recording, out)
    print(f"{out}: " + ", ".join(f"{topic} {n}" for topic, n in summary.items()))
    return 0


def add_parser(subparsers: Any) -> list[argparse.ArgumentParser]:
    """Register ``evaluate`` and ``export``."""
    p = subparsers.add_parser(
        "evaluate", help="score a recording the way the letter scores its flights",
        description="Replay a --record recording through the pipeline and compute the "
                    "letter's metrics (section V): position error per distance bin "
                    "(Table II), detection and avoidance rates (Table III), d_t, t_r, "
                    "t_cm, t_ca and d_s per throw and ball size (Tables IV, VI), as "
                    "Markdown tables. Without --truth, what needs no truth (d_t, t_cm, "
                    "t_r from the vehicle's own velocity, rates per obstacle track).")
    p.add_argument("recording", metavar="RECORDING", help="a --record recording")
    p.add_argument("--truth", metavar="MOCAP.csv", default=None,
                   help="ground truth (format: doa_daemon.evaluation.truth)")
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    p.add_argument("--out", metavar="FILE.md", default=None, type=output_file,
                   help="also write the Markdown")
    p.add_argument("--plots", metavar="DIR", default=None, type=plot_dir,
                   help="write PNG plots there (needs the 'plots' extra: matplotlib)")
    p.add_argument("--join-window", type=float, default=0.020, metavar="S",
                   help="largest |t_detection - t_truth| of a pair (letter: 20 ms)")
    p.add_argument("--offset", type=_triple, default=(0.0, 0.0, 0.0), metavar="DX,DY,DZ",
                   help="rigid offset radar -> MOCAP in the radar frame [m], compensated")
    p.add_argument("--letter-offset", action="store_true",
                   help="the letter's offset, 17.67, 239.25, 4.83 mm")
    p.add_argument("--marker-cap-radius", type=float, default=None, metavar="M",
                   help="the truth's ball rows are a marker cap of this radius on top of "
                        "the ball (letter), not its centre")
    p.add_argument("--reference", choices=("centre", "bottom", "near"), default="centre",
                   help="ball point the detections are compared with (letter: bottom)")
    p.add_argument("--bins", type=_bins, default=(0.0, 1.0, 2.0, 3.0, 5.0), metavar="EDGES",
                   help="distance bin edges [m] (letter: 0,1,2,3,5)")
    p.add_argument("--match-gate", type=float, default=1.0, metavar="M",
                   help="a frame's nearest candidate farther than this is no detection")
    p.add_argument("--motion-threshold", type=float, default=0.05, metavar="M/S",
                   help="velocity change that counts as the first avoidance motion (t_r)")
    p.add_argument("--truth-time-offset", type=float, default=0.0, metavar="S",
                   help="added to the truth's t_s to put it on the recording's clock")
    p.set_defaults(func=run_evaluate)
    q = subparsers.add_parser(
        "export", help="write a recording as MCAP for Foxglove",
        description="Replay a --record recording and write its points (static and "
                    "dynamic), candidate boxes, tracks with covariance, vehicle pose, "
                    "commands and trigger events in Foxglove's schemas to an MCAP file "
                    "(needs the 'foxglove' extra: foxglove-sdk).")
    q.add_argument("recording", metavar="RECORDING", help="a --record recording")
    q.add_argument("--mcap", metavar="OUT.mcap", required=True, type=mcap_file,
                   help="the file to write")
    q.add_argument("--force", action="store_true", help="overwrite OUT.mcap")
    q.set_defaults(func=run_export)
    return [p, q]
