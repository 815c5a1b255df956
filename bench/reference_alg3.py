"""A plain-Python reference of the engine's decisions, written from docs/design.md §2, §5 and §6.

Everything here loops over candidates, props and objects with ``math`` and plain floats: no
numpy vectorisation and no call into ``pihr.server.engine``. It is slow on purpose and only
meant to be obviously right, so that the tests (``tests/engine/test_importance.py``,
``tests/engine/test_scene_parameters.py``) and the benchmark (``bench/decisions.py``) can hold the
vectorised engine against it.

Inputs may be numpy arrays or sequences of ``(x, y)``; they are read into tuples of floats.
Thresholds may be an engine ``Thresholds`` (duck-typed: ``angular_deg``, ``translation``,
``translation_rule``), a ``(θ_T, g_T)`` or ``(θ_T, g_T, rule)`` tuple, or a preset name
``"T1"``–``"T3"``; the translation rule is ``"one-sided"`` (``g = |v|/|p|``) unless given.

API (all positions on the table plane, metres):

- ``gains(p0, v0, p1, v1, rule)`` → ``(θ, g)``; ``needs_reset``, ``normalised_gain``, ``check_gain``
- ``coverage``, ``valid_proxy_distance`` (Algorithm 1), ``no_reset_fraction``,
  ``reset_region_radius`` (Algorithm 2), ``reset_check``
- ``proxy_closeness``, ``reset_avoidance``, ``punishment``, ``importance`` (Algorithm 3, one
  candidate at a time)
- ``reference_select(...)`` and ``reference_place(...)`` → :class:`RefDecision`, which unpacks as
  ``candidates, PC, PR, PN, I, chosen`` and carries ``d_valid``, ``r_region``, ``prop``,
  ``location``, ``candidate_props``, ``theta``, ``gain``, ``needs_reset`` and ``fallback``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# ---- docs/design.md defaults -------------------------------------------------------------------------
EPS = 1e-3                 # §2: moves shorter than 1 mm are no move
RATIO_D = 0.8              # §5
RATIO_R = 0.5              # §5
K_SAMPLES = 28             # §5
SEARCH_TOL = 1e-3          # §5: binary searches stop under 1 mm
WEIGHT_PC = 2.0            # §6: a
WEIGHT_PR = 5.0            # §6: b
WEIGHT_PN = 1.0            # §6: |c|
CELL = 0.03                # §6: 3 cm grid
FOOTPRINT = 0.10           # §6: 10 cm square prop
TOUCH_TOL = 1e-12          # squares that only touch (up to rounding) do not overlap
MAX_DOUBLINGS = 60         # Algorithm 2's upper end gives up (R = ∞) after this many doublings
PRESETS = {"T1": (5.0, 1.1), "T2": (15.0, 1.2), "T3": (30.0, 1.3)}  # §2

Point = tuple[float, float]


# ---- small helpers ------------------------------------------------------------------------------
def _pt(p) -> Point:
    return (float(p[0]), float(p[1]))


def _pts(a) -> list[Point]:
    return [_pt(p) for p in a]


def _thr(thresholds) -> tuple[float, float, str]:
    if isinstance(thresholds, str):
        return (*PRESETS[thresholds.upper()], "one-sided")
    if hasattr(thresholds, "angular_deg"):
        return (float(thresholds.angular_deg), float(thresholds.translation),
                getattr(thresholds, "translation_rule", "one-sided"))
    a, g, *rule = thresholds
    return float(a), float(g), (rule[0] if rule else "one-sided")


def dist(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


# ---- §2 gains -----------------------------------------------------------------------------------
def gains(p0, v0, p1, v1, rule: str = "one-sided", eps: float = EPS) -> tuple[float, float]:
    """θ (degrees) and g of the redirection real P0→P1, virtual V0→V1: |v|/|p| one-sided,
    max(|v|/|p|, |p|/|v|) two-sided."""
    px, py = p1[0] - p0[0], p1[1] - p0[1]
    vx, vy = v1[0] - v0[0], v1[1] - v0[1]
    lp, lv = math.hypot(px, py), math.hypot(vx, vy)
    if lp < eps and lv < eps:
        return 0.0, 1.0
    if lp < eps or lv < eps:
        return 0.0, math.inf
    cos = (px * vx + py * vy) / (lp * lv)
    cos = max(-1.0, min(1.0, cos))
    return math.degrees(math.acos(cos)), (max(lv / lp, lp / lv) if rule == "two-sided" else lv / lp)


def needs_reset(theta: float, g: float, thresholds) -> bool:
    theta_t, g_t, _ = _thr(thresholds)
    return theta > theta_t or g > g_t


def normalised_gain(theta: float, g: float, thresholds) -> float:
    theta_t, g_t, _ = _thr(thresholds)
    return max(theta / theta_t, max(math.log(g), 0.0) / math.log(g_t))  # math.log(inf) = inf


def check_gain(p0, v0, p1, v1, thresholds, eps: float = EPS) -> bool:
    """True iff the redirection (P0→P1, V0→V1) needs **no** reset."""
    theta, g = gains(p0, v0, p1, v1, _thr(thresholds)[2], eps)
    return not needs_reset(theta, g, thresholds)


# ---- §5 scene parameters ------------------------------------------------------------------------
def coverage(props, objects, d: float) -> float:
    """#{(prop, object) pairs with distance < d} / #objects."""
    count = 0
    for p in props:
        for v in objects:
            if dist(p, v) < d:
                count += 1
    return count / len(objects)


