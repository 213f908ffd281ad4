"""Gauss-Southwell (Hildreth) projection: exact where it converges, safe where not.

Cross-checked against OSQP (test-only dependency) on the QP
min 1/2 |x - x0|^2 s.t. g_j . x >= h_j with 1-5 obstacle half-spaces and the
six faces of the actuator box |x_i| <= a_max.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from doa_daemon.pipeline.avoidance.projection import (
    LAMBDA_RESET,
    STATUS_CONVERGED,
    STATUS_FEASIBLE,
    STATUS_INFEASIBLE,
    fallback_along,
    gauss_southwell,
    project_command,
)

osqp = pytest.importorskip("osqp")

A_MAX = 15.0
BOX = np.array([[-A_MAX] * 3, [A_MAX] * 3])   # the actuator box, per axis
ITERATIONS = 15
TOL = 1e-9


def _box_rows(d: int) -> tuple[np.ndarray, np.ndarray]:
    g, h = [], []
    for j in range(d):
        e = np.zeros(d)
        e[j] = 1.0
        g += [e, -e]
        h += [-A_MAX, -A_MAX]
    return np.array(g), np.array(h)


def random_feasible_qp(rng: np.random.Generator, n_obstacles: int, d: int = 3):
    """x0 and 1-5 half-spaces all satisfied by an interior point of the box."""
    x_feasible = rng.uniform(-0.9, 0.9, d) * A_MAX
    x0 = rng.uniform(-1.0, 1.0, d) * A_MAX * rng.uniform(0.0, 1.0)
    g, h = [], []
    for _ in range(n_obstacles):
        n = rng.normal(size=d)
        n /= np.linalg.norm(n)
        g.append(n * rng.uniform(0.2, 3.0))             # rows are not normalised
        h.append(g[-1] @ x_feasible - rng.exponential(3.0))
    gb, hb = _box_rows(d)
    return x0, np.vstack([np.array(g), gb]), np.concatenate([np.array(h), hb])


def osqp_project(x0: np.ndarray, g: np.ndarray, h: np.ndarray):
    m = osqp.OSQP()
    m.setup(sp.identity(len(x0), format="csc"), -x0, sp.csc_matrix(g), h,
            np.full(len(h), np.inf), eps_abs=1e-10, eps_rel=1e-10, polishing=True,
            verbose=False, max_iter=200000)
    r = m.solve(raise_error=False)
    return r.x, r.info.status


def gs(x0, g, h, iterations=ITERATIONS):
    m = len(h)
    x = np.zeros(len(x0))
    stats = np.zeros(3)
    status = gauss_southwell(x0, g, h, m, iterations, 1.0, TOL, x, np.zeros(m),
                             np.zeros(m), stats)
    return status, x, stats


def test_converged_projection_equals_osqp_on_10000_random_cases() -> None:
    rng = np.random.default_rng(20260101)
    counts = {STATUS_CONVERGED: 0, STATUS_FEASIBLE: 0, STATUS_INFEASIBLE: 0}
    by_obstacles = {k: [0, 0] for k in range(1, 6)}     # [cases, fallbacks]
    worst = 0.0
    for _ in range(10_000):
        k = int(rng.integers(1, 6))
        x0, g, h = random_feasible_qp(rng, k)
        status, x, stats = gs(x0, g, h)
        counts[status] += 1
        by_obstacles[k][0] += 1
        by_obstacles[k][1] += status == STATUS_INFEASIBLE
        if status == STATUS_CONVERGED:
            ref, ref_status = osqp_project(x0, g, h)
            assert ref_status == "solved"
            worst = max(worst, float(np.abs(x - ref).max()))
            assert np.abs(x - ref).max() <= 1e-6, (x0, g, h, x, ref)
            assert stats[1] <= TOL
        if status != STATUS_INFEASIBLE:
            assert np.all(g @ x >= h - TOL * np.linalg.norm(g, axis=1) * 1.0001)
    fallback_rate = counts[STATUS_INFEASIBLE] / 10_000
    per_k = {k: round(f / n, 3) for k, (n, f) in by_obstacles.items()}
    print(f"\nGauss-Southwell, {ITERATIONS} iterations, 10,000 feasible QPs: "
          f"converged {counts[STATUS_CONVERGED]}, feasible-unconverged "
          f"{counts[STATUS_FEASIBLE]}, fallback {counts[STATUS_INFEASIBLE]} "
          f"({fallback_rate:.1%}); fallback rate by obstacle count {per_k}; "
          f"max |x - x_osqp| {worst:.2e}")
    assert counts[STATUS_CONVERGED] > 5000, counts   # the comparison covers most cases


def test_with_a_large_budget_every_feasible_case_converges_to_osqp() -> None:
    rng = np.random.default_rng(7)
    for _ in range(2000):
        x0, g, h = random_feasible_qp(rng, int(rng.integers(1, 6)))
        status, x, _ = gs(x0, g, h, iterations=10_000)   # linear rate: near-parallel rows
        assert status == STATUS_CONVERGED
        ref, _ = osqp_project(x0, g, h)
        assert np.abs(x - ref).max() <= 1e-6


def test_infeasible_qp_is_never_reported_as_converged() -> None:
    rng = np.random.default_rng(3)
    for _ in range(500):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        x0 = rng.uniform(-A_MAX, A_MAX, 3)
        gb, hb = _box_rows(3)
        # two opposite half-spaces 1 m/s^2 apart: no common point
        g = np.vstack([n, -n, gb])
        h = np.concatenate([[1.0, 0.0], hb])
        status, x, stats = gs(x0, g, h, iterations=200)
        assert status == STATUS_INFEASIBLE and stats[1] > TOL
        assert osqp_project(x0, g, h)[1] == "primal infeasible"
        assert np.all(np.isfinite(x))


def test_lateral_subspace_qp_equals_osqp() -> None:
    """The lateral mode's 2-D QP in (Delta a_N, Delta a_E)."""
    rng = np.random.default_rng(11)
    compared = 0
    for _ in range(2000):
        x0, g, h = random_feasible_qp(rng, int(rng.integers(1, 6)), d=2)
        status, x, _ = gs(x0, g, h)
        if status == STATUS_CONVERGED:
            compared += 1
            assert np.abs(x - osqp_project(x0, g, h)[0]).max() <= 1e-6
    assert compared > 1000


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-40, 40), min_size=3, max_size=3),
       st.lists(st.floats(-1, 1), min_size=3, max_size=3))
