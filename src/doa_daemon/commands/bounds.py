"""``doa-daemon bounds``: the letter's Table I; the work is
:mod:`doa_daemon.pipeline.avoidance.bounds`."""

from __future__ import annotations

import argparse
import json
import math
import sys

__all__ = ["add_parser", "run_bounds"]


# ------------------------------------------------------------------------------ CLI
def _positive_list(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of numbers") from None
    if not values:
        raise argparse.ArgumentTypeError("needs at least one number")
    for v in values:
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{v:g} must be a positive finite number")
    return values


def _number(minimum_exclusive: bool):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(v) or v < 0 or (minimum_exclusive and v == 0):
            raise argparse.ArgumentTypeError(
                f"{text} must be {'positive' if minimum_exclusive else 'non-negative'}")
        return v
    return parse


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``bounds`` on the CLI's subparsers; its handler is :func:`run_bounds`.

    Options left unset take their values from ``cfg.bounds`` (the paper's Table I
    values by default) of the configuration named by ``--config``.
    """
    p = subparsers.add_parser(
        "bounds", help="print the paper's Table I (v_max, d_crit) and minimum sensing range",
        description="Section III limits: v_max = max(0, sqrt(2aR) - a t_end), "
                    "t_evade = sqrt(2 R_sum / a), d_crit = v_rel (t_end + t_evade) at "
                    "v_rel = v_max, and the smallest R with d_crit <= R.")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="TOML configuration whose [bounds] gives the defaults")
    p.add_argument("--ranges", metavar="M", type=_positive_list, default=None,
                   help="sensing ranges R, e.g. '2 4 5 8' (default: bounds.ranges_m)")
    p.add_argument("--accelerations", metavar="MPS2", type=_positive_list, default=None,
                   help="lateral acceleration budgets a, e.g. '10,25,50,200' "
                        "(default: bounds.accelerations_mps2)")
    p.add_argument("--t-end", metavar="S", type=_number(False), default=None,
                   help="end-to-end latency t_end (default: bounds.t_end_s)")
    p.add_argument("--r-sum", metavar="M", type=_number(True), default=None,
                   help="aggregated radius R_sum (default: bounds.r_sum_m)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run_bounds)
    return p


def run_bounds(args: argparse.Namespace, cfg: object | None = None) -> int:
    """Handler of ``doa-daemon bounds``; ``cfg`` (a Config) overrides ``--config``."""
    if cfg is None:
        from doa_daemon.config import load_config

        cfg = load_config(getattr(args, "config", None))
    from doa_daemon.pipeline.avoidance.bounds import bounds_table, format_table

    b = cfg.bounds  # type: ignore[attr-defined]
    table = bounds_table(args.ranges or b.ranges_m,
                         args.accelerations or b.accelerations_mps2,
                         b.t_end_s if args.t_end is None else args.t_end,
                         b.r_sum_m if args.r_sum is None else args.r_sum)
    if args.json:
        sys.stdout.write(json.dumps(table.as_dict(), indent=2) + "\n")
    else:
        sys.stdout.write(format_table(table))
    return 0
