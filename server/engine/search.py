"""Beam search over moves: the one core of the expected-reset and look-ahead planners and of the
simulator's oracle bound.

A *state* is what a sequence of decisions leaves behind: where every prop stands, and from which
(real, virtual) pair each user's next redirection starts. A *step* is one move (a pick, then a
placement) of a known user and object to a known target. Expanding a batch of B states by a step
scores every child — every (state, prop, placement candidate) — in one numpy pass: the resets of
the pick and of the placement (the engine's gain test, exactly as the session counts them), the
real hand's travel, and a heuristic for the pick after the step:

- the next pick known (its user and object): 1 if no prop then allows it without a reset, else 0;
- the next pick unknown: the expected value of the same, its user drawn from ``user_probs`` and
  its object uniformly from the objects that user may move (ownership; under every strategy a
  user's own objects weigh 1, docs/design.md §8), or by a task model's weights (docs/design.md
  §11);
- nothing after: 0.

Children are ranked by resets so far + heuristic, ties broken by the hand's travel (a lexicographic
tie-break: ``tie_travel`` per metre is far below the smallest step of the expected value); the
``per_prop`` best placements of each (state, prop) survive, and of those the ``width`` best. The
candidate sets are the engine's: any free prop for a pick (the redirection test, not a distance,
decides), and for a placement the centres of the ``cell`` grid within the state's own valid proxy
distance D of the target (docs/design.md §5–§6) where the prop fits, else the nearest free location.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from pihr.server.engine import kernels
from pihr.server.engine.gains import EPS, Thresholds, gains, gains_of_moves, needs_reset, passes, reset_and_length_of
from pihr.server.engine.gains import reset_and_length_xy as reset_and_length
from pihr.server.engine.geometry import nearest_free_location, on_table_axis, reach
from pihr.server.engine.scene import Table
from pihr.server.engine.scene_parameters import valid_proxy_distances
from pihr.server.engine.settings import Budget, EngineSettings


@dataclass(frozen=True)
class Problem:
    """What stays fixed while the search runs."""

    table: Table
    sizes: np.ndarray
    """(K,) footprint sides of the props."""
    reset_points: np.ndarray
    """(U, 2) each user's reset point."""
    rest_points: np.ndarray
    """(U, 2) each user's rest point; NaN rows for users without one."""
    may_move: np.ndarray
    """(U, M) the objects each user may pick."""
    thresholds: Thresholds
    settings: EngineSettings


@dataclass(frozen=True)
class Step:
    """One move to decide: ``user`` moves object ``obj`` (positions ``objects`` before the move,
    ``kept`` those on the board) to ``target``."""

    user: int
    obj: int
    target: np.ndarray
    objects: np.ndarray
    kept: np.ndarray
    prop: int | None = None
    """The prop already picked: only the placement is decided (its pick costs nothing here)."""
    available: np.ndarray | None = None
    """(K,) the props that may be picked (None: all)."""


@dataclass(frozen=True)
class NextMoves:
    """The moves the pick after a step may start, with their targets (a task model's, docs/design.md §11):
    move ``t`` takes object ``obj[t]`` to ``targets[t]``, per user with chance ``weights[u, t]`` (rows
    summing to 1, or all 0)."""

    obj: np.ndarray
    """(T,) object indices."""
    targets: np.ndarray
    """(T, 2)."""
    weights: np.ndarray
    """(U, T)."""

    def translated(self, delta) -> NextMoves:
        return NextMoves(self.obj, self.targets + np.asarray(delta, dtype=float), self.weights)


@dataclass(frozen=True)
class NextPick:
    """What the heuristic knows of the pick after a step."""

    user_probs: np.ndarray
    """(U,) the chance that each user picks next."""
    objects: np.ndarray
    """(M, 2) object positions after the step."""
    kept: np.ndarray
    obj: int | None = None
    """The next object, when known."""
    weights: np.ndarray | None = None
    """(U, M) the chance of each object, per user, when not known (a task model's); None: uniform over the
    objects the user may move."""
    moves: NextMoves | None = None
    """The next moves with their targets, when a task model knows them (the object not known): the
    heuristic is then the chance that the next move needs a reset, at its pick or at its placement
    (``place_possible``), in place of ``weights``."""


@dataclass
class Beam:
    """B states."""

    props: np.ndarray
    """(B, K, 2)."""
    real: np.ndarray
    """(B, U, 2) where each user's next redirection starts: the real hand…"""
    virtual: np.ndarray
    """… and the virtual hand."""
    resets: np.ndarray
    """(B,) resets so far."""
    travel: np.ndarray
    """(B,) the real hands' travel so far (m)."""
    key: np.ndarray = field(default_factory=lambda: np.zeros(1))
    """(B,) the rank of each state: resets + heuristic + tie-break."""

    @classmethod
    def start(cls, props, real, virtual) -> Beam:
        return cls(np.asarray(props, dtype=float)[None].copy(), np.asarray(real, dtype=float)[None].copy(),
                   np.asarray(virtual, dtype=float)[None].copy(), np.zeros(1), np.zeros(1))

    @property
    def size(self) -> int:
        return int(self.resets.shape[0])


@dataclass
class Level:
    """How the states of one level came from the previous one (for reading the best path back)."""

    parent: np.ndarray
    prop: np.ndarray
    location: np.ndarray
    pick_reset: np.ndarray
    place_reset: np.ndarray
    fallback: np.ndarray
    """0: a grid point; 1: the nearest free location; 2: none, the table is full (docs/design.md §6)."""
    candidates: np.ndarray | None = None
    """The placement candidates of the first state's chosen prop (first level only, for display)."""
    children: int = 0
    """How many children were scored (the work of the level, with the scene's size)."""


FALLBACKS = (None, "nearest_free_location", "table_full")

SCORER = True
"""The search's fast path: the heuristic's per-expansion tables (``_NextPickTables``) built once per
expansion and laid out (objects, props, children); the cone of a placement enumerated row by row; the
placement's reset test taking arccos only near θ_T (``gains.reset_and_length_xy``); the children scored
in two batches (the least lower bounds, then those that can still enter) and the next beam chosen among
those at or below the width-th best. False: the plain path, each piece as it was before (the heuristic
laid out (children, props, objects), the cone in its box, ``gains_of_moves`` and ``needs_reset``, the
children scored in doubling chunks in order of their lower bound, the next beam chosen among all). The
same decisions (``tests/engine/test_fixed_cost.py``; ``bench/kernels.py`` times both)."""


