"""A scripted user that speaks the protocol: the simulator's bot, without a socket (sans-I/O).

It follows every plan exactly: to the reset point when told (and says ``reset_done``), to the
planned prop (``grabbed``), to the planned location (``placed``), then back to its rest point
with the carried offset, so that its virtual hand lands on the rest point (docs/design.md §8). Server
messages go in (:meth:`ScriptedUser.receive`); the client messages to send come out as
:class:`Step` s, each after a delay of the bot's own time. Any transport runs it: the
WebSocket runner in :mod:`clients.netbot`, or a test feeding a SyncManager directly.

While moving, the hand streams poses at ``rate_hz`` along a straight line. Intermediate poses stop
``settle_radius`` short of the goal and the last pose lands on it exactly, so a server that
detects grabs, placements and resets from the pose sees them at the same point as the
simulator's bots (the same decisions, whatever the rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from pydantic import BaseModel

from pihr.protocol import (PROTOCOL_VERSION, GrabbedMsg, Hello, Phase, PickMsg, PlacedMsg, PlaceMsg, PlanMsg,
                           PoseMsg, ResetDoneMsg, StateMsg, TaskMsg, Welcome)


@dataclass(frozen=True)
class Step:
    """Send ``message`` ``delay`` seconds (bot time) after the previous step."""

    delay: float
    message: BaseModel


@dataclass
class MoveRecord:
    """One move as the bot saw it (for live lines and summaries)."""

    move: int | None
    object: str
    props: list[str] = field(default_factory=list)
    resets: int = 0


def _dist(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


class ScriptedUser:
    def __init__(self, user: str, token: str, *, session: str | None = None,
                 movement_time: Callable[[float], float] = lambda d: 0.0, reset_pause: float = 0.0,
                 rate_hz: float | None = None, settle_radius: float = 0.06, hand_z: float = 0.0,
                 send_events: bool = True, free_moves: list[tuple[str, tuple[float, float]]] | None = None) -> None:
        self.user, self.token, self.session = user, token, session
        self.movement_time, self.reset_pause = movement_time, reset_pause
        self.rate_hz, self.settle_radius, self.hand_z = rate_hz, settle_radius, hand_z
        self.send_events = send_events
        """Say grabbed/placed/reset_done too (a server may also detect them from the pose)."""
        self.hand: tuple[float, float] | None = None
        """Where the hand is once the steps handed out so far are sent."""
        self.sent_hand: tuple[float, float] | None = None
        """Where the last pose actually sent put it (see :meth:`sent`)."""
        self.rest_point: tuple[float, float] | None = None
        self.carried = (0.0, 0.0)
        """Virtual − real offset carried since the last placement."""
        self.seq = 0
        self.task: TaskMsg | None = None
        self.moves: list[MoveRecord] = []
        self.last_plan: PlanMsg | None = None
        self.free_moves = list(free_moves or [])
        """Free mode: the (object, target) moves this user makes in turn, saying ``pick``/``place``."""
        self.free_next = 0
        """Index of the free move under way (or next)."""
        self._resync = False
        """Set by ``welcome``: the next ``state`` tells where the server sees this user."""

    # --- in -----------------------------------------------------------------------------------

    def sent(self, step: Step) -> None:
        """The transport sent ``step``."""
        if isinstance(step.message, PoseMsg):
            self.sent_hand = (step.message.hand[0], step.message.hand[1])

    def connection_lost(self) -> None:
        """The steps not sent are gone with the connection: plan again from where the hand is."""
        self.hand = self.sent_hand

    def hello(self) -> Step:
        return Step(0.0, Hello(protocol=PROTOCOL_VERSION, session=self.session, user=self.user, token=self.token))

    def receive(self, msg: BaseModel) -> list[Step]:
        if isinstance(msg, Welcome):
            return self._welcome(msg)
        if isinstance(msg, StateMsg):
            return self._state(msg)
        if isinstance(msg, TaskMsg):
            self.task = msg
            if not self.moves or self.moves[-1].move != msg.move:
                self.moves.append(MoveRecord(msg.move, msg.object))
            return []
        if isinstance(msg, PlanMsg):
            return self._plan(msg)
        return []

    def _welcome(self, msg: Welcome) -> list[Step]:
        me = next(u for u in msg.scene["users"] if u["id"] == self.user)
        if self.hand is None:
            self.hand = tuple(me.get("hand") or me["reset_point"])[:2]
        self.rest_point = tuple(me["rest_point"]) if me.get("rest_point") else None
        self._resync = True
        return []

    def _free_pick(self) -> list[Step]:
        if self.free_next >= len(self.free_moves):
            return []
        obj, _ = self.free_moves[self.free_next]
        if not self.moves or self.moves[-1].move != self.free_next:
            self.moves.append(MoveRecord(self.free_next, obj))
        return [Step(0.0, PickMsg(object=obj))]

    def _state(self, msg: StateMsg) -> list[Step]:
        """The first state after a (re)connection says where the server sees this user: on its way
        back to rest (go there), or in free mode idle or holding (say the pick or place again)."""
        if not self._resync:
            return []
        self._resync = False
        me = msg.users.get(self.user)
        phase = None if me is None else me.phase
        if self.free_moves and phase == Phase.IDLE:
            return self._free_pick()  # (again) the move under way: the server has no plan of it
        if self.free_moves and phase == Phase.HOLDING:
            return [Step(0.0, PlaceMsg(target=(*self.free_moves[self.free_next][1], 0.0)))]
        if phase == Phase.RETURNING and self.rest_point is not None:
            real, virtual = me.hand_real, me.hand_virtual
            self.carried = (virtual[0] - real[0], virtual[1] - real[1])
            return self._go((self.rest_point[0] - self.carried[0], self.rest_point[1] - self.carried[1]))
        return []

    def _plan(self, msg: PlanMsg) -> list[Step]:
        # A plan the server sends again (on reconnection) is one it has not seen carried out: do it
        # (again) from where the hand is; moving to where the hand already is costs nothing.
        same = {"reset", "warp_origin_real", "warp_origin_virtual"}  # what a resent plan may change
        again = self.last_plan is not None and self.last_plan.model_dump(exclude=same) == \
            msg.model_dump(exclude=same)
        self.last_plan = msg
        if not self.moves or self.moves[-1].object != msg.object:
            self.moves.append(MoveRecord(self.task.move if self.task else None, msg.object))
        record = self.moves[-1]
        if not again:
            record.props.append(msg.prop)
        steps: list[Step] = []
        if msg.reset:
            record.resets += 0 if again else 1
            steps += self._go(msg.reset_point[:2], pause=self.reset_pause)
            if self.send_events:
                steps.append(Step(0.0, ResetDoneMsg()))
        steps += self._go(msg.physical_target[:2])
        if msg.phase == "pick":
            if self.send_events or self.free_moves:
                steps.append(Step(0.0, GrabbedMsg()))
            if self.free_moves:
                steps.append(Step(0.0, PlaceMsg(target=(*self.free_moves[self.free_next][1], 0.0))))
            return steps
        if self.send_events or self.free_moves:
            steps.append(Step(0.0, PlacedMsg()))
        self.carried = (msg.virtual_target[0] - msg.physical_target[0], msg.virtual_target[1] - msg.physical_target[1])
        if self.rest_point is not None:
            steps += self._go((self.rest_point[0] - self.carried[0], self.rest_point[1] - self.carried[1]))
        if self.free_moves:
            self.free_next += 0 if again else 1  # a plan done again is the move already counted
            steps += self._free_pick()
        return steps

    # --- out ----------------------------------------------------------------------------------

    def pose(self, p, delay: float = 0.0) -> Step:
        self.seq += 1
        self.hand = (float(p[0]), float(p[1]))
        return Step(delay, PoseMsg(seq=self.seq, t=0.0, hand=(self.hand[0], self.hand[1], self.hand_z)))

    def _go(self, goal, pause: float = 0.0) -> list[Step]:
        """Poses along the straight line from the hand to ``goal``, the last one on it."""
        start = self.hand if self.hand is not None else tuple(goal)
        d = _dist(start, goal)
        duration = pause + (self.movement_time(d) if d > 0 else 0.0)
        steps: list[Step] = []
        if self.rate_hz and duration > 0:
            n = max(1, int(duration * self.rate_hz))
            dt = duration / n
            for k in range(1, n):
                f = k / n
                p = (start[0] + f * (goal[0] - start[0]), start[1] + f * (goal[1] - start[1]))
                if _dist(p, goal) <= self.settle_radius:
                    break
                steps.append(self.pose(p, dt))
            steps.append(self.pose(goal, duration - dt * len(steps)))
        else:
            steps.append(self.pose(goal, duration))
        return steps
