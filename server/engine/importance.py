"""Proxy importance I = a·PC + b·PR + c·PN (Algorithm 3, docs/design.md §6), for many candidates at once.

A candidate is a position P where a prop stands (prop selection) or could stand (placement)
to proxy the selected object at V. Every function scores all N candidates in one pass.
"""

from __future__ import annotations

import numpy as np

from pihr.server.engine.gains import Thresholds, gains, needs_reset, normalised_gain
from pihr.server.engine.reset_avoidance import reset_avoidance

__all__ = ["combine", "proxy_closeness", "punishment", "reset_avoidance"]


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


def punishment(origin_real, origin_virtual, candidates, target_virtual, thresholds: Thresholds
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PN = G + p of the current redirection (P0, V0)→(candidate, V): returns PN, θ, g, needs."""
    theta, g = gains(origin_real, origin_virtual, candidates, target_virtual, thresholds.translation_rule)
    needs = needs_reset(theta, g, thresholds)
    return normalised_gain(theta, g, thresholds) + needs, theta, g, needs


def combine(pc, pr, pn, a: float, b: float, c: float) -> np.ndarray:
    """I = a·PC + b·PR + c·PN; c is +|c| for selection, −|c| for placement."""
    return a * pc + b * pr + c * pn
