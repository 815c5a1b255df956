"""The dense PR (reset avoidance) as the engine computed it before the pruned form
(``server/engine/reset_avoidance.py``): every (prop, object, candidate) triple tested, the sums as
two float64 matrix-vector products. Kept as the reference that ``bench/pr.py`` times the engine
against and that ``tests/engine/test_pr_fast.py`` checks it against."""

from __future__ import annotations

import numpy as np

from pihr.server.engine.gains import EPS, Thresholds


def reset_avoidance_dense(candidates, shift_real, from_virtual, props, objects, weights,
                          r_region: float, thresholds: Thresholds, eps: float = EPS) -> np.ndarray:
    """PR per candidate (N,): the engine's former ``reset_avoidance``, unchanged."""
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
