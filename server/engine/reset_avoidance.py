"""PR, the reset avoidance of a placement (docs/design.md §6), for many candidates at once, by exact pruning.

For candidate n the next redirection starts with the real hand at ``start_n`` and the virtual hand
at ``from_virtual``. A pair (prop k, object m) counts when its midpoint lies within R of the start
pair's midpoint; it is good when the redirection p = P'_k − start_n, v = V'_m − from_virtual needs
no reset. PR is the weighted share of good pairs among those that count.

The dense form tests every (prop, object, candidate) triple. Here the candidates are grouped in
b × b tiles of their starts (b strips of equal count by y, each cut in b of equal count by x; about
``TILE_CANDIDATES`` to a tile, b ≤ ``MAX_TILES_PER_SIDE``), and each (tile, pair) is first
classified from the tile's centre and radius, with no loop over tiles or candidates:

- in the region for every candidate of the tile, in none, or maybe;
- a good redirection for every candidate of the tile (angle, gain and the ε rule all pass with a
  margin), for none, or maybe.

A (tile, pair) sure for the whole tile adds its weight to the tile's sums at once; only the
"maybe" ones are tested against each candidate of the tile, with the dense form's own
floating-point expressions, so every boolean is the dense form's. The margins are far above the
rounding of those expressions (1e-9 relative and more), so a sure class never disagrees with the
exact test. Only the order of the weighted sums differs from the dense form (by rounding, ~1e-16).
Small problems (pairs × candidates ≤ ``DENSE_MAX``) take the dense form, which is then faster:
the pruning's fixed cost (~100 numpy calls) is only repaid on many entries, e.g. a full 3 cm grid
(300–1 300 candidates) against hundreds of pairs. Nothing is cached between decisions (the layout,
the frame and the pair set change with each one) and no pair is sampled: the pruning is exact.
"""

from __future__ import annotations

import numpy as np

from pihr.server.engine import kernels
from pihr.server.engine.gains import EPS, Thresholds

TILE_CANDIDATES = 24
"""About this many candidates to a tile."""
MAX_TILES_PER_SIDE = 8
DENSE_MAX = 150_000
"""Up to this many (pair, candidate) entries, every triple is tested (the dense form)."""
ANGLE_MARGIN = 1e-5
"""Radians: a (tile, pair) is sure about the angle test only this far from θ_T or more."""
LENGTH_MARGIN = 1e-6
"""Relative: a (tile, pair) is sure about the gain test only this far from its bound or more."""
ANGLE_PRUNE = 1e-3
"""Radians: the angle test is classified per tile only for θ_T in [this, π − this] (else it is
tested per candidate), where the margin above is surely wider than its rounding."""


def reset_avoidance(candidates, shift_real, from_virtual, props, objects, weights,
                    r_region: float, thresholds: Thresholds, eps: float = EPS) -> np.ndarray:
    """PR per candidate (N,) for a placement (docs/design.md §6).

    The next redirection starts from the pair (candidate + ``shift_real``, ``from_virtual``):
    shift 0 and the virtual target for the placed pair itself, or the offset to a rest point.
    Over every pair (prop P' in ``props`` (K', 2), object V' in ``objects`` (M', 2)) whose
    midpoint lies within R of that pair's midpoint, PR is the ``weights``-weighted fraction whose
    redirection (→P', →V') needs no reset; 0 when no pair counts. ``weights`` is (M',) or (K', M').

    Computed by exact pruning (this module's docstring): the dense form's tests, on the few
    (pair, candidate) entries that the tiles leave in doubt. The same as
    ``ResetAvoidance(shift_real, …)(candidates)``, which a caller scoring several candidate sets
    against one layout builds once."""
    return ResetAvoidance(shift_real, from_virtual, props, objects, weights, r_region, thresholds, eps)(candidates)


