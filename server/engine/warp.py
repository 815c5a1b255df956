"""Body warping with a carried-over offset (docs/design.md §3; Azmandian et al. 2016)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Redirection:
    """One redirection: the real hand starts at ``origin`` carrying ``origin_offset`` (virtual −
    real) and must end at the pair (``real_target``, ``virtual_target``)."""

    origin: np.ndarray
    origin_offset: np.ndarray
    real_target: np.ndarray
    virtual_target: np.ndarray
    _floats: tuple | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if all(np.shape(v) == (2,) for v in (self.origin, self.origin_offset, self.real_target, self.virtual_target)):
            t = np.asarray(self.virtual_target, dtype=float) - np.asarray(self.real_target, dtype=float)
            object.__setattr__(self, "_floats", tuple(float(v) for v in (
                *self.origin, *self.real_target, *self.origin_offset, *t)))

    @classmethod
    def between(cls, real0, virtual0, real1, virtual1) -> "Redirection":
        r0 = np.asarray(real0, dtype=float)
        return cls(r0, np.asarray(virtual0, dtype=float) - r0,
                   np.asarray(real1, dtype=float), np.asarray(virtual1, dtype=float))

    @property
    def target_offset(self) -> np.ndarray:
        return self.virtual_target - self.real_target

    def offset(self, hand) -> np.ndarray:
        return warp_offset(hand, self.origin, self.origin_offset, self.real_target, self.target_offset)

    def offset_at(self, x: float, y: float) -> tuple[float, float]:
        """:meth:`offset` for one 2-D hand position in plain floats: the per-pose path, where
        numpy's call overhead would cost more than the arithmetic."""
        if self._floats is None:
            o = self.offset(np.array((x, y)))
            return float(o[0]), float(o[1])
        ox, oy, tx, ty, o0x, o0y, o1x, o1y = self._floats
        d_o = math.hypot(x - ox, y - oy)
        d_t = math.hypot(x - tx, y - ty)
        total = d_o + d_t
        alpha = 1.0 if d_t == 0 or total <= 0 else min(max(d_o / total, 0.0), 1.0)
        return (1.0 - alpha) * o0x + alpha * o1x, (1.0 - alpha) * o0y + alpha * o1y


def warp_offset(hand, origin, origin_offset, real_target, target_offset) -> np.ndarray:
    """Offset (virtual − real) for the real hand at ``hand``: ``(1 − α)·O0 + α·O1`` with
    ``α = dO / (dO + dT)``; exact at both ends, α = 1 on the target. Works on ``(..., d)``."""
    h = np.asarray(hand, dtype=float)
    d_o = np.linalg.norm(h - origin, axis=-1)
    d_t = np.linalg.norm(h - real_target, axis=-1)
    total = d_o + d_t
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.where(total > 0, d_o / np.where(total > 0, total, 1.0), 1.0)
    alpha = np.where(d_t == 0, 1.0, np.clip(alpha, 0.0, 1.0))[..., None]
    return (1.0 - alpha) * np.asarray(origin_offset, dtype=float) + alpha * np.asarray(target_offset, dtype=float)
