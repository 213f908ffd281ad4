"""``doa-daemon sim``: closed-loop throw campaigns; the work is :mod:`doa_daemon.sim.campaign`
(and :mod:`doa_daemon.sim.acceptance` for ``--acceptance``)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from doa_daemon.argtypes import (
    LazyChoices,
    factor_at_least_one,
    non_negative_float,
    positive_int,
)
from doa_daemon.commands import add_corridor_option
from doa_daemon.config import Config

__all__ = ["add_parser", "run_acceptance_command", "run_sim"]


def _choices(mapping: str, *, sort: bool = False) -> LazyChoices:
    return LazyChoices("doa_daemon.sim.campaign", mapping, sort=sort)


def add_parser(sub) -> argparse.ArgumentParser:
    """``doa-daemon sim``: the closed-loop campaigns (:mod:`doa_daemon.sim.campaign`)."""
    p = sub.add_parser(
        "sim", help="closed-loop throw campaigns: radar model -> the real chain -> vehicle",
        description="Fly seeded throws end to end through the real chain against a vehicle "
                    "model and report collisions, triggers and the share of saveable throws "
                    "avoided (saveable: a perfect full lateral step at first detection "
                    "avoids it).")
    p.add_argument("--vehicle", action="append", choices=_choices("VEHICLE_MODELS", sort=True),
                   metavar="NAME", help="vehicle model: %(choices)s (repeatable; default: px4 "
                                        "and ideal)")
    p.add_argument("--scenario", action="append", choices=_choices("SCENARIOS"), metavar="NAME",
                   help="scenario class (repeatable; default: all of %(choices)s)")
    p.add_argument("--throws", type=positive_int, default=100, metavar="N",
                   help="throws per scenario (default 100)")
    p.add_argument("--seed", type=int, default=2026, help="campaign seed (default 2026)")
    p.add_argument("--ball", choices=_choices("BALLS"), default="tennis",
                   metavar="NAME", help="ball size: %(choices)s (default tennis, 0.1 m)")
    p.add_argument("--slower", type=factor_at_least_one, default=1.0, metavar="F",
                   help="fly a vehicle F times slower than the model (lags x F, limits / F)")
    p.add_argument("--radar", choices=_choices("RADAR_PROFILES"), default="letter",
                   metavar="NAME", help="radar profile, %(choices)s: the letter's measured "
                                        "radar (default), or the clean one that sees a "
                                        "ball in range in every frame")
    p.add_argument("--ego", choices=_choices("EGO_PATHS"), default="px4",
                   metavar="NAME", help="%(choices)s: the ego state as PX4 delivers it "
                                        "(default: sampled, stamped, noisy, late), or the "
                                        "truth at once (perfect)")
    p.add_argument("--ego-lag", type=non_negative_float, default=0.0, metavar="S",
                   help="the ego state lags the truth by S seconds for the whole throw (a "
                        "lagging estimator or relay: the static world seems to move)")
    add_corridor_option(p, "the table says how far the vehicle left it")
    p.add_argument("--tail", type=non_negative_float, default=None, metavar="S",
                   help="fly S seconds past the last ball's closest approach (default 0.6; "
                        "4 or more to see the vehicle come to rest and return)")
    p.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="worker processes (default: all cores)")
    p.add_argument("--json", action="store_true", help="rows (and every throw) as JSON")
    p.add_argument("--acceptance", action="store_true",
                   help="fly the rows of the avoidance's acceptance (px4, ideal, px4 30 %% "
                        "slower) and judge each criterion; exit 1 when one fails")
    p.add_argument("--no-evasion", action="store_true",
                   help="fly the same throws without evasion (the chain runs, PX4 gets "
                        "only the nominal setpoints): what the vehicle would suffer")
    p.add_argument("--record", metavar="DIR", default=None,
                   help="write every throw as a recording (doa-daemon --replay, evaluate, "
                        "identify read it) with its ground truth (<name>.rec.truth.csv)")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="TOML configuration (default: the paper's values)")
    p.set_defaults(func=run_sim)
    return p


def run_sim(args: argparse.Namespace) -> int:
    from doa_daemon.config import load_config
    from doa_daemon.sim.campaign import (
        BALLS,
        SCENARIOS,
        corridor,
        format_rows,
        run_campaign,
        sim_settings,
        stderr_progress,
    )

    cfg = load_config(args.config)
    if args.corridor is not None:
        cfg = corridor(cfg, args.corridor)
    if args.acceptance:
        return run_acceptance_command(args, cfg)
    vehicles = args.vehicle or ["px4", "ideal"]
    scenarios = [SCENARIOS[n] for n in (args.scenario or list(SCENARIOS))]
    progress = stderr_progress if sys.stderr.isatty() and not args.json else None
    settings = sim_settings(args.radar, args.ego, args.ego_lag, args.tail)
    all_rows, all_outcomes = [], []
    for vehicle in vehicles:
        rows, outcomes = run_campaign(cfg, scenarios, vehicle, args.throws, args.seed,
                                      slower_factor=args.slower, ball=BALLS[args.ball],
                                      settings=settings, jobs=args.jobs,
                                      record_dir=args.record, evade=not args.no_evasion,
                                      progress=progress)
        all_rows += rows
        all_outcomes += [(vehicle, o) for o in outcomes]
    if args.json:
        json.dump({"seed": args.seed, "throws": args.throws, "ball": args.ball,
                   "slower": args.slower, "radar": args.radar, "ego": args.ego,
                   "ego_lag_s": args.ego_lag,
                   "rows": [r.as_dict() for r in all_rows],
                   "throws_detail": [dict(vehicle=v, **dataclasses.asdict(o))
                                     for v, o in all_outcomes]},
                  sys.stdout, indent=1, default=float)
        sys.stdout.write("\n")
    else:
        slower = (f", vehicle {args.slower:g}x slower than its model"
                  if args.slower != 1.0 else "")
        lag = f", lagging {args.ego_lag:g} s" if args.ego_lag > 0 else ""
        print(f"doa-daemon sim: {args.throws} throws per row, seed {args.seed}, "
              f"{args.ball} ball{slower}; radar profile {args.radar}, ego state "
              f"{'as PX4 delivers it' if args.ego == 'px4' else 'the truth at once'}{lag}")
        print(format_rows(all_rows))
    return 0


def run_acceptance_command(args: argparse.Namespace, cfg: Config) -> int:
    from doa_daemon.sim.acceptance import format_report, run_acceptance, verdicts_as_dicts
    from doa_daemon.sim.campaign import stderr_progress

    progress = stderr_progress if sys.stderr.isatty() and not args.json else None
    outcomes: list = []
    verdicts, rows = run_acceptance(cfg, args.throws, args.seed, jobs=args.jobs,
                                    progress=progress, outcomes=outcomes)
    if args.json:
        json.dump({"seed": args.seed, "throws": args.throws,
                   "verdicts": verdicts_as_dicts(verdicts),
                   "rows": [r.as_dict() for r in rows]}, sys.stdout, indent=1, default=float)
        sys.stdout.write("\n")
    else:
        print(f"doa-daemon sim --acceptance: {args.throws} throws a row, seed {args.seed}, "
              "tennis ball, the shipped configuration")
        print(format_report(verdicts, rows, outcomes, args.throws))
    return 0 if all(v.passed for v in verdicts) else 1