def valid_proxy_distance(props, objects, ratio_d: float = RATIO_D, tol: float = SEARCH_TOL) -> float:
    """Algorithm 1: binary search on [min, max] pair distance for the smallest D with
    coverage(D) ≥ ratio_d, until the interval is under ``tol``; 2 × the final midpoint when no
    probe satisfied it."""
    props, objects = _pts(props), _pts(objects)
    if not props or not objects:
        raise ValueError("valid proxy distance needs at least one prop and one object")
    lo = math.inf
    hi = -math.inf
    for p in props:
        for v in objects:
            d = dist(p, v)
            lo = min(lo, d)
            hi = max(hi, d)
    found = False
    mid = (lo + hi) / 2.0
    while hi - lo >= tol:
        mid = (lo + hi) / 2.0
        if coverage(props, objects, mid) >= ratio_d:
            hi = mid
            found = True
        else:
            lo = mid
    return hi if found else 2.0 * mid


def no_reset_fraction(r: float, d: float, thresholds, k: int = K_SAMPLES) -> float:
    """Prop R1 at the origin, object V1 at (d, 0); K points c on the circle of radius r around
    their midpoint; fraction of c for which (R1→c, V1→c) needs no reset."""
    prop, obj = (0.0, 0.0), (d, 0.0)
    m = (d / 2.0, 0.0)
    ok = 0
    for i in range(k):
        phi = 2.0 * math.pi * i / k
        c = (m[0] + r * math.cos(phi), m[1] + r * math.sin(phi))
        if check_gain(prop, obj, c, c, thresholds):
            ok += 1
    return ok / k


def reset_region_radius(d: float, thresholds, ratio_r: float = RATIO_R, k: int = K_SAMPLES,
                        tol: float = SEARCH_TOL) -> float:
    """Algorithm 2: smallest r with no-reset fraction ≥ ratio_r; the upper end starts at D and
    doubles until the fraction is reached, the lower end at 0; binary search to ``tol``."""
    if not d > 0:
        return 0.0
    lo, hi = 0.0, d
    doublings = 0
    while no_reset_fraction(hi, d, thresholds, k) < ratio_r:
        hi *= 2.0
        doublings += 1
        if doublings > MAX_DOUBLINGS:
            return math.inf
    while hi - lo >= tol:
        mid = (lo + hi) / 2.0
        if no_reset_fraction(mid, d, thresholds, k) >= ratio_r:
            hi = mid
        else:
            lo = mid
    return hi