@dataclass(frozen=True)
class Choice:
    prop: int
    location: np.ndarray
    pick_reset: bool
    place_reset: bool
    fallback: str | None = None
    """``nearest_free_location`` or ``table_full`` where no grid point fitted."""


@dataclass(frozen=True)
class Path:
    """The best sequence of decisions found, and what it costs."""

    choices: tuple[Choice, ...]
    resets: int
    key: float
    """resets + the heuristic after the last step + tie-break."""
    travel: float
    candidates: np.ndarray | None = None
    levels: int = 0
    """Steps searched: all of them, unless the budget cut the search."""
    cut: bool = False
    """Whether the decision budget stopped the search before its last step."""


def _dist(a, b) -> np.ndarray:
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return np.hypot(d[..., 0], d[..., 1])


def _grid_offsets(radius: float, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """The ``cell`` grid centred on the origin, within ``radius``: offsets (G, 2) and |offset|² (G,),
    in the order ``geometry.grid_candidates`` gives them (rows of y, then x)."""
    n = int(np.ceil(radius / cell))
    steps = np.arange(-n, n + 1, dtype=float) * cell
    r2 = steps[None, :] ** 2 + steps[:, None] ** 2
    jj, ii = np.nonzero(r2 <= radius * radius)
    return np.stack([steps[ii], steps[jj]], axis=1), r2[jj, ii]


def _fits(problem: Problem, locs: np.ndarray, props: np.ndarray, pb: np.ndarray, pk: np.ndarray) -> np.ndarray:
    """(P, G) where prop ``pk`` of state ``pb`` fits at ``locs`` (G, 2), the state's other props
    standing: the comparisons of ``geometry.footprint_fits``."""
    table, sizes = problem.table, problem.sizes
    half = sizes[pk, None] / 2.0  # (P, 1)
    lx, ly = np.array(locs[:, 0]), np.array(locs[:, 1])  # contiguous: the long inner axis
    fits = on_table_axis(lx, half, table, 0) & on_table_axis(ly, half, table, 1)
    q = props[pb]  # (P, Kq, 2)
    r = reach(sizes[pk, None], sizes[None, :])[:, :, None]  # (P, Kq, 1)
    near = (np.abs(lx - q[:, :, 0, None]) < r) & (np.abs(ly - q[:, :, 1, None]) < r)  # (P, Kq, G)
    near[np.arange(pb.size), pk] = False  # its own old place
    return fits & ~np.logical_or.reduce(near, axis=1)


def _cone_cells(problem: Problem, props: np.ndarray, allowed: np.ndarray, target: np.ndarray,
                move_v: np.ndarray, d_valid: np.ndarray, cell: float):
    """The reset-free placements on the ``cell`` grid laid on the target, for every allowed
    (state, prop): the grid points within the state's D of the target where the prop fits and the
    redirection (prop → point, object → target) passes the thresholds. Enumerated in the bounding
    box of that cone of real moves (a fixed shape, moved to each prop) instead of testing the whole
    disc: the same points, a fraction of the work. Returns (state, prop, point) arrays."""
    th = problem.thresholds
    length = float(np.hypot(*move_v))
    g, half_angle = th.translation, np.radians(th.angular_deg)
    if length < EPS:
        # The object goes nowhere: the one reset-free placement is the prop put back where it
        # stands (no real move either, docs/design.md §2), on the grid or not.
        pb, pk = np.nonzero(allowed)
        return pb, pk, props[pb, pk].copy()
    # Bounding box of {w: angle(w, v) ≤ θ_T, |v|/g_T ≤ |w| ≤ g_T|v|} (two-sided; one-sided the
    # outer arc is the table's diagonal, as no real move on the table is longer): its two arcs
    # and, where the angular range crosses an axis, the arcs' extreme points.
    outer = g if th.two_sided else max(g, (float(np.hypot(*problem.table.size)) + 2 * cell) / length)
    base = np.arctan2(move_v[1], move_v[0])
    angles = np.concatenate([_fan(half_angle) + base,
                             _AXES[np.abs((_AXES - base + np.pi) % (2 * np.pi) - np.pi) <= half_angle]])  # _wrap's
    radii = np.array([length / g, length * outer])
    pts = radii[:, None, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)[None]
    lo, hi = pts.reshape(-1, 2).min(axis=0), pts.reshape(-1, 2).max(axis=0)
    # Only the (state, prop) pairs whose cone reaches the disc: the cone lies within ρ of the
    # ideal point prop + v, which is |prop − object| from the target.
    rho = length * max(abs(outer * np.exp(1j * half_angle) - 1.0), abs(np.exp(1j * half_angle) / g - 1.0))
    ideal = props + move_v - target
    reach_ok = np.hypot(ideal[..., 0], ideal[..., 1]) <= d_valid[:, None] + rho + 2 * cell
    pb, pk = np.nonzero(allowed & reach_ok)
    # Each pair's box of grid indices around the target (the cone's box and a cell more), cut to the
    # disc's square: every point of the disc that passes lies in it.
    n = int(np.ceil(float(d_valid.max()) / cell))
    first = np.maximum(np.floor((props[pb, pk] - target + lo) / cell).astype(int) - 1, -n)  # (P, 2)
    last = np.minimum(np.ceil((props[pb, pk] - target + hi) / cell).astype(int) + 1, n)
    size = np.maximum((last - first + 1).max(axis=0, initial=0), 0)
    if SCORER and half_angle < CONE_ROWS_MAX_ANGLE and pb.size * int(size[0]) * int(size[1]) > CONE_ROWS_MIN_BOX:
        return _cone_rows(problem, props, pb, pk, first, last, target, move_v, d_valid, cell, base, half_angle)
    start = np.minimum(first, n + 1 - size)
    # The box's rows (y) and columns (x) per pair: the table, the disc and the cone are tested on
    # them and broadcast to (P, rows, cols), never materialising the box's points.
    ox = (start[:, 0, None] + np.arange(size[0])) * cell  # (P, cols) offsets from the target
    oy = (start[:, 1, None] + np.arange(size[1])) * cell  # (P, rows)
    x, y = target[0] + ox, target[1] + oy
    table, sizes = problem.table, problem.sizes
    half = (sizes[pk] / 2.0)[:, None]
    ok_x = on_table_axis(x, half, table, 0)
    ok_y = on_table_axis(y, half, table, 1)
    ok = (ok_y[:, :, None] & ok_x[:, None, :]
          & (ox[:, None, :] ** 2 + oy[:, :, None] ** 2 <= (d_valid[pb] ** 2)[:, None, None]))
    q = props[pb, pk]
    ok &= passes((x - q[:, 0, None])[:, None, :], (y - q[:, 1, None])[:, :, None], move_v[0], move_v[1], th)
    pp, jy, jx = np.nonzero(ok)
    return _free_cells(problem, props, pb[pp], pk[pp], np.stack([x[pp, jx], y[pp, jy]], axis=1))


CONE_ROWS_MAX_ANGLE = np.radians(80.0)
CONE_ROWS_MIN_BOX = 4000
"""``_cone_cells`` enumerates a cone of half-angle below ``CONE_ROWS_MAX_ANGLE`` row by row (its cells in
each row lie in one interval) when its boxes hold more than this many cells; else, or a wider cone, in
its box (fewer numpy calls). The same points either way."""


def _cone_rows(problem: Problem, props, pb, pk, first, last, target, move_v, d_valid, cell: float, base: float,
               half_angle: float):
    """``_cone_cells``'s points, enumerated row by row: in each row of a pair's box, only the columns
    between the cone's two sides (widened by 10⁻⁶ rad and a cell) and within the disc (and a cell) are
    tested, with the box method's own expressions, in its order (pair, row, column). Those intervals
    hold every point that passes, so the same points come out, from about as many tests as there are."""
    th = problem.thresholds
    rows = np.maximum(last[:, 1] - first[:, 1] + 1, 0)  # (P,)
    r_max = int(rows.max(initial=0))
    j = first[:, 1, None] + np.arange(r_max)  # (P, R) row indices (past a pair's last: no columns)
    live = np.arange(r_max) < rows[:, None]
    qrel = props[pb, pk] - target  # (P, 2) the props, from the target
    yrel = j * cell - qrel[:, 1, None]  # (P, R) the row's y from the prop
    lo = np.full(j.shape, -np.inf)
    hi = np.full(j.shape, np.inf)
    # The cone's sides d1 (counter-clockwise) and d2: a point p lies between them iff d1 × p ≤ 0 ≤ d2 × p,
    # i.e. d1y·x ≥ d1x·y and d2y·x ≤ d2x·y, each a half-line of x (none where the side runs along the row).
    for angle, below in ((base + half_angle + 1e-6, True), (base - half_angle - 1e-6, False)):
        dx, dy = np.cos(angle), np.sin(angle)
        if abs(dy) > 1e-9:
            bound = dx * yrel / dy
            if (dy > 0) == below:
                lo = np.maximum(lo, bound)
            else:
                hi = np.minimum(hi, bound)
    # in the disc of the largest D (and the state's own, tested below)
    half_chord = np.sqrt(np.maximum(float(d_valid.max()) ** 2 - (j * cell) ** 2, 0.0))
    lo = np.maximum(lo + qrel[:, 0, None], -half_chord)
    hi = np.minimum(hi + qrel[:, 0, None], half_chord)
    i_lo = np.maximum(np.floor(lo / cell).astype(int) - 1, first[:, 0, None])  # lo, hi: finite (the chord)
    i_hi = np.minimum(np.ceil(hi / cell).astype(int) + 1, last[:, 0, None])
    count = np.where(live, np.maximum(i_hi - i_lo + 1, 0), 0).reshape(-1)
    total = int(count.sum())
    line = np.repeat(np.arange(count.size), count)  # (C,) each point's (pair, row)
    col = np.repeat(i_lo.reshape(-1) - np.cumsum(count) + count, count) + np.arange(total)
    pair = line // max(r_max, 1)
    ox = col * cell  # offsets from the target, as the box method's
    oy = j.reshape(-1)[line] * cell
    x, y = target[0] + ox, target[1] + oy
    table, sizes = problem.table, problem.sizes
    half = (sizes[pk] / 2.0)[pair]
    ok = (on_table_axis(y, half, table, 1) & on_table_axis(x, half, table, 0)
          & (ox ** 2 + oy ** 2 <= (d_valid[pb] ** 2)[pair]))
    ok &= passes(x - props[pb, pk, 0][pair], y - props[pb, pk, 1][pair], move_v[0], move_v[1], th)
    pair = pair[ok]
    return _free_cells(problem, props, pb[pair], pk[pair], np.stack([x[ok], y[ok]], axis=1))


def _free_cells(problem: Problem, props, bb, kk, at):
    """The placements (state ``bb``, prop ``kk``, point ``at``) where the prop clears its state's other
    props (``geometry.footprint_fits``'s comparisons)."""
    sizes = problem.sizes
    # laid out (props, placements): the placements on the long inner axis
    r = reach(sizes[:, None], sizes[kk][None, :])  # (Kq, C)
    near = ((np.abs(at[:, 0] - props[:, :, 0].T[:, bb]) < r) & (np.abs(at[:, 1] - props[:, :, 1].T[:, bb]) < r))
    near[kk, np.arange(bb.size)] = False  # its own old place
    free = ~np.logical_or.reduce(near, axis=0)
    return bb[free], kk[free], at[free]


_AXES = np.arange(-4, 5) * (np.pi / 2)


@lru_cache(maxsize=64)
def _fan(half_angle: float) -> np.ndarray:
    """``np.linspace(-half_angle, half_angle, 33)``: the cone's sampled directions, once per threshold."""
    fan = np.linspace(-half_angle, half_angle, 33)
    fan.flags.writeable = False
    return fan


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


class Placing:
    """Whether a prop picked at p as a proxy of the object at o may be put down for the target t without a
    reset: two necessary conditions for some point within ``d`` of the target (the placement's candidates,
    docs/design.md §6) to pass the gain test from the prop: the disc meets the cone about the virtual move's
    direction (θ_T), and it reaches |v| / g_T from the prop (and within g_T·|v| two-sided). Each in closed
    form, the move's side computed once (``__init__``: objects and targets, any shape), the prop's per call
    (``at``). Together not sufficient near the cone's corners, and the table's edges and the other props'
    footprints are not looked at: an optimistic heuristic's test, as the next pick's is (it never refuses a
    placement the disc allows)."""

    def __init__(self, ox, oy, tx, ty, thresholds: Thresholds, eps: float = EPS) -> None:
        self.tx, self.ty = np.asarray(tx, dtype=float), np.asarray(ty, dtype=float)
        vx, vy = self.tx - ox, self.ty - oy
        lv = np.hypot(vx, vy)
        self.still = lv < eps
        safe = np.where(self.still, 1.0, lv)
        self.ux, self.uy = vx / safe, vy / safe
        t = np.radians(thresholds.angular_deg)
        self.cos_t, self.sin_t, self.tan_t = np.cos(t), np.sin(t), np.tan(t)
        self.g = thresholds.translation
        self.short = lv / self.g  # the real move's least length
        self.long = lv * self.g if thresholds.two_sided else None

    def at(self, px, py, d) -> np.ndarray:
        """The test for props at (px, py) with D ``d`` (broadcasting against the moves' shape)."""
        wx, wy = self.tx - px, self.ty - py
        along = wx * self.ux + wy * self.uy
        across = np.abs(wx * self.uy - wy * self.ux)
        lw2 = wx * wx + wy * wy
        d2 = d * d
        edge = across * self.cos_t - along * self.sin_t
        ahead = along * self.cos_t + across * self.sin_t >= 0
        near = (across <= along * self.tan_t) | np.where(ahead, edge <= d, lw2 <= d2)
        reach = self.short - d
        ok = near & ((reach <= 0) | (lw2 >= reach * reach))
        if self.long is not None:
            ok &= (lw2 <= (self.long + d) ** 2)
        return np.where(self.still, lw2 <= d2, ok)


def place_possible(px, py, ox, oy, tx, ty, d_valid, thresholds: Thresholds, eps: float = EPS) -> np.ndarray:
    """``Placing(ox, oy, tx, ty).at(px, py, d_valid)``: one call, everything broadcast."""
    return Placing(ox, oy, tx, ty, thresholds, eps).at(px, py, d_valid)


class _Moves:
    """The virtual side of ``gains.passes`` for fixed virtual moves ``vx``, ``vy`` (any shape):
    |v|², √|v|², g_T²|v|² and the ε test, computed once. ``passes(px, py)`` is ``gains.passes(px, py,
    vx, vy)``, from the same floating-point expressions."""

    def __init__(self, vx, vy, thresholds: Thresholds, eps: float = EPS) -> None:
        self.vx, self.vy = vx, vy
        self.lv2 = lv2 = vx * vx + vy * vy
        self.root_lv2 = np.sqrt(lv2)
        self.g2 = g2 = thresholds.translation * thresholds.translation
        self.g2_lv2 = g2 * lv2
        self.cos_t = np.cos(np.radians(thresholds.angular_deg))
        self.two_sided = thresholds.two_sided
        self.eps2 = eps * eps
        self.small_v = lv2 < self.eps2
        self.any_small_v = bool(self.small_v.any())

    def passes_t(self, px, py) -> np.ndarray:
        """``passes`` of the real moves ``px``, ``py`` (any shape S) against each virtual move, laid out
        (virtual moves, *S): the same booleans (``vx`` one-dimensional)."""
        vx, vy = self.vx, self.vy
        shape = (-1,) + (1,) * np.ndim(px)
        lp2 = px * px + py * py
        ok = ((px * vx.reshape(shape) + py * vy.reshape(shape)
               >= (self.cos_t * np.sqrt(lp2)) * self.root_lv2.reshape(shape))
              & (self.lv2.reshape(shape) <= self.g2 * lp2))
        if self.two_sided:
            ok &= lp2 <= self.g2_lv2.reshape(shape)
        small_p = lp2 < self.eps2
        if small_p.any() or self.any_small_v:
            ok = np.where(small_p | self.small_v.reshape(shape), small_p & self.small_v.reshape(shape), ok)
        return ok

    def passes(self, px, py) -> np.ndarray:
        lp2 = px * px + py * py
        ok = ((px * self.vx + py * self.vy >= (self.cos_t * np.sqrt(lp2)) * self.root_lv2)
              & (self.lv2 <= self.g2 * lp2))
        if self.two_sided:
            ok &= lp2 <= self.g2_lv2
        small_p = lp2 < self.eps2
        if small_p.any() or self.any_small_v:
            ok = np.where(small_p | self.small_v, small_p & self.small_v, ok)
        return ok


class _NextPickTables:
    """What the heuristic (``_next_pick_free``) needs of one expansion that does not depend on the
    child: per user who may pick next, the objects it may pick; for the mover, their virtual moves
    from where this move leaves the hand (and whether the placed prop itself allows each); for the
    others, which props of each state allow each object from that user's hands, computed once per
    state instead of once per child (the scorer of the look-ahead, as ``PIHR._scorer`` is PIHR's)."""

    def __init__(self, problem: Problem, beam: Beam, mover: int, target: np.ndarray, nxt: NextPick,
                 d_valid: np.ndarray | None = None) -> None:
        rest = problem.rest_points[mover]
        has_rest = bool(np.all(np.isfinite(rest)))
        self.users = []
        self.places = []
        """Per entry of ``users``, None or, for a next move with its target (``NextPick.moves``): (whether
        each state's props can place it (B, Kq, M2), its ``Placing`` laid out (M2,) and (M2, 1), the moves'
        weights (M2,), each state's D (B,))."""
        moves = nxt.moves if nxt.obj is None else None
        if moves is not None and d_valid is None:
            d_valid = valid_proxy_distances(beam.props, nxt.objects[nxt.kept], problem.settings.ratio_d,
                                            problem.settings.search_tol)
        for u2 in np.flatnonzero(nxt.user_probs > 0):
            if moves is not None:
                sel = np.flatnonzero((moves.weights[u2] > 0) & nxt.kept[moves.obj])
                if sel.size == 0:
                    continue
                idx = moves.obj[sel]
                self._add(problem, beam, mover, target, nxt, u2, idx, float(nxt.user_probs[u2]), rest, has_rest)
                objs, tgts = nxt.objects[idx], moves.targets[sel]
                d = np.asarray(d_valid, dtype=float)
                placing = Placing(objs[:, 0], objs[:, 1], tgts[:, 0], tgts[:, 1], problem.thresholds)
                fixed = placing.at(beam.props[..., 0, None], beam.props[..., 1, None], d[:, None, None])  # (B, Kq, M2)
                col = Placing(objs[:, 0, None], objs[:, 1, None], tgts[:, 0, None], tgts[:, 1, None],
                              problem.thresholds)
                self.places[-1] = (fixed, placing, col, moves.weights[u2, sel], d)
                continue
            idx = np.array([nxt.obj]) if nxt.obj is not None else np.flatnonzero(problem.may_move[u2] & nxt.kept)
            if idx.size == 0:
                continue
            if nxt.weights is not None and nxt.obj is None:
                # A weighted mean as plain means over the objects of equal weight, each group's term scaled
                # by its share: the same tables and scorers (and kernels) serve it.
                # One group (equal weights) is the plain mean, its chance untouched: the same floats.
                w = np.asarray(nxt.weights[u2], dtype=float)[idx]
                total = float(w.sum())
                values = np.unique(w[w > 0]) if total > 0 else ()
                for value in values:
                    group = idx[w == value]
                    share = 1.0 if len(values) == 1 else float(value) * group.size / total
                    self._add(problem, beam, mover, target, nxt, u2, group, float(nxt.user_probs[u2]) * share,
                              rest, has_rest)
                continue
            self._add(problem, beam, mover, target, nxt, u2, idx, float(nxt.user_probs[u2]), rest, has_rest)

    def _add(self, problem: Problem, beam: Beam, mover: int, target: np.ndarray, nxt: NextPick, u2: int,
             idx: np.ndarray, prob: float, rest: np.ndarray, has_rest: bool) -> None:
        """The entry of user ``u2`` who picks one of objects ``idx`` (uniformly) next, with chance ``prob``."""
        th = problem.thresholds
        objs = nxt.objects[idx]  # (M2, 2)
        if u2 == mover:
            # The next pick starts where this move leaves the hand: (loc, target), or with a rest
            # point (rest − (target − loc), rest).
            base = (rest - target) if has_rest else np.zeros(2)
            vm = objs - (rest if has_rest else target)  # (M2, 2)
            moves = _Moves(vm[:, 0], vm[:, 1], th)
            moved_ok = passes(-base[0], -base[1], vm[:, 0], vm[:, 1], th)[None]  # the placed prop itself
            self.users.append((prob, True, (base, moves, moved_ok)))
            self.places.append(None)
        else:
            r0, v0 = beam.real[:, u2], beam.virtual[:, u2]  # (B, 2)
            vm = objs[None] - v0[:, None]  # (B, M2, 2)
            rf = beam.props - r0[:, None]  # (B, Kq, 2)
            fixed_ok = passes(rf[..., 0, None], rf[..., 1, None], vm[:, None, :, 0], vm[:, None, :, 1], th)
            self.users.append((prob, False, (r0, vm, fixed_ok)))
            self.places.append(None)


def _next_pick_free(problem: Problem, beam: Beam, parent: np.ndarray, prop: np.ndarray, loc: np.ndarray,
                    mover: int, target: np.ndarray, nxt: NextPick, tables: _NextPickTables | None = None
                    ) -> np.ndarray:
    """The heuristic for N children (state ``parent``, ``prop`` placed at ``loc``): the (expected)
    chance that the pick after the step needs a reset whatever prop is taken then. ``tables``: the
    expansion's (``_NextPickTables``), built here when not given."""
    th = problem.thresholds
    n = parent.shape[0]
    out = np.zeros(n)
    if n == 0:
        return out
    if tables is None:
        tables = _NextPickTables(problem, beam, mover, target, nxt)
    kern = kernels.get() if not any(p is not None for p in tables.places) else None
    if kern is not None:  # the compiled loops (kernels.py): the same tests, no (N, Kq, M2) arrays
        c = np.ascontiguousarray
        props, parent, prop = c(beam.props, dtype=float), c(parent, dtype=np.intp), c(prop, dtype=np.intp)
        for prob, is_mover, t in tables.users:
            if is_mover:
                base, moves, moved_ok = t
                bx, by = c((base + loc).T)
                kern.next_pick_mover(props, parent, prop, bx, by, c(moved_ok[0]), c(moves.vx), c(moves.vy),
                                     c(moves.lv2), c(moves.root_lv2), float(moves.g2), c(moves.g2_lv2),
                                     float(moves.cos_t), bool(moves.two_sided), float(moves.eps2), c(moves.small_v),
                                     prob, out)
            else:
                r0_all, vm_all, fixed_all = t
                rx, ry = c((loc - r0_all[parent]).T)
                g2 = th.translation * th.translation
                kern.next_pick_other(parent, prop, rx, ry, c(fixed_all), c(vm_all, dtype=float), g2,
                                     float(np.cos(np.radians(th.angular_deg))), bool(th.two_sided), EPS * EPS, prob,
                                     out)
        return out
    # Laid out (objects, props, children), the children on the long inner axis: the same tests as
    # (children, props, objects), without numpy's short inner loops.
    lx, ly = np.array(loc[:, 0]), np.array(loc[:, 1])
    kq = beam.props.shape[1]
    moved_away = np.arange(kq)[:, None] == prop  # (Kq, N) the moved prop's old place, where it stands no more
    for (prob, is_mover, t), place in zip(tables.users, tables.places):
        if is_mover:
            base, moves, moved_ok = t
            px = beam.props[:, :, 0].T[:, parent] - (base[0] + lx)  # (Kq, N) as (props − (base + loc))
            py = beam.props[:, :, 1].T[:, parent] - (base[1] + ly)
            fixed_ok = moves.passes_t(px, py)  # (M2, Kq, N)
            moved_ok = moved_ok.T  # (M2, 1)
        else:
            r0_all, vm_all, fixed_all = t
            fixed_ok = fixed_all.transpose(2, 1, 0)[:, :, parent]  # (M2, Kq, N)
            vmx, vmy = vm_all[..., 0].T[:, parent], vm_all[..., 1].T[:, parent]  # (M2, N)
            moved_ok = passes((lx - r0_all[parent, 0])[None], (ly - r0_all[parent, 1])[None], vmx, vmy, th)
        if place is not None:  # a move with its target: its placement from the prop too
            fixed_place, _, col, _, d = place
            fixed_ok = fixed_ok & fixed_place.transpose(2, 1, 0)[:, :, parent]
            moved_ok = moved_ok & col.at(lx[None], ly[None], d[parent][None])  # (M2, N)
        # some prop allows the object (not the moved one from its old place), or the placed one does
        free = np.logical_or.reduce(fixed_ok & ~moved_away, axis=1) | moved_ok  # (M2, N)
        if place is not None:
            out += prob * (1.0 - (place[3] @ free) / place[3].sum())
        else:
            out += prob * (1.0 - free.mean(axis=0))
    return out


def _next_pick_by_children(problem: Problem, beam: Beam, parent: np.ndarray, prop: np.ndarray, loc: np.ndarray,
                           mover: int, target: np.ndarray, nxt: NextPick, tables: _NextPickTables | None = None
                           ) -> np.ndarray:
    """``_next_pick_free`` by the plain path (``SCORER`` False), laid out (children, props, objects)."""
    th = problem.thresholds
    n = parent.shape[0]
    out = np.zeros(n)
    if n == 0:
        return out
    if tables is None:
        tables = _NextPickTables(problem, beam, mover, target, nxt)
    q = beam.props[parent]  # (N, Kq, 2) the props before the step
    rows = np.arange(n)
    for (prob, is_mover, t), place in zip(tables.users, tables.places):
        if is_mover:
            base, moves, moved_ok = t
            rf = q - (base + loc)[:, None]  # (N, Kq, 2)
            fixed_ok = moves.passes(rf[..., 0, None], rf[..., 1, None])  # (N, Kq, M2)
        else:
            r0_all, vm_all, fixed_all = t
            r0, vm = r0_all[parent], vm_all[parent]  # (N, 2), (N, M2, 2)
            fixed_ok = fixed_all[parent]  # (N, Kq, M2)
            rm = loc - r0
            moved_ok = passes(rm[:, 0, None], rm[:, 1, None], vm[..., 0], vm[..., 1], th)  # (N, M2)
        if place is not None:  # a move with its target: its placement from the prop too
            fixed_place, placing, _, _, d = place
            fixed_ok = fixed_ok & fixed_place[parent]
            moved_ok = moved_ok & placing.at(loc[:, 0, None], loc[:, 1, None], d[parent][:, None])  # (N, M2)
        # the props that would allow it, but the moved one's old place, where it stands no more
        others = fixed_ok.sum(axis=1) - fixed_ok[rows, prop]
        free = (others > 0) | moved_ok
        if place is not None:
            out += prob * (1.0 - (free @ place[3]) / place[3].sum())
        else:
            out += prob * (1.0 - free.mean(axis=-1))
    return out


def _top_per_group(group: np.ndarray, key: np.ndarray, m: int) -> np.ndarray:
    """Indices of the ``m`` lowest keys of every group, best first within each (ties by index)."""
    order = np.lexsort((key, group))  # stable: ties stay in index order
    g = group[order]
    starts = np.empty(g.size, dtype=bool)
    starts[:1] = True
    np.not_equal(g[1:], g[:-1], out=starts[1:])
    if m == 1:
        return order[starts]
    first = np.flatnonzero(starts)
    rank = np.arange(g.size) - np.repeat(first, np.diff(np.r_[first, g.size]))
    return order[rank < m]


def expand(problem: Problem, beam: Beam, step: Step, nxt: NextPick | None, width: int, per_prop: int,
           keep_candidates: bool = False, cell: float | None = None, reset_cell: float | None = None
           ) -> tuple[Beam, Level]:
    """Every child of every state in ``beam`` by ``step``; the best ``width`` of them (at most
    ``per_prop`` per state and prop) as the next beam, best first. ``cell``: the placement grid's
    (default: the settings'); ``reset_cell``: a coarser grid for the placements that need a reset
    (default: the same), which may then go anywhere the prop fits.

    The heuristic, the costly part, is computed only where it can change the ranking: a
    placement that needs a reset costs 1 more than one that does not, and the heuristic is at
    most 1, so the placements needing one are looked at only for a (state, prop) whose
    ``per_prop``-th best reset-free placement ranks no better than a reset."""
    s, th = problem.settings, problem.thresholds
    b, k = beam.props.shape[:2]
    u = step.user
    target = np.asarray(step.target, dtype=float)
    obj_pos = step.objects[step.obj]
    kept_objects = step.objects[step.kept]
    d_valid = valid_proxy_distances(beam.props, kept_objects, s.ratio_d, s.search_tol)

    allowed = np.ones((b, k), dtype=bool)
    if step.available is not None:
        allowed &= np.asarray(step.available, dtype=bool)[None]
    reset_u = problem.reset_points[u]
    if step.prop is not None:
        allowed &= (np.arange(k) == step.prop)[None]
        pick = np.zeros((b, k), dtype=bool)
        pick_travel = np.zeros((b, k))
    else:
        r0, v0 = beam.real[:, u, None], beam.virtual[:, u, None]
        if SCORER:  # ``gains``' test, and |prop − hand| (its travel without a reset)
            pick, direct = reset_and_length_of(beam.props[:, :, 0] - r0[..., 0], beam.props[:, :, 1] - r0[..., 1],
                                               obj_pos[0] - v0[..., 0], obj_pos[1] - v0[..., 1], th)
        else:
            theta, gain = gains(r0, v0, beam.props, obj_pos, th.translation_rule)
            pick, direct = needs_reset(theta, gain, th), _dist(beam.props, r0)
        pick_travel = np.where(pick, _dist(r0, reset_u) + _dist(reset_u, beam.props), direct)

    move_v = target - obj_pos
    d2 = d_valid * d_valid
    # per (state, prop), flat: what a child's travel and resets add to (the same sums as per child)
    to_reset = _dist(beam.props, reset_u).reshape(-1)  # a placement that needs a reset goes by the reset point
    props_x, props_y = beam.props[:, :, 0].reshape(-1), beam.props[:, :, 1].reshape(-1)
    travel_before = (pick_travel + beam.travel[:, None]).reshape(-1)
    resets_before = (beam.resets[:, None] + pick).reshape(-1)

    def grid(size: float, pb: np.ndarray, pk: np.ndarray, tested: bool = True):
        """The placement grid laid on the target (the same for every state): points (G, 2), and
        for the pairs (state pb, prop pk) where the prop fits (P, G) and (``tested``) where its
        placement needs no reset."""
        offsets, r2 = _grid_offsets(float(d_valid.max()), size)
        locs = target + offsets
        fits = _fits(problem, locs, beam.props, pb, pk) & (r2[None, :] <= d2[pb, None])
        if not tested:
            return locs, fits, None
        real_x = locs[:, 0] - beam.props[pb, pk, 0][:, None]  # (P, G) the real moves, by coordinate
        real_y = locs[:, 1] - beam.props[pb, pk, 1][:, None]
        return locs, fits, passes(real_x, real_y, move_v[0], move_v[1], th)

    fine = s.cell if cell is None else cell
    made: list[_NextPickTables] = []

    def tables() -> _NextPickTables:
        """The heuristic's tables of this expansion, built at its first use."""
        if not made:
            made.append(_NextPickTables(problem, beam, u, target, nxt, d_valid))
        return made[0]

    def evaluate(bb, kk, loc, threshold: float):
        """(place reset, travel, key) of children; the heuristic, the costly part (≥ 0), by
        branch and bound: in order of the key without it, until the next one's cannot enter the
        width best (key ∞ for those not scored)."""
        if not SCORER:
            return evaluate_plain(bb, kk, loc, threshold)
        pair = bb * k + kk
        # the placement's reset (``gains_of_moves``' test) and |loc − origin|: its travel without one
        place, travel = reset_and_length(loc[:, 0] - props_x[pair], loc[:, 1] - props_y[pair], move_v, th)
        if np.count_nonzero(place):  # by the reset point: origin → reset point → loc
            at = np.flatnonzero(place)
            travel[at] = to_reset[pair[at]] + _dist(reset_u, loc[at])
        travel += travel_before[pair]
        lower = resets_before[pair] + place + s.tie_travel * travel
        if nxt is None:
            return place, travel, lower
        # The least lower bounds first (a first batch), then the rest that can still enter below the
        # threshold they leave. Which children past the width best get scored changes nothing: those
        # that can enter (key ≤ the final width-th best ≤ any threshold) are scored whatever the order,
        # and a child's heuristic does not depend on the others scored with it.
        key = np.full(bb.size, np.inf)
        first = max(1024, 8 * width)
        if bb.size > first:
            head = np.argpartition(lower, first - 1)[:first]
            head = head[lower[head] <= threshold]
            key[head] = lower[head] + _next_pick_free(problem, beam, bb[head], kk[head], loc[head], u, target, nxt,
                                                      tables())
            threshold = min(threshold, cut(bb[head], kk[head], key[head]))
            rest = np.flatnonzero((lower <= threshold) & np.isinf(key))
        else:
            rest = np.flatnonzero(lower <= threshold)
        if rest.size:
            key[rest] = lower[rest] + _next_pick_free(problem, beam, bb[rest], kk[rest], loc[rest], u, target, nxt,
                                                      tables())
        return place, travel, key

    def evaluate_plain(bb, kk, loc, threshold: float):
        """``evaluate`` by the plain path (``SCORER`` False)."""
        origin = beam.props[bb, kk]
        theta, gain = gains_of_moves(loc - origin, move_v, th.translation_rule)
        place = needs_reset(theta, gain, th)
        travel = np.where(place, _dist(origin, reset_u) + _dist(reset_u, loc), _dist(loc, origin))
        travel += pick_travel[bb, kk] + beam.travel[bb]
        lower = beam.resets[bb] + pick[bb, kk] + place + s.tie_travel * travel
        if nxt is None:
            return place, travel, lower
        key = np.full(bb.size, np.inf)
        order = np.argsort(lower, kind="stable")
        done, chunk = 0, max(1024, 8 * width)
        while done < order.size and lower[order[done]] <= threshold:
            idx = order[done:done + chunk]
            key[idx] = lower[idx] + _next_pick_by_children(problem, beam, bb[idx], kk[idx], loc[idx], u, target, nxt,
                                                           tables())
            done += idx.size
            chunk *= 2
            threshold = min(threshold, cut(bb[order[:done]], kk[order[:done]], key[order[:done]]))
        return place, travel, key

    def cut(bb, kk, key) -> float:
        """The width-th best key once each (state, prop) keeps its per_prop best (∞ if fewer)."""
        if per_prop == 1 and SCORER:  # each (state, prop)'s least key
            best = np.full(b * k, np.inf)
            np.minimum.at(best, bb * k + kk, key)
        else:
            best = key[_top_per_group(bb * k + kk, key, per_prop)]
        best = best[np.isfinite(best)]
        return float(np.partition(best, width - 1)[width - 1]) if best.size >= width else np.inf

    # Stage 1: the reset-free placements.
    parts = [_cone_cells(problem, beam.props, allowed, target, move_v, d_valid, fine)]
    codes = [np.zeros(parts[0][0].size, dtype=np.int8)]
    scored = [evaluate(*parts[0], np.inf)]
    threshold = cut(parts[0][0], parts[0][1], scored[0][2])
    # Stage 2: a placement that needs a reset ranks at best at resets + pick + 1, so a pair's are
    # looked at only where that could still enter the width best; where nothing fits, the
    # nearest free location (docs/design.md §6), which ranks at best at resets + pick.
    has_cone = np.zeros((b, k), dtype=bool)
    has_cone[parts[0][0], parts[0][1]] = True
    base = beam.resets[:, None] + pick
    pb, pk = np.nonzero(allowed & ((base + 1.0 <= threshold) | (~has_cone & (base <= threshold))))
    if pb.size:
        coarse = fine if reset_cell is None else reset_cell
        r_locs, r_fits, r_free = grid(coarse, pb, pk)
        lost = ~has_cone[pb, pk] & ~r_fits.any(axis=1)
        take = r_fits & ~r_free & (base[pb, pk] + 1.0 <= threshold)[:, None]
        pp, gg = np.nonzero(take)
        if pp.size:
            parts.append((pb[pp], pk[pp], r_locs[gg]))
            codes.append(np.zeros(pp.size, dtype=np.int8))
            scored.append(evaluate(*parts[-1], threshold))
        if lost.any() and coarse != fine:
            # nothing fits on the coarse grid: the engine's own grid, before the last resort
            f_locs, f_fits, f_free = grid(fine, pb[lost], pk[lost])
            found_fine = f_fits.any(axis=1)
            pp, gg = np.nonzero(f_fits & ~f_free & found_fine[:, None])
            if pp.size:
                parts.append((pb[lost][pp], pk[lost][pp], f_locs[gg]))
                codes.append(np.zeros(pp.size, dtype=np.int8))
                scored.append(evaluate(*parts[-1], threshold))
            lost[np.flatnonzero(lost)[found_fine]] = False
        if lost.any():
            li, lj = pb[lost], pk[lost]
            found = [nearest_free_location(target, float(problem.sizes[j]), problem.table,
                                           beam.props[i, np.arange(k) != j], problem.sizes[np.arange(k) != j],
                                           s.free_search_step) for i, j in zip(li, lj)]
            parts.append((li, lj, np.array([f[0] for f in found])))
            codes.append(np.array([1 if f[1] else 2 for f in found], dtype=np.int8))
            scored.append(evaluate(*parts[-1], threshold))
    bb = np.concatenate([p[0] for p in parts])
    kk = np.concatenate([p[1] for p in parts])
    loc = np.concatenate([p[2] for p in parts])
    place, travel, key = (np.concatenate([sc[i] for sc in scored]) for i in range(3))
    code = np.concatenate(codes)
    if bb.size == 0:  # every allowed pair has a candidate (a grid point, or the last resort)
        raise ValueError("no legal move: no prop may be picked")

    # The per_prop best placements of every (state, prop), then the width best of those: among the
    # children at or below the width-th best of those (``cut``), the only ones that can be kept.
    within = np.flatnonzero(key <= cut(bb, kk, key)) if SCORER else np.arange(bb.size)
    keep = within[_top_per_group((bb * k + kk)[within], key[within], per_prop)]
    keep = keep[np.isfinite(key[keep])]
    keep = keep[np.lexsort((keep, key[keep]))][:width]
    parent, prop, location = bb[keep], kk[keep], loc[keep]

    props = beam.props[parent].copy()
    props[np.arange(parent.size), prop] = location
    real, virtual = beam.real[parent].copy(), beam.virtual[parent].copy()
    rest = problem.rest_points[u]
    if np.all(np.isfinite(rest)):
        real[:, u], virtual[:, u] = rest - (target - location), rest
    else:
        real[:, u], virtual[:, u] = location, target
    level = Level(parent, prop, location, pick[parent, prop], place[keep], code[keep], children=int(bb.size))
    if keep_candidates:  # the engine's grid where the chosen prop fits, for display
        c_locs, c_fits, _ = grid(fine, parent[:1], prop[:1], tested=False)
        level.candidates = c_locs[c_fits[0]]
    new = Beam(props, real, virtual, beam.resets[parent] + pick[parent, prop] + place[keep], travel[keep], key[keep])
    return new, level


def search(problem: Problem, start: Beam, steps: list[Step], tail: np.ndarray | None, width: int,
           per_prop: int, keep_candidates: bool = False, future_cell: float | None = None,
           budget: Budget | None = None, tail_weights: np.ndarray | None = None,
           tail_moves: NextMoves | None = None) -> Path:
    """The best path through ``steps`` from ``start`` found with a beam of ``width``. Between two
    steps the heuristic knows the next step's user and object; after the last, ``tail`` (U,) gives
    the chance of each user picking next (the next object uniformly drawn from what that user may
    move, or by ``tail_weights`` (U, M), a task model's; ``tail_moves``: its moves with their targets, which
    the heuristic then judges at their placement too), or None for nothing.
    ``future_cell``: the grid of the placements that need a reset, which may then go anywhere the
    prop fits (default: the settings' cell). ``budget``: read before each step after the first; once
    it is over, the best path of the steps searched so far (by their key, the heuristic of the next
    known pick included) is returned, marked ``cut``. Each level spends its children × the scene's
    (prop, object) pairs of work."""
    if not steps:
        raise ValueError("search needs at least one step")
    beam, levels = start, []
    pairs = start.props.shape[1] * max(steps[0].objects.shape[0], 1)
    cut = False
    for i, step in enumerate(steps):
        if i > 0 and budget is not None and budget.over():
            cut = True
            break
        after = step.objects.copy()
        after[step.obj] = step.target
        if i + 1 < len(steps):
            n = steps[i + 1]
            probs = np.zeros(problem.reset_points.shape[0])
            probs[n.user] = 1.0
            nxt = NextPick(probs, after, n.kept, n.obj)
        elif tail is not None:
            nxt = NextPick(np.asarray(tail, dtype=float), after, step.kept, weights=tail_weights, moves=tail_moves)
        else:
            nxt = None
        w, cap = width, per_prop
        if i == 0 and beam.size == 1:
            # A live decision. A placement: every child is of the one (state, prop), and per_prop
            # would cut the choice to the greedy one. A pick: every prop keeps its per_prop best
            # placements, so that each prop is looked at ahead (what the pick decides).
            k = beam.props.shape[1]
            w, cap = (width, width) if step.prop is not None else (max(width, k * per_prop), per_prop)
        if i == len(steps) - 1:
            w = 1  # only the best path is read back
        beam, level = expand(problem, beam, step, nxt, w, cap, keep_candidates and i == 0,
                             reset_cell=future_cell)
        levels.append(level)
        if budget is not None:
            budget.spend(level.children * pairs)
    best = int(np.argmin(beam.key))  # the beam is sorted already; argmin keeps the first of ties
    choices = []
    j = best
    for level in reversed(levels):
        choices.append(Choice(int(level.prop[j]), level.location[j].copy(), bool(level.pick_reset[j]),
                              bool(level.place_reset[j]), FALLBACKS[int(level.fallback[j])]))
        j = int(level.parent[j])
    return Path(tuple(reversed(choices)), int(round(beam.resets[best])), float(beam.key[best]),
                float(beam.travel[best]), levels[0].candidates, len(levels), cut)
