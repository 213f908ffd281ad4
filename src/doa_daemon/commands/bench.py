"""``doa-daemon bench``: t_det and t_avoid per stage; the work is :mod:`doa_daemon.bench`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from doa_daemon.argtypes import positive_float, positive_int
from doa_daemon.config import Config

__all__ = ["add_parser", "run_bench_command"]

_DESCRIPTION = """Runs the chain exactly as the service does (parser -> detection -> tracker ->
trigger -> ACBF -> projection) on simulated throws at a hovering vehicle
(:class:`~doa_daemon.sim.scene.ThrowScene`, different seeds), or on a capture
given with ``--capture``, and reports every stage of the letter's Table IV with
t_det = clustering + candidates + boxes + tracker and t_avoid = trigger + ACBF +
projection. The letter's own figures (7.63 ms on an i7 laptop, 13.65 ms on a
Pi 4B) are printed beside ours for scale; they are published numbers, not a run
on this machine (``benchmarks/bench_chain.py`` runs the library peers in the
same process for a same-run ratio).
"""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "bench", help="t_det and t_avoid per stage on simulated throws (or a capture)",
        description=_DESCRIPTION)
    p.add_argument("--throws", type=positive_int, default=5,
                   help="simulated throws (2 s each)")
    p.add_argument("--capture", metavar="FILE", help="use a raw TLV capture instead")
    p.add_argument("--frame-period", type=positive_float, default=None, metavar="S",
                   help="the capture's frame period (default: from its timeCpuCycles, "
                        "else radar.frame_period_s)")
    p.add_argument("--repeats", type=positive_int, default=3, help="passes over the frames")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="TOML configuration (default: the paper's values)")
    p.set_defaults(handler=run_bench_command)
    return p


def run_bench_command(args: argparse.Namespace, cfg: Config) -> int:
    """``bench``; a capture that yields no frame, or frames without points, is an
    InputError naming it (a latency of empty frames would measure nothing)."""
    from doa_daemon.bench import (
        chain_frames,
        check_capture_result,
        format_report,
        run_chain_bench,
    )

    period = args.frame_period if args.frame_period else cfg.radar.frame_period_s
    how = "--frame-period" if args.frame_period else "radar.frame_period_s"
    if args.capture is not None:
        from doa_daemon.replay import capture_period

        if not Path(args.capture).is_file():
            chain_frames(1, args.capture)  # raises the InputError naming the file
        period, how = capture_period(cfg, args.capture, args.frame_period)
    frames = chain_frames(args.throws, args.capture, period)
    result = run_chain_bench(cfg, frames, repeats=args.repeats)
    if args.capture is not None:
        result["frame_period_s"], result["frame_period_source"] = period, how
        check_capture_result(args.capture, result)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_report(result))
    return 0
