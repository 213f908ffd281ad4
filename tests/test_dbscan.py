"""DBSCAN against scikit-learn: same core points, same clusters, admissible border points."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.cluster import DBSCAN

from doa_daemon.pipeline.detection.dbscan import NOISE, DbscanWorkspace, dbscan_labels

METHODS = {"brute": 1 << 30, "grid": 0}


def run(pts: np.ndarray, eps: float, min_points: int, method: str,
        ws: DbscanWorkspace | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Our labels, core flags and cluster count for an (n, 3) float64 cloud."""
    n = len(pts)
    ws = ws or DbscanWorkspace(max(n, 1))
    xyz = np.zeros((max(n, 1), 3))
    xyz[:n] = pts
    k = ws.run(xyz, n, eps, min_points, METHODS[method])
    return ws.labels[:n].copy(), ws.core[:n].copy(), k


def assert_matches_sklearn(pts: np.ndarray, eps: float, min_points: int,
                           labels: np.ndarray, core: np.ndarray, n_clusters: int,
                           **sk) -> None:
    """The brief's criterion: equal core points, equal clusters up to relabelling,
    every border point in the cluster of one of its core neighbours."""
    n = len(pts)
    if n == 0:
        assert n_clusters == 0
        return
    ref = DBSCAN(eps=eps, min_samples=min_points, **sk).fit(pts)
    ref_core = np.zeros(n, dtype=bool)
    ref_core[ref.core_sample_indices_] = True
    np.testing.assert_array_equal(core, ref_core, err_msg="core points differ")
    np.testing.assert_array_equal(labels == NOISE, ref.labels_ == -1,
                                  err_msg="noise points differ")
    assert n_clusters == len(set(ref.labels_[ref_core]))
    # the core points' partition, up to relabelling: a bijection of labels
    ours_to_ref: dict[int, int] = {}
    for a, b in zip(labels[core], ref.labels_[core], strict=True):
        assert ours_to_ref.setdefault(int(a), int(b)) == b, "a cluster of ours is split"
    assert len(set(ours_to_ref.values())) == len(ours_to_ref), "two clusters merged"
    assert sorted(ours_to_ref) == list(range(n_clusters))
    # ours are numbered by their lowest core point, as scikit-learn's
    first_core = [int(np.flatnonzero(core & (labels == c))[0]) for c in range(n_clusters)]
    assert first_core == sorted(first_core)
    # border points: in a cluster of one of their core neighbours
    border = np.flatnonzero(~core & (labels != NOISE))
    core_idx = np.flatnonzero(core)
    for b in border:
        d2 = ((pts[core_idx] - pts[b]) ** 2).sum(axis=1)
        allowed = {ours_to_ref[int(c)] for c in labels[core_idx[d2 <= eps * eps]]}
        assert ours_to_ref[int(labels[b])] in allowed, f"border point {b} misplaced"


def clustered_cloud(rng: np.random.Generator, n: int) -> tuple[np.ndarray, float, int]:
    """A radar-like cloud of n points: blobs of varied size and spread, chains,
    duplicates, lattice points (exact eps distances), uniform clutter; sometimes
    flat (2-D). Returns (points, eps, min_points)."""
    eps = 0.5 if rng.random() < 0.5 else float(rng.uniform(0.1, 1.5))
    min_points = 2 if rng.random() < 0.5 else int(rng.integers(1, 7))
    extent = float(rng.uniform(2.0, 30.0))
    parts = []
    left = n
    while left > 0:
        kind = rng.random()
        m = int(min(left, rng.integers(1, 60)))
        if kind < 0.45:      # a blob
            c = rng.uniform(-extent, extent, 3)
            parts.append(c + rng.normal(0, rng.uniform(0.05, 1.0) * eps, (m, 3)))
        elif kind < 0.6:     # a chain of points about eps apart
            c = rng.uniform(-extent, extent, 3)
            step = rng.normal(0, 1, 3)
            step *= eps * rng.uniform(0.7, 1.05) / np.linalg.norm(step)
            parts.append(c + np.arange(m)[:, None] * step)
        elif kind < 0.7:     # duplicates
            parts.append(np.repeat(rng.uniform(-extent, extent, (1, 3)), m, axis=0))
        elif kind < 0.8:     # lattice points: distances of exactly eps, 2 eps, ...
            base = np.round(rng.uniform(-extent, extent, 3) / eps) * eps
            parts.append(base + eps * rng.integers(-3, 4, (m, 3)))
        else:                # clutter
            parts.append(rng.uniform(-extent, extent, (m, 3)))
        left -= m
    pts = np.concatenate(parts) if parts else np.zeros((0, 3))
    if rng.random() < 0.2:
        pts[:, 2] = 0.0
    return pts[rng.permutation(len(pts))], eps, min_points


# ------------------------------------------------------------- the 1,000-cloud check
@pytest.mark.parametrize("block", range(10))
def test_thousand_random_clouds_match_sklearn(block: int) -> None:
    """1,000 clouds (10 blocks of 100) of 0 to 2,000 points, grid and brute force."""
    rng = np.random.default_rng(1000 + block)
    ws = DbscanWorkspace(2000)
    for _ in range(100):
        # mostly small and mid-sized frames, as a radar gives, with the tail to 2,000
        n = int(min(2000, rng.exponential(400))) if rng.random() < 0.9 else \
            int(rng.integers(0, 2001))
        pts, eps, min_points = clustered_cloud(rng, n)
        method = "grid" if n > 300 or rng.random() < 0.5 else "brute"
        labels, core, k = run(pts, eps, min_points, method, ws)
        assert_matches_sklearn(pts, eps, min_points, labels, core, k)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(*[st.integers(-12, 12)] * 3), max_size=60),
       st.sampled_from([0.25, 0.5, 1.0]), st.integers(1, 5), st.sampled_from(["brute", "grid"]))
