"""Section III bounds: Table I, the minimum sensing range, and the CLI."""

from __future__ import annotations

import argparse
import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from doa_daemon.config import Config, config_from_mapping
from doa_daemon.commands import bounds as bounds_command
from doa_daemon.pipeline.avoidance import bounds

# The letter's Table I: {R: [(v_max, d_crit) for a = 10, 25, 50, 200]}
TABLE_I = {
    2.0: [(6.17, 2.56), (9.63, 2.58), (13.39, 2.60), (25.28, 2.64)],
    4.0: [(8.79, 3.65), (13.77, 3.69), (19.25, 3.73), (37.00, 3.86)],
    5.0: [(9.85, 4.09), (15.44, 4.14), (21.61, 4.19), (41.72, 4.36)],
    8.0: [(12.50, 5.19), (19.63, 5.26), (27.53, 5.34), (53.57, 5.59)],
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="doa-daemon")
    bounds_command.add_parser(p.add_subparsers(dest="command"))
    return p


def test_table_i_to_two_decimals() -> None:
    b = Config().bounds
    table = bounds.bounds_table(b.ranges_m, b.accelerations_mps2, b.t_end_s, b.r_sum_m)
    for row in table.cells:
        expected = TABLE_I[row[0].range_m]
        got = [(bounds.round_half_up(c.v_max_mps), bounds.round_half_up(c.d_crit_m))
               for c in row]
        assert got == [(f"{v:.2f}", f"{d:.2f}") for v, d in expected], row[0].range_m


def test_minimum_sensing_range_is_3_3_to_3_7_m() -> None:
    b = Config().bounds
    mins = [bounds.min_sensing_range_m(a, b.t_end_s, b.r_sum_m) for a in b.accelerations_mps2]
    assert round(mins[0], 1) == 3.3 and round(mins[-1], 1) == 3.7
    assert mins == sorted(mins)
    # the letter adopts R >= 4 m, where d_crit stays below 3.9 m for every budget
    table = bounds.bounds_table([4.0], b.accelerations_mps2, b.t_end_s, b.r_sum_m)
    assert max(c.d_crit_m for c in table.cells[0]) < 3.9


@given(st.floats(1.0, 500.0), st.floats(0.0, 0.2), st.floats(0.1, 2.0))
def test_minimum_range_is_where_d_crit_meets_r(a: float, t_end: float, r_sum: float) -> None:
    r_min = bounds.min_sensing_range_m(a, t_end, r_sum)
    t_ev = bounds.t_evade_s(r_sum, a)

    def excess(r: float) -> float:        # d_crit(v_max(R)) - R
        return bounds.d_crit_m(bounds.v_max_mps(r, a, t_end), t_end, t_ev) - r

    if r_min == 0.0:
        assert t_end > t_ev
        return
    assert excess(r_min) == pytest.approx(0.0, abs=1e-9 * max(1.0, r_min))
    for factor in (1.01, 1.5, 4.0, 100.0):
        assert excess(r_min * factor) < 0.0


def test_d_crit_reproduces_the_safety_analysis() -> None:
    # section V-D: t_end 13.65 ms, R_sum 0.8 m, a 15 m/s^2; v_rel 3 m/s -> ~1.02 m,
    # v_rel 7.43 m/s -> ~2.53 m; 1.5 m at 6 m/s is short of d_crit = 2.04 m
    t_ev = bounds.t_evade_s(0.8, 15.0)
    assert bounds.d_crit_m(3.0, 0.01365, t_ev) == pytest.approx(1.02, abs=0.01)
    assert bounds.d_crit_m(7.43, 0.01365, t_ev) == pytest.approx(2.53, abs=0.01)
    assert bounds.d_crit_m(6.0, 0.01365, t_ev) == pytest.approx(2.04, abs=0.01)


def test_v_max_is_zero_when_latency_dominates() -> None:
    assert bounds.v_max_mps(0.01, 200.0, 0.1) == 0.0


def test_cli_prints_table_i(capsys) -> None:
    args = _parser().parse_args(["bounds"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "2  0.015    6.17    2.56    9.63    2.58   13.39    2.60   25.28    2.64" in out
    assert "3.32 m (a=10)" in out and "3.71 m (a=200)" in out


def test_cli_json_and_options(capsys) -> None:
    args = _parser().parse_args(["bounds", "--json", "--ranges", "4,8",
                                 "--accelerations", "15", "--t-end", "0.01365",
                                 "--r-sum", "0.8"])
    assert args.func(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert [r["range_m"] for r in data["rows"]] == [4.0, 8.0]
    cell = data["rows"][0]["cells"][0]
    assert cell["accel_mps2"] == 15.0
    assert cell["v_max_mps"] == pytest.approx(math.sqrt(2 * 15 * 4) - 15 * 0.01365)
    assert data["min_range_m"][0]["accel_mps2"] == 15.0


def test_cli_defaults_come_from_the_config(capsys) -> None:
    cfg = config_from_mapping({"bounds": {"ranges_m": [3.0], "accelerations_mps2": [20.0],
                                          "t_end_s": 0.02, "r_sum_m": 1.0}})
    args = _parser().parse_args(["bounds", "--json"])
    assert bounds_command.run_bounds(args, cfg) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["t_end_s"] == 0.02 and data["r_sum_m"] == 1.0
    assert data["rows"][0]["range_m"] == 3.0


@pytest.mark.parametrize("argv, word", [
    (["bounds", "--ranges", "2 x"], "--ranges"),
    (["bounds", "--ranges", "-1"], "--ranges"),
    (["bounds", "--accelerations", ""], "--accelerations"),
    (["bounds", "--t-end", "nan"], "--t-end"),
    (["bounds", "--r-sum", "0"], "--r-sum"),
])
def test_cli_rejects_bad_numbers_naming_the_option(argv, word, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(argv)
    assert exc.value.code == 2
    assert word in capsys.readouterr().err
