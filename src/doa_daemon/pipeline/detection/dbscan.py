"""DBSCAN over preallocated buffers: brute force for small clouds, a uniform grid above.

Density-based clustering (Ester, Kriegel, Sander, Xu, KDD 1996) with
scikit-learn's conventions, which the paper's parameters (eps 0.5 m, minPts 2)
are written in:

* the neighbourhood of p is N(p) = {q : |p - q| <= eps}, p itself included
  (``radius_neighbors`` uses <=);
* p is a core point when |N(p)| >= min_points;
* clusters are the connected components of the core points under "is a
  neighbour of"; a non-core point in the neighbourhood of a core point is a
  border point and joins one such cluster (the first whose expansion reaches
  it); every other point is noise, label -1.

Labels are numbered 0, 1, ... in the order of each cluster's lowest-index core
point, as scikit-learn numbers them. Core points and clusters are unique; the
cluster of a border point reachable from two clusters depends on the expansion
order (in scikit-learn too).

Neighbour search: up to ``brute_force_max_points`` points, every point is
tested against all (N^2 distances: the grid below with a single cell); above,
the points are bucketed by a counting sort into cubic cells of side h >= eps and
only the 27 cells around a point are searched. h grows above eps only when the
cloud's bounding box would need more than ``GRID_CELLS_PER_POINT`` cells per
point (or more than the workspace holds).
Coordinates are 3-D; to cluster on two axes, pass the third as zeros (its cells
collapse to one layer, the 9-cell case). Distances are compared squared,
d^2 <= eps^2, in float64, as scikit-learn's tree searches do.

Each neighbourhood is searched once (pass 1) and kept as a neighbour list for
the expansion (pass 2) while the workspace has room; a crowded cloud whose
lists do not fit searches the rest again. The expansion marks a point when it
is pushed, so every point enters the stack at most once and N entries suffice.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from doa_daemon.config import DetectionConfig

__all__ = [
    "ADJACENCY_PER_POINT",
    "GRID_CELLS_PER_POINT",
    "NOISE",
    "DbscanWorkspace",
    "dbscan",
    "dbscan_labels",
]

#: Grid cells the workspace holds per point of capacity (bounds the memory the
#: counting sort zeroes; a sparser cloud gets cells larger than eps).
GRID_CELLS_PER_POINT = 16

#: Cell side is eps * (1 + this), so that two points within eps always land in
#: adjacent cells despite the rounding of (x - x_min) / h.
GRID_CELL_MARGIN = 1e-9

#: Neighbour-list entries the workspace holds per point of capacity; a cloud
#: with more neighbour pairs searches the rest again during the expansion.
ADJACENCY_PER_POINT = 32

#: Factor by which the cell side grows while the grid needs too many cells.
GRID_GROWTH = 1.25

NOISE = -1


class DbscanWorkspace:
    """The arrays :func:`dbscan` works in, for clouds of up to ``capacity`` points."""

    __slots__ = ("adjacency", "adjacency_start", "capacity", "cell_of", "cell_order",
                 "cell_start", "core", "count", "labels", "neighbours", "stack")

    def __init__(self, capacity: int, adjacency_per_point: int = ADJACENCY_PER_POINT,
                 cells_per_point: int = GRID_CELLS_PER_POINT) -> None:
        if capacity < 1 or adjacency_per_point < 1 or cells_per_point < 1:
            raise ValueError("capacity, adjacency_per_point and cells_per_point must be "
                             "at least 1")
        self.capacity = capacity
        self.labels = np.full(capacity, NOISE, dtype=np.int32)
        self.core = np.zeros(capacity, dtype=np.bool_)
        self.count = np.zeros(capacity, dtype=np.int32)
        self.stack = np.zeros(capacity, dtype=np.int32)
        self.neighbours = np.zeros(capacity, dtype=np.int32)
        self.adjacency = np.zeros(adjacency_per_point * capacity, dtype=np.int32)
        self.adjacency_start = np.zeros(capacity + 1, dtype=np.int32)
        self.cell_of = np.zeros(capacity, dtype=np.int32)
        self.cell_order = np.zeros(capacity, dtype=np.int32)
        self.cell_start = np.zeros(cells_per_point * capacity + 2, dtype=np.int32)

    def run(self, pts: np.ndarray, n: int, eps: float, min_points: int,
            brute_force_max_points: int) -> int:
        """:func:`dbscan` on this workspace; returns the number of clusters."""
        if not 0 <= n <= min(self.capacity, pts.shape[0]):
            raise ValueError(f"n = {n} points, but the workspace holds {self.capacity} "
                             f"and the array {pts.shape[0]}")
        return dbscan(pts, n, eps, min_points, brute_force_max_points, self.labels,
                      self.core, self.count, self.stack, self.neighbours, self.adjacency,
                      self.adjacency_start, self.cell_of, self.cell_order, self.cell_start)


@numba.njit(cache=True)
def _grid_cell(x: float, lo: float, inv_h: float, cells: int) -> int:
    c = int((x - lo) * inv_h)
    if c < 0:
        return 0
    if c >= cells:
        return cells - 1
    return c


@numba.njit(cache=True)
def _grid_build(pts: np.ndarray, n: int, eps: float, max_cells: int,
                cell_of: np.ndarray, cell_order: np.ndarray,
                cell_start: np.ndarray) -> tuple:
    """Bucket the points into at most ``max_cells`` cells by a counting sort.

    Cell c holds ``cell_order[cell_start[c]:cell_start[c + 1]]`` (ascending
    indices). One cell is the brute-force search. Returns the geometry
    (x0, y0, z0, 1/h, nx, ny, nz).
    """
    lo0 = hi0 = pts[0, 0]
    lo1 = hi1 = pts[0, 1]
    lo2 = hi2 = pts[0, 2]
    for i in range(1, n):
        lo0 = min(lo0, pts[i, 0])
        hi0 = max(hi0, pts[i, 0])
        lo1 = min(lo1, pts[i, 1])
        hi1 = max(hi1, pts[i, 1])
        lo2 = min(lo2, pts[i, 2])
        hi2 = max(hi2, pts[i, 2])
    h = eps * (1.0 + GRID_CELL_MARGIN)
    if max_cells <= 1:
        h = math.inf
    while True:
        fx = math.floor((hi0 - lo0) / h) + 1.0
        fy = math.floor((hi1 - lo1) / h) + 1.0
        fz = math.floor((hi2 - lo2) / h) + 1.0
        if fx * fy * fz <= max_cells:
            break
        h *= GRID_GROWTH
    nx = int(fx)
    ny = int(fy)
    nz = int(fz)
    inv_h = 1.0 / h
    n_cells = nx * ny * nz
    for c in range(n_cells + 2):
        cell_start[c] = 0
    for i in range(n):
        c = ((_grid_cell(pts[i, 0], lo0, inv_h, nx) * ny
              + _grid_cell(pts[i, 1], lo1, inv_h, ny)) * nz
             + _grid_cell(pts[i, 2], lo2, inv_h, nz))
        cell_of[i] = c
        cell_start[c + 2] += 1
    # after the prefix sum cell_start[c + 1] is where cell c begins ...
    for c in range(2, n_cells + 2):
        cell_start[c] += cell_start[c - 1]
    # ... and, used as a cursor, it ends where cell c + 1 begins.
    for i in range(n):
        c = cell_of[i]
        cell_order[cell_start[c + 1]] = i
        cell_start[c + 1] += 1
    return lo0, lo1, lo2, inv_h, nx, ny, nz


@numba.njit(cache=True)
def _grid_neighbours(pts: np.ndarray, i: int, eps2: float, grid: tuple,
                     cell_order: np.ndarray, cell_start: np.ndarray,
                     out: np.ndarray, cap: int) -> int:
    """Count the j with |p_j - p_i|^2 <= eps2 (i included) in the 27 cells around p_i;
    store the first ``cap`` in ``out``."""
    lo0, lo1, lo2, inv_h, nx, ny, nz = grid
    xi = pts[i, 0]
    yi = pts[i, 1]
    zi = pts[i, 2]
    cx = _grid_cell(xi, lo0, inv_h, nx)
    cy = _grid_cell(yi, lo1, inv_h, ny)
    cz = _grid_cell(zi, lo2, inv_h, nz)
    k = 0
    for ax in range(max(cx - 1, 0), min(cx + 2, nx)):
        for ay in range(max(cy - 1, 0), min(cy + 2, ny)):
            row = (ax * ny + ay) * nz
            # the cells of one (ax, ay) column in z are contiguous in cell_order
            first = cell_start[row + max(cz - 1, 0)]
            last = cell_start[row + min(cz + 2, nz)]
            for s in range(first, last):
                j = cell_order[s]
                dx = pts[j, 0] - xi
                dy = pts[j, 1] - yi
                dz = pts[j, 2] - zi
                if dx * dx + dy * dy + dz * dz <= eps2:
                    if k < cap:
                        out[k] = j
                    k += 1
    return k


@numba.njit(cache=True)
def dbscan(pts: np.ndarray, n: int, eps: float, min_points: int,
           brute_force_max_points: int, labels: np.ndarray, core: np.ndarray,
           count: np.ndarray, stack: np.ndarray, neighbours: np.ndarray,
           adjacency: np.ndarray, adjacency_start: np.ndarray, cell_of: np.ndarray,
           cell_order: np.ndarray, cell_start: np.ndarray) -> int:
    """Cluster the first ``n`` rows of ``pts`` (finite float64, (>= n, 3)).

    Writes ``labels[:n]`` (cluster 0, 1, ... or -1 noise), ``core[:n]`` and
    ``count[:n]`` (|N(p)|, p included); returns the number of clusters. The other
    arrays are scratch (sizes in :class:`DbscanWorkspace`).

    Pass 1 finds every neighbourhood once and keeps it as a neighbour list
    (``adjacency[adjacency_start[i]:adjacency_start[i + 1]]``) while the buffer has
    room; pass 2 expands the clusters from those lists, searching again only for
    points whose list did not fit (a crowded cloud).
    """
    if n > pts.shape[0] or n > labels.shape[0]:
        raise ValueError("dbscan: n exceeds the points or the workspace")
    eps2 = eps * eps
    max_cells = 1  # brute force: every point in one cell
    if n > brute_force_max_points:
        max_cells = max(1, min(cell_start.shape[0] - 2, GRID_CELLS_PER_POINT * n))
    grid = (0.0, 0.0, 0.0, 1.0, 1, 1, 1)
    if n > 0:
        grid = _grid_build(pts, n, eps, max_cells, cell_of, cell_order, cell_start)
    # pass 1: neighbourhoods -> sizes, core points, neighbour lists
    capacity = adjacency.shape[0]
    stored = n          # points [0, stored) have their list in adjacency
    used = 0
    adjacency_start[0] = 0
    for i in range(n):
        if i < stored:
            out = adjacency[used:]
            cap = capacity - used
        else:
            out = neighbours
            cap = 0
        k = _grid_neighbours(pts, i, eps2, grid, cell_order, cell_start, out, cap)
        count[i] = k
        if i < stored:
            if k <= cap:
                used += k
                adjacency_start[i + 1] = used
            else:
                stored = i
    for i in range(n):
        core[i] = count[i] >= min_points
        labels[i] = NOISE
    # pass 2: grow a cluster from each unlabelled core point (depth first)
    n_clusters = 0
    for seed in range(n):
        if labels[seed] != NOISE or not core[seed]:
            continue
        labels[seed] = n_clusters
        stack[0] = seed
        top = 1
        while top > 0:
            top -= 1
            i = stack[top]
            if i < stored:
                nbrs = adjacency[adjacency_start[i]:adjacency_start[i + 1]]
                k = nbrs.shape[0]
            else:
                # its list did not fit in pass 1: search again
                nbrs = neighbours
                k = _grid_neighbours(pts, i, eps2, grid, cell_order, cell_start,
                                     neighbours, neighbours.shape[0])
            for s in range(k):
                j = nbrs[s]
                if labels[j] == NOISE:
                    labels[j] = n_clusters
                    if core[j]:
                        stack[top] = j
                        top += 1
        n_clusters += 1
    return n_clusters


def dbscan_labels(points: np.ndarray, eps: float, min_points: int,
                  method: str = "auto",
                  brute_force_max_points: int | None = None) -> np.ndarray:
    """Labels of an (n, 2) or (n, 3) cloud: a convenience that allocates its workspace.

    ``method``: "brute", "grid" or "auto" (brute force up to
    ``brute_force_max_points`` points, default the configuration's). For tests
    and offline use; the detector calls :func:`dbscan` on its own buffers.
    """
    if brute_force_max_points is None:
        brute_force_max_points = DetectionConfig().brute_force_max_points
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"points must be (n, 2) or (n, 3), got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points must be finite")
    n = pts.shape[0]
    xyz = np.zeros((max(n, 1), 3))
    xyz[:n, :pts.shape[1]] = pts
    limit = {"brute": max(n, 1), "grid": 0, "auto": brute_force_max_points}.get(method)
    if limit is None:
        raise ValueError(f"method must be 'auto', 'brute' or 'grid', not {method!r}")
    ws = DbscanWorkspace(max(n, 1))
    ws.run(xyz, n, float(eps), int(min_points), int(limit))
    return ws.labels[:n].copy()
