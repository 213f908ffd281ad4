"""The avoidance's acceptance in closed loop, with the machine and the command: ``make acceptance``.

``doa-daemon sim --acceptance`` (:mod:`doa_daemon.sim.acceptance`) as a result file:
every row (the real chain against the ``px4`` and ``ideal`` vehicle models and the
``px4`` model 30 % slower), every criterion's verdict, and the pass-bys' triggers by
the ball's speed. No peer: the reference is the perfect-controller oracle of each
throw (``saveable``), flown in the same run. The figures are behaviour, not speed:
they do not depend on the machine (seeded throws, a virtual clock), only the wall
time does.

    python -m benchmarks.sim_acceptance [--throws 100] [--seed 2026] [--jobs N]
"""

from __future__ import annotations

import argparse
import time

from benchmarks._harness import write_result
from doa_daemon.argtypes import positive_int
from doa_daemon.config import Config
from doa_daemon.sim.acceptance import format_report, run_acceptance, verdicts_as_dicts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.sim_acceptance")
    ap.add_argument("--throws", type=positive_int, default=100)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--jobs", type=positive_int, default=None)
    args = ap.parse_args(argv)
    outcomes: list = []
    t0 = time.monotonic()
    verdicts, rows = run_acceptance(Config(), args.throws, args.seed, jobs=args.jobs,
                                    outcomes=outcomes)
    wall_s = time.monotonic() - t0
    table = (f"{args.throws} seeded throws a row (seed {args.seed}), tennis ball (0.1 m) "
             f"from 4-6 m, the shipped configuration; {len(outcomes)} throws in "
             f"{wall_s:.0f} s.\n\n" + format_report(verdicts, rows, outcomes, args.throws))
    write_result("sim_acceptance", {
        "throws": args.throws, "seed": args.seed, "wall_s": wall_s,
        "verdicts": verdicts_as_dicts(verdicts),
        "rows": [r.as_dict() for r in rows]}, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
