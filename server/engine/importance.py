"""Proxy importance I = a·PC + b·PR + c·PN (Algorithm 3, docs/design.md §6), for many candidates at once.

A candidate is a position P where a prop stands (prop selection) or could stand (placement)
to proxy the selected object at V. Every function scores all N candidates in one pass.
"""

from __future__ import annotations

import numpy as np

from pihr.server.engine.gains import EPS, Thresholds, gains, needs_reset, normalised_gain


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) distances; b's coordinates are made contiguous for the inner loops."""
    bx, by = np.ascontiguousarray(np.asarray(b, dtype=float).reshape(-1, 2).T)
    dx = a[:, 0, None] - bx
    dy = a[:, 1, None] - by
    return np.sqrt(dx * dx + dy * dy)


def proxy_closeness(candidates, objects, weights, others, d_valid: float, n_props: int) -> np.ndarray:
    """PC per candidate (N,).

    ``objects`` (M, 2) and ``weights`` (M,) are the objects V' ≠ V; ``others`` (K', 2) the props
    a candidate competes with for rank (for an existing prop: all props, its own equal distance
    never counting as closer; for a placement candidate: all props but the one being moved).
    When nothing is covered, PC = −D·√|props|, the lowest value PC can take (docs/design.md §6)."""
    cand = np.asarray(candidates, dtype=float).reshape(-1, 2)
    # Candidates on the last axis throughout: numpy's inner loops then run over the long axis.
    d = _dist(objects, cand)  # (M, N)
    covered = d < d_valid
    d_others = _dist(np.asarray(others, dtype=float).reshape(-1, 2), objects)  # (K', M)
    rank = 1.0 + (d[None, :, :] > d_others[:, :, None]).sum(axis=0)  # (M, N)
    w = np.where(covered, np.asarray(weights, dtype=float)[:, None], 0.0)
    vnum = w.sum(axis=0)
    pc_sum = -(w * d * np.sqrt(rank)).sum(axis=0)
    lowest = -d_valid * np.sqrt(n_props)
    with np.errstate(divide="ignore", invalid="ignore"):
        pc = np.where(vnum > 0, pc_sum / np.where(vnum > 0, vnum, 1.0) ** 1.5, lowest)
    return pc


def reset_avoidance(candidates, shift_real, from_virtual, props, objects, weights,
                    r_region: float, thresholds: Thresholds, eps: float = EPS) -> np.ndarray:
    """PR per candidate (N,) for a placement (docs/design.md §6).

    The next redirection starts from the pair (candidate + ``shift_real``, ``from_virtual``):
    shift 0 and the virtual target for the placed pair itself, or the offset to a rest point.
    Over every pair (prop P' in ``props`` (K', 2), object V' in ``objects`` (M', 2)) whose
    midpoint lies within R of that pair's midpoint, PR is the ``weights``-weighted fraction whose
    redirection (→P', →V') needs no reset; 0 when no pair counts.

    Vectorised by structure: the real move P' − start depends only on (candidate, prop) and the
    virtual move V' − from_virtual only on the object, so the only (N, K'·M') work is a few
    comparisons and two matrix products."""
    cand = np.asarray(candidates, dtype=float).reshape(-1, 2)
    n = cand.shape[0]
    k, m = props.shape[0], objects.shape[0]
    if n == 0 or k == 0 or m == 0:
        return np.zeros(n)
    start = cand + np.asarray(shift_real, dtype=float)  # (N, 2) real hand at the next start
    fv = np.asarray(from_virtual, dtype=float)
    # Layout (K', M', N): candidates last, so every elementwise pass runs over the long axis.
    sx, sy = np.ascontiguousarray(start.T)
    px = props[:, 0, None] - sx  # (K', N) real moves P' − start
    py = props[:, 1, None] - sy
    lp2 = px * px + py * py
    v = objects - fv  # (M', 2) virtual moves V' − fv
    lv2 = np.einsum("ij,ij->i", v, v)
    g2 = thresholds.translation ** 2
    cos_t = np.cos(np.radians(thresholds.angular_deg))
    # p·v = P'·v − start·v
    dot = (props @ v.T)[:, :, None] - (v[:, 0, None] * sx + v[:, 1, None] * sy)[None, :, :]
    lp2_ = lp2[:, None, :]
    ok = ((dot >= np.sqrt(lp2)[:, None, :] * (cos_t * np.sqrt(lv2))[None, :, None])
          & (lp2_ >= (lv2 / g2)[None, :, None]))
    if thresholds.two_sided:
        ok &= lp2_ <= (lv2 * g2)[None, :, None]
    small_p = lp2 < eps * eps
    small_v = lv2 < eps * eps
    if small_p.any() or small_v.any():
        degenerate = small_p[:, None, :] | small_v[None, :, None]
        ok = np.where(degenerate, small_p[:, None, :] & small_v[None, :, None], ok)
    # Reset-region membership of the pair midpoints: |mid − pm|² ≤ R², as 2·pm·mid ≥ |mid|² + |pm|² − R².
    mid = (start + fv) / 2.0  # (N, 2)
    pair_mid = ((props[:, None, :] + objects[None, :, :]) / 2.0).reshape(-1, 2)  # (Q, 2)
    rhs = np.einsum("ij,ij->i", pair_mid, pair_mid) - r_region * r_region  # (Q,)
    mx, my = np.ascontiguousarray(mid.T)
    in_region = ((2.0 * pair_mid[:, 0, None]) * mx + (2.0 * pair_mid[:, 1, None]) * my
                 >= rhs[:, None] + (mx * mx + my * my))  # (Q, N)
    w = np.broadcast_to(np.asarray(weights, dtype=float), (k, m)).reshape(-1)  # (Q,)
    count = w @ in_region
    good = w @ (in_region & ok.reshape(-1, n))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(count > 0, good / np.where(count > 0, count, 1.0), 0.0)


def punishment(origin_real, origin_virtual, candidates, target_virtual, thresholds: Thresholds
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PN = G + p of the current redirection (P0, V0)→(candidate, V): returns PN, θ, g, needs."""
    theta, g = gains(origin_real, origin_virtual, candidates, target_virtual, thresholds.translation_rule)
    needs = needs_reset(theta, g, thresholds)
    return normalised_gain(theta, g, thresholds) + needs, theta, g, needs


def combine(pc, pr, pn, a: float, b: float, c: float) -> np.ndarray:
    """I = a·PC + b·PR + c·PN; c is +|c| for selection, −|c| for placement."""
    return a * pc + b * pr + c * pn
