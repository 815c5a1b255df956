"""The SyncManager: the protocol around the pure session (the paper's SyncManager, still sans-I/O).

A frame in (with the connection it came on and the server's clock), the frames to send out and
the record to log (``receive``, the one way in). The app (sockets, asyncio) only moves text,
commits the record and sends; this class validates every frame at the edge,
authenticates users, translates between wire messages and session events, and addresses the
answers: to one connection, to one user, or to everybody. One client's garbage gets that client
an ``error`` and changes nothing else.
"""

from __future__ import annotations

import datetime
import hashlib
import hmac
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np
from pydantic import BaseModel, ValidationError

from pihr.protocol import (PROTOCOL_VERSION, Bye, ErrorMsg, GrabbedMsg, Hello, OffsetMsg, Phase, PickMsg, PlacedMsg,
                           PlaceMsg, PlanMsg, PoseMsg, ResetClearMsg, ResetDoneMsg, ResetPromptMsg, SessionDoneMsg, StateMsg,
                           GameStatus, TaskMsg, Thresholds, UserFigures, UserStatus, Welcome, parse_client)
from pihr.server.scenes.scene_file import scene_to_dict
from pihr.server.session import (DecisionJob, Error, Grabbed, Offset, Pick, Place, Placed, Plan, Planning, Pose,
                                 ResetClear, ResetDone, ResetPrompt, Session, SessionDone, StateChanged, Task)
from pihr.server.sync.admission import Admission, Admit
from pihr.server.sync.limits import CLOSE_AUTH, CLOSE_FULL, MAX_ECHO_BYTES, Limits

HOLDS = frozenset({Phase.HOLDING, Phase.RESET_PLACE, Phase.CARRYING})
"""The phases in which a user has its object in hand (``state``'s ``holding``)."""
HANDS_REFRESH_HZ = 30.0
"""With two users or more, ``state`` goes to everybody at most this often while poses come in, so
that each sees the partner's hand move (``users[].hand_virtual``) between the session's changes."""
MAX_FRAME_BYTES = Limits.max_frame_bytes
"""Frames larger than this are refused (the app closes the connection with code 1009)."""


@dataclass(frozen=True)
class Outgoing:
    """One frame to send: to a connection (``conn``), to a user's connection (``user``), or to
    every connected user (both None)."""

    message: BaseModel
    conn: str | None = None
    user: str | None = None
    refresh: bool = False
    """A ``state`` sent only to refresh the users' hands (``HANDS_REFRESH_HZ``): no change of the
    session, so the log keeps no snapshot for it."""


@dataclass(frozen=True)
class Record:
    """One frame's entry for the session log (``pihr.server.store.journal``), committed before any
    of its answers is sent."""

    now: float
    user: str | None
    """Who sent it, as it was before the frame (a ``bye`` unbinds the connection)."""
    message: BaseModel | None
    """None: refused before it parsed (too large, not JSON, binary, over the flood limit)."""
    frames: list[Outgoing]
    conn: str | None = None
    """The connection it came on."""
    refused: bool = False
    """Refused at the edge (unparseable, too large, over the flood limit, before hello, a failed
    or replayed hello): it reached nothing, so the journal counts it instead of a row each."""


@dataclass(frozen=True)
class Received:
    """What the edge does with one frame: commit ``record`` (None: nothing to log, a dropped
    frame), then send ``frames``, then close the connection when ``close`` (code, reason) says so
    (a failed hello: one guess per connection)."""

    frames: list[Outgoing]
    record: Record | None
    close: tuple[int, str] | None = None
    delay_s: float = 0.0
    """Wait this long before sending ``frames`` and closing: a failed hello from an address in
    back-off (``admission``)."""
    jobs: list[DecisionJob] = field(default_factory=list)
    """Decisions to make apart (``Session.deferred``), once ``frames`` are sent: run each
    ``job.compute()`` in a worker and hand the result to ``SyncManager.complete``."""


