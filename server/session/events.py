"""What goes into the session (from a user) and what comes out (to a user, or to all)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pihr.protocol import PlanPhase

# --- in ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Pose:
    user: str
    t: float
    hand: tuple[float, float]
    seq: int = 0
    props: dict[str, tuple[float, float]] | None = None
    """Tracked prop positions by id; the real placement wins over the planned one."""


@dataclass(frozen=True)
class Pick:
    """Free mode: the user chooses the object to move."""
    user: str
    t: float
    object: str


@dataclass(frozen=True)
class Place:
    """Free mode: the user chooses where the held object goes."""
    user: str
    t: float
    target: tuple[float, float]
    promotion: str | None = None
    """A chess game: the piece (q, r, b, n) a pawn reaching its last rank becomes; a queen when None."""


@dataclass(frozen=True)
class Grabbed:
    user: str
    t: float


@dataclass(frozen=True)
class Placed:
    user: str
    t: float
    position: tuple[float, float] | None = None
    """Where the prop really stands, when the client knows; else the planned location."""


@dataclass(frozen=True)
class ResetDone:
    user: str
    t: float


# --- out --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Task:
    """What to move where: a script's move, or in a game the rook of a castling (``move``: the ply's index)."""
    user: str
    object: str
    target: tuple[float, float]
    move: int


@dataclass(frozen=True)
class Plan:
    user: str
    phase: PlanPhase
    object: str
    prop: str
    physical_target: np.ndarray
    virtual_target: np.ndarray
    origin_real: np.ndarray
    origin_virtual: np.ndarray
    reset: bool
    reset_point: np.ndarray
    decision: object = field(repr=False, compare=False)
    decision_ms: float = field(default=0.0, compare=False)
    warp_real: np.ndarray | None = field(default=None, compare=False)
    """Where the warp of this plan starts: the real hand, and (``warp_virtual``) the virtual one."""
    warp_virtual: np.ndarray | None = field(default=None, compare=False)


@dataclass(frozen=True)
class ResetPrompt:
    user: str
    reset_point: np.ndarray


@dataclass(frozen=True)
class ResetClear:
    user: str


@dataclass(frozen=True)
class Offset:
    user: str
    seq: int
    offset: np.ndarray
    virtual_hand: np.ndarray


@dataclass(frozen=True)
class Planning:
    """A decision to be made off the event loop (``Session.deferred``): run ``job.compute()`` in a
    worker, then give its result to ``Session.complete``. The user keeps its warp meanwhile."""
    job: object


@dataclass(frozen=True)
class StateChanged:
    """To every user: the scene changed (props, objects or users)."""


@dataclass(frozen=True)
class MoveDone:
    user: str
    move: int
    object: str
    prop: str
    resets: int
    distance: float
    duration: float


@dataclass(frozen=True)
class SessionDone:
    """The session is over: every move of the script is done, or the game it follows is over."""


@dataclass(frozen=True)
class Error:
    user: str | None
    code: str
    message: str