def reset_check(p, v, p2, v2, r: float) -> bool:
    """The midpoint of (P', V') lies within R of the midpoint of (P, V)."""
    m1 = ((p[0] + v[0]) / 2.0, (p[1] + v[1]) / 2.0)
    m2 = ((p2[0] + v2[0]) / 2.0, (p2[1] + v2[1]) / 2.0)
    return dist(m1, m2) <= r


# ---- §6 Algorithm 3, one candidate at a time ------------------------------------------------------
def proxy_closeness(P, objects, weights, skip_object: int, rank_props, d_valid: float, n_props: int) -> float:
    """PC of a prop (or candidate) at P. ``objects``/``weights`` are all objects; ``skip_object``
    is the selected one (V). ``rank_props`` are the props P competes with for rank (all props but
    P itself / the moving prop). PC = −D·√|props| when nothing is covered."""
    pc = 0.0
    vnum = 0.0
    for j, v2 in enumerate(objects):
        if j == skip_object:
            continue
        d = dist(P, v2)
        if d < d_valid:
            rank = 1
            for q in rank_props:
                if dist(q, v2) < d:
                    rank += 1
            pc -= weights[j] * d * math.sqrt(rank)
            vnum += weights[j]
    if vnum == 0:
        return -d_valid * math.sqrt(n_props)
    return pc / vnum ** 1.5


def reset_avoidance(P, V, props, objects, weights, skip_prop: int, skip_object: int, r_region: float,
                    thresholds, eps: float = EPS) -> float:
    """PR from the pair (P, V): over every prop P' and object V' except the moving pair, the
    weighted fraction of those passing ResetCheck whose redirection (P→P', V→V') needs no reset;
    0 when nothing counts."""
    count = 0.0
    good = 0.0
    for i, p2 in enumerate(props):
        if i == skip_prop:
            continue
        for j, v2 in enumerate(objects):
            if j == skip_object:
                continue
            if reset_check(P, V, p2, v2, r_region):
                count += weights[j]
                if check_gain(P, V, p2, v2, thresholds, eps):
                    good += weights[j]
    return good / count if count > 0 else 0.0


def punishment(p0, v0, P, V, thresholds, eps: float = EPS) -> tuple[float, float, float, bool]:
    """PN = G + p of the current redirection (P0, V0)→(P, V); returns (PN, θ, g, needs)."""
    theta, g = gains(p0, v0, P, V, _thr(thresholds)[2], eps)
    needs = needs_reset(theta, g, thresholds)
    return normalised_gain(theta, g, thresholds) + (1.0 if needs else 0.0), theta, g, needs


def importance(pc: float, pr: float, pn: float, a: float = WEIGHT_PC, b: float = WEIGHT_PR,
               c: float = WEIGHT_PN) -> float:
    return a * pc + b * pr + c * pn


# ---- footprints -----------------------------------------------------------------------------------
def footprint_fits(pt, size: float, table_lo, table_hi, others, other_sizes, touch_tol: float = TOUCH_TOL) -> bool:
    """A square of side ``size`` at ``pt`` stays on the table and overlaps none of ``others``."""
    half = size / 2.0
    if pt[0] - half < table_lo[0] or pt[0] + half > table_hi[0]:
        return False
    if pt[1] - half < table_lo[1] or pt[1] + half > table_hi[1]:
        return False
    for q, s in zip(others, other_sizes):
        reach = (size + s) / 2.0
        if abs(pt[0] - q[0]) < reach - touch_tol and abs(pt[1] - q[1]) < reach - touch_tol:
            return False
    return True