def test_lattice_clouds_with_ties_match_sklearn(cells, eps, min_points, method) -> None:
    """Points on a 0.25 m lattice: many pairs exactly eps apart (d^2 exact in binary)."""
    pts = 0.25 * np.array(cells, dtype=np.float64).reshape(-1, 3)
    labels, core, k = run(pts, eps, min_points, method)
    assert_matches_sklearn(pts, eps, min_points, labels, core, k, algorithm="kd_tree")


# ------------------------------------------------------------------------ edge cases
@pytest.mark.parametrize("method", list(METHODS))
def test_empty_cloud(method) -> None:
    labels, core, k = run(np.zeros((0, 3)), 0.5, 2, method)
    assert k == 0 and labels.size == 0


@pytest.mark.parametrize("method", list(METHODS))
def test_single_point(method) -> None:
    assert run(np.zeros((1, 3)), 0.5, 2, method)[0].tolist() == [NOISE]
    assert run(np.zeros((1, 3)), 0.5, 1, method)[0].tolist() == [0]


@pytest.mark.parametrize("method", list(METHODS))
def test_duplicates_form_one_cluster(method) -> None:
    pts = np.repeat([[1.0, 2.0, 3.0]], 7, axis=0)
    labels, core, k = run(pts, 0.5, 7, method)
    assert k == 1 and (labels == 0).all() and core.all()


@pytest.mark.parametrize("method", list(METHODS))
def test_points_exactly_eps_apart_are_neighbours(method) -> None:
    chain = np.array([[0.5 * i, 0.0, 0.0] for i in range(6)])
    labels, core, k = run(chain, 0.5, 2, method)
    assert k == 1 and (labels == 0).all()
    # one ulp further apart and the chain falls apart into noise
    apart = np.array([[np.nextafter(0.5, 1.0) * i, 0.0, 0.0] for i in range(2)])
    assert (run(apart, 0.5, 2, method)[0] == NOISE).all()


@pytest.mark.parametrize("method", list(METHODS))
def test_all_noise(method) -> None:
    pts = np.array([[i * 1.01, 0.0, 0.0] for i in range(50)])
    labels, _, k = run(pts, 1.0, 2, method)
    assert k == 0 and (labels == NOISE).all()


@pytest.mark.parametrize("method", list(METHODS))
def test_one_dense_cluster(method) -> None:
    rng = np.random.default_rng(7)
    pts = rng.normal(0.0, 0.1, (400, 3))
    labels, core, k = run(pts, 0.5, 2, method)
    assert k == 1 and (labels == 0).all()
    assert_matches_sklearn(pts, 0.5, 2, labels, core, k)


def test_border_point_joins_a_neighbouring_cluster() -> None:
    # two clusters (min_points 4) with one border point between them, in reach
    # of a core point of each: 0.5 and 1.5 are core, 1.0 has only 3 neighbours
    x = [0.0, 0.125, 0.25, 0.5, 1.0, 1.5, 1.75, 1.875, 2.0]
    pts = np.array([[v, 0.0, 0.0] for v in x])
    for method in METHODS:
        labels, core, k = run(pts, 0.5, 4, method)
        assert k == 2 and not core[4] and core[3] and core[5]
        assert labels[4] in (labels[3], labels[5])
        assert_matches_sklearn(pts, 0.5, 4, labels, core, k)


def test_two_axes_ignore_the_third() -> None:
    rng = np.random.default_rng(3)
    flat = rng.uniform(-3, 3, (300, 2))
    labels = dbscan_labels(flat, 0.3, 3, method="grid")
    np.testing.assert_array_equal(labels, dbscan_labels(flat, 0.3, 3, method="brute"))
    ref = DBSCAN(eps=0.3, min_samples=3).fit(flat).labels_
    np.testing.assert_array_equal(labels == NOISE, ref == -1)


# ------------------------------------------------------------ workspace limits
def test_neighbour_lists_that_do_not_fit_are_searched_again() -> None:
    rng = np.random.default_rng(11)
    pts, eps, min_points = clustered_cloud(rng, 800)
    full = run(pts, eps, min_points, "grid")
    for method in METHODS:
        tight = DbscanWorkspace(800, adjacency_per_point=1)
        got = run(pts, eps, min_points, method, tight)
        assert tight.adjacency_start[-1] <= tight.adjacency.size
        assert_matches_sklearn(pts, eps, min_points, *got)
        np.testing.assert_array_equal(got[1], full[1])


def test_sparse_cloud_grows_the_grid_cells() -> None:
    """A cloud spread over kilometres cannot have eps-sized cells; larger ones stay exact."""
    rng = np.random.default_rng(5)
    pts = np.concatenate([rng.uniform(-5000, 5000, (200, 3)),
                          rng.normal(100.0, 0.2, (50, 3))])
    labels, core, k = run(pts, 0.5, 2, "grid", DbscanWorkspace(250, cells_per_point=1))
    assert_matches_sklearn(pts, 0.5, 2, labels, core, k)


def test_convenience_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="finite"):
        dbscan_labels(np.array([[0.0, np.nan, 0.0]]), 0.5, 2)
    with pytest.raises(ValueError, match="shape"):
        dbscan_labels(np.zeros((3, 4)), 0.5, 2)
    with pytest.raises(ValueError, match="method"):
        dbscan_labels(np.zeros((3, 3)), 0.5, 2, method="kd")
