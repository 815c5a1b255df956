"""Proxy importance I = a·PC + b·PR + c·PN (Algorithm 3, docs/design.md §6), for many candidates at once.

A candidate is a position P where a prop stands (prop selection) or could stand (placement)
to proxy the selected object at V. Every function scores all N candidates in one pass.
"""

from __future__ import annotations

import numpy as np

from pihr.server.engine import kernels
from pihr.server.engine.gains import EPS, TWO_SIDED, Thresholds, check_rule, gains, needs_reset, normalised_gain
from pihr.server.engine.reset_avoidance import ResetAvoidance, reset_avoidance

__all__ = ["Closeness", "Punishment", "ResetAvoidance", "combine", "proxy_closeness", "punishment", "reset_avoidance"]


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
    When nothing is covered, PC = −D·√|props|, the lowest value PC can take (docs/design.md §6).
    The same as ``Closeness(objects, …)(candidates)``, built once for several candidate sets."""
    return Closeness(objects, weights, others, d_valid, n_props)(candidates)


class Closeness:
    """PC's candidate-independent part: the objects' coordinates, their weights, and the distances
    from every competing prop to every object (``d_others``). Calling it with candidates (N, 2)
    gives ``proxy_closeness``'s values, from the same floating-point expressions."""

    def __init__(self, objects, weights, others, d_valid: float, n_props: int) -> None:
        self.objects = objects = np.asarray(objects, dtype=float).reshape(-1, 2)
        self.ox, self.oy = objects[:, 0, None], objects[:, 1, None]
        self.w = np.asarray(weights, dtype=float)[:, None]  # (M, 1)
        self.d_others = _dist(np.asarray(others, dtype=float).reshape(-1, 2), objects)[:, :, None]  # (K', M, 1)
        self.d_valid = d_valid
        self.lowest = -d_valid * np.sqrt(n_props)

    def __call__(self, candidates) -> np.ndarray:
        return self.of_xy(*np.ascontiguousarray(np.asarray(candidates, dtype=float).reshape(-1, 2).T))

    def of_xy(self, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
        """PC of the candidates of coordinates ``bx``, ``by`` (N,) each."""
        kern = kernels.get()
        if kern is not None:  # the compiled loop (kernels.py), the same expressions
            if not hasattr(self, "_kernel_args"):
                c = np.ascontiguousarray
                self._kernel_args = (c(self.ox[:, 0]), c(self.oy[:, 0]), c(self.w[:, 0]), c(self.d_others[:, :, 0]),
                                     float(self.d_valid), float(self.lowest))
            out = np.empty(bx.shape[0])
            kern.pc(np.ascontiguousarray(bx, dtype=float), np.ascontiguousarray(by, dtype=float), *self._kernel_args,
                    out)
            return out
        # Candidates on the last axis throughout: numpy's inner loops then run over the long axis.
        dx = self.ox - bx
        dy = self.oy - by
        d = np.sqrt(dx * dx + dy * dy)  # (M, N)
        rank = 1.0 + (d[None, :, :] > self.d_others).sum(axis=0)  # (M, N)
        w = np.where(d < self.d_valid, self.w, 0.0)
        vnum = w.sum(axis=0)
        pc_sum = -(w * d * np.sqrt(rank)).sum(axis=0)
        some = vnum > 0
        with np.errstate(divide="ignore", invalid="ignore"):  # only for weights given infinite
            return np.where(some, pc_sum / np.where(some, vnum, 1.0) ** 1.5, self.lowest)


def punishment(origin_real, origin_virtual, candidates, target_virtual, thresholds: Thresholds
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PN = G + p of the current redirection (P0, V0)→(candidate, V): returns PN, θ, g, needs."""
    theta, g = gains(origin_real, origin_virtual, candidates, target_virtual, thresholds.translation_rule)
    needs = needs_reset(theta, g, thresholds)
    return normalised_gain(theta, g, thresholds) + needs, theta, g, needs


class Punishment:
    """``punishment`` from one origin (P0, V0) to one virtual target V, for candidate sets (N, 2):
    the virtual move, its length and the thresholds' logarithms computed once; the values are
    ``punishment``'s, from the same floating-point expressions (``gains.gains_of_moves``,
    ``needs_reset``, ``normalised_gain``)."""

    def __init__(self, origin_real, origin_virtual, target_virtual, thresholds: Thresholds, eps: float = EPS):
        self.rx, self.ry = np.asarray(origin_real, dtype=float)
        self.thresholds = thresholds
        v = np.asarray(target_virtual, dtype=float) - np.asarray(origin_virtual, dtype=float)
        self.vx, self.vy = np.array(v[0]), np.array(v[1])
        self.lv = np.hypot(self.vx, self.vy)
        self.small_v = bool(self.lv < eps)
        self.eps = eps
        self.two_sided = check_rule(thresholds.translation_rule) == TWO_SIDED
        self.log_g = np.log(thresholds.translation)

    def __call__(self, candidates) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.of_xy(*np.ascontiguousarray(np.asarray(candidates, dtype=float).reshape(-1, 2).T))

    def of_xy(self, cx: np.ndarray, cy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """PN, θ, g, needs of the candidates of coordinates ``cx``, ``cy`` (N,) each."""
        kern = kernels.get()
        if kern is not None:  # the compiled loop (kernels.py), the same expressions
            n = cx.shape[0]
            pn, theta, g, needs = np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=bool)
            t = self.thresholds
            kern.pn(np.ascontiguousarray(cx, dtype=float), np.ascontiguousarray(cy, dtype=float), float(self.rx),
                    float(self.ry), float(self.vx), float(self.vy), float(self.lv), self.small_v, float(self.eps),
                    self.two_sided, float(t.angular_deg), float(t.translation), float(self.log_g), pn, theta, g, needs)
            return pn, theta, g, needs
        px = cx - self.rx
        py = cy - self.ry
        vx, vy, lv = self.vx, self.vy, self.lv
        lp = np.hypot(px, py)
        small_p = lp < self.eps
        with np.errstate(divide="ignore", invalid="ignore"):
            cos = (px * vx + py * vy) / (lp * lv)
            g = lv / lp
            if self.two_sided:
                g = np.maximum(g, lp / lv)
        theta = np.degrees(np.arccos(np.minimum(np.maximum(cos, -1.0), 1.0)))  # np.clip's values
        if self.small_v:
            theta = np.zeros_like(theta)
            g = np.where(small_p, 1.0, np.inf)
        elif small_p.any():
            theta = np.where(small_p, 0.0, theta)
            g = np.where(small_p, np.inf, g)
        t = self.thresholds
        needs = (theta > t.angular_deg) | (g > t.translation)
        pn = np.maximum(theta / t.angular_deg, np.maximum(np.log(g), 0.0) / self.log_g)
        return pn + needs, theta, g, needs


def combine(pc, pr, pn, a: float, b: float, c: float) -> np.ndarray:
    """I = a·PC + b·PR + c·PN; c is +|c| for selection, −|c| for placement."""
    return a * pc + b * pr + c * pn
