"""Every number the engine uses, named, with the defaults docs/design.md fixes."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

PLACEMENTS = ("coarse-to-fine", "full")
CELL_RULES = ("scene", "fixed")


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
    """Side of a placement-candidate grid cell (m) with ``cell_rule`` ``fixed`` (the paper's 3 cm); the
    look-ahead's grid is always this one."""
    cell_rule: str = "scene"
    """PIHR's placement grid: ``scene``, its cell follows the valid proxy distance D, D / ``cells_per_d``
    within [``cell_min``, ``cell_max``] (docs/design.md §6, placement candidates); ``fixed``: ``cell``."""
    cells_per_d: float = 10.0
    """``cell_rule`` ``scene``: cells per D, so that the disc of radius D holds about π·10² ≈ 314 grid
    points while the cell is within its bounds."""
    cell_min: float = 0.02
    cell_max: float = 0.06
    placement: str = "coarse-to-fine"
    """PIHR's placement search: ``coarse-to-fine`` scores the grid's points on a coarse lattice, then
    refines around the best few, halving the step down to the grid's cell (docs/design.md §6);
    ``full`` scores every grid point (the paper's, and this engine's before)."""
    coarse_factor: int = 3
    """Coarse-to-fine: the first lattice's step, in grid cells (doubled while more than
    ``coarse_max`` grid points lie on it)."""
    coarse_max: int = 128
    """Coarse-to-fine: most points scored on the first lattice."""
    refine_keep: int = 4
    """Coarse-to-fine: the best points so far around which each finer lattice is scored (its 3 × 3
    neighbourhood on that lattice)."""
    decision_budget_ms: float = 8.0
    """Time a decision may take (``math.inf``: none). At the budget the best so far is taken and the
    decision says it was cut (``Decision.extra["cut"]``): PIHR's placement between its lattices, the
    look-ahead's beam search between its levels. Never before ``budget_free_work``."""
    budget_free_work: float = 1e7
    """Work a decision always does before the budget may cut it, in candidate-pair evaluations (a
    placement candidate, or a beam search child, scored against one (prop, object) pair): a count,
    not a time, so that on scenes of normal size no decision is ever cut and the decisions do not
    depend on the machine's speed; past it (an overload: a huge scene) the clock decides. 0 lets the
    clock cut from the first stage on (``bench/budget.py``)."""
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
    scenarios: int = 3
    """Expected-reset and look-ahead planners: most ways a move may go (a task model's target
    scenarios, docs/design.md §11) a free-mode pick is judged over; more are sampled down to this
    many, systematically by weight."""
    sampled_width: int = 3
    """Look-ahead planner in free mode (no task known past the move, a task model's next moves): the
    placements, best by the one-step key, judged over the sampled next moves."""
    scenario_cell: float = 0.12
    """Expected-reset and look-ahead planners: grid cell (m) of the placements a free-mode pick's scenarios
    are judged with (what the prop's placement could be; the placement itself is decided on ``cell``'s
    grid once its target is known)."""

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
            "scenarios": self.scenarios >= 1,
            "scenario_cell": self.scenario_cell > 0,
            "sampled_width": self.sampled_width >= 1,
            "future_cell": self.future_cell > 0,
            "weight_ready": self.weight_ready >= 0,
            "cell_rule": self.cell_rule in CELL_RULES,
            "cells_per_d": self.cells_per_d > 0,
            "cell_min": 0 < self.cell_min <= self.cell_max,
            "placement": self.placement in PLACEMENTS,
            "coarse_factor": self.coarse_factor >= 1,
            "coarse_max": self.coarse_max >= 1,
            "refine_keep": self.refine_keep >= 1,
            "decision_budget_ms": self.decision_budget_ms > 0,
            "budget_free_work": self.budget_free_work >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid engine settings: {', '.join(f'{k}={getattr(self, k)!r}' for k in bad)}")

    def with_(self, **changes) -> EngineSettings:
        return replace(self, **changes)

    def full_grid(self) -> EngineSettings:
        """These settings with PIHR's placement as before: every point of the fixed ``cell`` grid."""
        return replace(self, placement="full", cell_rule="fixed")

    def placement_cell(self, d_valid: float) -> float:
        """PIHR's placement grid cell for a scene of valid proxy distance ``d_valid``."""
        if self.cell_rule == "fixed":
            return self.cell
        return float(min(max(d_valid / self.cells_per_d, self.cell_min), self.cell_max))


class Budget:
    """One decision's time budget, on an injectable clock (``timer``, seconds). With no budget
    (``ms`` infinite) the clock is never read. ``spend`` counts the work done; ``over`` is True once
    the work is past ``free_work`` and the time past the budget, and stays so (``cut``)."""

    def __init__(self, ms: float, timer: Callable[[], float] | None = None, free_work: float = 0.0) -> None:
        self.limit = ms / 1e3 if math.isfinite(ms) else None
        self.timer = timer or time.perf_counter
        self.free_work = float(free_work)
        self.work = 0.0
        self.cut = False
        self.start = self.timer() if self.limit is not None else 0.0

    @classmethod
    def of(cls, settings: EngineSettings, timer: Callable[[], float] | None = None) -> Budget:
        return cls(settings.decision_budget_ms, timer, settings.budget_free_work)

    def spend(self, work: float) -> None:
        self.work += float(work)

    def over(self) -> bool:
        if not self.cut and self.limit is not None and self.work >= self.free_work:
            self.cut = self.timer() - self.start >= self.limit
        return self.cut
