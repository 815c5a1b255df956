"""Footprints on the table: where a prop may stand, and the nearest such place (DESIGN §6, §7)."""

from __future__ import annotations

import numpy as np

from .scene import Table


def footprint_fits(points, size: float, table: Table, others, other_sizes) -> np.ndarray:
    """Mask of ``points`` (N, 2) where a square prop of side ``size`` stays on the table and
    overlaps none of the ``others`` (K, 2) squares of sides ``other_sizes`` (K,).
    Squares that only touch do not overlap."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    half = size / 2.0
    on_table = np.all((pts - half >= table.lo) & (pts + half <= table.hi), axis=1)
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    if others.shape[0] == 0:
        return on_table
    reach = (size + np.asarray(other_sizes, dtype=float)) / 2.0  # (K,)
    gap = np.abs(pts[:, None, :] - others[None, :, :])  # (N, K, 2)
    overlap = np.all(gap < (reach - 1e-12)[None, :, None], axis=2)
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
    c = np.asarray(centre, dtype=float)
    n = int(np.ceil(radius / cell))
    steps = np.arange(-n, n + 1, dtype=float) * cell
    in_disc = steps[None, :] ** 2 + steps[:, None] ** 2 <= radius * radius  # [row j (y), col i (x)]
    xs, ys = c[0] + steps, c[1] + steps
    half = size / 2.0
    ok_x = (xs - half >= table.lo[0]) & (xs + half <= table.hi[0])
    ok_y = (ys - half >= table.lo[1]) & (ys + half <= table.hi[1])
    keep = in_disc & ok_y[:, None] & ok_x[None, :]
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    if others.shape[0]:
        reach = (size + np.asarray(other_sizes, dtype=float)) / 2.0 - 1e-12  # (K,)
        near_x = np.abs(xs[None, :] - others[:, 0, None]) < reach[:, None]  # (K, cols)
        near_y = np.abs(ys[None, :] - others[:, 1, None]) < reach[:, None]  # (K, rows)
        keep &= ~((near_y.T.astype(np.int32) @ near_x.astype(np.int32)) > 0)
    jj, ii = np.nonzero(keep)
    return np.stack([xs[ii], ys[jj]], axis=1)


def nearest_free_location(target, size: float, table: Table, others, other_sizes, step: float
                          ) -> tuple[np.ndarray, bool]:
    """The place nearest ``target`` where the prop fits, searched on a grid of ``step`` laid from
    the target and clamped onto the table. Returns (location, found); when the table is full
    (nothing fits), the target clamped onto the table, and ``found`` False: the caller never fails."""
    target = np.asarray(target, dtype=float)
    half = size / 2.0
    lo, hi = table.lo + half, table.hi - half
    if np.any(lo > hi):  # the prop is larger than the table
        return (table.lo + table.hi) / 2.0, False
    clamped = np.clip(target, lo, hi)
    # Offsets from the clamped target reaching every corner of the feasible box.
    reach = np.maximum(np.abs(clamped - lo), np.abs(hi - clamped))
    nx, ny = (np.ceil(reach / step)).astype(int)
    xs = clamped[0] + np.arange(-nx, nx + 1) * step
    ys = clamped[1] + np.arange(-ny, ny + 1) * step
    xs = np.clip(xs, lo[0], hi[0])
    ys = np.clip(ys, lo[1], hi[1])
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    ok = footprint_fits(pts, size, table, others, other_sizes)
    if not ok.any():
        return clamped, False
    pts = pts[ok]
    d2 = np.einsum("ij,ij->i", pts - target, pts - target)
    return pts[int(np.argmin(d2))], True
