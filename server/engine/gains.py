"""Redirection gains and thresholds (docs/design.md §2).

A redirection takes the real hand P0→P1 while the virtual hand goes V0→V1. All functions take
arrays of any matching (broadcastable) shape ``(..., 2)`` so that the planners can score every
candidate at once; they never return NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

EPS = 1e-3
"""Moves shorter than this (metres) count as no move (docs/design.md §2: 1 mm)."""

ONE_SIDED = "one-sided"
"""g = |v|/|p|: only a virtual path longer than the real one is limited (the default; docs/design.md §2)."""
TWO_SIDED = "two-sided"
"""g = max(|v|/|p|, |p|/|v|): shrinking is limited as much as stretching (docs/design.md §2)."""
TRANSLATION_RULES = (ONE_SIDED, TWO_SIDED)


def check_rule(rule: str) -> str:
    """``rule`` if it is a translation rule, else a ValueError naming the two."""
    if rule not in TRANSLATION_RULES:
        raise ValueError(f"unknown translation rule {rule!r}; choose {' or '.join(TRANSLATION_RULES)}")
    return rule


@dataclass(frozen=True)
class Thresholds:
    """The largest unnoticeable redirection: angle in degrees, translation gain, and how the
    translation gain is read (``translation_rule``)."""

    angular_deg: float
    translation: float
    name: str = "custom"
    translation_rule: str = ONE_SIDED

    def __post_init__(self) -> None:
        if not (np.isfinite(self.angular_deg) and 0.0 < self.angular_deg <= 180.0):
            raise ValueError(f"angular threshold must be in (0, 180] degrees, got {self.angular_deg}")
        if not (np.isfinite(self.translation) and self.translation > 1.0):
            raise ValueError(f"translation threshold must be > 1, got {self.translation}")
        check_rule(self.translation_rule)

    @property
    def two_sided(self) -> bool:
        return self.translation_rule == TWO_SIDED

    def with_rule(self, rule: str) -> Thresholds:
        return self if rule == self.translation_rule else replace(self, translation_rule=check_rule(rule))

    @classmethod
    def preset(cls, name: str, rule: str = ONE_SIDED) -> Thresholds:
        try:
            return PRESETS[name.upper()].with_rule(rule)
        except KeyError:
            raise ValueError(f"unknown threshold preset {name!r}; choose one of {', '.join(PRESETS)}") from None


PRESETS: dict[str, Thresholds] = {
    "T1": Thresholds(5.0, 1.1, "T1"),
    "T2": Thresholds(15.0, 1.2, "T2"),
    "T3": Thresholds(30.0, 1.3, "T3"),
}


def gains(p0, v0, p1, v1, rule: str = ONE_SIDED, eps: float = EPS) -> tuple[np.ndarray, np.ndarray]:
    """Angular gain θ (degrees, [0, 180]) and translation gain g under ``rule`` (∞ if impossible):
    ``|v|/|p|`` one-sided, ``max(|v|/|p|, |p|/|v|) ≥ 1`` two-sided. Callers that hold thresholds
    pass ``thresholds.translation_rule``."""
    p = np.asarray(p1, dtype=float) - np.asarray(p0, dtype=float)
    v = np.asarray(v1, dtype=float) - np.asarray(v0, dtype=float)
    return gains_of_moves(p, v, rule, eps)


def gains_of_moves(p: np.ndarray, v: np.ndarray, rule: str = ONE_SIDED, eps: float = EPS
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Gains from the real move ``p`` and the virtual move ``v`` (broadcastable ``(..., 2)``)."""
    p = np.asarray(p, dtype=float)
    v = np.asarray(v, dtype=float)
    # Components as contiguous arrays: the inner loops then run over the long axis.
    px, py = (np.array(p[..., i]) for i in (0, 1))  # copies: contiguous, 0-d kept
    vx, vy = (np.array(v[..., i]) for i in (0, 1))
    lp = np.hypot(px, py)  # hypot, as the reference and math.hypot: the same ε boundary, to the ulp
    lv = np.hypot(vx, vy)
    small_p = lp < eps
    small_v = lv < eps
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = (px * vx + py * vy) / (lp * lv)
        theta = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        g = lv / lp
        if check_rule(rule) == TWO_SIDED:
            g = np.maximum(g, lp / lv)
    theta = np.where(small_p | small_v, 0.0, theta)
    g = np.where(small_p & small_v, 1.0, np.where(small_p ^ small_v, np.inf, g))
    return theta, g


ANGLE_BAND = 1e-7
"""Radians: ``needs_reset_of_moves`` takes an angle's arccos only when its cosine is within this of θ_T's
(far above any arccos's rounding, ~1e-16), and decides the others by the cosine alone."""


