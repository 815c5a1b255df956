"""A scripted user that speaks the protocol: the simulator's bot, without a socket (sans-I/O).

It follows every plan exactly: to the reset point when told (and says ``reset_done``), to the
planned prop (``grabbed``), to the planned location (``placed``), then back to its rest point
with the carried offset, so that its virtual hand lands on the rest point (DESIGN §8). Server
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

from protocol import (PROTOCOL_VERSION, GrabbedMsg, Hello, PlacedMsg, PlanMsg, PoseMsg, ResetDoneMsg, StateMsg,
                      TaskMsg, Welcome)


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
                 send_events: bool = True) -> None:
        self.user, self.token, self.session = user, token, session
        self.movement_time, self.reset_pause = movement_time, reset_pause
        self.rate_hz, self.settle_radius, self.hand_z = rate_hz, settle_radius, hand_z
        self.send_events = send_events
        """Say grabbed/placed/reset_done too (a server may also detect them from the pose)."""
        self.hand: tuple[float, float] | None = None
        self.rest_point: tuple[float, float] | None = None
        self.carried = (0.0, 0.0)
        """Virtual − real offset carried since the last placement."""
        self.seq = 0
        self.task: TaskMsg | None = None
        self.moves: list[MoveRecord] = []
        self.welcomed = False
        self.done_plans: set[tuple] = set()

    # --- in -----------------------------------------------------------------------------------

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
        self._returning_checked = False
        self.welcomed = True
        return []

    def _state(self, msg: StateMsg) -> list[Step]:
        """After a (re)connection, a user the server sees on its way back to rest goes there."""
        if getattr(self, "_returning_checked", True):
            return []
        self._returning_checked = True
        me = msg.users.get(self.user, {})
        if me.get("phase") == "returning" and self.rest_point is not None:
            real, virtual = me["hand_real"], me["hand_virtual"]
            self.carried = (virtual[0] - real[0], virtual[1] - real[1])
            return self._go((self.rest_point[0] - self.carried[0], self.rest_point[1] - self.carried[1]))
        return []

    def _plan(self, msg: PlanMsg) -> list[Step]:
        key = (msg.phase, msg.object, msg.prop, msg.physical_target, msg.reset)
        if key in self.done_plans and self.hand is not None and _dist(self.hand, msg.physical_target) == 0.0:
            return []  # a plan sent again on reconnection that this bot already carried out
        self.done_plans.add(key)
        if not self.moves or self.moves[-1].object != msg.object:
            self.moves.append(MoveRecord(self.task.move if self.task else None, msg.object))
        record = self.moves[-1]
        record.props.append(msg.prop)
        steps: list[Step] = []
        if msg.reset:
            record.resets += 1
            steps += self._go(msg.reset_point[:2], pause=self.reset_pause)
            if self.send_events:
                steps.append(Step(0.0, ResetDoneMsg()))
        steps += self._go(msg.physical_target[:2])
        if msg.phase == "pick":
            if self.send_events:
                steps.append(Step(0.0, GrabbedMsg()))
            return steps
        if self.send_events:
            steps.append(Step(0.0, PlacedMsg()))
        self.carried = (msg.virtual_target[0] - msg.physical_target[0], msg.virtual_target[1] - msg.physical_target[1])
        if self.rest_point is not None:
            steps += self._go((self.rest_point[0] - self.carried[0], self.rest_point[1] - self.carried[1]))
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