# ---- decisions ------------------------------------------------------------------------------------
@dataclass
class RefDecision:
    """Unpacks as ``candidates, PC, PR, PN, I, chosen``; the rest are attributes."""

    candidates: list[Point]
    pc: list[float]
    pr: list[float]
    pn: list[float]
    importance: list[float]
    chosen: int | None
    d_valid: float
    r_region: float
    prop: int | None = None
    location: Point | None = None
    candidate_props: list[int] = field(default_factory=list)
    theta: list[float] = field(default_factory=list)
    gain: list[float] = field(default_factory=list)
    needs_reset: list[bool] = field(default_factory=list)
    fallback: str | None = None

    def __iter__(self):
        return iter((self.candidates, self.pc, self.pr, self.pn, self.importance, self.chosen))


def _argmin(values) -> int:
    best = 0
    for i in range(1, len(values)):
        if values[i] < values[best]:
            best = i
    return best


def _argmax(values) -> int:
    best = 0
    for i in range(1, len(values)):
        if values[i] > values[best]:
            best = i
    return best


def _scene_parameters(props, objects, thresholds, d_valid, r_region, ratio_d, ratio_r, k_samples, tol):
    if d_valid is None:
        d_valid = valid_proxy_distance(props, objects, ratio_d, tol)
    if r_region is None:
        r_region = reset_region_radius(d_valid, thresholds, ratio_r, k_samples, tol)
    return float(d_valid), float(r_region)


def reference_select(scene_props, objects, obj_index: int, hand_real, hand_virtual, thresholds, *,
                     available=None, weights=None, d_valid: float | None = None, r_region: float | None = None,
                     ratio_d: float = RATIO_D, ratio_r: float = RATIO_R, k_samples: int = K_SAMPLES,
                     search_tol: float = SEARCH_TOL, a: float = WEIGHT_PC, b: float = WEIGHT_PR,
                     c: float = WEIGHT_PN, eps: float = EPS) -> RefDecision:
    """Prop selection (docs/design.md §6): free props within D of the object (else the nearest free prop),
    PR = 0, I = a·PC + c·PN with c = +|c|, the lowest I wins. ``d_valid``/``r_region`` override
    the reference's own Algorithms 1/2 (to compare against an engine's D and R exactly)."""
    props, objs = _pts(scene_props), _pts(objects)
    n_props = len(props)
    free = [True] * n_props if available is None else [bool(x) for x in available]
    if not any(free):
        raise ValueError("no free prop")
    w = [1.0] * len(objs) if weights is None else [float(x) for x in weights]
    d_valid, r_region = _scene_parameters(props, objs, thresholds, d_valid, r_region, ratio_d, ratio_r,
                                          k_samples, search_tol)
    V = objs[obj_index]
    idx = [i for i in range(n_props) if free[i] and dist(props[i], V) < d_valid]
    fallback = None
    if not idx:
        best_i, best_d = None, math.inf
        for i in range(n_props):
            if free[i] and dist(props[i], V) < best_d:
                best_i, best_d = i, dist(props[i], V)
        idx = [best_i]
        fallback = "nearest_free_prop"
    h_real, h_virt = _pt(hand_real), _pt(hand_virtual)
    out = RefDecision([], [], [], [], [], None, d_valid, r_region, candidate_props=idx, fallback=fallback)
    for i in idx:
        P = props[i]
        rank_props = [props[q] for q in range(n_props) if q != i]
        pc = proxy_closeness(P, objs, w, obj_index, rank_props, d_valid, n_props)
        pr = 0.0
        pn, theta, g, needs = punishment(h_real, h_virt, P, V, thresholds, eps)
        out.candidates.append(P)
        out.pc.append(pc)
        out.pr.append(pr)
        out.pn.append(pn)
        out.importance.append(importance(pc, pr, pn, a, b, +abs(c)))
        out.theta.append(theta)
        out.gain.append(g)
        out.needs_reset.append(needs)
    out.chosen = _argmin(out.importance)
    out.prop = idx[out.chosen]
    out.location = out.candidates[out.chosen]
    return out