class ResetAvoidance:
    """PR's candidate-independent part, built once per layout: over every (prop, object) pair its
    weight, midpoint, region right-hand side, P'·v, and per object v, |v|², the gain bounds and
    the angle test's factor. Calling it with candidates (N, 2) gives ``reset_avoidance``'s values,
    from the same floating-point expressions."""

    def __init__(self, shift_real, from_virtual, props, objects, weights, r_region: float,
                 thresholds: Thresholds, eps: float = EPS) -> None:
        props = np.asarray(props, dtype=float).reshape(-1, 2)
        objects = np.asarray(objects, dtype=float).reshape(-1, 2)
        self.k, self.m = k, m = props.shape[0], objects.shape[0]
        self.empty = k == 0 or m == 0
        self.props, self.thresholds, self.eps, self.r_region = props, thresholds, eps, float(r_region)
        self.shift = np.asarray(shift_real, dtype=float)
        self.fv = fv = np.asarray(from_virtual, dtype=float)
        self.w = np.ascontiguousarray(np.broadcast_to(np.asarray(weights, dtype=float), (k, m))).reshape(-1)
        self.px0, self.py0 = props[:, 0, None], props[:, 1, None]
        self.v = v = objects - fv  # (M', 2) virtual moves V' − fv
        self.lv2 = lv2 = np.einsum("ij,ij->i", v, v)
        g2 = thresholds.translation ** 2
        self.cos_t = np.cos(np.radians(thresholds.angular_deg))
        self.pv = props @ v.T  # (K', M') P'·v
        self.vx, self.vy = np.ascontiguousarray(v.T)
        self.cvl = self.cos_t * np.sqrt(lv2)
        self.lv_lo, self.lv_hi = lv2 / g2, lv2 * g2
        self.pair_mid = pm = ((props[:, None, :] + objects[None, :, :]) / 2.0).reshape(-1, 2)  # (Q, 2)
        self.rhs = np.einsum("ij,ij->i", pm, pm) - self.r_region * self.r_region
        self.ax, self.ay = 2.0 * pm[:, 0], 2.0 * pm[:, 1]
        self.small_v = lv2 < eps * eps
        self.any_small_v = bool(self.small_v.any())
        # the dense form's broadcast views
        self.pv3 = self.pv[:, :, None]
        self.vx2, self.vy2 = self.vx[:, None], self.vy[:, None]
        self.cvl3 = self.cvl[None, :, None]
        self.lv_lo3, self.lv_hi3 = self.lv_lo[None, :, None], self.lv_hi[None, :, None]
        self.ax2, self.ay2, self.rhs2 = self.ax[:, None], self.ay[:, None], self.rhs[:, None]
        # the tiles' candidate-independent factors (``_Factors.pruned``) are built at their first use
        # (``tile_factors``): a decision whose lattices all take the dense form never needs them.

    def tile_factors(self) -> ResetAvoidance:
        """The tiles' factors (``pm_abs``, ``props_abs``, ``lv``, ``lv_max``, ``v_angle``), computed once, at
        the first pruned call; returns the layout."""
        if not hasattr(self, "v_angle"):
            self.pm_abs = float(np.abs(self.pair_mid).max())
            self.props_abs = float(np.abs(self.props).max())
            self.lv = np.sqrt(self.lv2)
            self.lv_max = float(self.lv.max())
            self.v_angle = np.arctan2(self.vy, self.vx)
        return self

    def __call__(self, candidates) -> np.ndarray:
        cand = np.asarray(candidates, dtype=float).reshape(-1, 2)
        return self.of_xy(*np.ascontiguousarray(cand.T))

    def of_xy(self, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
        """PR of the candidates of coordinates ``cx``, ``cy`` (N,) each."""
        n = cx.shape[0]
        if n == 0 or self.empty:
            return np.zeros(n)
        kern = kernels.get()
        if kern is not None:  # the compiled dense form (kernels.py), every triple in one call
            out = np.empty(n)
            kern.pr(np.ascontiguousarray(cx, dtype=float), np.ascontiguousarray(cy, dtype=float), *self._flat(), out)
            return out
        f = _Factors(None, layout=self, xy=(cx, cy))
        count, good = f.dense() if self.k * self.m * n <= DENSE_MAX else f.pruned()
        some = count > 0  # the weights are finite, so that good / count is too where count > 0
        return np.where(some, good / np.where(some, count, 1.0), 0.0)

    def _flat(self) -> tuple:
        """The kernel's arguments after the candidates (``kernels._pr``), built at its first use."""
        if not hasattr(self, "_kernel_args"):
            c = np.ascontiguousarray
            self._kernel_args = (float(self.shift[0]), float(self.shift[1]), float(self.fv[0]), float(self.fv[1]),
                                 c(self.props[:, 0]), c(self.props[:, 1]), c(self.pv.reshape(-1)), c(self.vx),
                                 c(self.vy), c(self.cvl), c(self.lv_lo), c(self.lv_hi), bool(self.thresholds.two_sided),
                                 c(self.small_v), c(self.ax), c(self.ay), c(self.rhs), c(self.w),
                                 float(self.eps * self.eps))
        return self._kernel_args


class _Factors:
    """The per-axis factors of the tests, each computed exactly as the dense form computes it:
    per (prop, candidate) row r = k·N + n, per object m, per pair q = k·M' + m, per candidate n.
    The candidate-independent ones are the layout's (:class:`ResetAvoidance`, built here when not
    given)."""

    def __init__(self, cand, shift_real=None, from_virtual=None, props=None, objects=None, weights=None,
                 r_region=None, thresholds=None, eps=EPS, layout: ResetAvoidance | None = None, xy=None):
        if layout is None:
            layout = ResetAvoidance(shift_real, from_virtual, props, objects, weights, r_region, thresholds, eps)
        if xy is None:
            xy = np.ascontiguousarray(np.asarray(cand, dtype=float).reshape(-1, 2).T)
        a = self.layout = layout
        self.n, self.k, self.m = xy[0].shape[0], a.k, a.m
        self.props, self.thresholds, self.eps, self.r_region = a.props, a.thresholds, a.eps, a.r_region
        self.fv, self.w, self.v, self.lv2, self.cos_t, self.pv = a.fv, a.w, a.v, a.lv2, a.cos_t, a.pv
        self.vx, self.vy, self.cvl, self.lv_lo, self.lv_hi = a.vx, a.vy, a.cvl, a.lv_lo, a.lv_hi
        self.pair_mid, self.rhs, self.ax, self.ay, self.small_v = a.pair_mid, a.rhs, a.ax, a.ay, a.small_v
        # the starts (candidate + shift) and the start pairs' midpoints, by coordinate
        self.sx = sx = xy[0] + a.shift[0]
        self.sy = sy = xy[1] + a.shift[1]
        self.px = a.px0 - sx  # (K', N) real moves P' − start
        self.py = a.py0 - sy
        self.lp2 = self.px * self.px + self.py * self.py
        self.mx = (sx + a.fv[0]) / 2.0
        self.my = (sy + a.fv[1]) / 2.0
        self.mm = self.mx * self.mx + self.my * self.my
        self.small_p = self.lp2 < a.eps * a.eps

    @property
    def start(self) -> np.ndarray:
        """(N, 2) the starts."""
        return np.stack([self.sx, self.sy], axis=1)

    # ---- the dense form: every triple --------------------------------------------------------------
    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        t, n, a = self.thresholds, self.n, self.layout
        dot = a.pv3 - (a.vx2 * self.sx + a.vy2 * self.sy)[None, :, :]
        lp2_ = self.lp2[:, None, :]
        ok = (dot >= np.sqrt(self.lp2)[:, None, :] * a.cvl3) & (lp2_ >= a.lv_lo3)
        if t.two_sided:
            ok &= lp2_ <= a.lv_hi3
        if a.any_small_v or self.small_p.any():
            degenerate = self.small_p[:, None, :] | self.small_v[None, :, None]
            ok = np.where(degenerate, self.small_p[:, None, :] & self.small_v[None, :, None], ok)
        inside = (a.ax2 * self.mx + a.ay2 * self.my) >= (a.rhs2 + self.mm)  # (Q, N)
        return self.w @ inside, self.w @ (inside & ok.reshape(-1, n))

    # ---- exact tests on listed entries ---------------------------------------------------------------
    def inside(self, q: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The region test of pair q for candidate c."""
        return (self.ax[q] * self.mx[c] + self.ay[q] * self.my[c]) >= (self.rhs[q] + self.mm[c])

    def ok(self, q: np.ndarray, c: np.ndarray) -> np.ndarray:
        """No reset for the redirection of pair q from candidate c, object q's moving (not within ε)."""
        kk, mo = np.divmod(q, self.m)
        row = kk * self.n + c
        lp2 = self.lp2.reshape(-1)[row]
        keep = lp2 >= self.lv_lo[mo]
        if self.thresholds.two_sided:
            keep &= lp2 <= self.lv_hi[mo]
        keep &= ~self.small_p.reshape(-1)[row]
        dot = self.pv.reshape(-1)[q] - (self.vx[mo] * self.sx[c] + self.vy[mo] * self.sy[c])
        return keep & (dot >= np.sqrt(lp2) * self.cvl[mo])

    # ---- tiles -----------------------------------------------------------------------------------
    def pruned(self) -> tuple[np.ndarray, np.ndarray]:
        """(count, good) per candidate, by tiles (the module's docstring)."""
        n = self.n
        t = self.thresholds
        self.layout.tile_factors()
        members, first, size = self._tiles(TILE_CANDIDATES)  # (T, S) candidate indices, n for padding
        nt = size.size
        order = members[members < n]  # the candidates, tile by tile
        start = self.start
        st = start[order]
        lo, hi = np.minimum.reduceat(st, first, axis=0), np.maximum.reduceat(st, first, axis=0)
        sc = (lo + hi) / 2.0  # (T, 2) tile centres (starts)
        rs = np.sqrt(np.maximum.reduceat(((st - np.repeat(sc, size, axis=0)) ** 2).sum(axis=1), first))  # (T,)
        # Region, per (tile, pair): the tile's midpoints lie within rs/2 of (sc + fv)/2.
        mc = (sc + self.fv) / 2.0
        rm = rs / 2.0
        dx = self.pair_mid[None, :, 0] - mc[:, 0, None]
        dy = self.pair_mid[None, :, 1] - mc[:, 1, None]
        d2 = dx * dx + dy * dy  # (T, Q)
        scale = 1.0 + max(self.layout.pm_abs, float(np.abs(mc).max()) + float(rm.max()),
                          abs(self.r_region))
        margin = 1e-9 * scale * scale
        inner = np.maximum(self.r_region - rm, 0.0)
        reg_in = (d2 <= (inner * inner - margin)[:, None]) & (self.r_region > rm)[:, None]
        outer = self.r_region + rm
        reg_maybe = ~reg_in & (d2 <= (outer * outer + margin)[:, None])
        count = np.zeros((nt, members.shape[1]))
        count += (reg_in @ self.w)[:, None]
        ext = _Padded(self, members)
        et, eq = np.nonzero(reg_maybe)
        if et.size:
            inside = ext.inside(eq, et)
            tiles, starts = _segments(et)
            count[tiles] += np.add.reduceat(inside * self.w[eq][:, None], starts, axis=0)
        valid = members < n
        out_count = np.zeros(n)
        out_count[members[valid]] = count[valid]
        # No reset, per (tile, prop, object): from a start of the tile the real move is p_c ± rs.
        pcx = self.props[None, :, 0] - sc[:, 0, None]  # (T, K')
        pcy = self.props[None, :, 1] - sc[:, 1, None]
        lpc = np.hypot(pcx, pcy)
        p_lo, p_hi = lpc - rs[:, None], lpc + rs[:, None]
        lv = self.layout.lv
        g = t.translation
        lam = LENGTH_MARGIN
        mover = ~self.small_v
        len_pass = p_lo[:, :, None] >= (lv / g * (1.0 + lam))[None, None, :]
        len_fail = p_hi[:, :, None] < (lv / g * (1.0 - lam))[None, None, :]
        if t.two_sided:
            len_pass &= p_hi[:, :, None] <= (lv * g * (1.0 - lam))[None, None, :]
            len_fail |= p_lo[:, :, None] > (lv * g * (1.0 + lam))[None, None, :]
        clear = (p_lo >= self.eps * (1.0 + lam))[:, :, None]  # no real move within ε in the tile
        theta = float(np.radians(t.angular_deg))
        coord = 1.0 + max(self.layout.props_abs, float(np.abs(start).max()), self.layout.lv_max)
        # The dot test's rounding relative to |p||v| (|p| ≥ ε), as an angle near θ_T ∈ [ANGLE_PRUNE, π − it].
        delta = ANGLE_MARGIN + 100.0 * (256.0 * np.finfo(float).eps * coord / self.eps) / np.sin(ANGLE_PRUNE)
        if ANGLE_PRUNE <= theta <= np.pi - ANGLE_PRUNE:
            with np.errstate(divide="ignore", invalid="ignore"):
                beta = np.where(lpc > rs[:, None], np.arcsin(np.minimum(rs[:, None] / lpc, 1.0)), np.pi)  # (T, K')
            diff = np.abs(np.arctan2(pcy, pcx)[:, :, None] - self.layout.v_angle[None, None, :])
            alpha = np.minimum(diff, 2.0 * np.pi - diff)  # (T, K', M') the angle between p_c and v
            ang_pass = alpha + beta[:, :, None] <= theta - delta
            ang_fail = alpha - beta[:, :, None] > theta + delta
        else:
            ang_pass = ang_fail = np.zeros((1, 1, 1), dtype=bool)
        ok_pass = (ang_pass & len_pass & clear & mover).reshape(nt, -1)  # (T, Q)
        ok_fail = (ang_fail | len_fail | ~mover).reshape(nt, -1)
        sure_good = reg_in & ok_pass
        good_maybe = (reg_in | reg_maybe) & ~ok_fail & ~sure_good
        good = np.zeros((nt, members.shape[1]))
        good += (sure_good @ self.w)[:, None]
        # The (tile, pair) entries in doubt, each against the tile's row of candidates.
        et, eq = np.nonzero(good_maybe)
        if et.size:
            yes = ext.inside(eq, et) & ext.ok(eq, et)
            tiles, starts = _segments(et)
            good[tiles] += np.add.reduceat(yes * self.w[eq][:, None], starts, axis=0)
        out_good = np.zeros(n)
        out_good[members[valid]] = good[valid]
        return out_count, out_good + self._degenerate()

    def _tiles(self, per_tile: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidates in b × b tiles of equal size (±1): b strips by y, each cut in b by x. Returns
        the (T, S) candidate indices, tile by tile (n pads a short row), each tile's first index in
        the unpadded order, and its size."""
        n = self.n
        b = int(np.clip(np.round(np.sqrt(n / per_tile)), 1, MAX_TILES_PER_SIDE))
        if b == 1:
            return np.arange(n)[None, :], np.zeros(1, dtype=np.intp), np.array([n])
        by_y = np.argsort(self.sy, kind="stable")
        strip = np.empty(n, dtype=np.intp)
        strip[by_y] = np.arange(n) * b // n
        order = np.lexsort((self.sx, strip))  # by strip, then x (ties by index)
        strip_sorted = strip[order]
        strip_first = np.searchsorted(strip_sorted, np.arange(b))
        strip_len = np.diff(np.append(strip_first, n))
        pos = np.arange(n) - strip_first[strip_sorted]
        tile = strip_sorted * b + pos * b // strip_len[strip_sorted]
        first = np.concatenate([[0], np.flatnonzero(np.diff(tile)) + 1])
        size = np.diff(np.append(first, n))
        members = np.full((size.size, int(size.max())), n, dtype=np.intp)
        slot = np.arange(n) - np.repeat(first, size)
        members[np.repeat(np.arange(size.size), size), slot] = order
        return members, first, size

    def _degenerate(self) -> np.ndarray:
        """A prop on the start with an object at from_virtual: no move, no reset, a good pair."""
        still_p, still_v = np.flatnonzero(self.small_p), np.flatnonzero(self.small_v)
        if not (still_p.size and still_v.size):
            return np.zeros(self.n)
        kk, c = np.divmod(np.repeat(still_p, still_v.size), self.n)
        q = kk * self.m + np.tile(still_v, still_p.size)
        inside = self.inside(q, c)
        return np.bincount(c[inside], weights=self.w[q[inside]], minlength=self.n)


def _segments(et: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct values of a sorted index array and where each starts."""
    starts = np.concatenate([[0], np.flatnonzero(np.diff(et)) + 1])
    return et[starts], starts


class _Padded:
    """The per-candidate factors laid out by tile, (T, S), NaN in the padding (every test on NaN is
    false): an entry (pair q, tile t) then reads its tile's row at once."""

    def __init__(self, f: _Factors, members: np.ndarray):
        self.f = f
        padded = members.size > f.n

        def pad(a):
            return (np.append(a, np.nan) if padded else a)[members]

        self.mx, self.my, self.mm = pad(f.mx), pad(f.my), pad(f.mm)
        self.sx, self.sy = pad(f.sx), pad(f.sy)
        lp2, still = f.lp2, f.small_p
        if padded:
            lp2 = np.concatenate([lp2, np.full((f.k, 1), np.nan)], axis=1)
            still = np.concatenate([still, np.zeros((f.k, 1), dtype=bool)], axis=1)
        self.lp2 = lp2[:, members]  # (K', T, S)
        self.still = still[:, members]

    def inside(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(E, S): the region test of pair q for each candidate of tile t."""
        f = self.f
        return (f.ax[q, None] * self.mx[t] + f.ay[q, None] * self.my[t]) >= (f.rhs[q, None] + self.mm[t])

    def ok(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(E, S): no reset for pair q from each candidate of tile t, object q moving (not within ε)."""
        f = self.f
        kk, mo = np.divmod(q, f.m)
        lp2 = self.lp2[kk, t]
        keep = lp2 >= f.lv_lo[mo, None]
        if f.thresholds.two_sided:
            keep &= lp2 <= f.lv_hi[mo, None]
        keep &= ~self.still[kk, t]
        dot = f.pv.reshape(-1)[q, None] - (f.vx[mo, None] * self.sx[t] + f.vy[mo, None] * self.sy[t])
        return keep & (dot >= np.sqrt(lp2) * f.cvl[mo, None])
