"""The body warp computed on the client from ``plan`` (docs/design.md §3), so that the rendered hand
never waits for the network: what a Unity/HaRT client does every frame, in Python.

It follows the server's own warp exactly: each plan's warp runs from
(``warp_origin_real``, ``warp_origin_virtual``) to (``physical_target``, ``virtual_target``);
with ``reset``, first to (``reset_point``, ``reset_point``) and, once ``reset_clear`` comes, from
there to the targets. Between plans the carried offset holds (object − prop while holding,
virtual − real placement after it): the ``state`` that the server sends when a grab or a
placement is done says so (the user's phase, and its real and virtual hand). The offset is
``(1 − α)·O0 + α·O1`` with ``α = dO/(dO + dT)``.
"""

from __future__ import annotations

import math

from pydantic import BaseModel

from pihr.protocol import PlanMsg, ResetClearMsg, StateMsg, Welcome


def warp_offset(hand, origin, origin_offset, real_target, target_offset) -> tuple[float, float]:
    """The offset (virtual − real, x and y) at ``hand``."""
    d_o = math.hypot(hand[0] - origin[0], hand[1] - origin[1])
    d_t = math.hypot(hand[0] - real_target[0], hand[1] - real_target[1])
    total = d_o + d_t
    alpha = 1.0 if d_t == 0 or total <= 0 else min(max(d_o / total, 0.0), 1.0)
    return ((1 - alpha) * origin_offset[0] + alpha * target_offset[0],
            (1 - alpha) * origin_offset[1] + alpha * target_offset[1])


class LocalWarp:
    def __init__(self, user: str) -> None:
        self.user = user
        self.plan: PlanMsg | None = None
        self.leg: tuple | None = None
        """(origin, origin offset, real target, target offset) of the warp under way."""
        self.carried = (0.0, 0.0)

    def observe(self, msg: BaseModel) -> None:
        if isinstance(msg, Welcome):
            self.plan, self.leg = None, None
        elif isinstance(msg, StateMsg):
            me = msg.users.get(self.user)
            if me is not None and me.phase.plan is None:  # no warp under way: the offset is carried as it is
                self.leg = None
                self.carried = _sub(me.hand_virtual, me.hand_real)
        elif isinstance(msg, PlanMsg):
            self.plan = msg
            origin = msg.warp_origin_real or msg.origin_real
            virtual = msg.warp_origin_virtual or msg.origin_virtual
            o0 = _sub(virtual, origin)
            if msg.reset:
                self.leg = (origin, o0, msg.reset_point, (0.0, 0.0))
            else:
                self.leg = (origin, o0, msg.physical_target, _sub(msg.virtual_target, msg.physical_target))
        elif isinstance(msg, ResetClearMsg) and self.plan is not None:
            p = self.plan
            self.leg = (p.reset_point, (0.0, 0.0), p.physical_target, _sub(p.virtual_target, p.physical_target))

    def offset(self, hand) -> tuple[float, float]:
        if self.leg is None:
            return self.carried
        return warp_offset(hand, *self.leg)


def _sub(a, b) -> tuple[float, float]:
    return (a[0] - b[0], a[1] - b[1])
