"""A user's phase, as ``state`` sends it, and the plan phases (``plan.phase``).

The values are the wire strings; they are never renamed. A pick or place plan that needs a reset
first puts the user in that plan's reset phase (:meth:`Phase.reset_for`); each phase under a plan
names its plan phase (:attr:`Phase.plan`), so that nobody rebuilds one name from another.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Literal

PlanPhase = Literal["pick", "place"]
"""What a ``plan`` is for: reaching for a prop (``pick``) or putting it down (``place``)."""


class Phase(StrEnum):  # a StrEnum: each member is its wire string (JSON, f-strings, == with a str)
    """Where a user is in a move: idle → [reset_pick] → reaching → holding → [reset_place] →
    carrying → idle, or after the placement → returning (to its rest point) → idle. In a reset
    phase the hand goes to the reset point before the plan's warp starts."""

    IDLE = "idle"
    """No move under way."""
    RESET_PICK = "reset_pick"
    """A pick that needs a reset: the hand goes to the reset point first."""
    REACHING = "reaching"
    """The warp to the planned prop runs."""
    HOLDING = "holding"
    """The prop is in the hand; its placement is not planned yet."""
    RESET_PLACE = "reset_place"
    """A placement that needs a reset: the hand goes to the reset point first."""
    CARRYING = "carrying"
    """The warp to the planned placement runs."""
    RETURNING = "returning"
    """Placed: the hand goes back to the rest point before the script goes on."""

    @classmethod
    def reset_for(cls, plan: PlanPhase) -> Phase:
        """The phase of a ``plan`` that needs a reset, before its warp starts."""
        return _RESET_FOR[plan]

    @classmethod
    def warp_for(cls, plan: PlanPhase) -> Phase:
        """The phase in which the warp of a ``plan`` runs (straight away, or once its reset is done)."""
        return _WARP_FOR[plan]

    @property
    def plan(self) -> PlanPhase | None:
        """The plan phase under way in this phase; None when no plan is (idle, holding, returning:
        the offset is carried as it is)."""
        return _PLAN_OF.get(self)

    @property
    def is_reset(self) -> bool:
        """The user is sent to the reset point (a ``reset_prompt`` stands)."""
        return self in _RESET_FOR.values()


_RESET_FOR: dict[PlanPhase, Phase] = {"pick": Phase.RESET_PICK, "place": Phase.RESET_PLACE}
"""The one mapping from a plan phase to its reset phase."""
_WARP_FOR: dict[PlanPhase, Phase] = {"pick": Phase.REACHING, "place": Phase.CARRYING}
_PLAN_OF: dict[Phase, PlanPhase] = {**{p: k for k, p in _RESET_FOR.items()}, **{p: k for k, p in _WARP_FOR.items()}}

__all__ = ["Phase", "PlanPhase"]