HELLO_REFUSALS = frozenset({"auth", "protocol", "unknown_session", "full"})
"""Codes of a failed hello on a connection that has not joined: answered, then closed (4401)."""
EDGE_REFUSALS = frozenset({"bad_message", "too_large", "rate_limited", "hello_first", "already_joined"}) | HELLO_REFUSALS
"""Codes the SyncManager answers without the session: the frame reached nothing."""


def token_hash(token: str) -> str:
    """What is kept of a token (SHA-256, hex): the log and the SyncManager hold no token itself.
    Tokens are random (16+ characters), so an unsalted hash cannot be reversed by guessing."""
    return hashlib.sha256(token.encode()).hexdigest()


def _echo(text: object) -> str:
    """Client input as it may be quoted: at most ``MAX_ECHO_BYTES`` of it."""
    text = str(text)
    raw = text.encode("utf-8", "replace")
    if len(raw) <= MAX_ECHO_BYTES:
        return text
    return raw[:MAX_ECHO_BYTES].decode("utf-8", "ignore") + f"… ({len(raw)} bytes)"


def public_scene(spec) -> dict:
    """The scene as clients see it: the scene file's content without any user's token."""
    scene = scene_to_dict(spec)
    for u in scene["users"]:
        u.pop("token", None)
    return scene


def _v3(p, z: float = 0.0) -> tuple[float, float, float]:
    """A point (2-D on the table, or 3-D) as the wire's [x, y, z]."""
    return (float(p[0]), float(p[1]), float(p[2]) if len(p) > 2 else z)


