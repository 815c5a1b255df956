"""Optional compiled kernels (numba, the ``fast`` extra) for the decision's hot loops (docs/design.md §6).

Each kernel computes, in one call, what a scorer otherwise computes in tens of small numpy calls:

- ``pr``: PR of a lattice's candidates, the dense form of ``reset_avoidance`` (every (prop, object,
  candidate) triple: the region test, the angle, gain and ε tests, the weighted sums);
- ``pc``: PC of a lattice's candidates (``importance.Closeness``);
- ``pn``: PN, θ, g and the reset test of a lattice's candidates (``importance.Punishment``);
- ``next_pick_mover``, ``next_pick_other``: the look-ahead heuristic's term of one user for a batch
  of children (``search._next_pick_free``: ``gains.passes`` over (child, prop, object) and the share
  of free objects), for the user who moves and for another.

Every boolean comes from the numpy path's own floating-point expressions, in the same order (no
fast-math, so no fused multiply-add), so the tests are the numpy path's; only the order of the
weighted sums can differ (by rounding, ~1e-16). numba is imported lazily, at the first decision that
asks for a kernel, never at import; the kernels are compiled with ``cache=True`` into
``NUMBA_CACHE_DIR``, or when it is not set ``$XDG_CACHE_HOME/pihr/numba`` (by default
``~/.cache/pihr/numba``; numba's own setting, set for this process only), so that a read-only
install still caches. When numba is not installed, when ``PIHR_NO_NUMBA=1``, or unless the kernels
are on (``ENABLED``, or ``PIHR_NUMBA=1``), ``get()`` is None and the numpy path runs.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

ENABLED = False
"""Whether the kernels are used when numba is importable (``PIHR_NUMBA=1`` turns them on,
``PIHR_NO_NUMBA=1`` off, whatever this says). Off by default: see docs/design.md §6 for why."""

_compiled: list = []
"""[the kernels' namespace, or None when numba failed to import], once tried."""


def wanted() -> bool:
    """Whether the kernels should run (the switches only; numba not imported). Off unless asked for
    (``ENABLED`` or ``PIHR_NUMBA``), and then ``PIHR_NO_NUMBA`` wins: the usual case (nothing asked)
    reads one variable."""
    env = os.environ
    if not ENABLED and env.get("PIHR_NUMBA", "") in ("", "0"):
        return False
    return env.get("PIHR_NO_NUMBA", "") in ("", "0")


def cache_dir() -> Path:
    """Where the compiled kernels are cached: NUMBA_CACHE_DIR, else the user's cache."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pihr" / "numba"


def get():
    """The kernels (``pr``, ``pc``, ``pn``, ``next_pick_mover``, ``next_pick_other``), or None: the
    numpy path."""
    if not wanted():
        return None
    if not _compiled:
        _compiled.append(_build())
    return _compiled[0]


def _build():
    try:
        import numba  # optional: the ``fast`` extra
    except ImportError:
        return None
    if not numba.config.CACHE_DIR:  # NUMBA_CACHE_DIR unset: the user's cache, not the package's folder
        numba.config.CACHE_DIR = str(cache_dir())
    return _Kernels(numba.njit(cache=True, nogil=True))


class _Kernels:
    def __init__(self, njit) -> None:
        global _passes_nb
        _passes_nb = njit(_passes)
        self.pr = njit(_pr)
        self.pc = njit(_pc)
        self.pn = njit(_pn)
        self.next_pick_mover = njit(_next_pick_mover)
        self.next_pick_other = njit(_next_pick_other)


# ---- the kernels' Python source (compiled by numba; also runnable as plain Python, slowly) ----------

def _pr(cx, cy, shift0, shift1, fv0, fv1, px0, py0, pv, vx, vy, cvl, lv_lo, lv_hi, two_sided, small_v,
        ax, ay, rhs, w, eps2, out):
    """PR per candidate into ``out`` (N,): ``reset_avoidance._Factors.dense``'s tests per triple.
    ``pv``, ``ax``, ``ay``, ``rhs``, ``w``: per pair q = k·M + m (flat)."""
    n, k, m = cx.shape[0], px0.shape[0], vx.shape[0]
    for c in range(n):
        sx = cx[c] + shift0
        sy = cy[c] + shift1
        mx = (sx + fv0) / 2.0
        my = (sy + fv1) / 2.0
        mm = mx * mx + my * my
        count = 0.0
        good = 0.0
        for kk in range(k):
            px = px0[kk] - sx
            py = py0[kk] - sy
            lp2 = px * px + py * py
            root = np.sqrt(lp2)
            small_p = lp2 < eps2
            for mo in range(m):
                q = kk * m + mo
                if (ax[q] * mx + ay[q] * my) >= (rhs[q] + mm):
                    count += w[q]
                    if small_p or small_v[mo]:
                        ok = small_p and small_v[mo]
                    else:
                        dot = pv[q] - (vx[mo] * sx + vy[mo] * sy)
                        ok = (dot >= root * cvl[mo]) and (lp2 >= lv_lo[mo])
                        if two_sided:
                            ok = ok and lp2 <= lv_hi[mo]
                    if ok:
                        good += w[q]
        out[c] = good / count if count > 0 else 0.0


def _pc(bx, by, ox, oy, w, d_others, d_valid, lowest, out):
    """PC per candidate into ``out`` (N,): ``importance.Closeness.of_xy``'s expressions."""
    n, m, k = bx.shape[0], ox.shape[0], d_others.shape[0]
    for c in range(n):
        vnum = 0.0
        total = 0.0
        for mo in range(m):
            dx = ox[mo] - bx[c]
            dy = oy[mo] - by[c]
            d = np.sqrt(dx * dx + dy * dy)
            if d < d_valid:
                rank = 1.0
                for kk in range(k):
                    if d > d_others[kk, mo]:
                        rank += 1.0
                wm = w[mo]
                vnum += wm
                total += wm * d * np.sqrt(rank)
        out[c] = -total / vnum ** 1.5 if vnum > 0 else lowest


def _pn(cx, cy, rx, ry, vx, vy, lv, small_v, eps, two_sided, angular_deg, translation, log_g, pn, theta, g, needs):
    """PN, θ, g, needs per candidate into the four (N,) arrays: ``importance.Punishment.of_xy``'s
    expressions (hypot; θ = degrees(arccos(clip(cos))), as numpy's degrees, x·(180/π))."""
    for c in range(cx.shape[0]):
        px = cx[c] - rx
        py = cy[c] - ry
        lp = math.hypot(px, py)
        small_p = lp < eps
        if small_v:
            th = 0.0
            gg = 1.0 if small_p else math.inf
        elif small_p:
            th = 0.0
            gg = math.inf
        else:
            cos = (px * vx + py * vy) / (lp * lv)
            gg = lv / lp
            if two_sided:
                gg = max(gg, lp / lv)
            th = math.acos(min(max(cos, -1.0), 1.0)) * (180.0 / math.pi)
        need = th > angular_deg or gg > translation
        theta[c] = th
        g[c] = gg
        needs[c] = need
        pn[c] = max(th / angular_deg, max(math.log(gg), 0.0) / log_g) + (1.0 if need else 0.0)


def _passes(px, py, vx, vy, lv2, root_lv2, g2, g2_lv2, cos_t, two_sided, eps2, small_v):
    """``gains.passes`` of one (p, v) from v's precomputed parts (``search._Moves``)."""
    lp2 = px * px + py * py
    small_p = lp2 < eps2
    if small_p or small_v:
        return small_p and small_v
    ok = (px * vx + py * vy >= (cos_t * np.sqrt(lp2)) * root_lv2) and (lv2 <= g2 * lp2)
    if two_sided:
        ok = ok and lp2 <= g2_lv2
    return ok


def _next_pick_mover(props, parent, prop, bx, by, moved_ok, vx, vy, lv2, root_lv2, g2, g2_lv2, cos_t, two_sided,
                     eps2, small_v, prob, out):
    """The mover's term of ``search._next_pick_free`` added into ``out`` (N,): child c's props
    (``props[parent[c]]``, (B, Kq, 2)) allow object j when ``passes(prop − (bx[c], by[c]), v_j)``
    (base + loc; v_j's parts as ``search._Moves`` holds them, (M2,)), the placed prop when
    ``moved_ok[j]``; the prop moved away (``prop[c]``) no longer counts at its old place."""
    n, kq, m2 = parent.shape[0], props.shape[1], vx.shape[0]
    for c in range(n):
        b = parent[c]
        free = 0
        for j in range(m2):
            if moved_ok[j]:
                free += 1
                continue
            for kk in range(kq):
                if kk != prop[c] and _passes_nb(props[b, kk, 0] - bx[c], props[b, kk, 1] - by[c], vx[j], vy[j],
                                                lv2[j], root_lv2[j], g2, g2_lv2[j], cos_t, two_sided, eps2,
                                                small_v[j]):
                    free += 1
                    break
        out[c] += prob * (1.0 - free / m2)


def _next_pick_other(parent, prop, rx, ry, fixed_ok, vm, g2, cos_t, two_sided, eps2, prob, out):
    """Another user's term of ``search._next_pick_free`` added into ``out`` (N,): the state's props
    allow object j by ``fixed_ok`` (B, Kq, M2), but the one moved away (``prop[c]``); the placed prop
    when ``gains.passes(rx[c], ry[c], vm[b, j])`` (loc − r0; vm (B, M2, 2) the virtual moves)."""
    n, kq, m2 = parent.shape[0], fixed_ok.shape[1], vm.shape[1]
    for c in range(n):
        b = parent[c]
        free = 0
        for j in range(m2):
            wx = vm[b, j, 0]
            wy = vm[b, j, 1]
            lv2 = wx * wx + wy * wy
            if _passes_nb(rx[c], ry[c], wx, wy, lv2, np.sqrt(lv2), g2, g2 * lv2, cos_t, two_sided, eps2,
                          lv2 < eps2):
                free += 1
                continue
            for kk in range(kq):
                if kk != prop[c] and fixed_ok[b, kk, j]:
                    free += 1
                    break
        out[c] += prob * (1.0 - free / m2)


_passes_nb = _passes
"""What the look-ahead kernels call: ``_passes`` in plain Python, its compiled form once built."""
