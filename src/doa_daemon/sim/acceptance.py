"""The avoidance's acceptance in closed loop: issue 9's criteria on ``doa-daemon sim``.

``doa-daemon sim --acceptance`` flies every row the criteria need, with the shipped
configuration, against the ``px4`` and ``ideal`` vehicle models and against the
``px4`` model made 30 % slower than configured (:func:`~.campaign.slower`), and
judges:

* ``px4``: collisions <= 5 % head-on at 3 and 5 m/s; >= 90 % of the saveable throws
  avoided at 6.5 m/s, from 45 deg to the side, in forward flight at 1 m/s and for two
  balls together;
* ``ideal``: <= 1 % collisions head-on up to 6.5 m/s, <= 5 % at 8.4 m/s and for two
  balls;
* the ``px4`` vehicle 30 % slower: the share of saveable throws avoided over those
  rows drops by at most 10 points;
* pass-bys (``px4``): <= 5 % triggers at 3 m, <= 30 % at 2 m.

Rates are of ``throws`` seeded throws a row (100 for the issue's figures).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

from doa_daemon.config import Config
from doa_daemon.sim.campaign import (
    SCENARIOS,
    CampaignRow,
    ThrowOutcome,
    format_rows,
    run_campaign,
)

__all__ = ["CRITERIA", "Criterion", "Verdict", "format_report", "format_speed_bands",
           "format_verdicts", "run_acceptance"]

SLOWER = 1.3


@dataclass(frozen=True)
class Criterion:
    vehicle: str            # "px4", "ideal", or "px4 x1.3" (30 % slower)
    scenario: str           # a row, or "saveable rows" (the drop criterion)
    metric: str             # a CampaignRow rate, or "saveable_avoided_drop"
    op: str                 # "<=" or ">="
    limit: float


_PX4_SAVEABLE_ROWS = ("head-on-6.5", "side-45", "forward-1", "two-balls")

CRITERIA: tuple[Criterion, ...] = (
    Criterion("px4", "head-on-3", "collision_rate", "<=", 0.05),
    Criterion("px4", "head-on-5", "collision_rate", "<=", 0.05),
    *(Criterion("px4", row, "saveable_avoided_rate", ">=", 0.90)
      for row in _PX4_SAVEABLE_ROWS),
    *(Criterion("ideal", row, "collision_rate", "<=", 0.01)
      for row in ("head-on-3", "head-on-5", "head-on-6.5")),
    Criterion("ideal", "head-on-8.4", "collision_rate", "<=", 0.05),
    Criterion("ideal", "two-balls", "collision_rate", "<=", 0.05),
    Criterion(f"px4 x{SLOWER:g}", "saveable rows", "saveable_avoided_drop", "<=", 0.10),
    Criterion("px4", "pass-by-3", "trigger_rate", "<=", 0.05),
    Criterion("px4", "pass-by-2", "trigger_rate", "<=", 0.30),
)


@dataclass
class Verdict:
    criterion: Criterion
    value: float
    passed: bool
    detail: str = ""


def _rows_needed() -> dict[str, list[str]]:
    need: dict[str, list[str]] = {"px4": [], "ideal": [], f"px4 x{SLOWER:g}": []}
    for c in CRITERIA:
        rows = (list(_PX4_SAVEABLE_ROWS) + ["head-on-3", "head-on-5"]
                if c.scenario == "saveable rows" else [c.scenario])
        for vehicle in ((c.vehicle, "px4") if c.metric == "saveable_avoided_drop"
                        else (c.vehicle,)):
            for row in rows:
                if row not in need[vehicle]:
                    need[vehicle].append(row)
    return need


def run_acceptance(cfg: Config, throws: int, seed: int, *, jobs: int | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   outcomes: list[tuple[str, ThrowOutcome]] | None = None
                   ) -> tuple[list[Verdict], list[CampaignRow]]:
    """Fly the rows and judge every criterion (module docstring); every throw's outcome
    is appended to ``outcomes`` (with its vehicle) when given."""
    rows: dict[tuple[str, str], CampaignRow] = {}
    for vehicle, names in _rows_needed().items():
        base, _, factor = vehicle.partition(" x")
        got, flown = run_campaign(cfg, [SCENARIOS[n] for n in names], base, throws, seed,
                                  slower_factor=float(factor) if factor else 1.0,
                                  jobs=jobs, progress=progress)
        if outcomes is not None:
            outcomes.extend((vehicle, o) for o in flown)
        for r in got:
            r.vehicle = vehicle
            rows[(vehicle, r.scenario)] = r
    verdicts = []
    for c in CRITERIA:
        if c.metric == "saveable_avoided_drop":
            names = list(_PX4_SAVEABLE_ROWS) + ["head-on-3", "head-on-5"]

            def share(vehicle: str) -> float:
                saveable = sum(rows[(vehicle, n)].saveable for n in names)
                avoided = sum(rows[(vehicle, n)].saveable_avoided for n in names)
                return avoided / saveable if saveable else math.nan

            base, slow = share("px4"), share(c.vehicle)
            value = base - slow
            detail = f"{100 * base:.1f} % -> {100 * slow:.1f} % over {', '.join(names)}"
        else:
            value = getattr(rows[(c.vehicle, c.scenario)], c.metric)
            detail = ""
        passed = (value <= c.limit) if c.op == "<=" else (value >= c.limit)
        verdicts.append(Verdict(c, float(value), bool(passed and math.isfinite(value)),
                                detail))
    return verdicts, list(rows.values())


def format_verdicts(verdicts: list[Verdict], throws: int) -> str:
    lines = [f"| vehicle | row | criterion | measured ({throws} throws a row) | verdict |",
             "|---|---|---|---|---|"]
    names = {"collision_rate": "collisions", "saveable_avoided_rate": "saveable avoided",
             "trigger_rate": "triggers",
             "saveable_avoided_drop": "drop of the saveable avoided"}
    for v in verdicts:
        c = v.criterion
        limit = f"{names[c.metric]} {c.op} {100 * c.limit:g} %"
        value = f"{100 * v.value:.1f} %" + (f" ({v.detail})" if v.detail else "")
        lines.append(f"| {c.vehicle} | {c.scenario} | {limit} | {value} | "
                     f"{'pass' if v.passed else 'FAIL'} |")
    return "\n".join(lines)


def verdicts_as_dicts(verdicts: list[Verdict]) -> list[dict]:
    return [dict(asdict(v.criterion), value=v.value, passed=v.passed, detail=v.detail)
            for v in verdicts]


#: the speed bands of the pass-by report [m/s]
SPEED_BANDS_MPS = ((3.0, 5.0), (5.0, 6.5), (6.5, 8.4))


def format_speed_bands(outcomes: list[tuple[str, ThrowOutcome]]) -> str:
    """Triggers on the pass-bys by the ball's speed: a ball first seen at 4-6 m arrives
    within the time a PX4-like vehicle needs to escape (about 0.9 s with the margin)
    once it is faster than about 5 m/s; such a throw must be evaded before its miss
    can be known, the slower ones can be watched."""
    lines = ["| vehicle | row | " + " | ".join(f"{lo:g}-{hi:g} m/s" for lo, hi in
                                               SPEED_BANDS_MPS) + " |",
             "|---|---|" + "---|" * len(SPEED_BANDS_MPS)]
    keys = sorted({(v, o.scenario) for v, o in outcomes if not o.threat})
    for vehicle, scenario in keys:
        cells = []
        for k, (lo, hi) in enumerate(SPEED_BANDS_MPS):
            last = k == len(SPEED_BANDS_MPS) - 1
            band = [o for v, o in outcomes if v == vehicle and o.scenario == scenario
                    and not o.threat and lo <= o.speed_mps
                    and (o.speed_mps <= hi if last else o.speed_mps < hi)]
            fired = sum(o.triggered for o in band)
            cells.append(f"{fired}/{len(band)} triggers" if band else "-")
        lines.append(f"| {vehicle} | {scenario} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_report(verdicts: list[Verdict], rows: list[CampaignRow],
                  outcomes: list[tuple[str, ThrowOutcome]], throws: int) -> str:
    """The rows, the verdicts and the pass-bys by speed, as ``doa-daemon sim
    --acceptance`` prints them and ``benchmarks/sim_acceptance.py`` stores them."""
    passed = sum(v.passed for v in verdicts)
    return (format_rows(rows) + "\n\n"
            + f"{passed} of {len(verdicts)} criteria pass:\n\n"
            + format_verdicts(verdicts, throws) + "\n\n"
            + "Pass-bys by the ball's speed (faster than about 5 m/s, a ball first seen at "
              "4-6 m must be evaded before its miss can be known):\n\n"
            + format_speed_bands(outcomes))