def test_fallback_is_full_authority_inside_the_box(a_nom, direction) -> None:
    a_nom = np.array(a_nom)
    u = np.array(direction)
    out = np.zeros(3)
    s = fallback_along(a_nom, u, A_MAX, out)
    clipped = np.clip(a_nom, -A_MAX, A_MAX)
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= A_MAX)
    if np.linalg.norm(u) == 0:
        assert s == 0 and np.array_equal(out, clipped)
        return
    uh = u / np.linalg.norm(u)
    assert np.allclose(out, np.clip(clipped + s * uh, -A_MAX, A_MAX), atol=1e-9)
    # maximal: a slightly longer step leaves the box along some moving axis
    beyond = clipped + (s + 1e-6) * uh
    assert np.any(np.abs(beyond) > A_MAX) or s == 0


def test_project_command_falls_back_along_the_most_violated_obstacle() -> None:
    # lateral (d = 2): two obstacles demand more than the box allows to the east
    a_nom = np.array([0.0, 0.0, 1.0])
    g = np.zeros((8, 3))
    h = np.zeros(8)
    row_slot = np.full(8, -1)
    row_dir = np.zeros((8, 3))
    g[0, :2] = (0.0, 1.0)
    h[0] = 14.0
    row_slot[0] = 0
    row_dir[0] = (0.0, 1.0, 0.0)
    g[1, :2] = (0.0, -1.0)
    h[1] = 14.0                         # contradicts row 0
    row_slot[1] = 1
    row_dir[1] = (0.0, -1.0, 0.0)
    m = 2
    for j in range(2):
        for sgn in (1.0, -1.0):
            g[m, j] = sgn
            h[m] = -A_MAX - sgn * a_nom[j]
            m += 1
    out = np.zeros(3)
    stats = np.zeros(3)
    key = np.arange(8)
    store = np.zeros(8)
    status = project_command(a_nom, g, h, m, 2, row_slot, row_dir, key, store, ITERATIONS,
                             1.0, TOL, BOX, np.zeros(3), np.zeros(3), np.zeros(8),
                             np.zeros(8), stats, out)
    assert status == STATUS_INFEASIBLE and stats[1] > 1.0
    assert np.all(np.isfinite(store)) and np.all(store >= 0.0)
    # the dual ascent continues across frames; on this infeasible QP it grows until
    # the guard drops it, and the command stays the fallback
    for _ in range(200):
        status = project_command(a_nom, g, h, m, 2, row_slot, row_dir, key, store,
                                 ITERATIONS, 1.0, TOL, BOX, np.zeros(3), np.zeros(3),
                                 np.zeros(8), np.zeros(8), stats, out)
        assert status == STATUS_INFEASIBLE and np.all(store <= LAMBDA_RESET)
    assert abs(out[1]) == pytest.approx(A_MAX) and out[2] == 1.0 and out[0] == 0.0
    # no rows: the nominal passes through
    status = project_command(a_nom, g, h, 0, 2, row_slot, row_dir, key, store, ITERATIONS,
                             1.0, TOL, BOX, np.zeros(3), np.zeros(3), np.zeros(8),
                             np.zeros(8), stats, out)
    assert status == -1 and np.array_equal(out, a_nom)


def test_warm_start_reaches_the_same_optimum_within_the_budget() -> None:
    """A QP that needs hundreds of cold steps converges in a few frames when warm."""
    rng = np.random.default_rng(13)
    gains = []
    for _ in range(300):
        x0, g, h = random_feasible_qp(rng, 5)
        m = len(h)
        cold, x_cold, _ = gs(x0, g, h)
        if cold == STATUS_CONVERGED:
            continue
        ref, _ = osqp_project(x0, g, h)
        lam = np.zeros(m)
        x = np.zeros(3)
        stats = np.zeros(3)
        for frame in range(1, 200):             # the same QP, frame after frame
            status = gauss_southwell(x0, g, h, m, ITERATIONS, 1.0, TOL, x, lam,
                                     np.zeros(m), stats, True)
            if status == STATUS_CONVERGED:
                break
        assert status == STATUS_CONVERGED
        assert np.abs(x - ref).max() <= 1e-6
        gains.append(frame)
    assert gains and np.median(gains) <= 10, gains