def reference_place(scene_props, objects, prop_index: int, obj_index: int, target, origin_real=None,
                    origin_virtual=None, thresholds="T2", *, table_origin=(0.0, 0.0), table_size=(2.0, 2.0),
                    prop_sizes=None, weights=None, next_from_virtual=None, d_valid: float | None = None,
                    r_region: float | None = None, ratio_d: float = RATIO_D, ratio_r: float = RATIO_R,
                    k_samples: int = K_SAMPLES, search_tol: float = SEARCH_TOL, a: float = WEIGHT_PC,
                    b: float = WEIGHT_PR, c: float = WEIGHT_PN, cell: float = CELL,
                    footprint: float = FOOTPRINT, eps: float = EPS, touch_tol: float = TOUCH_TOL) -> RefDecision:
    """Placement (docs/design.md §6): centres of a ``cell`` grid laid on the virtual target, kept within
    D of it, dropped where the moving prop's footprint overlaps another prop or leaves the table;
    I = a·PC + b·PR − |c|·PN, the highest I wins. ``origin_real``/``origin_virtual`` default to the
    held prop's and the held object's positions. With ``next_from_virtual`` (a rest point), PR is
    computed from (candidate + (rest − target), rest). Candidates are listed row by row (y
    outer, x inner, both ascending). When no candidate survives, ``chosen`` is None and
    ``fallback`` says so (the engine then searches the nearest free location)."""
    props, objs = _pts(scene_props), _pts(objects)
    n_props = len(props)
    w = [1.0] * len(objs) if weights is None else [float(x) for x in weights]
    sizes = [footprint] * n_props if prop_sizes is None else [float(s) for s in prop_sizes]
    d_valid, r_region = _scene_parameters(props, objs, thresholds, d_valid, r_region, ratio_d, ratio_r,
                                          k_samples, search_tol)
    T = _pt(target)
    p0 = props[prop_index] if origin_real is None else _pt(origin_real)
    v0 = objs[obj_index] if origin_virtual is None else _pt(origin_virtual)
    lo = _pt(table_origin)
    hi = (lo[0] + float(table_size[0]), lo[1] + float(table_size[1]))
    others = [props[q] for q in range(n_props) if q != prop_index]
    other_sizes = [sizes[q] for q in range(n_props) if q != prop_index]
    size = sizes[prop_index]
    if next_from_virtual is None:
        shift, from_virtual = (0.0, 0.0), T
    else:
        from_virtual = _pt(next_from_virtual)
        shift = (from_virtual[0] - T[0], from_virtual[1] - T[1])

    out = RefDecision([], [], [], [], [], None, d_valid, r_region, prop=prop_index)
    n = int(math.ceil(d_valid / cell))
    for j in range(-n, n + 1):
        for i in range(-n, n + 1):
            ox, oy = i * cell, j * cell
            if ox * ox + oy * oy > d_valid * d_valid:
                continue
            P = (T[0] + ox, T[1] + oy)
            if not footprint_fits(P, size, lo, hi, others, other_sizes, touch_tol):
                continue
            pc = proxy_closeness(P, objs, w, obj_index, others, d_valid, n_props)
            start = (P[0] + shift[0], P[1] + shift[1])
            pr = reset_avoidance(start, from_virtual, props, objs, w, prop_index, obj_index, r_region,
                                 thresholds, eps)
            pn, theta, g, needs = punishment(p0, v0, P, T, thresholds, eps)
            out.candidates.append(P)
            out.pc.append(pc)
            out.pr.append(pr)
            out.pn.append(pn)
            out.importance.append(importance(pc, pr, pn, a, b, -abs(c)))
            out.theta.append(theta)
            out.gain.append(g)
            out.needs_reset.append(needs)
    if not out.candidates:
        out.fallback = "nearest_free_location"
        return out
    out.chosen = _argmax(out.importance)
    out.location = out.candidates[out.chosen]
    return out
