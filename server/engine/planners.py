"""Planners: which prop proxies a picked object, and where it is put down.

``PIHR`` is the paper's proxy-importance method (docs/design.md §6); ``CC1`` and ``CC2`` its baselines
(docs/design.md §7). Every planner returns a :class:`Decision` carrying what it chose and why, so that a
caller can log or draw it. Planners hold no scene state: scene in, decision out.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal, Protocol

import numpy as np
from scipy.optimize import minimize

from pihr.server.engine import kernels
from pihr.server.engine.gains import EPS, Thresholds, gains, needs_reset, passes
from pihr.server.engine.geometry import (
    TOUCH_SLACK,
    footprint_fits,
    grid_mask,
    near_any,
    nearest_free_location,
    on_lattice,
)
from pihr.server.engine.importance import (
    Closeness,
    Punishment,
    ResetAvoidance,
    combine,
    proxy_closeness,
    punishment,
    reset_avoidance,
)
from pihr.server.engine.reset_avoidance import DENSE_MAX
from pihr.server.engine.scene import Scene
from pihr.server.engine.scene_parameters import reset_region_radius, valid_proxy_distance
from pihr.server.engine.settings import Budget, EngineSettings


@dataclass
class Decision:
    """One choice of a planner, with its reasons (candidates and their PC/PR/PN/I where used)."""

    method: str
    kind: Literal["select", "place"]
    prop: int
    obj: int
    """The object, in the caller's numbering (see :class:`Planner`'s ``object_index``)."""
    location: np.ndarray
    """Where the real hand must go: the prop (select) or the placement location (place)."""
    virtual_target: np.ndarray
    origin_real: np.ndarray
    origin_virtual: np.ndarray
    theta: float
    gain: float
    needs_reset: bool
    """Whether the redirection origin → (location, virtual_target) exceeds the thresholds."""
    d_valid: float | None = None
    r_region: float | None = None
    candidates: np.ndarray | None = None
    candidate_props: np.ndarray | None = None
    pc: np.ndarray | None = None
    pr: np.ndarray | None = None
    pn: np.ndarray | None = None
    importance: np.ndarray | None = None
    chosen: int | None = None
    """Index of the choice among ``candidates``."""
    fallback: str | None = None
    extra: dict = field(default_factory=dict)

    def translated(self, delta: np.ndarray) -> Decision:
        """The same decision in a frame moved by ``delta`` (positions only)."""
        for name in ("location", "virtual_target", "origin_real", "origin_virtual", "candidates"):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, value + delta)
        return self


class Planner(Protocol):
    """What the session calls, and what it reads of a planner (the common base gives the defaults).

    ``reset_point``: the user's, where a redirection that needs a reset starts from (a reset-aware
    planner judges such a candidate from there; others ignore it). ``object_index``: when the scene
    given leaves out some of the caller's objects (the pieces taken off the board), the caller's
    index of each of its objects; the decision names the object by it, so that nobody renumbers a
    decision afterwards (None: the scene's own numbering). A planner that ``uses_upcoming`` is also
    given ``upcoming=`` (:class:`~pihr.server.engine.ahead.Upcoming`), with the next ``horizon``
    tasks when they are known."""

    name: str
    settings: EngineSettings
    """Its engine settings: the session sizes the props by ``footprint``; the view says
    ``reset_aware``."""
    uses_upcoming: bool
    """Whether it looks past this move (and takes ``upcoming=``)."""
    horizon: int
    """How many known next tasks it looks at (with ``uses_upcoming``)."""

    def select(self, scene: Scene, obj: int, hand_real, hand_virtual, *,
               available: np.ndarray | None = None, weights: np.ndarray | None = None,
               reset_point=None, object_index=None) -> Decision: ...

    def place(self, scene: Scene, prop: int, obj: int, target, *, origin_real=None,
              origin_virtual=None, weights: np.ndarray | None = None,
              next_from_virtual=None, reset_point=None, object_index=None) -> Decision: ...


def _own(obj: int, object_index) -> int:
    """``obj`` (an index into the scene given) in the caller's numbering."""
    return int(obj) if object_index is None else int(np.asarray(object_index)[obj])


def _available(scene: Scene, available) -> np.ndarray:
    mask = np.ones(scene.n_props, dtype=bool) if available is None else np.asarray(available, dtype=bool)
    if not mask.any():
        raise ValueError("no free prop: every prop is held by another user")
    return mask


def _nearest_prop(scene: Scene, obj: int, mask: np.ndarray) -> int:
    d = np.linalg.norm(scene.props - scene.objects[obj], axis=1)
    d = np.where(mask, d, np.inf)
    return int(np.argmin(d))


def _without(a: np.ndarray, i: int) -> np.ndarray:
    """``a[np.arange(len(a)) != i]``: ``a`` without its row ``i`` (all of it when there is no such row),
    in one call."""
    return np.concatenate([a[:i], a[i + 1:]]) if 0 <= i < a.shape[0] else a.copy()


def _others_except(scene: Scene, prop: int, default_size: float) -> tuple[np.ndarray, np.ndarray]:
    keep = np.arange(scene.n_props) != prop
    return scene.props[keep], scene.sizes(default_size)[keep]


class _Base:
    """What every planner shares: thresholds, settings, and the :class:`Planner` defaults (no
    look-ahead)."""

    name = "base"
    uses_upcoming = False
    horizon = 0

    def __init__(self, thresholds: Thresholds, settings: EngineSettings | None = None, timer=None) -> None:
        self.thresholds = thresholds
        self.settings = settings or EngineSettings()
        self.timer = time.perf_counter if timer is None else timer
        """The clock of the decision budget (seconds; ``EngineSettings.decision_budget_ms``): injectable,
        so that a test can make a budget run out when it wants."""

    def _redirection(self, real0, virtual0, real1, virtual1) -> tuple[float, float, bool]:
        theta, g = gains(real0, virtual0, real1, virtual1, self.thresholds.translation_rule)
        return float(theta), float(g), bool(needs_reset(theta, g, self.thresholds))

    def _selected(self, scene: Scene, obj: int, prop: int, hand_real, hand_virtual, object_index=None,
                  **kw) -> Decision:
        real = np.asarray(hand_real, dtype=float)
        virt = np.asarray(hand_virtual, dtype=float)
        loc = scene.props[prop].copy()
        target = scene.objects[obj].copy()
        theta, g, needs = self._redirection(real, virt, loc, target)
        return Decision(self.name, "select", prop, _own(obj, object_index), loc, target, real, virt, theta, g,
                        needs, **kw)

    def _placed(self, scene: Scene, prop: int, obj: int, location, target, origin_real, origin_virtual,
                object_index=None, **kw) -> Decision:
        theta, g, needs = self._redirection(origin_real, origin_virtual, location, target)
        return Decision(self.name, "place", prop, _own(obj, object_index), np.asarray(location, dtype=float),
                        np.asarray(target, dtype=float), np.asarray(origin_real, dtype=float),
                        np.asarray(origin_virtual, dtype=float), theta, g, needs, **kw)

    def _origin(self, scene: Scene, prop: int, obj: int, origin_real, origin_virtual):
        real = scene.props[prop] if origin_real is None else np.asarray(origin_real, dtype=float)
        virt = scene.objects[obj] if origin_virtual is None else np.asarray(origin_virtual, dtype=float)
        return real, virt

    def _free_near(self, scene: Scene, prop: int, wanted) -> tuple[np.ndarray, str | None]:
        """``wanted`` if the prop fits there, else the nearest location where it does."""
        s = self.settings
        size = float(scene.sizes(s.footprint)[prop])
        others, other_sizes = _others_except(scene, prop, s.footprint)
        wanted = np.asarray(wanted, dtype=float)
        if footprint_fits(wanted[None], size, scene.table, others, other_sizes)[0]:
            return wanted, None
        # Searched in a frame centred on ``wanted``, as PIHR does, so that translating the scene
        # translates the result exactly, ties between equally near places included.
        loc, found = nearest_free_location(np.zeros(2), size, scene.table.translated(-wanted), others - wanted,
                                           other_sizes, s.free_search_step)
        return loc + wanted, ("nearest_free_location" if found else "table_full")


class _NearestProp(_Base):
    """Both baselines pick the free prop nearest the selected object."""

    def select(self, scene, obj, hand_real, hand_virtual, *, available=None, weights=None, reset_point=None,
               object_index=None):
        return self._selected(scene, obj, _nearest_prop(scene, obj, _available(scene, available)),
                              hand_real, hand_virtual, object_index)


class CC1(_NearestProp):
    """Nearest prop; placement keeps the prop's offset to its object (docs/design.md §7)."""

    name = "cc1"

    def place(self, scene, prop, obj, target, *, origin_real=None, origin_virtual=None, weights=None,
              next_from_virtual=None, reset_point=None, object_index=None):
        real, virt = self._origin(scene, prop, obj, origin_real, origin_virtual)
        target = np.asarray(target, dtype=float)
        loc, fallback = self._free_near(scene, prop, scene.props[prop] + (target - scene.objects[obj]))
        return self._placed(scene, prop, obj, loc, target, real, virt, object_index, fallback=fallback)


def geometric_median(points: np.ndarray, iterations: int = 200, tol: float = 1e-9) -> np.ndarray:
    """Point minimising the sum of distances to ``points``.

    A data point is the median iff the unit vectors from it to the other points sum to at most
    its multiplicity (Kuhn): those are tested first, all at once. Otherwise the sum is smooth
    near the optimum, and scipy's L-BFGS-B with the analytic gradient finds it from the centroid
    (Weiszfeld's iteration crawls when the points are nearly collinear: centimetres off after
    200 steps)."""
    points = np.asarray(points, dtype=float)
    diff = points[None, :, :] - points[:, None, :]  # [i, j] = p_j − p_i
    dist = np.linalg.norm(diff, axis=2)
    same = dist < tol
    unit = np.where(same[..., None], 0.0, diff / np.where(same, 1.0, dist)[..., None])
    optimal = np.linalg.norm(unit.sum(axis=1), axis=1) <= same.sum(axis=1)
    if optimal.any():
        return points[int(np.argmax(optimal))].copy()

    origin = points[0]  # solved relative to a data point: translating the points translates the answer
    local = points - origin

    def total(y: np.ndarray) -> tuple[float, np.ndarray]:
        r = y - local
        d = np.maximum(np.sqrt(np.einsum("ij,ij->i", r, r)), tol)
        return float(d.sum()), (r / d[:, None]).sum(axis=0)

    result = minimize(total, local.mean(axis=0), jac=True, method="L-BFGS-B",
                      options={"maxiter": iterations, "gtol": 1e-12, "ftol": 1e-15})
    return np.asarray(result.x, dtype=float) + origin


class CC2(_NearestProp):
    """Nearest prop; placement at the geometric median of all objects after the move (docs/design.md §7)."""

    name = "cc2"

    def place(self, scene, prop, obj, target, *, origin_real=None, origin_virtual=None, weights=None,
              next_from_virtual=None, reset_point=None, object_index=None):
        real, virt = self._origin(scene, prop, obj, origin_real, origin_virtual)
        target = np.asarray(target, dtype=float)
        after = scene.objects.copy()
        after[obj] = target
        median = geometric_median(after, self.settings.median_iterations)
        loc, fallback = self._free_near(scene, prop, median)
        return self._placed(scene, prop, obj, loc, target, real, virt, object_index, fallback=fallback,
                            extra={"median": median})


class PIHR(_Base):
    """Proxy-importance haptic retargeting (the paper's Algorithm 3 and §3.3; docs/design.md §5–§6).

    Both decisions are computed in a frame centred on the selected object (selection) or the
    virtual target (placement), so that translating the whole scene translates the decision
    exactly, and every candidate is scored in one vectorised pass."""

    name = "pihr"

    def scene_parameters(self, props, objects) -> tuple[float, float]:
        """(D, R) of the layout, recomputed at every interaction (docs/design.md §5)."""
        s = self.settings
        d = valid_proxy_distance(props, objects, s.ratio_d, s.search_tol)
        return d, reset_region_radius(d, self.thresholds, s.ratio_r, s.k_samples, s.search_tol)

    def _punishment(self, real, virt, cands, target, reset_point, ref):
        """PN of every candidate (docs/design.md §6), and the gains and reset need of its redirection from
        the hand. Reset-aware (``settings.reset_aware``, beyond the paper; docs/design.md §4): a candidate
        that needs a reset is judged by the redirection it will really be, from the reset point:
        PN = 2 + G from the reset point + 1 more if that is still over the thresholds. The 2 keeps
        a reset at least as costly as plain PIHR makes it (1 + G with G > 1), so that among
        candidates that need a reset one below the thresholds from the reset point wins, whatever
        the gain from the hand would have been."""
        pn, theta, g, needs = punishment(real, virt, cands, target, self.thresholds)
        if self.settings.reset_aware and reset_point is not None and needs.any():
            home = np.asarray(reset_point, dtype=float) - ref
            pn_home = punishment(home, home, cands, target, self.thresholds)[0]
            pn = np.where(needs, 2.0 + pn_home, pn)
        return pn, theta, g, needs

    def _ready_after_reset(self, props, target, mask, idx, hand_real, hand_virtual, reset_point, ref) -> np.ndarray:
        """Reset-aware selection: when every candidate ``idx`` needs a reset, the free props that
        need none from the reset point. The reset is made anyway and the redirection then starts
        there, so such a prop is as good a candidate as one within D, and better than one still
        over the thresholds from there. (While a candidate needs no reset, nothing is added: a
        far prop taken then would only move props away from the objects they serve.)"""
        real, virt = np.asarray(hand_real, dtype=float) - ref, np.asarray(hand_virtual, dtype=float) - ref
        rule = self.thresholds.translation_rule
        from_hand = needs_reset(*gains(real, virt, props, target, rule), self.thresholds)
        if not from_hand[idx].all():
            return np.zeros(0, dtype=int)
        home = np.asarray(reset_point, dtype=float) - ref
        from_home = needs_reset(*gains(home, home, props, target, rule), self.thresholds)
        return np.flatnonzero(mask & ~from_home)

    def _readiness(self, cands, others, objects, weights, home) -> np.ndarray:
        """Reset-aware placement: for each candidate, the weighted share of objects that some prop
        (the other props, and the placed one at the candidate) could proxy right after a reset,
        with no warp over the thresholds from the reset point ``home``: the chance that a later
        pick which needs a reset is not still noticeable after it."""
        vx, vy = (objects - home).T  # (M,)
        ox, oy = (others - home).T  # (K',)
        covered = passes(ox[:, None], oy[:, None], vx[None], vy[None], self.thresholds).any(axis=0)  # (M,)
        cx, cy = (cands - home).T  # (N,)
        ready = covered[None, :] | passes(cx[:, None], cy[:, None], vx[None], vy[None], self.thresholds)
        total = float(weights.sum())
        return (ready @ weights) / total if total > 0 else np.zeros(len(cands))

    def _scorer(self, real, virt, tgt, objs, w_rest, others, d_valid, r_region, n_props, shift, from_virtual,
                reset_point, ref, ready):
        """The placement's scoring function, ``score(candidates) -> (PC, PR, PN, θ, g, needs, I)``, with
        the candidate-independent parts of PC, PR, PN (and the readiness) built once for the decision
        (docs/design.md §6, placement candidates): the values of the plain functions, from the same
        floating-point expressions, on each lattice of coarse-to-fine at the cost of its candidates
        only. ``ready``: (objects after the move, weights, reset point) of the readiness, or None."""
        s, th = self.settings, self.thresholds
        closeness = Closeness(objs, w_rest, others, d_valid, n_props)
        avoidance = ResetAvoidance(shift, from_virtual, others, objs, w_rest, r_region, th)
        from_hand = Punishment(real, virt, tgt, th)
        aware = s.reset_aware and reset_point is not None
        from_home = None
        if aware:
            home = np.asarray(reset_point, dtype=float) - ref
            from_home = Punishment(home, home, tgt, th)
        readiness = _Readiness(*ready, th) if ready is not None else None
        a, b, c = s.weight_pc, s.weight_pr, -s.weight_pn

        def score(cands: np.ndarray):
            cx, cy = np.ascontiguousarray(cands.T)
            pc = closeness.of_xy(cx, cy)
            pr = avoidance.of_xy(cx, cy)
            pn, theta, g, needs = from_hand.of_xy(cx, cy)
            if from_home is not None and needs.any():
                pn = np.where(needs, 2.0 + from_home.of_xy(cx, cy)[0], pn)
            imp = combine(pc, pr, pn, a, b, c)
            if readiness is not None:
                imp = imp + s.weight_ready * readiness.of_xy(cx, cy)
            return pc, pr, pn, theta, g, needs, imp

        return score

    def _weights(self, scene: Scene, weights, d_valid: float, r_region: float) -> np.ndarray:
        """Object weights: none (all 1), an array, or a callable ``(D, R) -> array`` for strategies
        that need this interaction's scene parameters (the weighted strategy)."""
        if weights is None:
            return np.ones(scene.n_objects)
        if callable(weights):
            weights = weights(d_valid, r_region)
        w = np.asarray(weights, dtype=float)
        if w.shape != (scene.n_objects,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"weights must be {scene.n_objects} finite non-negative numbers")
        return w

    def select(self, scene, obj, hand_real, hand_virtual, *, available=None, weights=None, reset_point=None,
               object_index=None):
        s = self.settings
        mask = _available(scene, available)
        ref = scene.objects[obj].copy()
        props, objects = scene.props - ref, scene.objects - ref
        d_valid, r_region = self.scene_parameters(props, objects)
        dist = np.linalg.norm(props - objects[obj], axis=1)
        idx = np.flatnonzero(mask & (dist < d_valid))
        fallback = None
        if idx.size == 0:
            idx = np.array([_nearest_prop(scene, obj, mask)])
            fallback = "nearest_free_prop"
        if s.reset_aware and reset_point is not None:
            idx = np.union1d(idx, self._ready_after_reset(props, objects[obj], mask, idx, hand_real, hand_virtual,
                                                          reset_point, ref))
        w = self._weights(scene, weights, d_valid, r_region)
        rest = np.arange(scene.n_objects) != obj
        cands = props[idx]
        pc = proxy_closeness(cands, objects[rest], w[rest], props, d_valid, scene.n_props)
        pr = np.zeros(idx.size)
        h_real = np.asarray(hand_real, dtype=float) - ref
        h_virt = np.asarray(hand_virtual, dtype=float) - ref
        pn, theta, g, needs = self._punishment(h_real, h_virt, cands, objects[obj], reset_point, ref)
        imp = combine(pc, pr, pn, s.weight_pc, s.weight_pr, +s.weight_pn)
        best = int(np.argmin(imp))
        return Decision(self.name, "select", int(idx[best]), _own(obj, object_index), cands[best] + ref, ref,
                        h_real + ref, h_virt + ref, float(theta[best]), float(g[best]), bool(needs[best]),
                        d_valid=d_valid, r_region=r_region, candidates=cands + ref, candidate_props=idx,
                        pc=pc, pr=pr, pn=pn, importance=imp, chosen=best, fallback=fallback)

    def place(self, scene, prop, obj, target, *, origin_real=None, origin_virtual=None, weights=None,
              next_from_virtual=None, reset_point=None, object_index=None):
        s = self.settings
        ref = np.array(target, dtype=float)
        real, virt = self._origin(scene, prop, obj, origin_real, origin_virtual)
        real, virt, tgt = real - ref, virt - ref, np.zeros(2)
        props, objects = scene.props - ref, scene.objects - ref
        table = scene.table.translated(-ref)
        d_valid, r_region = self.scene_parameters(props, objects)
        sizes = scene.sizes(s.footprint)
        size = float(sizes[prop])
        others, other_sizes = _without(props, prop), _without(sizes, prop)
        cell = s.placement_cell(d_valid)
        keep, axes, half = grid_mask(tgt, d_valid, cell, size, table, others, other_sizes)
        jj, ii = np.nonzero(keep)  # the grid's points, in ``grid_lattice``'s order
        x, y = axes[0][ii], axes[1][jj]
        if x.shape[0] == 0:
            loc, found = nearest_free_location(tgt, size, table, others, other_sizes, s.free_search_step)
            # gains in the target's frame too, then moved back: exact under translation
            decision = self._placed(scene, prop, obj, loc, tgt, real, virt, object_index, d_valid=d_valid,
                                    r_region=r_region, fallback="nearest_free_location" if found else "table_full")
            return decision.translated(ref)
        w = self._weights(scene, weights, d_valid, r_region)
        objs, w_rest = _without(objects, obj), _without(w, obj)
        # PR: the next redirection starts at the placed pair (candidate, target), or, with a rest
        # point, with the virtual hand at the rest point and the real hand keeping the offset.
        if next_from_virtual is None:
            shift, from_virtual = np.zeros(2), tgt
        else:
            from_virtual = np.asarray(next_from_virtual, dtype=float) - ref
            shift = from_virtual - tgt
        ready = s.reset_aware and reset_point is not None and s.weight_ready > 0
        if ready:
            after = objects.copy()
            after[obj] = tgt
            home = np.asarray(reset_point) - ref
        pair_work = max(others.shape[0], 1) * max(objs.shape[0], 1)
        scorer_path = _scorer_path()
        if scorer_path and FUSED and kernels.get() is None:
            # The numpy path: the decision's fused scorer (``_Fused``), its lattices on the grid's mask.
            aware = s.reset_aware and reset_point is not None
            # the closest a grid point comes to another prop's centre on its nearer axis (``reach``)
            reach_min = (size + float(other_sizes.min())) / 2.0 - TOUCH_SLACK if other_sizes.size else np.inf
            with np.errstate(divide="ignore", invalid="ignore"):  # Punishment's and Closeness's
                fused = _Fused(s, self.thresholds, x, y, real, virt, objs, w_rest, others, d_valid, r_region,
                               scene.n_props, shift, from_virtual,
                               np.asarray(reset_point, dtype=float) - ref if aware else None,
                               (others, after, w, home) if ready else None, reach_min)
                budget = Budget.of(s, self.timer)
                sel, pc, pr, imp, cut = _lattices(keep, ii, jj, half, fused.lattice, s, budget, pair_work)
            best = int(np.argmax(imp))
            at = sel[best]
            candidates = np.empty((sel.size, 2))
            candidates[:, 0], candidates[:, 1] = x[sel], y[sel]
            candidates += ref
            return Decision(self.name, "place", prop, _own(obj, object_index), candidates[best].copy(), ref,
                            real + ref, virt + ref, float(fused.theta[at]), float(fused.g[at]),
                            bool(fused.needs[at]), d_valid=d_valid, r_region=r_region, candidates=candidates,
                            pc=pc, pr=pr, pn=fused.pn[sel], importance=imp, chosen=best,
                            extra={"cut": cut, "cell": cell, "scored": int(sel.size), "grid": int(x.shape[0])})
        cands, ij = np.stack([x, y], axis=1), np.stack([ii - half, jj - half], axis=1)
        if scorer_path:
            score = self._scorer(real, virt, tgt, objs, w_rest, others, d_valid, r_region, scene.n_props, shift,
                                 from_virtual, reset_point, ref, (others, after, w, home) if ready else None)
        else:
            def score(c: np.ndarray):
                """(PC, PR, PN, θ, g, needs, I) of the candidates ``c``, each independently of the others."""
                pc = proxy_closeness(c, objs, w_rest, others, d_valid, scene.n_props)
                pr = reset_avoidance(c, shift, from_virtual, others, objs, w_rest, r_region, self.thresholds)
                pn, theta, g, needs = self._punishment(real, virt, c, tgt, reset_point, ref)
                imp = combine(pc, pr, pn, s.weight_pc, s.weight_pr, -s.weight_pn)
                if ready:
                    imp = imp + s.weight_ready * self._readiness(c, others, after, w, home)
                return pc, pr, pn, theta, g, needs, imp

        budget = Budget.of(s, self.timer)
        done, (pc, pr, pn, theta, g, needs, imp), cut = _coarse_to_fine(ij, lambda i: score(cands[i]), s, budget,
                                                                        pair_work)
        sel = np.flatnonzero(done)  # the points scored, in the grid's order
        best = int(np.argmax(imp[sel]))
        at = sel[best]
        return Decision(self.name, "place", prop, _own(obj, object_index), cands[at] + ref, ref, real + ref,
                        virt + ref, float(theta[at]), float(g[at]), bool(needs[at]), d_valid=d_valid,
                        r_region=r_region, candidates=cands[sel] + ref, pc=pc[sel], pr=pr[sel], pn=pn[sel],
                        importance=imp[sel], chosen=best,
                        extra={"cut": cut, "cell": cell, "scored": int(sel.size), "grid": int(cands.shape[0])})


FUSED = True
"""On the numpy path (the kernels off), the scorer path is the fused scorer (``_Fused``, its lattices by
``_lattices``); False: the decision's scorer as before it (``PIHR._scorer`` and ``_coarse_to_fine``), the
same decisions (``tests/engine/test_fixed_cost.py``; ``bench/kernels.py`` times both)."""

SCORER = True
"""PIHR's placement scores its candidates with the decision's scorer (``PIHR._scorer``: the plain
functions' tables built once); False, or one of the plain functions replaced (a test's reference),
calls the plain functions on every lattice, as before."""
_PLAIN = (proxy_closeness, reset_avoidance, punishment)


def _scorer_path() -> bool:
    return SCORER and (proxy_closeness, reset_avoidance, punishment) == _PLAIN


class _Readiness:
    """``PIHR._readiness`` for candidate sets against one layout: which objects the other props cover
    from the reset point, and the objects' moves from it and their lengths, computed once; the
    candidates' test is ``gains.passes``'s expressions."""

    def __init__(self, others, objects, weights, home, thresholds: Thresholds, eps: float = EPS):
        self.home = home = np.asarray(home, dtype=float)
        vx, vy = (objects - home).T  # (M,)
        ox, oy = (others - home).T  # (K',)
        self.covered = passes(ox[:, None], oy[:, None], vx[None], vy[None], thresholds).any(axis=0)[None, :]  # (1, M)
        self.vx, self.vy = vx[None], vy[None]
        lv2 = self.vx * self.vx + self.vy * self.vy
        self.g2 = thresholds.translation * thresholds.translation
        self.lv2, self.root_lv2, self.g2_lv2 = lv2, np.sqrt(lv2), self.g2 * lv2
        self.cos_t = np.cos(np.radians(thresholds.angular_deg))
        self.two_sided = thresholds.two_sided
        self.eps2 = eps * eps
        self.small_v = lv2 < self.eps2
        self.any_small_v = bool(self.small_v.any())
        self.weights = weights
        self.total = float(weights.sum())

    def of_xy(self, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
        """The readiness of the candidates of coordinates ``cx``, ``cy`` (N,) each."""
        if not self.total > 0:
            return np.zeros(cx.shape[0])
        px, py = (cx - self.home[0])[:, None], (cy - self.home[1])[:, None]
        lp2 = px * px + py * py
        ok = ((px * self.vx + py * self.vy >= (self.cos_t * np.sqrt(lp2)) * self.root_lv2) & (self.lv2 <= self.g2 * lp2))
        if self.two_sided:
            ok &= lp2 <= self.g2_lv2
        small_p = lp2 < self.eps2
        if self.any_small_v or small_p.any():
            ok = np.where(small_p | self.small_v, small_p & self.small_v, ok)
        return ((self.covered | ok) @ self.weights) / self.total


EXACT_SCALE = 2.0 ** 20


def _exact_sums(weights: np.ndarray) -> bool:
    """Whether every sum of some of ``weights`` (finite, ≥ 0) is exact in floating point, whatever the
    order of its additions: each a multiple of 2⁻²⁰ (1, ½, ¾: the default weights and most strategies')
    and all together below 2³². A weighted count of them then comes out the same however a BLAS kernel
    splits or orders it (by the lattice's size, or a point's place in it)."""
    scaled = np.asarray(weights, dtype=float) * EXACT_SCALE
    return bool(np.all(scaled == np.floor(scaled))) and float(scaled.sum()) < 2.0 ** 52


class _Fused:
    """PIHR's placement scorer on the numpy path (the kernels off), built once per decision on its
    grid points ``x``, ``y`` (G,): ``lattice(indices) -> (PC, PR, I)`` gives the plain functions'
    values, from their own floating-point expressions (docs/design.md §6, how scoring is organised),
    at a few tens of numpy calls per decision and per lattice.

    Every score is a function of its candidate alone. What of it is elementwise is computed for the
    whole grid at once, here, into a table of rows (G,) that a lattice takes its columns of in one
    call: PN from the hand and, reset-aware, from the reset point (``_punish_row``), θ, g and the reset
    test, c·PN; PR's starts and their midpoints; and the readiness when its weighted counts are exact
    (``_exact_sums``; else per lattice, by ``_Readiness``). An elementwise value does not depend on
    which other points share its array. PC and PR, which test every (prop, object) pair against
    each candidate, are computed per lattice, fused: one set of distances from the candidates to the
    objects and, when the starts are the candidates (no rest point), to the props serves both. Their
    tables are ``Closeness``'s and ``ResetAvoidance``'s, from the same expressions, and their sums keep
    the shapes and calls of ``Closeness.of_xy`` and ``reset_avoidance._Factors.dense`` (a lattice past
    ``DENSE_MAX`` goes to the layout's tiles)."""

    def __init__(self, s: EngineSettings, th: Thresholds, x, y, real, virt, objs, w_rest, others, d_valid, r_region,
                 n_props: int, shift, fv, home, ready, reach_min: float, eps: float = EPS):
        k, m, n = others.shape[0], objs.shape[0], x.shape[0]
        self.k, self.m, self.th, self.eps, self.args = k, m, th, eps, (shift, fv, others, objs, w_rest, r_region, th, eps)
        self.two_sided = th.two_sided
        self.a, self.b = s.weight_pc, s.weight_pr
        # ---- per grid point: PN from the hand and from the reset point, and the readiness's real moves
        tgt = np.zeros(2)
        moves = (tgt - virt)[None] if home is None else np.array([tgt - virt, tgt - home])
        lv, (v_hand, *v_home) = np.hypot(moves[:, 0], moves[:, 1]).tolist(), moves.tolist()
        pn, self.theta, self.g, self.needs = _punish_row(x - float(real[0]), y - float(real[1]), *v_hand, lv[0], th,
                                                         eps)
        if home is not None:
            hx, hy = float(home[0]), float(home[1])
            if ready is not None:  # the other props' moves from the reset point ride along (the readiness's)
                px, py = np.concatenate([x, others[:, 0]]) - hx, np.concatenate([y, others[:, 1]]) - hy
            else:
                px, py = x - hx, y - hy
            pn = np.where(self.needs, 2.0 + _punish_row(px[:n], py[:n], *v_home[0], lv[1], th, eps)[0], pn)
        self.pn = pn
        self.shared = not (shift[0] or shift[1])  # the starts are the candidates (x + 0 is x: no grid point is −0)
        rows = [x, y] if self.shared else [x, y, x + shift[0], y + shift[1]]
        mx = (rows[-2] + fv[0]) / 2.0
        my = (rows[-1] + fv[1]) / 2.0
        rows += [mx, my, mx * mx + my * my, -s.weight_pn * pn]
        self.at_mid = len(rows) - 4
        self.readiness, self.weight_ready, self.ready_row = None, s.weight_ready, False
        if ready is not None:
            others_r, after, w_all, home_r = ready
            if _exact_sums(w_all):
                rows.append(s.weight_ready * _readiness_of(px, py, n, after, w_all, home_r, th, eps))
                self.ready_row = True
            else:
                self.readiness = _Readiness(others_r, after, w_all, home_r, th)
        self.table = np.array(rows)  # (R, G)
        # ---- PC's tables (``Closeness``'s)
        self.d_valid, self.lowest = d_valid, -d_valid * np.sqrt(n_props)
        self.w_pc = w_rest[:, None]
        self.unit = bool(np.all(w_rest == 1.0))
        dx = others[:, 0, None] - objs[:, 0]  # ``importance._dist``'s
        dy = others[:, 1, None] - objs[:, 1]
        self.d_others = np.sqrt(dx * dx + dy * dy)[:, :, None]  # (K', M, 1)
        self.sqrt_rank = _sqrt_rank(k)
        # ---- PR: its dense tables (``ResetAvoidance``'s) at the first lattice that takes the dense form
        self.empty = k == 0 or m == 0
        self.dense_args, self.dense = (objs, w_rest, others, fv, r_region), False
        anchors = objs
        self.check_small_p = not self.shared
        if not self.empty and self.shared:
            anchors = np.concatenate([objs, others])
            # No start within ε of a prop: each is a grid point, clear of every other prop's footprint,
            # so at least ``reach_min`` from its centre on one axis (unless the footprints are tiny).
            self.check_small_p = not reach_min > 2.0 * eps
        self.anchor_x, self.anchor_y = anchors[:, 0, None], anchors[:, 1, None]
        self._layout = None

    def _dense_tables(self) -> None:
        """PR's dense-form tables: ``ResetAvoidance``'s, from the same expressions."""
        objs, w_rest, others, fv, r_region = self.dense_args
        th, eps, k = self.th, self.eps, self.k
        v = objs - fv
        lv2 = np.einsum("ij,ij->i", v, v)
        g2 = th.translation ** 2
        self.pv3 = (others @ v.T)[:, :, None]  # (K', M, 1) P'·v
        self.vx2, self.vy2 = v[:, 0, None], v[:, 1, None]
        self.cvl3 = (_cos_deg(th.angular_deg) * np.sqrt(lv2))[None, :, None]
        self.lv_lo3, self.lv_hi3 = (lv2 / g2)[None, :, None], (lv2 * g2)[None, :, None]
        pm = ((others[:, None, :] + objs[None, :, :]) / 2.0).reshape(-1, 2)  # (Q, 2) pair midpoints
        self.rhs2 = (np.einsum("ij,ij->i", pm, pm) - float(r_region) * float(r_region))[:, None]
        self.ax2, self.ay2 = 2.0 * pm[:, 0, None], 2.0 * pm[:, 1, None]
        self.w_q = w_rest[None].repeat(k, axis=0).reshape(-1) + 0.0  # per pair q = k·M + m; −0 made +0
        self.small_v = lv2 < eps * eps
        self.any_small_v = bool(np.count_nonzero(self.small_v))
        self.px0, self.py0 = others[:, 0, None], others[:, 1, None]
        self.dense = True

    def layout(self) -> ResetAvoidance:
        """The full PR layout (its tiles), for a lattice past ``DENSE_MAX``."""
        if self._layout is None:
            self._layout = ResetAvoidance(*self.args)
        return self._layout

    def lattice(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(PC, PR, I) of the grid points ``idx``."""
        t = self.table[:, idx]
        n = idx.shape[0]
        cx, cy = t[0], t[1]
        dx = self.anchor_x - cx
        dy = self.anchor_y - cy
        sq = dx * dx + dy * dy  # (objects [+ props], N)
        root = np.sqrt(sq)
        # PC: Closeness.of_xy's expressions
        m = self.m
        d = root[:m]
        within = d < self.d_valid
        if self.unit:  # every weight 1: w is within's 0 or 1, w·d is d or 0 (d ≥ 0), the counts exact as ints
            vnum = np.add.reduce(within, 0)
            wd = d * within
        else:
            w = np.where(within, self.w_pc, 0.0)
            vnum = np.add.reduce(w, 0)
            wd = w * d
        pc_sum = -np.add.reduce(wd * self.sqrt_rank[np.add.reduce(d[None] > self.d_others, 0)], 0)
        some = vnum > 0
        if np.count_nonzero(some) == n:  # every candidate has an object within D: the where()s pick vnum
            pc = pc_sum / vnum ** 1.5
        else:
            pc = np.where(some, pc_sum / np.where(some, vnum, 1.0) ** 1.5, self.lowest)
        # PR: _Factors.dense's
        if self.empty:
            pr = np.zeros(n)
        elif self.k * m * n > DENSE_MAX:
            pr = self.layout().of_xy(cx, cy)
        else:
            if not self.dense:
                self._dense_tables()
            if self.shared:
                sx, sy, lp2, root_p = cx, cy, sq[m:], root[m:]
            else:
                sx, sy = t[2], t[3]
                px = self.px0 - sx
                py = self.py0 - sy
                lp2 = px * px + py * py
                root_p = np.sqrt(lp2)
            at = self.at_mid
            dot = self.pv3 - (self.vx2 * sx + self.vy2 * sy)[None, :, :]
            lp2_ = lp2[:, None, :]
            ok = (dot >= root_p[:, None, :] * self.cvl3) & (lp2_ >= self.lv_lo3)
            if self.two_sided:
                ok &= lp2_ <= self.lv_hi3
            if self.any_small_v or self.check_small_p:
                small_p = lp2 < self.eps * self.eps
                if self.any_small_v or np.count_nonzero(small_p):
                    degenerate = small_p[:, None, :] | self.small_v[None, :, None]
                    ok = np.where(degenerate, small_p[:, None, :] & self.small_v[None, :, None], ok)
            inside = (self.ax2 * t[at] + self.ay2 * t[at + 1]) >= (self.rhs2 + t[at + 2])  # (Q, N)
            w_q = self.w_q
            count = w_q @ inside
            # where no pair counts, none is good either (good is +0: the weights carry no −0), so good / 1
            # is the dense form's 0
            pr = (w_q @ (inside & ok.reshape(-1, n))) / np.where(count > 0, count, 1.0)
        imp = self.a * pc + self.b * pr + t[self.at_mid + 3]  # combine(): a·PC + b·PR + c·PN
        if self.ready_row:
            imp = imp + t[-1]
        elif self.readiness is not None:
            imp = imp + self.weight_ready * self.readiness.of_xy(cx, cy)
        return pc, pr, imp


def _punish_row(px, py, vx: float, vy: float, lv: float, th: Thresholds, eps: float):
    """``Punishment.of_xy`` (PN, θ, g, needs) from the real moves ``px``, ``py`` (N,) and the virtual
    move (``vx``, ``vy``) of length ``lv`` (``np.hypot``'s): the same expressions, on flat arrays."""
    lp = np.hypot(px, py)
    small_p = lp < eps
    cos = (px * vx + py * vy) / (lp * lv)  # 0/0 and x/0 where a move is none: replaced below
    g = lv / lp
    if th.two_sided:
        g = np.maximum(g, lp / lv)
    theta = np.degrees(np.arccos(np.minimum(np.maximum(cos, -1.0), 1.0)))
    if lv < eps:
        theta = np.zeros_like(theta)
        g = np.where(small_p, 1.0, np.inf)
    elif np.count_nonzero(small_p):
        theta = np.where(small_p, 0.0, theta)
        g = np.where(small_p, np.inf, g)
    needs = (theta > th.angular_deg) | (g > th.translation)
    pn = np.maximum(theta / th.angular_deg, np.maximum(np.log(g), 0.0) / _log(th.translation))
    return pn + needs, theta, g, needs


@lru_cache(maxsize=64)
def _log(x: float) -> float:
    """``np.log(x)`` of a threshold, once."""
    return np.log(x)


@lru_cache(maxsize=64)
def _cos_deg(deg: float) -> float:
    """``np.cos(np.radians(deg))`` of a threshold, once."""
    return np.cos(np.radians(deg))


def _readiness_of(px, py, n: int, objects, weights, home, th: Thresholds, eps: float) -> np.ndarray:
    """``_Readiness.of_xy`` of the ``n`` candidates whose real moves from the reset point are the first
    ``n`` of ``px``, ``py``; the rest are the other props' (their cover of each object). Laid out
    (objects, moves): the same booleans; the weighted counts are exact (``_exact_sums``), so their
    layout changes nothing."""
    v = objects - home
    vx, vy = v[:, 0, None], v[:, 1, None]  # (M, 1)
    lv2 = vx * vx + vy * vy
    lp2 = px * px + py * py
    ok = (vx * px + vy * py >= (_cos_deg(th.angular_deg) * np.sqrt(lp2)) * np.sqrt(lv2))
    g2 = th.translation * th.translation
    ok &= lv2 <= g2 * lp2
    if th.two_sided:
        ok &= lp2 <= g2 * lv2
    eps2 = eps * eps
    small_v, small_p = lv2 < eps2, lp2 < eps2
    if np.count_nonzero(small_v) or np.count_nonzero(small_p):
        ok = np.where(small_p | small_v, small_p & small_v, ok)
    total = float(weights.sum())
    if not total > 0:
        return np.zeros(n)
    ready = ok[:, :n] | ok[:, n:].any(axis=1, keepdims=True)
    return (weights @ ready) / total


_SQRT_RANK: dict[int, np.ndarray] = {}


def _sqrt_rank(k: int) -> np.ndarray:
    """√(1 + c) for c = 0 … k: PC's √rank by the count c of closer props."""
    if k not in _SQRT_RANK:
        _SQRT_RANK[k] = np.sqrt(1.0 + np.arange(k + 1))
    return _SQRT_RANK[k]


def _lattices(keep: np.ndarray, ii: np.ndarray, jj: np.ndarray, half: int, score, s: EngineSettings,
              budget: Budget, pair_work: float):
    """``_coarse_to_fine`` for ``_Fused``, on the grid's mask ``keep`` (``geometry.grid_mask``: its points
    row by row, point p at row ``jj[p]``, column ``ii[p]``, lattice index = column/row − ``half``) and
    ``score(indices) -> (PC, PR, I)``: the same lattices, points (in the grid's order) and budget
    readings. A lattice of step k is a strided view of the mask (the rows and columns ≡ ``half`` mod k);
    a refinement marks the 3 × 3 neighbourhoods of the best points so far (``near_any``) as rectangles
    of the mask. The best so far are those of the previous best and the last lattice (by I, ties by the
    grid's order: the stable sort of the whole). Returns (the points scored, in the grid's order, and
    their PC, PR and I, whether the budget cut it)."""
    g = ii.shape[0]
    pos = np.empty(keep.shape, dtype=np.intp)
    pos[keep] = np.arange(g)  # each grid point's index, at its place in the mask
    todo = keep.copy()
    step = 1
    if not (s.placement == "full" or g <= s.coarse_max):
        step = s.coarse_factor
        while step < g and np.count_nonzero(keep[_on(half, step)]) > s.coarse_max:
            step *= 2
        while step > 1 and not np.count_nonzero(keep[_on(half, step)]):
            step = max(1, step // 2)
    on = _on(half, step)
    mask = keep[on]
    idx = pos[on][mask]
    idxs, outs, top, top_imp = [], [], None, None
    cut = False
    while True:
        if idx.size:
            outs.append(score(idx))
            idxs.append(idx)
            todo[on][mask] = False
            budget.spend(idx.size * pair_work)
        if step == 1:
            break
        if budget.over():
            cut = True
            break
        step = max(1, step // 2)
        if idx.size:  # the refine_keep best so far: of the previous best and this lattice
            cand = idx if top is None else np.concatenate([top, idx])
            val = outs[-1][2] if top is None else np.concatenate([top_imp, outs[-1][2]])
            best = np.lexsort((cand, -val))[:s.refine_keep]
            top, top_imp = cand[best], val[best]
        near = np.zeros(keep.shape, dtype=bool)
        for i, j in zip(ii[top].tolist(), jj[top].tolist()):
            near[max(j - step, 0):j + step + 1, max(i - step, 0):i + step + 1] = True
        on = _on(half, step)
        mask = near[on] & todo[on]
        idx = pos[on][mask]
    if len(idxs) == 1:
        return idxs[0], *outs[0], cut
    idx = np.concatenate(idxs)
    order = np.argsort(idx, kind="stable")
    return (idx[order], np.concatenate([o[0] for o in outs])[order], np.concatenate([o[1] for o in outs])[order],
            np.concatenate([o[2] for o in outs])[order], cut)


def _on(half: int, step: int) -> tuple[slice, slice]:
    """The rows and columns of a grid mask (``geometry.grid_mask``, lattice index = place − ``half``) on
    the lattice of ``step`` cells."""
    lane = slice(half % step, None, step)
    return lane, lane


def _coarse_to_fine(ij: np.ndarray, score, s: EngineSettings, budget: Budget, pair_work: float):
    """Which grid points to score, and their scores (docs/design.md §6, placement candidates).

    ``ij`` (N, 2): the grid points' lattice indices; ``score(indices)`` gives the tuple of arrays of
    those points (the last one, I, is maximised). ``full`` placement, or a grid of at most
    ``coarse_max`` points: every point at once. Coarse-to-fine: the points on a lattice of
    ``coarse_factor`` cells (the step doubled while more than ``coarse_max`` points lie on it,
    halved while none does), then, halving the step down to one cell, the points of the finer
    lattice in the 3 × 3 neighbourhood of the ``refine_keep`` best so far (ties: the grid's order).
    The budget is read between two lattices, never before the first is scored. Returns (the mask
    of points scored, the arrays (N,) with those points' scores, whether the budget cut it)."""
    n = ij.shape[0]
    if s.placement == "full" or n <= s.coarse_max:
        step, idx = 1, np.arange(n)
    else:
        step = s.coarse_factor
        while step < n and np.count_nonzero(on_lattice(ij, step)) > s.coarse_max:
            step *= 2
        while step > 1 and not on_lattice(ij, step).any():
            step = max(1, step // 2)
        idx = np.flatnonzero(on_lattice(ij, step))
    done = np.zeros(n, dtype=bool)
    out = None
    cut = False
    while True:
        if idx.size:
            parts = score(idx)
            if out is None:
                out = tuple(np.empty(n, dtype=np.asarray(p).dtype) for p in parts)
                out[-1][:] = -np.inf
            for full, part in zip(out, parts):
                full[idx] = part
            done[idx] = True
            budget.spend(idx.size * pair_work)
        if step == 1:
            break
        if budget.over():
            cut = True
            break
        step = max(1, step // 2)
        scored = np.flatnonzero(done)
        top = scored[np.argsort(-out[-1][scored], kind="stable")[:s.refine_keep]]
        idx = np.flatnonzero(~done & on_lattice(ij, step) & near_any(ij, ij[top], step))
    return done, out, cut
