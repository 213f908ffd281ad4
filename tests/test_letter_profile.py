"""The simulated radar against the letter's measured one (the campaign tier: ``make
test-campaign``; ``benchmarks/radar_profile.py`` writes the same figures as a result).

A simulated copy of the letter's stationary experiment (three ball sizes thrown from
5 m at the UAV held still) with the ``letter`` radar profile and PX4's ego streams,
scored by ``evaluate``'s own code: per ball size, the error std per axis and distance
bin within 30 % of Table II's light condition, the detection rate per bin within 10
points of Table III's. The clean profile is far from both (a profile that drifted
towards it would be caught)."""

from __future__ import annotations

import pytest

from benchmarks.radar_profile import run

pytestmark = pytest.mark.campaign


def test_the_letter_profile_reproduces_tables_ii_and_iii() -> None:
    _, comparisons, _ = run(100, 1)
    assert {c.size for c in comparisons} == {"<=0.1", "<=0.2", "<=0.3"}
    for c in comparisons:
        assert c.passed, c


def test_the_clean_profile_does_not() -> None:
    _, comparisons, _ = run(20, 1, clean=True)
    assert not any(c.passed for c in comparisons)
