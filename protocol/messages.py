"""The pihr wire protocol: JSON text frames, each an object with a ``type``.

Positions are ``[x, y, z]`` in metres in the table frame (docs/design.md §1: x right, y away from the
user, z up); the engine decides on x, y and a warp offset has z = 0.

Unknown fields: a message **from a client** with a field this version does not know is refused
(``error {code: "bad_message"}``), so that a misspelt field never passes silently; messages
**from the server** may gain fields in later versions, and clients must ignore fields they do
not know. Names and fields listed here are never renamed.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from pihr.protocol.phases import Phase, PlanPhase

PROTOCOL_VERSION = "1.0"

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-1e4, le=1e4)]
"""A coordinate in metres: finite and within 10 km of the table's origin (absurd values refused)."""
Vec3 = tuple[Finite, Finite, Finite]
Reach = Annotated[float, Field(allow_inf_nan=False, ge=-1e6, le=1e6)]
"""A coordinate the server computes (a virtual hand, a warp origin): a client hand at the
client bound plus an offset may pass it, so server messages allow 1000 km."""
ServerVec3 = tuple[Reach, Reach, Reach]
Id = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$")]


class _FromClient(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class _FromServer(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)


# --- client → server --------------------------------------------------------------------------

class Hello(_FromClient):
    """First message of every connection."""
    type: Literal["hello"] = "hello"
    protocol: Annotated[str, Field(max_length=16)]
    session: Id | None = None
    """May be left out when the server runs one session."""
    user: Id
    token: Annotated[str, Field(min_length=1, max_length=256)]


class PoseMsg(_FromClient):
    """The hand's (and optionally the tracked props') positions; answered by one ``offset``."""
    type: Literal["pose"] = "pose"
    seq: Annotated[int, Field(strict=True, ge=0, le=2**53)]
    t: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
    hand: Vec3
    props: Annotated[dict[Id, Vec3], Field(max_length=256)] | None = None


class PickMsg(_FromClient):
    """Free mode: the object the user will move."""
    type: Literal["pick"] = "pick"
    object: Id


class PlaceMsg(_FromClient):
    """Free mode: where the held object goes."""
    type: Literal["place"] = "place"
    target: Vec3
    promotion: Literal["q", "r", "b", "n"] | None = None
    """A chess game: the piece a pawn reaching the last rank becomes (a queen when not given)."""


class GrabbedMsg(_FromClient):
    type: Literal["grabbed"] = "grabbed"


class PlacedMsg(_FromClient):
    type: Literal["placed"] = "placed"
    position: Vec3 | None = None
    """Where the prop really stands, when the client knows."""


class ResetDoneMsg(_FromClient):
    type: Literal["reset_done"] = "reset_done"


class Bye(_FromClient):
    type: Literal["bye"] = "bye"


# --- server → client --------------------------------------------------------------------------

class Thresholds(_FromServer):
    angular_deg: float
    translation: float
    name: str
    translation_rule: Literal["one-sided", "two-sided"] = "one-sided"
    """How the translation gain g is read: ``one-sided`` g = |v|/|p| (only a virtual path longer
    than the real one is limited), ``two-sided`` g = max(|v|/|p|, |p|/|v|). A redirection needs a
    reset when its angle is over ``angular_deg`` or g is over ``translation``."""


class Welcome(_FromServer):
    type: Literal["welcome"] = "welcome"
    protocol: str
    user: str
    scene: dict
    """The scene as in its TOML file (table, users, props, objects), positions as [x, y]."""
    thresholds: Thresholds


class TaskMsg(_FromServer):
    """Script mode: what to move where."""
    type: Literal["task"] = "task"
    object: str
    target: ServerVec3
    move: int | None = None


class PlanMsg(_FromServer):
    """A redirection to perform: clients that warp locally (Unity/HaRT) need only this."""
    type: Literal["plan"] = "plan"
    phase: PlanPhase
    object: str
    prop: str
    physical_target: ServerVec3
    virtual_target: ServerVec3
    origin_real: ServerVec3
    origin_virtual: ServerVec3
    reset: bool
    """True when the user must touch the reset point first."""
    reset_point: ServerVec3
    warp_origin_real: ServerVec3 | None = None
    """Where the server's warp for this plan starts (the real hand when it was planned, or the
    reset point once a reset is done); ``warp_origin_virtual`` is the virtual hand there. The
    warp runs from this pair to (``physical_target``, ``virtual_target``); with ``reset``, it
    first runs from it to (``reset_point``, ``reset_point``), and after ``reset_clear`` from there
    to the targets. (``origin_real``/``origin_virtual`` are the planner's origin: for a place,
    the prop and its object.)"""
    warp_origin_virtual: ServerVec3 | None = None


class OffsetMsg(_FromServer):
    """The answer to one pose: virtual hand = real hand + offset."""
    type: Literal["offset"] = "offset"
    seq: int
    offset: ServerVec3
    virtual_hand: ServerVec3


class ResetPromptMsg(_FromServer):
    type: Literal["reset_prompt"] = "reset_prompt"
    reset_point: ServerVec3


class ResetClearMsg(_FromServer):
    type: Literal["reset_clear"] = "reset_clear"


class UserStatus(_FromServer):
    """One user as ``state`` shows it to everybody: its phase, whether it is connected, its hands
    (the offset carried between plans is ``hand_virtual`` − ``hand_real``; z is the height of the
    user's last pose), its counters, and the object it holds."""
    phase: Phase
    connected: bool
    hand_real: ServerVec3
    hand_virtual: ServerVec3
    moves: int
    resets: int
    redirections: int
    holding: str | None = None
    """The object in the user's hand (from its grab to its placement), else None: a client shows
    the partner's carried object at the partner's virtual hand."""


class GameStatus(_FromServer):
    """A session that follows a game (``[game]`` in the scene file): where the game stands."""
    kind: str
    """The game: ``chess``."""
    position: str
    """The position in the game's own notation (chess: FEN)."""
    to_move: str | None
    """The user whose turn it is (None once the game is over)."""
    last_move: str | None = None
    """The last move in the game's notation (chess: SAN, e.g. ``Nxf7+``)."""
    moves: int = 0
    """Moves (plies) played."""
    check: bool = False
    result: str | None = None
    """None while the game goes on; chess: ``1-0``, ``0-1`` or ``1/2-1/2``."""
    termination: str | None = None
    """Why it ended (chess: checkmate, stalemate, insufficient_material, fifty_moves, threefold_repetition …)."""
    pending: dict[str, str] | None = None
    """A part of the move still to make before the turn passes (chess castling: the rook),
    as ``{"user", "object", "square"}``; its ``task`` is sent to that user."""


class StateMsg(_FromServer):
    """To every user on every change."""
    type: Literal["state"] = "state"
    props: dict[str, ServerVec3]
    objects: dict[str, ServerVec3]
    users: dict[str, UserStatus]
    game: GameStatus | None = None


class UserFigures(_FromServer):
    """One user's figures at the end of a session (``session_done``)."""
    moves: int
    redirections: int
    resets: int
    reset_rate: float
    """Resets over redirections (0 with no redirection)."""
    hand_distance_m: float
    """The real hand's path over the user's moves, in metres."""


class SessionDoneMsg(_FromServer):
    """To every user, once, when the session is over (every scripted move done, or the game over), and again to a
    user who connects after: the session is then read-only. A client may stop streaming and exit."""
    type: Literal["session_done"] = "session_done"
    participant: str | None = None
    """The participant the session was run for (``pihr serve --participant``), if given."""
    ended_at: str
    """When it ended, ISO 8601 in UTC."""
    completion_time_s: float
    """From the first user's first move to the last user's last one."""
    reset_rate: float
    users: dict[str, UserFigures]
    game: GameStatus | None = None
    """A game's last status, with its ``result``, when the session followed one."""


class ErrorMsg(_FromServer):
    type: Literal["error"] = "error"
    code: str
    message: str


ClientMessage = Annotated[Union[Hello, PoseMsg, PickMsg, PlaceMsg, GrabbedMsg, PlacedMsg, ResetDoneMsg, Bye],
                          Field(discriminator="type")]
ServerMessage = Annotated[Union[Welcome, TaskMsg, PlanMsg, OffsetMsg, ResetPromptMsg, ResetClearMsg, StateMsg,
                                SessionDoneMsg, ErrorMsg], Field(discriminator="type")]

CLIENT_MESSAGES: tuple[type[BaseModel], ...] = (Hello, PoseMsg, PickMsg, PlaceMsg, GrabbedMsg, PlacedMsg,
                                                ResetDoneMsg, Bye)
SERVER_MESSAGES: tuple[type[BaseModel], ...] = (Welcome, TaskMsg, PlanMsg, OffsetMsg, ResetPromptMsg,
                                                ResetClearMsg, StateMsg, SessionDoneMsg, ErrorMsg)

client_message = TypeAdapter(ClientMessage)
server_message = TypeAdapter(ServerMessage)


def parse_client(text: str | bytes) -> BaseModel:
    """One client frame → its message; raises pydantic.ValidationError on anything else."""
    return client_message.validate_json(text)


def parse_server(text: str | bytes) -> BaseModel:
    return server_message.validate_json(text)
