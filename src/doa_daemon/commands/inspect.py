"""``doa-daemon inspect FILE``: a capture's summary; the work is :mod:`doa_daemon.capture`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

from doa_daemon.config import RadarConfig

__all__ = ["add_parser", "run_inspect"]


def run_inspect(args: argparse.Namespace) -> int:
    """The ``inspect`` command: print the summary (``--json``: as JSON)."""
    from doa_daemon.capture import format_summary, summarise

    summary = summarise(args.file, args.dialect, config=args.config,
                        frames_table=args.frames, radar_profile=args.radar_profile)
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    else:
        sys.stdout.write(format_summary(summary))
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``inspect FILE [--json] [--frames] [--dialect D] [--config FILE]``."""
    p = subparsers.add_parser(
        "inspect", help="summarise a capture of the radar's data port (or a recording)",
        description="Parse a capture of the radar's data UART, or the data-port bytes of "
                    "a --record recording, and summarise it: dialect, frames, points per "
                    "frame, TLV types, frame period, the radar's stats and temperatures, "
                    "frame-number gaps, bytes skipped and frames dropped by reason.")
    p.add_argument("file", metavar="FILE", help="raw bytes read from the data port, or a "
                   "recording")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--frames", action="store_true",
                   help="add a table of every frame: number, points, period, TLV types")
    dialects = next(f.metadata["choices"] for f in dataclasses.fields(RadarConfig)
                    if f.name == "dialect")
    p.add_argument("--dialect", choices=dialects, default=None,
                   help="header dialect (default: radar.dialect of the configuration)")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="TOML configuration (default: the paper's values)")
    p.add_argument("--radar-profile", metavar="FILE.cfg", default=None,
                   help="the .cfg of the radar that made the capture: check its maximum "
                        "radial velocity and range against the avoidance too")
    p.set_defaults(func=run_inspect)
    return p
