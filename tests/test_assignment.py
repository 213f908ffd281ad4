"""The shortest-augmenting-path assignment against brute force and SciPy."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.pipeline.tracking.assignment import AssignmentWork, solve_assignment


def _solve(cost: np.ndarray) -> tuple[bool, np.ndarray]:
    nr, nc = cost.shape
    work = AssignmentWork(nr, nc)
    ok = solve_assignment(np.ascontiguousarray(cost), nr, nc, *work.arrays())
    return ok, work.col4row.copy()


def _brute_force(cost: np.ndarray) -> float:
    nr, nc = cost.shape
    best = math.inf
    for cols in itertools.permutations(range(nc), nr):
        best = min(best, sum(cost[i, j] for i, j in enumerate(cols)))
    return best


@st.composite
def cost_matrices(draw):
    nr = draw(st.integers(1, 5))
    nc = draw(st.integers(nr, 7))
    values = draw(st.lists(st.one_of(st.floats(0.0, 100.0), st.just(math.inf)),
                           min_size=nr * nc, max_size=nr * nc))
    return np.array(values, dtype=np.float64).reshape(nr, nc)


@settings(max_examples=300, deadline=None)
@given(cost=cost_matrices())
def test_matches_brute_force(cost: np.ndarray) -> None:
    best = _brute_force(cost)
    ok, col4row = _solve(cost)
    if not math.isfinite(best):
        assert not ok
        return
    assert ok
    assert len(set(col4row.tolist())) == cost.shape[0]
    total = sum(cost[i, j] for i, j in enumerate(col4row))
    assert total == pytest.approx(best, rel=1e-12, abs=1e-12)


def test_matches_scipy_on_tracker_sized_problems() -> None:
    optimize = pytest.importorskip("scipy.optimize")
    rng = np.random.default_rng(7)
    for _ in range(50):
        nr = int(rng.integers(1, 17))
        nc = int(rng.integers(nr, 49))
        cost = rng.uniform(0.0, 30.0, size=(nr, nc))
        rows, cols = optimize.linear_sum_assignment(cost)
        ok, col4row = _solve(cost)
        assert ok
        assert cost[np.arange(nr), col4row].sum() == pytest.approx(cost[rows, cols].sum(),
                                                                   rel=1e-12)


def test_more_rows_than_columns_is_refused() -> None:
    ok, _ = _solve(np.zeros((3, 2)))
    assert not ok


def test_a_row_with_only_forbidden_columns_is_infeasible() -> None:
    cost = np.array([[1.0, 2.0], [math.inf, math.inf]])
    ok, _ = _solve(cost)
    assert not ok