class SyncManager:
    def __init__(self, session: Session, tokens: dict[str, str], session_id: str = "default",
                 limits: Limits | None = None, token_hashes: dict[str, str] | None = None,
                 participant: str | None = None, epoch: float = 0.0) -> None:
        """``tokens``: user → token; or, for users whose token is only known hashed (a resumed
        log), ``token_hashes``: user → ``token_hash(token)``. Only the hashes are kept; two users
        may not share a token. ``participant``: who the session is run for (``session_done``);
        ``epoch``: the wall-clock time (Unix seconds) of session time 0, for ``ended_at``."""
        tokens = {**(token_hashes or {}), **{u: token_hash(t) for u, t in tokens.items()}}
        if len(set(tokens.values())) != len(tokens):
            raise ValueError("two users were given the same token; each user needs its own")
        missing = [u for u in session.users if u not in tokens]
        if missing:
            raise ValueError(f"no token for users {missing}")
        limits = limits or Limits()
        if len(session.users) > limits.max_users_per_session:
            raise ValueError(f"{len(session.users)} users in the scene; this server takes at most "
                             f"{limits.max_users_per_session} per session")
        self.session = session
        self.participant = participant
        self.epoch = epoch
        self._hands_t = -float("inf")
        """Session time of the last ``state`` sent (any: a change's or a refresh)."""
        self.token_hashes = tokens
        """user → SHA-256 hex of its token (the token itself is never kept)."""
        self.admission = Admission(limits)
        self.session_id = session_id
        self.conn_user: dict[str, str] = {}
        self.user_conn: dict[str, str] = {}
        self.hand_z: dict[str, float] = {}
        self.limits = limits
        self._buckets: dict[str, list[float]] = {}
        """conn → [tokens left, time of the last refill, time of the last rate_limited error]."""
        self._jobs: list[DecisionJob] = []
        """Decisions handed out by the session while one frame was handled (``Received.jobs``)."""
        self.version = 0
        """Counts the frames that reached the session and the departures: the live view is sent
        again when it moves."""

    # --- connections ------------------------------------------------------------------------

    def connect(self, conn: str, address: str | None, now: float) -> Admit:
        """A new connection from ``address``: whether to keep it, and which older not-joined
        connections to close to make room (``admission``)."""
        return self.admission.open(conn, address, now, len(self.conn_user))

    def pace(self, address: str | None, now: float) -> float | None:
        """Before a new connection from ``address`` is even read: seconds it waits (the
        address is in back-off), or None to close it (``admission``)."""
        return self.admission.pace(address, now)

    def hello_deadline(self, conn: str) -> float | None:
        """When ``conn`` must have joined (from its opening), or None once joined."""
        return self.admission.hello_deadline(conn)

    def disconnect(self, conn: str) -> list[Outgoing]:
        """A connection went away (closed or vanished): the user's state is kept for its return,
        and everybody else is told (``state``, the user no longer ``connected``)."""
        self._buckets.pop(conn, None)
        self.admission.closed(conn)
        self.version += 1
        user = self.conn_user.pop(conn, None)
        if user is not None and self.user_conn.get(user) == conn:
            del self.user_conn[user]
            return [Outgoing(self.state())]  # the others see the user gone
        return []

    def receive(self, conn: str, frame: str | bytes, now: float) -> Received:
        """The one way in: a frame from ``conn`` (text, or a binary frame, which is refused), and
        what the edge does with it: the frames to send and the record to commit before them.

        A frame over the flood limit is dropped (an error at most once a second); one that does
        not parse, or is too large, gets its error and reaches nothing else."""
        user = self.conn_user.get(conn)  # before the frame: a bye unbinds the connection
        refused = self._throttle(conn, now)
        bad_hello = False
        if refused is None:
            parsed = self._parse(conn, frame)
            if isinstance(parsed, Outgoing):
                refused = [parsed]
                bad_hello = user is None and parsed.message.message.startswith("hello.")
        if refused is not None:
            close, delay = self._failed_hello(conn, now) if bad_hello else (None, 0.0)
            return Received(refused, Record(now, user, None, refused, conn, True) if refused else None, close, delay)
        frames = self._handle(conn, parsed, now)
        self.version += 1
        codes = [f.message.code for f in frames if f.message.type == "error"]
        edge = len(frames) == 1 and bool(codes) and codes[0] in EDGE_REFUSALS
        close, delay = None, 0.0
        if user is None and isinstance(parsed, Hello) and edge and codes[0] in HELLO_REFUSALS:
            close, delay = ((CLOSE_FULL, "the server is full"), 0.0) if codes[0] == "full" else \
                self._failed_hello(conn, now)
        return Received(frames, Record(now, user, parsed, frames, conn, edge), close, delay, self._take_jobs())

    # --- decisions made apart -------------------------------------------------------------------

    def plan_apart(self) -> None:
        """From now on decisions are handed out (``Received.jobs``) instead of made inside
        ``receive``: the server runs them in a worker so that no pose waits for a decision."""
        self.session.deferred = True

    def complete(self, job: DecisionJob, decision, decision_ms: float, fitted: bool, now: float) -> Received:
        """The result of a job from ``Received.jobs`` (``job.compute()``): its plan, or the job made
        again when the decision no longer holds; to commit and send like a frame's."""
        return self._done(job.user, self.session.complete(job, decision, decision_ms, fitted), now)

    def abandon(self, job: DecisionJob, reason: str, now: float) -> Received:
        """A job whose computation failed: its user is told."""
        return self._done(job.user, self.session.abandon(job, reason), now)

    def resume(self, now: float) -> Received:
        """After a restart from the log: the decisions that were under way, made again."""
        return self._done(None, self.session.resume_pending(), now)

    def _done(self, user: str | None, outs: list, now: float) -> Received:
        """The session's answer outside any frame (a decision's), as a frame's would be."""
        frames = self._translate(outs)
        self.version += 1
        return Received(frames, Record(now, user, None, frames), jobs=self._take_jobs())

    def _take_jobs(self) -> list[DecisionJob]:
        jobs, self._jobs = self._jobs, []
        return jobs

    def _failed_hello(self, conn: str, now: float) -> tuple[tuple[int, str], float]:
        """A hello that failed on a connection not joined: counted against its address, and the
        connection is to be closed (one guess per connection), after the back-off's delay."""
        return (CLOSE_AUTH, "hello refused"), self.admission.failed(conn, now)

    def _throttle(self, conn: str, now: float) -> list[Outgoing] | None:
        """None when ``conn`` may send this message; else what to answer (an error at most once a
        second) for the message, which is dropped."""
        lim = self.limits
        bucket = self._buckets.get(conn)
        if bucket is None:
            bucket = self._buckets[conn] = [lim.burst, now, -np.inf]
        bucket[0] = min(lim.burst, bucket[0] + max(0.0, now - bucket[1]) * lim.messages_per_second)
        bucket[1] = now
        if bucket[0] >= 1.0:
            bucket[0] -= 1.0
            return None
        if now - bucket[2] < 1.0:
            return []
        bucket[2] = now
        return [self._error(conn, "rate_limited",
                            f"over {lim.messages_per_second:g} messages per second: messages are being dropped")]

    def _parse(self, conn: str, frame: str | bytes) -> BaseModel | Outgoing:
        """The frame's message, or the error to send back for it."""
        if not isinstance(frame, str):
            return self._error(conn, "bad_message", "binary frames are not part of the protocol: send JSON text")
        if len(frame) > self.limits.max_frame_bytes:
            return self._error(conn, "too_large",
                               f"frame of {len(frame)} bytes; the limit is {self.limits.max_frame_bytes}")
        try:
            return parse_client(frame)
        except ValidationError as e:  # pydantic's messages may quote the input: quoted in part only
            errors = e.errors(include_input=False, include_url=False)
            first = errors[0] if errors else {"loc": (), "msg": "invalid"}
            where = _echo(".".join(str(x) for x in first.get("loc", ())))
            what = _echo(first.get("msg", "invalid"))
            return self._error(conn, "bad_message", f"{where}: {what}" if where else what)

    def _handle(self, conn: str, msg: BaseModel, now: float) -> list[Outgoing]:
        """A parsed message from ``conn``."""
        if isinstance(msg, Hello):
            return self._hello(conn, msg, now)
        user = self.conn_user.get(conn)
        if user is None:
            return [self._error(conn, "hello_first", "say hello (with your user and token) first")]
        if isinstance(msg, Bye):
            return self.disconnect(conn)
        return self._event(user, msg, now)

    def _error(self, conn: str, code: str, message: str) -> Outgoing:
        return Outgoing(ErrorMsg(code=code, message=message), conn=conn)

    def _hello(self, conn: str, msg: Hello, now: float) -> list[Outgoing]:
        if msg.protocol.split(".")[0] != PROTOCOL_VERSION.split(".")[0]:
            return [self._error(conn, "protocol",
                                f"this server speaks protocol {PROTOCOL_VERSION}, not {_echo(msg.protocol)}")]
        if msg.session not in (None, self.session_id):
            return [self._error(conn, "unknown_session", f"no session {_echo(repr(msg.session))} here")]
        if conn in self.conn_user:
            return [self._error(conn, "already_joined", f"this connection is already {self.conn_user[conn]}")]
        expected = self.token_hashes.get(msg.user)
        if expected is None or not hmac.compare_digest(expected.encode(), token_hash(msg.token).encode()):
            return [self._error(conn, "auth", "unknown user or wrong token")]
        out: list[Outgoing] = []
        old = self.user_conn.get(msg.user)
        if old is None and len(self.user_conn) >= self.limits.max_connections:
            return [self._error(conn, "full", f"the server has {self.limits.max_connections} users connected")]
        self.admission.joined(conn)
        if old is not None:  # the user is back on a new connection: the old one is dropped
            out.append(self._error(old, "replaced", "this user connected again elsewhere"))
            self.conn_user.pop(old, None)
        self.conn_user[conn] = msg.user
        self.user_conn[msg.user] = conn
        s = self.session
        th = s.spec.thresholds
        out.append(Outgoing(Welcome(protocol=PROTOCOL_VERSION, user=msg.user, scene=public_scene(s.spec),
                                    thresholds=Thresholds(angular_deg=th.angular_deg, translation=th.translation,
                                                          name=th.name, translation_rule=th.translation_rule)), conn=conn))
        out.append(Outgoing(self.state()))  # to everybody: the user is connected
        u = s.users[msg.user]
        if u.move is not None and u.target is not None and u.obj is not None:  # mid-move: its task again
            out.append(Outgoing(TaskMsg(object=s.spec.objects[u.obj].id, target=_v3(u.target), move=u.move),
                                conn=conn))
        elif u.pending is not None and u.pending.kind == "pick" and u.pending.move is not None \
                and u.pending.target is not None:  # its task's pick is being planned: the task again
            out.append(Outgoing(TaskMsg(object=s.spec.objects[u.pending.obj].id, target=_v3(u.pending.target),
                                        move=u.pending.move), conn=conn))
        g = s.game
        if g is not None and g.pending is not None and g.pending.user == msg.user and u.obj is None:
            # a castling's rook still to move: its task again
            out.append(Outgoing(TaskMsg(object=g.pending.piece, target=_v3(s.spec.game.centre(g.pending.square))),
                                conn=conn))
        if u.plan is not None and u.redirection is not None:  # mid-redirection: its plan again (holding: none)
            out.append(Outgoing(self._plan(msg.user, u.plan, u.phase.plan, u.phase.is_reset), conn=conn))
        if s.done:  # the session is over: read-only from now on
            out.append(Outgoing(self.session_done(), conn=conn))
        elif not s.started and all(uid in self.user_conn for uid in s.users):
            out += self._translate(s.start(now))
        return out

    # --- events -------------------------------------------------------------------------------

    def _event(self, user: str, msg: BaseModel, now: float) -> list[Outgoing]:
        if isinstance(msg, PoseMsg):
            self.hand_z[user] = msg.hand[2]
            props = None if msg.props is None else {k: (v[0], v[1]) for k, v in msg.props.items()}
            event = Pose(user, now, (msg.hand[0], msg.hand[1]), msg.seq, props)
        elif isinstance(msg, PickMsg):
            event = Pick(user, now, msg.object)
        elif isinstance(msg, PlaceMsg):
            event = Place(user, now, (msg.target[0], msg.target[1]), msg.promotion)
        elif isinstance(msg, GrabbedMsg):
            event = Grabbed(user, now)
        elif isinstance(msg, PlacedMsg):
            event = Placed(user, now, None if msg.position is None else (msg.position[0], msg.position[1]))
        elif isinstance(msg, ResetDoneMsg):
            event = ResetDone(user, now)
        else:  # pragma: no cover - every client message type is handled above
            return [Outgoing(ErrorMsg(code="bad_message", message=f"unexpected {msg.type}"), user=user)]
        frames = self._translate(self.session.handle(event))
        if isinstance(msg, PoseMsg) and len(self.session.users) > 1:
            if any(f.message.type == "state" for f in frames):
                self._hands_t = now
            elif now - self._hands_t >= 1.0 / HANDS_REFRESH_HZ:
                self._hands_t = now
                frames.append(Outgoing(self.state(), refresh=True))
        return frames

    def _plan(self, user: str, decision, phase: str, reset: bool, warp_real=None, warp_virtual=None) -> PlanMsg:
        s = self.session
        if warp_real is None:  # sent again on reconnection: the warp under way now
            r = s.users[user].redirection
            warp_real, warp_virtual = r.origin, r.origin + r.origin_offset
        return PlanMsg(phase=phase, object=s.spec.objects[decision.obj].id, prop=s.spec.props[decision.prop].id,
                       physical_target=_v3(decision.location), virtual_target=_v3(decision.virtual_target),
                       origin_real=_v3(decision.origin_real), origin_virtual=_v3(decision.origin_virtual),
                       reset=reset, reset_point=_v3(s.users[user].reset_point),
                       warp_origin_real=_v3(warp_real), warp_origin_virtual=_v3(warp_virtual))

    def _translate(self, outs: Iterable) -> list[Outgoing]:
        frames: list[Outgoing] = []
        changed = done = False
        for o in outs:
            if isinstance(o, Offset):  # every pose: built without re-validating the server's own floats
                z = self.hand_z.get(o.user, 0.0)
                frames.append(Outgoing(OffsetMsg.model_construct(type="offset", seq=o.seq, offset=_v3(o.offset),
                                                                 virtual_hand=_v3(o.virtual_hand, z)), user=o.user))
            elif isinstance(o, Plan):
                frames.append(Outgoing(self._plan(o.user, o.decision, o.phase, o.reset, o.warp_real, o.warp_virtual),
                                       user=o.user))
            elif isinstance(o, Task):
                frames.append(Outgoing(TaskMsg(object=o.object, target=_v3(o.target), move=o.move), user=o.user))
            elif isinstance(o, ResetPrompt):
                frames.append(Outgoing(ResetPromptMsg(reset_point=_v3(o.reset_point)), user=o.user))
            elif isinstance(o, ResetClear):
                frames.append(Outgoing(ResetClearMsg(), user=o.user))
            elif isinstance(o, Error):
                frames.append(Outgoing(ErrorMsg(code=o.code, message=o.message), user=o.user))
            elif isinstance(o, StateChanged):
                changed = True
            elif isinstance(o, Planning):
                self._jobs.append(o.job)
            elif isinstance(o, SessionDone):
                done = True
        if changed:
            frames.append(Outgoing(self.state()))
        if done:  # after the last state: the figures it gives are final
            frames.append(Outgoing(self.session_done()))
        return frames

    def session_done(self) -> SessionDoneMsg:
        """``session_done``: each user's figures, when the session ended (``epoch`` + its time), and the game's
        last status (its result) when the session followed one."""
        s = self.session
        game = s.game_status()
        m = s.metrics()
        ended = datetime.datetime.fromtimestamp(self.epoch + (s.ended_t or 0.0), datetime.timezone.utc)
        users = {uid: UserFigures(moves=f["moves"], redirections=f["redirections"], resets=f["resets"],
                                  reset_rate=f["reset_rate"], hand_distance_m=f["hand_distance_m"])
                 for uid, f in m["users"].items()}
        return SessionDoneMsg(participant=self.participant, ended_at=ended.isoformat(timespec="seconds"),
                              completion_time_s=m["completion_time_s"], reset_rate=m["reset_rate"], users=users,
                              game=None if game is None else GameStatus(**game))

    def state(self) -> StateMsg:
        """Everything everybody sees: props, objects on the table, users, and the game (when one is followed)."""
        s = self.session
        game = s.game_status()
        props = {p.id: _v3(s.scene.props[i]) for i, p in enumerate(s.spec.props)}
        objects = {o.id: _v3(s.scene.objects[i]) for i, o in enumerate(s.spec.objects) if i not in s.removed}
        users = {uid: UserStatus(phase=u.phase, connected=uid in self.user_conn,
                                 hand_real=_v3(u.hand_real, self.hand_z.get(uid, 0.0)),
                                 hand_virtual=_v3(u.hand_virtual, self.hand_z.get(uid, 0.0)), moves=u.stats["moves"],
                                 resets=u.stats["resets"], redirections=u.stats["redirections"],
                                 holding=s.spec.objects[u.obj].id if u.obj is not None and u.phase in HOLDS else None)
                 for uid, u in s.users.items()}
        return StateMsg(props=props, objects=objects, users=users, game=None if game is None else GameStatus(**game))
