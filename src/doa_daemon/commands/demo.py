"""``doa-daemon demo``: the command; the demo itself is :mod:`doa_daemon.sim.demo`.

Kept apart so that building the command line does not import numpy.
"""

from __future__ import annotations

import argparse
import json

from doa_daemon.argtypes import plot_file, positive_float, positive_int
from doa_daemon.commands import add_corridor_option
from doa_daemon.config import Config

__all__ = ["add_parser", "run_demo_command"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "demo", help="the service dodging simulated throws (no hardware needed)",
        description="The real service (python -m doa_daemon) against a simulated PX4 "
                    "and a simulated AWR2944, no hardware needed: balls are thrown at the "
                    "hovering vehicle and what happens is told line by line (the "
                    "daemon's own log in words, the closest approach from the "
                    "simulator's ground truth, a verdict and a top view).")
    p.add_argument("--throws", type=positive_int, default=3, metavar="N",
                   help="balls to throw (default: 3: 6.5 m/s from 4 m, 8 m/s from 5 m, "
                        "10 m/s from 6 m; more repeat them)")
    p.add_argument("--speed", type=positive_float, action="append", metavar="MPS",
                   dest="speeds",
                   help="a ball's speed in m/s (repeat for several throws; thrown from "
                        "--distance)")
    p.add_argument("--distance", type=positive_float, default=5.0, metavar="M",
                   help="with --speed: how far ahead the balls start (default 5)")
    p.add_argument("--miss", type=float, default=0.0, metavar="M",
                   help="how far from the vehicle's centre the balls are aimed, to its west "
                        "(default 0: at the centre; off centre, the side the avoider picks "
                        "at first sight is a coin flip, see the README)")
    p.add_argument("--spacing", type=positive_float, default=3.0, metavar="S",
                   help="seconds a throw is watched for after its release (default 3); "
                        "the next one waits until the vehicle is back at its hold point")
    add_corridor_option(p, "the top view draws its walls")
    p.add_argument("--seed", type=int, default=1, help="radar noise seed")
    p.add_argument("--plot", metavar="FILE.png", default=None, type=plot_file,
                   help="also draw the dodges with matplotlib (extra 'plots')")
    p.add_argument("--json", action="store_true", help="print the outcomes as JSON at the end")
    p.set_defaults(handler=run_demo_command)
    return p


def _check_reachable(spec) -> None:
    from doa_daemon.errors import InputError
    from doa_daemon.sim.throw import throw_at
    from doa_daemon.sim.vehicle import GRAVITY_MPS2

    try:
        throw_at((0.0, 0.0, 0.0), (spec.distance_m, 0.0, -spec.height_m), spec.speed_mps,
                 miss_m=spec.miss_m, gravity_mps2=GRAVITY_MPS2)
    except ValueError as exc:
        raise InputError(f"--speed {spec.speed_mps:g}", f"{exc} (throw faster, or from "
                         "nearer with --distance)") from None


def run_demo_command(args: argparse.Namespace, cfg: Config) -> int:
    from dataclasses import asdict

    from doa_daemon.compile import SERVICE_GROUPS, SIM_GROUPS, compile_kernels
    from doa_daemon.sim.campaign import corridor
    from doa_daemon.sim.demo import DEFAULT_THROWS, DemoThrow, run_demo

    if args.corridor is not None:
        cfg = corridor(cfg, args.corridor)

    if not 0.0 <= args.miss < 5.0:
        from doa_daemon.errors import InputError

        raise InputError("--miss", f"{args.miss} is not in [0, 5) m")
    if args.speeds:
        kinds = [DemoThrow(v, miss_m=args.miss, distance_m=args.distance) for v in args.speeds]
        n = len(kinds)
    else:
        kinds = [DemoThrow(t.speed_mps, miss_m=args.miss, distance_m=t.distance_m)
                 for t in DEFAULT_THROWS]
        n = args.throws
    throws = [kinds[i % len(kinds)] for i in range(n)]
    for t in kinds:
        _check_reachable(t)
    compile_kernels(cfg, groups=SERVICE_GROUPS + SIM_GROUPS)
    outcomes = run_demo(cfg, throws, spacing_s=args.spacing, seed=args.seed,
                        plot_path=args.plot)
    if args.json:
        print(json.dumps([asdict(o) for o in outcomes], indent=2))
    return 0
