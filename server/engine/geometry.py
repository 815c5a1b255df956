"""Footprints on the table: where a prop may stand, and the nearest such place (docs/design.md §6, §7)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from pihr.server.engine.scene import Table

EDGE_SLACK = 1e-12
"""A footprint flush with the table's edge is on the table even when rounding puts it a few ulps
over (e.g. a centre computed as edge + half a side, then tested as centre − half a side)."""
TOUCH_SLACK = 1e-12
"""Two squares overlap when their centres are closer than their half sides' sum less this, on both
axes: squares that only touch do not overlap."""


def on_table_axis(c, half, table: Table, axis: int) -> np.ndarray:
    """Where a footprint of half side ``half`` centred at coordinates ``c`` (along ``axis``) stays
    on the table: the one edge test every footprint check uses."""
    lo, hi = _bounds(table)[axis]
    return (c - half >= lo) & (c + half <= hi)


def _bounds(table: Table) -> tuple[tuple[float, float], tuple[float, float]]:
    """Per axis, (``table.lo`` − EDGE_SLACK, ``table.hi`` + EDGE_SLACK): the edge test's bounds, once per
    table (the search tests thousands of placements against one)."""
    try:
        return _table_bounds(table)
    except TypeError:  # a table of unhashable sizes
        return _table_bounds.__wrapped__(table)


@lru_cache(maxsize=64)
def _table_bounds(table: Table) -> tuple[tuple[float, float], tuple[float, float]]:
    lo, hi = table.lo - EDGE_SLACK, table.hi + EDGE_SLACK
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def reach(size, other_sizes) -> np.ndarray:
    """Closest centre distance per axis at which two squares do not overlap (less TOUCH_SLACK)."""
    return (np.asarray(size, dtype=float) + np.asarray(other_sizes, dtype=float)) / 2.0 - TOUCH_SLACK


def footprint_fits(points, size: float, table: Table, others, other_sizes) -> np.ndarray:
    """Mask of ``points`` (N, 2) where a square prop of side ``size`` stays on the table and
    overlaps none of the ``others`` (K, 2) squares of sides ``other_sizes`` (K,).
    Squares that only touch do not overlap."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    half = size / 2.0
    on_table = on_table_axis(pts[:, 0], half, table, 0) & on_table_axis(pts[:, 1], half, table, 1)
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    if others.shape[0] == 0:
        return on_table
    gap = np.abs(pts[:, None, :] - others[None, :, :])  # (N, K, 2)
    overlap = np.all(gap < reach(size, other_sizes)[None, :, None], axis=2)
    return on_table & ~overlap.any(axis=1)


def disc_grid(centre, radius: float, cell: float) -> np.ndarray:
    """Centres of a square grid of side ``cell`` centred on ``centre`` whose centres lie in the
    disc of ``radius``. The grid is laid relative to the centre so that it moves with the scene."""
    n = int(np.ceil(radius / cell))
    steps = np.arange(-n, n + 1, dtype=float) * cell
    gx, gy = np.meshgrid(steps, steps, indexing="xy")
    offsets = np.stack([gx.ravel(), gy.ravel()], axis=1)
    keep = np.einsum("ij,ij->i", offsets, offsets) <= radius * radius
    return np.asarray(centre, dtype=float) + offsets[keep]


def grid_candidates(centre, radius: float, cell: float, size: float, table: Table, others, other_sizes
                    ) -> np.ndarray:
    """``disc_grid`` filtered by ``footprint_fits``, computed on the grid's rows and columns: a
    square overlaps another square iff its x and its y both come too close, so each test is a
    product of per-axis masks. Same points and same comparisons as the two functions composed."""
    return grid_lattice(centre, radius, cell, size, table, others, other_sizes)[0]