@lru_cache(maxsize=64)
def _cos_band(angular_deg: float) -> tuple[float, float]:
    """The cosines of θ_T ± ``ANGLE_BAND``: below the first, θ > θ_T surely; above the second, θ ≤ θ_T."""
    t = float(np.radians(angular_deg))
    lo = float(np.cos(t + ANGLE_BAND)) if t + ANGLE_BAND < np.pi else -2.0  # -2, 2: no cosine is sure there
    hi = float(np.cos(t - ANGLE_BAND)) if t - ANGLE_BAND > 0.0 else 2.0
    return lo, hi


def needs_reset_of_moves(p: np.ndarray, v: np.ndarray, thresholds: Thresholds, eps: float = EPS) -> np.ndarray:
    """``needs_reset(*gains_of_moves(p, v, rule), thresholds)`` for real moves ``p`` (N, 2) and one virtual
    move ``v`` (2,), the same booleans from the same expressions, but θ's arccos is taken only where the
    cosine lies within ``ANGLE_BAND`` of θ_T's: elsewhere the cosine's side of the band decides (the
    look-ahead tests thousands of placements a step)."""
    return reset_and_length(p, v, thresholds, eps)[0]


def reset_and_length(p, v, thresholds: Thresholds, eps: float = EPS) -> tuple[np.ndarray, np.ndarray]:
    """``needs_reset_of_moves``, and the real moves' lengths |p| (``np.hypot``'s, as ``gains_of_moves``'s)."""
    return reset_and_length_xy(np.array(p[..., 0]), np.array(p[..., 1]), v, thresholds, eps)


def reset_and_length_xy(px: np.ndarray, py: np.ndarray, v, thresholds: Thresholds, eps: float = EPS
                        ) -> tuple[np.ndarray, np.ndarray]:
    """``reset_and_length`` of the real moves by coordinate, ``px``, ``py`` (N,)."""
    return reset_and_length_of(px, py, np.array(v[..., 0]), np.array(v[..., 1]), thresholds, eps)


def reset_and_length_of(px, py, vx, vy, thresholds: Thresholds, eps: float = EPS) -> tuple[np.ndarray, np.ndarray]:
    """``needs_reset(*gains_of_moves(p, v, rule), thresholds)`` and |p| from the moves' components (any
    broadcastable shapes), θ's arccos taken only within ``ANGLE_BAND`` of θ_T (``needs_reset_of_moves``)."""
    lp = np.hypot(px, py)
    lv = np.hypot(vx, vy)
    small_p = lp < eps
    small_v = lv < eps
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.minimum(np.maximum((px * vx + py * vy) / (lp * lv), -1.0), 1.0)  # np.clip's values
        g = lv / lp
        if thresholds.two_sided:
            g = np.maximum(g, lp / lv)
    lo, hi = _cos_band(thresholds.angular_deg)
    over = (c <= lo) | (g > thresholds.translation)
    band = (c > lo) & (c < hi)
    if np.count_nonzero(band):
        over[band] |= np.degrees(np.arccos(c[band])) > thresholds.angular_deg
    if np.count_nonzero(small_v) or np.count_nonzero(small_p):  # θ = 0; g = 1 when neither moves, ∞ when one does
        over = np.where(small_p | small_v, small_p ^ small_v, over)
    return over, lp


def needs_reset(theta, g, thresholds: Thresholds) -> np.ndarray:
    """A redirection needs a reset iff θ > θ_T or g > g_T (docs/design.md §2)."""
    return (np.asarray(theta) > thresholds.angular_deg) | (np.asarray(g) > thresholds.translation)


def normalised_gain(theta, g, thresholds: Thresholds) -> np.ndarray:
    """G = max(θ/θ_T, ln g / ln g_T): 1 exactly on the threshold, ∞ for an impossible move; a
    one-sided g below 1 (the virtual path shorter) counts as ln g = 0 (docs/design.md §2)."""
    with np.errstate(divide="ignore"):
        return np.maximum(np.asarray(theta) / thresholds.angular_deg,
                          np.maximum(np.log(np.asarray(g, dtype=float)), 0.0) / np.log(thresholds.translation))


def passes(px, py, vx, vy, thresholds: Thresholds, eps: float = EPS) -> np.ndarray:
    """``~needs_reset(gains_of_moves(p, v))`` from move components, without arccos or division:
    the hot path of the look-ahead search, which checks every candidate against every prop and
    object. The lengths are taken on the inputs before they broadcast (real moves and virtual
    moves usually vary along different axes), so that only a few operations run at full size."""
    px, py, vx, vy = (np.asarray(a, dtype=float) for a in (px, py, vx, vy))
    lp2 = px * px + py * py
    lv2 = vx * vx + vy * vy
    g2 = thresholds.translation * thresholds.translation
    ok = ((px * vx + py * vy >= (np.cos(np.radians(thresholds.angular_deg)) * np.sqrt(lp2)) * np.sqrt(lv2))
          & (lv2 <= g2 * lp2))
    if thresholds.two_sided:
        ok &= lp2 <= g2 * lv2
    eps2 = eps * eps
    small_p = lp2 < eps2
    small_v = lv2 < eps2
    if small_p.any() or small_v.any():
        ok = np.where(small_p | small_v, small_p & small_v, ok)
    return ok
