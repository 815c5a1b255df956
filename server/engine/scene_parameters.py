"""Scene parameters D (valid proxy distance) and R (reset region radius), docs/design.md §5.

Recomputed at every interaction by the planners.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from pihr.server.engine.gains import Thresholds, gains, needs_reset


def pair_distances(props, objects) -> np.ndarray:
    """(K, M) distances from every prop to every object."""
    p = np.asarray(props, dtype=float).reshape(-1, 2)
    v = np.asarray(objects, dtype=float).reshape(-1, 2)
    diff = p[:, None, :] - v[None, :, :]
    return np.hypot(diff[..., 0], diff[..., 1])


def coverage(distances: np.ndarray, n_objects: int, d: float) -> float:
    """#{(prop, object) pairs closer than d} / #objects (pairs, not objects: the paper's Fig. 3)."""
    return float(np.count_nonzero(distances < d)) / n_objects


def valid_proxy_distance(props, objects, ratio_d: float = 0.8, tol: float = 1e-3) -> float:
    """Smallest D with coverage(D) ≥ ratio_d, by binary search over [min, max] pair distance until
    the interval is under ``tol``; 2 × the final midpoint when no probe satisfied it (Algorithm 1).
    ``valid_proxy_distances`` of the one layout, in the fewest numpy calls (once per decision)."""
    p = np.asarray(props, dtype=float).reshape(-1, 2)
    v = np.asarray(objects, dtype=float).reshape(-1, 2)
    diff = p[:, None, :] - v[None, :, :]
    flat = np.sort(np.hypot(diff[..., 0], diff[..., 1]).reshape(-1))
    size = flat.shape[0]
    if size == 0:
        raise ValueError("valid proxy distance needs at least one prop and one object")
    need = _need(size, v.shape[0], float(ratio_d))
    critical = -np.inf if need == 0 else (np.inf if need > size else float(flat[need - 1]))
    return _search(float(flat[0]), float(flat[-1]), critical, tol)


def valid_proxy_distances(props, objects, ratio_d: float = 0.8, tol: float = 1e-3) -> np.ndarray:
    """``valid_proxy_distance`` of B layouts at once: props (B, K, 2), the same objects (M, 2)."""
    p = np.asarray(props, dtype=float)
    v = np.asarray(objects, dtype=float).reshape(-1, 2)
    diff = p[:, :, None, :] - v[None, None, :, :]
    flat = np.sort(np.hypot(diff[..., 0], diff[..., 1]).reshape(p.shape[0], -1), axis=1)
    if flat.shape[1] == 0:
        raise ValueError("valid proxy distance needs at least one prop and one object")
    size = flat.shape[1]
    need = _need(size, v.shape[0], float(ratio_d))
    out = np.empty(p.shape[0])
    for i in range(p.shape[0]):
        critical = -np.inf if need == 0 else (np.inf if need > size else float(flat[i, need - 1]))
        out[i] = _search(float(flat[i, 0]), float(flat[i, -1]), critical, tol)
    return out


@lru_cache(maxsize=256)
def _need(size: int, n_objects: int, ratio_d: float) -> int:
    """The fewest pairs within D that make the coverage reach ``ratio_d`` (``size`` + 1: never)."""
    return next(c for c in range(size + 2) if c / n_objects >= ratio_d or c > size)


def _search(lo: float, hi: float, critical: float, tol: float) -> float:
    """Algorithm 1's binary search on the sorted pair distances' [lo, hi]. coverage(mid) ≥ ratio ⟺
    #{pairs < mid} ≥ need ⟺ mid > the need-th smallest distance (``critical``): the search runs on
    plain floats, with the same probes and result as counting at every step."""
    found, mid = False, (lo + hi) / 2.0
    while hi - lo >= tol:
        mid = (lo + hi) / 2.0
        if mid > critical:
            hi, found = mid, True
        else:
            lo = mid
    return hi if found else 2.0 * mid


def no_reset_fraction(radius: float, d: float, thresholds: Thresholds, k: int) -> float:
    """Fraction of the K points c on the circle of ``radius`` around the midpoint of a prop at
    (0, 0) and an object at (d, 0) for which (prop→c, object→c) needs no reset."""
    phi = 2.0 * np.pi * np.arange(k) / k
    c = np.stack([d / 2.0 + radius * np.cos(phi), radius * np.sin(phi)], axis=1)
    theta, g = gains(np.zeros(2), np.array([d, 0.0]), c, c, thresholds.translation_rule)
    return float(np.count_nonzero(~needs_reset(theta, g, thresholds))) / k


@lru_cache(maxsize=256)
def _unit_reset_radius(thresholds: Thresholds, ratio_r: float, k: int, rel_tol: float) -> float:
    """R for D = 1. Gains depend only on angles and length ratios, so R scales with D exactly;
    searching once at unit scale (finely) and scaling gives the search's answer for any D."""
    hi, doublings = 1.0, 0
    while no_reset_fraction(hi, 1.0, thresholds, k) < ratio_r:
        hi *= 2.0
        doublings += 1
        if doublings > 60:
            return float("inf")
    lo = 0.0
    while hi - lo >= rel_tol:
        mid = (lo + hi) / 2.0
        if no_reset_fraction(mid, 1.0, thresholds, k) >= ratio_r:
            hi = mid
        else:
            lo = mid
    return hi


def reset_region_radius(d: float, thresholds: Thresholds, ratio_r: float = 0.5, k: int = 28,
                        tol: float = 1e-3) -> float:
    """Smallest radius r whose circle has a no-reset fraction ≥ ratio_r (Algorithm 2): the upper
    end starts at D and doubles until reached, then binary search to ``tol`` (done at unit
    scale, to tol/1000 of D, and scaled, which lands within ``tol`` of the direct search)."""
    if not d > 0:
        return 0.0
    return d * _unit_reset_radius(thresholds, float(ratio_r), int(k), min(tol, 1e-6))
