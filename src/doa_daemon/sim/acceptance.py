"""The avoidance's acceptance in closed loop: its criteria on ``doa-daemon sim``.

``doa-daemon sim --acceptance`` flies every row the criteria need, with the shipped
configuration, in two worlds, and judges each criterion:

* ``letter``: the letter's measured radar (:data:`~doa_daemon.sim.radar.LETTER_RADAR`:
  a ball seen in a few frames only, angles erring by 0.2-0.6 m) and PX4's ego streams
  as PX4 delivers them (:data:`~doa_daemon.sim.ego_path.PX4_EGO_PATH`), the ``px4``
  vehicle: head-on at 3 and 5 m/s and from 45 deg at most 1 % contact and 3 % inside
  R_sum; with the ego state lagging 100 ms for the whole throw, at most 0.5 tracks a
  throw that are not a ball's and 2 % of throws with a manoeuvre no ball caused;
* ``clean``: the clean radar (a ball in range seen in every frame) and the same ego
  streams, what the avoider does with perfect sensing: against the ``px4`` vehicle
  <= 5 % contact head-on at 3 and 5 m/s, >= 90 % of the saveable throws avoided at
  6.5 m/s, from 45 deg to the side, in forward flight at 1 m/s and for two balls
  together; against the ``ideal`` vehicle <= 1 % contact head-on up to 6.5 m/s, <= 5 %
  at 8.4 m/s and for two balls; the ``px4`` vehicle 30 % slower than configured
  (:func:`~.campaign.slower`): the share of saveable throws avoided over those rows
  drops by at most 10 points; pass-bys (``px4``): <= 5 % triggers at 3 m, <= 30 % at
  2 m.

A throw is saveable when a perfect controller, acting from the first frame in which
the radar has a point of the ball, avoids it: with the letter's radar a ball is now
and then first seen too late for any controller (the oracle's share is in each row).
Rates are of ``throws`` seeded throws a row (100 for the figures of the README).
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
    sim_settings,
)

__all__ = ["CRITERIA", "Criterion", "Verdict", "format_report", "format_speed_bands",
           "format_verdicts", "run_acceptance"]

SLOWER = 1.3
#: the lag of the ego state in the rows that judge the static world [s]
EGO_LAG_S = 0.1
#: the setups (vehicle, radar profile, ego lag) the criteria name
SETUPS: dict[str, tuple[str, float, str, float]] = {
    # name: (vehicle model, slower factor, radar profile, ego lag [s])
    "px4 letter": ("px4", 1.0, "letter", 0.0),
    f"px4 letter lag {EGO_LAG_S:g} s": ("px4", 1.0, "letter", EGO_LAG_S),
    "px4 clean": ("px4", 1.0, "clean", 0.0),
    "ideal clean": ("ideal", 1.0, "clean", 0.0),
    f"px4 x{SLOWER:g} clean": ("px4", SLOWER, "clean", 0.0),
}


@dataclass(frozen=True)
class Criterion:
    vehicle: str            # a setup of SETUPS
    scenario: str           # a row, or "saveable rows" (the drop criterion)
    metric: str             # a CampaignRow rate, or "saveable_avoided_drop"
    op: str                 # "<=" or ">="
    limit: float


_LAG = f"px4 letter lag {EGO_LAG_S:g} s"
_SLOW = f"px4 x{SLOWER:g} clean"
_PX4_SAVEABLE_ROWS = ("head-on-6.5", "side-45", "forward-1", "two-balls")

CRITERIA: tuple[Criterion, ...] = (
    *(Criterion("px4 letter", row, metric, "<=", limit)
      for row in ("head-on-3", "head-on-5", "side-45")
      for metric, limit in (("collision_rate", 0.01), ("inside_r_sum_rate", 0.03))),
    *(Criterion(_LAG, row, metric, "<=", limit)
      for row in ("head-on-5", "side-45")
      for metric, limit in (("other_tracks_per_throw", 0.5), ("spurious_trigger_rate", 0.02))),
    Criterion("px4 clean", "head-on-3", "collision_rate", "<=", 0.05),
    Criterion("px4 clean", "head-on-5", "collision_rate", "<=", 0.05),
    *(Criterion("px4 clean", row, "saveable_avoided_rate", ">=", 0.90)
      for row in _PX4_SAVEABLE_ROWS),
    *(Criterion("ideal clean", row, "collision_rate", "<=", 0.01)
      for row in ("head-on-3", "head-on-5", "head-on-6.5")),
    Criterion("ideal clean", "head-on-8.4", "collision_rate", "<=", 0.05),
    Criterion("ideal clean", "two-balls", "collision_rate", "<=", 0.05),
    Criterion(_SLOW, "saveable rows", "saveable_avoided_drop", "<=", 0.10),
    Criterion("px4 clean", "pass-by-3", "trigger_rate", "<=", 0.05),
    Criterion("px4 clean", "pass-by-2", "trigger_rate", "<=", 0.30),
)
#: the other rows flown with the letter's radar, for the report
_LETTER_REPORT_ROWS = ("head-on-6.5", "two-balls", "pass-by-3")


@dataclass
class Verdict:
    criterion: Criterion
    value: float
    passed: bool
    detail: str = ""


def _rows_needed() -> dict[str, list[str]]:
    need: dict[str, list[str]] = {name: [] for name in SETUPS}
    need["px4 letter"] += list(_LETTER_REPORT_ROWS)
    for c in CRITERIA:
        rows = (list(_PX4_SAVEABLE_ROWS) + ["head-on-3", "head-on-5"]
                if c.scenario == "saveable rows" else [c.scenario])
        for setup in ((c.vehicle, "px4 clean") if c.metric == "saveable_avoided_drop"
                      else (c.vehicle,)):
            for row in rows:
                if row not in need[setup]:
                    need[setup].append(row)
    return need


def run_acceptance(cfg: Config, throws: int, seed: int, *, jobs: int | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   outcomes: list[tuple[str, ThrowOutcome]] | None = None
                   ) -> tuple[list[Verdict], list[CampaignRow]]:
    """Fly the rows and judge every criterion (module docstring); every throw's outcome
    is appended to ``outcomes`` (with its setup) when given."""
    rows: dict[tuple[str, str], CampaignRow] = {}
    for setup, names in _rows_needed().items():
        vehicle, factor, radar, lag = SETUPS[setup]
        got, flown = run_campaign(cfg, [SCENARIOS[n] for n in names], vehicle, throws, seed,
                                  slower_factor=factor, settings=sim_settings(radar, "px4", lag),
                                  jobs=jobs, progress=progress)
        if outcomes is not None:
            outcomes.extend((setup, o) for o in flown)
        for r in got:
            r.vehicle = setup
            rows[(setup, r.scenario)] = r
    verdicts = []
    for c in CRITERIA:
        if c.metric == "saveable_avoided_drop":
            names = list(_PX4_SAVEABLE_ROWS) + ["head-on-3", "head-on-5"]

            def share(setup: str) -> float:
                saveable = sum(rows[(setup, n)].saveable for n in names)
                avoided = sum(rows[(setup, n)].saveable_avoided for n in names)
                return avoided / saveable if saveable else math.nan

            base, slow = share("px4 clean"), share(c.vehicle)
            value = base - slow
            detail = f"{100 * base:.1f} % -> {100 * slow:.1f} % over {', '.join(names)}"
        else:
            row = rows[(c.vehicle, c.scenario)]
            value = getattr(row, c.metric)
            detail = (f"{row.saveable} of {row.n} saveable"
                      if c.metric in ("collision_rate", "inside_r_sum_rate") else "")
        passed = (value <= c.limit) if c.op == "<=" else (value >= c.limit)
        verdicts.append(Verdict(c, float(value), bool(passed and math.isfinite(value)),
                                detail))
    return verdicts, list(rows.values())


def format_verdicts(verdicts: list[Verdict], throws: int) -> str:
    lines = [f"| setup | row | criterion | measured ({throws} throws a row) | verdict |",
             "|---|---|---|---|---|"]
    names = {"collision_rate": "contact", "saveable_avoided_rate": "saveable avoided",
             "inside_r_sum_rate": "inside R_sum", "trigger_rate": "triggers",
             "spurious_trigger_rate": "throws with a trigger no ball caused",
             "other_tracks_per_throw": "tracks a throw that are no ball's",
             "saveable_avoided_drop": "drop of the saveable avoided"}
    for v in verdicts:
        c = v.criterion
        if c.metric == "other_tracks_per_throw":
            limit = f"{names[c.metric]} {c.op} {c.limit:g}"
            value = f"{v.value:.2f}"
        else:
            limit = f"{names[c.metric]} {c.op} {100 * c.limit:g} %"
            value = f"{100 * v.value:.1f} %"
        value += f" ({v.detail})" if v.detail else ""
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
    lines = ["| setup | row | " + " | ".join(f"{lo:g}-{hi:g} m/s" for lo, hi in
                                               SPEED_BANDS_MPS) + " |",
             "|---|---|" + "---|" * len(SPEED_BANDS_MPS)]
    keys = sorted({(v, o.scenario) for v, o in outcomes if not o.threat})
    for setup, scenario in keys:
        cells = []
        for k, (lo, hi) in enumerate(SPEED_BANDS_MPS):
            last = k == len(SPEED_BANDS_MPS) - 1
            band = [o for v, o in outcomes if v == setup and o.scenario == scenario
                    and not o.threat and lo <= o.speed_mps
                    and (o.speed_mps <= hi if last else o.speed_mps < hi)]
            fired = sum(o.triggered for o in band)
            cells.append(f"{fired}/{len(band)} triggers" if band else "-")
        lines.append(f"| {setup} | {scenario} | " + " | ".join(cells) + " |")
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