def grid_lattice(centre, radius: float, cell: float, size: float, table: Table, others, other_sizes
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``grid_candidates`` (N, 2), and each point's lattice index (N, 2) of ints: its offset from
    the centre in cells along x and y (for coarse-to-fine: a coarser lattice is the points whose
    indices are multiples of its step)."""
    x, y, i, j = grid_axes(centre, radius, cell, size, table, others, other_sizes)
    return np.stack([x, y], axis=1), np.stack([i, j], axis=1)


def grid_axes(centre, radius: float, cell: float, size: float, table: Table, others, other_sizes
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``grid_lattice``'s points as four arrays (N,): x, y and the lattice indices i, j."""
    keep, xy, n = grid_mask(centre, radius, cell, size, table, others, other_sizes)
    jj, ii = np.nonzero(keep)
    return xy[0][ii], xy[1][jj], ii - n, jj - n


def grid_mask(centre, radius: float, cell: float, size: float, table: Table, others, other_sizes
              ) -> tuple[np.ndarray, np.ndarray, int]:
    """The grid of ``grid_lattice`` as a mask over the square of its 2n + 1 rows (y) and columns (x):
    (mask [row, column], the columns' x and the rows' y (2, 2n + 1), n). Its points, row by row, are
    ``grid_lattice``'s in its order (lattice index i = column − n, j = row − n): the same points from
    ``_free_mask``'s comparisons, both axes at once, for a caller where each numpy call counts (PIHR's
    placement)."""
    c = np.asarray(centre, dtype=float).reshape(2, 1)
    n = math.ceil(radius / cell)
    steps = np.arange(-n, n + 1) * cell  # as float(index) * cell
    sq = steps ** 2
    keep = sq[None, :] + sq[:, None] <= radius * radius  # [row j (y), col i (x)]
    xy = c + steps  # (2, L): the columns' x, the rows' y
    half = size / 2.0
    lo_x, lo_y = float(table.origin[0]), float(table.origin[1])
    bounds = np.array([[lo_x - EDGE_SLACK, lo_x + float(table.size[0]) + EDGE_SLACK],
                       [lo_y - EDGE_SLACK, lo_y + float(table.size[1]) + EDGE_SLACK]])  # ``on_table_axis``'s
    on = (xy - half >= bounds[:, :1]) & (xy + half <= bounds[:, 1:])
    keep &= on[1][:, None] & on[0][None, :]
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    if others.shape[0]:
        near = np.abs(xy[:, None, :] - others.T[:, :, None]) < reach(size, other_sizes)[:, None]  # (2, K, L)
        keep &= ~(near[1].T @ near[0])  # overlapping some prop on both axes (bool matmul: or of ands)
    return keep, xy, n


def on_lattice(ij: np.ndarray, step: int) -> np.ndarray:
    """Mask of the lattice indices ``ij`` (N, 2) that lie on the lattice of ``step`` cells."""
    return np.all(ij % step == 0, axis=1)


def near_any(ij: np.ndarray, centres: np.ndarray, reach_cells: int) -> np.ndarray:
    """Mask of the lattice indices ``ij`` (N, 2) within ``reach_cells`` of one of ``centres`` (C, 2)
    on both axes (Chebyshev distance, in cells)."""
    if centres.shape[0] == 0:
        return np.zeros(ij.shape[0], dtype=bool)
    return (np.abs(ij[:, None, :] - centres[None, :, :]).max(axis=2) <= reach_cells).any(axis=1)


def _free_mask(xs: np.ndarray, ys: np.ndarray, size: float, table: Table, others, other_sizes) -> np.ndarray:
    """[row (y), col (x)] mask of the grid points xs × ys where the prop fits (``footprint_fits``
    on the grid, from per-axis tests: squares overlap iff they overlap on both axes)."""
    half = size / 2.0
    keep = on_table_axis(ys, half, table, 1)[:, None] & on_table_axis(xs, half, table, 0)[None, :]
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    if others.shape[0]:
        r = reach(size, other_sizes)  # (K,)
        near_x = np.abs(xs[None, :] - others[:, 0, None]) < r[:, None]  # (K, cols)
        near_y = np.abs(ys[None, :] - others[:, 1, None]) < r[:, None]  # (K, rows)
        keep &= ~((near_y.T.astype(np.int32) @ near_x.astype(np.int32)) > 0)
    return keep


def nearest_free_location(target, size: float, table: Table, others, other_sizes, step: float
                          ) -> tuple[np.ndarray, bool]:
    """The place nearest ``target`` where the prop fits, searched on a grid of ``step`` laid from
    the target clamped onto the table (with the table's feasible edges added, so that a place
    flush against an edge or a prop is found). Returns (location, found); when nothing fits (the
    table is full), the clamped target and ``found`` False: the caller never fails."""
    target = np.asarray(target, dtype=float)
    half = size / 2.0
    lo, hi = table.lo + half, table.hi - half
    if np.any(lo > hi):  # the prop is larger than the table
        return (table.lo + table.hi) / 2.0, False
    clamped = np.clip(target, lo, hi)
    axes = []
    others_arr = np.asarray(others, dtype=float).reshape(-1, 2)
    reach_o = (size + np.asarray(other_sizes, dtype=float).reshape(-1)) / 2.0
    for a in range(2):
        n_lo = int(np.ceil((clamped[a] - lo[a]) / step))
        n_hi = int(np.ceil((hi[a] - clamped[a]) / step))
        coords = clamped[a] + np.arange(-n_lo, n_hi + 1) * step
        # flush positions: against the table's edges and against each other prop's sides
        flush = np.concatenate([[lo[a], hi[a]], others_arr[:, a] - reach_o, others_arr[:, a] + reach_o])
        coords = np.unique(np.clip(np.concatenate([coords, flush]), lo[a], hi[a]))
        axes.append(coords)
    xs, ys = axes
    keep = _free_mask(xs, ys, size, table, others, other_sizes)
    if not keep.any():
        return clamped, False
    d2 = (xs[None, :] - target[0]) ** 2 + (ys[:, None] - target[1]) ** 2
    d2 = np.where(keep, d2, np.inf)
    j, i = np.unravel_index(int(np.argmin(d2)), d2.shape)
    return np.array([xs[i], ys[j]]), True
