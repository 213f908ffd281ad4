"""``doa-daemon identify RECORDING...``: the vehicle's response; the work is
:mod:`doa_daemon.identify`."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from doa_daemon.errors import InputError

__all__ = ["add_parser", "run_identify"]


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "identify", help="fit the vehicle's lateral response from recordings",
        description="Fit dead time, tilt lag and achievable lateral acceleration to the "
                    "evasive manoeuvres of one or more recordings (--record), and print "
                    "the avoidance.* keys to set.")
    p.add_argument("recordings", nargs="+", metavar="RECORDING")
    p.add_argument("--json", action="store_true", help="the fit as JSON")
    p.set_defaults(func=run_identify)
    return p


def run_identify(args: argparse.Namespace) -> int:
    from doa_daemon.identify import fit_response, format_result, manoeuvre_windows

    windows: list = []
    for path in args.recordings:
        if not Path(path).is_file():
            raise InputError(path, "no such file" if not Path(path).exists() else "not a file")
        windows += manoeuvre_windows(path)
    result = fit_response(windows)
    if args.json:
        json.dump(asdict(result), sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    print(format_result(result, args.recordings))
    return 0
