"""Every number the engine uses, named, with the defaults docs/design.md fixes."""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class EngineSettings:
    ratio_d: float = 0.8
    """RATIO_D: wanted (prop, object) pairs within D per object (docs/design.md §5)."""
    ratio_r: float = 0.5
    """RATIO_R: wanted fraction of no-reset points on the reset-region circle (docs/design.md §5)."""
    k_samples: int = 28
    """K: points sampled on the reset-region circle."""
    search_tol: float = 1e-3
    """Binary searches for D and R stop when the interval is under this many metres."""
    weight_pc: float = 2.0
    """a: weight of proxy closeness in I."""
    weight_pr: float = 5.0
    """b: weight of reset-avoidance possibility in I."""
    weight_pn: float = 1.0
    """|c|: weight of the punishment; +c when selecting a prop, −c when placing."""
    cell: float = 0.03
    """Side of a placement-candidate grid cell (m)."""
    footprint: float = 0.10
    """Side of a prop's square footprint (m), used when a prop has no size of its own."""
    free_search_step: float = 0.01
    """Grid step (m) of the nearest-free-location search used as the last resort."""
    median_iterations: int = 200
    """Weiszfeld iterations for CC2's geometric median."""
    tie_travel: float = 1e-3
    """Expected-reset and look-ahead planners: cost of a metre of the real hand's travel, the
    tie-break between plans with the same expected resets (far below a reset's 1 and below the
    smallest step of an expectation over objects)."""
    beam_width: int = 6
    """Look-ahead planner: states kept per level of its beam search."""
    beam_per_prop: int = 1
    """Look-ahead planner: placements kept per (state, prop) in its beam search."""
    future_cell: float = 0.06
    """Expected-reset and look-ahead planners: grid cell (m) of the placements that need a reset
    (the reset-free ones are on ``cell``'s grid); a subset of the engine's grid, as after a reset
    only the placement's future counts. Where nothing fits on it, ``cell``'s grid is used."""
    reset_aware: bool = False
    """PIHR, beyond the paper: judge a candidate that needs a reset by its redirection from the
    reset point (docs/design.md §4; docs/ahead.md). Off here, so that the engine's PIHR is the paper's;
    the commands (``pihr simulate``, ``serve``, ``demo``) turn it on unless told ``off``, as it
    halves the post-reset over-threshold rate with no reset rate worse beyond noise."""
    weight_ready: float = 3.0
    """Reset-aware PIHR: weight in a placement's I of its readiness, the share of objects a prop
    could proxy right after a reset with no warp over the thresholds (docs/ahead.md)."""
    horizon: int = 3
    """Look-ahead planner: known next tasks it looks at (k), when the method name gives none."""

    def __post_init__(self) -> None:
        checks = {
            "ratio_d": self.ratio_d > 0,
            "ratio_r": 0 < self.ratio_r <= 1,
            "k_samples": self.k_samples >= 1,
            "search_tol": self.search_tol > 0,
            "cell": self.cell > 0,
            "footprint": self.footprint > 0,
            "free_search_step": self.free_search_step > 0,
            "median_iterations": self.median_iterations >= 1,
            "tie_travel": 0 <= self.tie_travel < 1e-2,
            "beam_width": self.beam_width >= 1,
            "beam_per_prop": self.beam_per_prop >= 1,
            "horizon": self.horizon >= 0,
            "future_cell": self.future_cell > 0,
            "weight_ready": self.weight_ready >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid engine settings: {', '.join(f'{k}={getattr(self, k)!r}' for k in bad)}")

    def with_(self, **changes) -> "EngineSettings":
        return replace(self, **changes)
