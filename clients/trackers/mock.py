"""A mock tracker: one simulated user's hand tracker and the prop trackers, for tests and
experiments without hardware.

It stands in for the physical world, not for the server: its user follows the server's plans
(the same plan-following as the network bot, :class:`clients.bot.ScriptedUser`), moving the hand
in straight lines at ``speed`` m/s, pausing ``dwell`` s at each goal (touch, grasp, release), and
carrying the prop it grasped. The frames it returns have what a real tracker adds: latency
(each pose is ``latency`` s old), jitter (Gaussian, per axis), dropouts (invalid poses, in
bursts), and a placement that lands ``placement_noise`` (σ, per axis) off the planned spot, on
the table. Positions are in tracking space: ``to_tracking`` maps the table frame there (the
inverse of the roles file's calibration).

Its user also says what it did, as a real user's client would (``grabbed``, ``placed`` with
where the prop really stands, ``reset_done``; ``pick``/``place`` in free mode): these come as
frame events, and the streamer sends them.

The mocks of several users share one :class:`MockWorld`, one table (``pihr track --backend mock
--user u1 --user u2``: a two-user study rehearsed in one process). A mock in a process of its own
learns the other users' placements from the server's ``state`` (see :class:`MockWorld`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pydantic import BaseModel

from pihr.clients.bot import ScriptedUser
from pihr.clients.trackers.base import DevicePose, TrackerFrame
from pihr.protocol import (GrabbedMsg, Phase, PickMsg, PlacedMsg, PlaceMsg, PlanMsg, PoseMsg, ResetDoneMsg, StateMsg,
                           Welcome)

IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass(frozen=True)
class MockConfig:
    rate_hz: float = 120.0
    speed: float = 1.0
    """Hand speed (m/s)."""
    dwell: float = 0.1
    """Pause at each goal before the action there (s)."""
    latency: float = 0.0
    """Age of each reported pose (s)."""
    jitter: float = 0.0
    """σ of the tracking noise, per axis (m)."""
    dropout: float = 0.0
    """Chance that a frame starts a dropout of the hand tracker."""
    dropout_frames: int = 3
    """Frames a dropout lasts."""
    placement_noise: float = 0.0
    """σ of where a prop is put down around the planned spot, per axis (m)."""
    hand_height: float = 0.03
    """z of the hand above the table while it moves (m)."""
    settle_radius: float = 0.0
    """A hand this close to its goal is on it at the next frame. With 0.06 (what ``pihr track``
    uses) the server, which detects grabs, placements, resets and the return to rest within 2 to
    5 cm (``SessionConfig``), sees each at the goal itself, as the simulator's users do, and so
    makes the simulator's decisions (the rule of ``clients.bot``'s ``settle_radius``). 0: the hand
    glides all the way (what ``bench/latency_error.py`` measures)."""
    seed: int = 0


PROP_PREFIX = "MOCK-PROP-"


def hand_serial(user: str) -> str:
    return f"MOCK-HAND-{user}"


def prop_serial(prop: str) -> str:
    return PROP_PREFIX + prop


HOLDING = frozenset({Phase.HOLDING, Phase.RESET_PLACE, Phase.CARRYING})
"""The phases in which a user has a prop in hand (from the grab to the placement)."""


class MockWorld:
    """Where the props really are: one table, shared by the mock users of one process (each
    reports every prop tracker, as one tracking system would).

    What the mocks' own hands do is the truth: a prop a local user carries follows its hand and
    stands where that hand put it down. What users of *other* processes do is learned from the
    server, the one that knows: the first ``state`` after a ``welcome`` gives every prop (a
    ``welcome``'s scene is the file's, not the table as it is now), and a ``state`` in which another
    user's move count went up (a placement) gives where that user put its prop. Until a local
    placement shows in a ``state`` (its user's count went up), a ``state`` does not move that prop:
    it was sent before. Props are not reported before the first ``state``, nor while another
    process's user holds a prop: a pose in flight when that placement lands would put the prop back
    where the scene had it (the server takes a reported position over its own)."""

    def __init__(self) -> None:
        self.props: dict[str, np.ndarray] = {}
        self.users: set[str] = set()
        """The users whose mocks share this world (the others are somebody else's)."""
        self.synced = False
        """A ``state`` has told where the props are since the last ``welcome``."""
        self.held: dict[str, str] = {}
        """prop → the local user holding it."""
        self.claims: dict[str, tuple[str, int]] = {}
        """prop → (local user, its move count before): grabbed here, its placement not yet in a ``state``."""
        self.moves: dict[str, int] = {}
        """Every user's move count, the highest any ``state`` gave."""
        self.away_holding: set[str] = set()
        """The other processes' users that hold a prop, as the last ``state`` has it."""

    @property
    def reporting(self) -> bool:
        """The prop trackers may be reported now (see the class doc)."""
        return self.synced and not self.away_holding

    def grab(self, user: str, prop: str) -> None:
        """A local user took ``prop``: from now on its hand says where the prop is."""
        self.held[prop] = user
        self.claims[prop] = (user, self.moves.get(user, 0))

    def put(self, prop: str) -> None:
        """The local user holding ``prop`` put it down (where ``props`` has it now)."""
        self.held.pop(prop, None)

    def observe(self, msg: BaseModel) -> None:
        """A server message to one of this world's users."""
        if isinstance(msg, Welcome):
            self.synced = False
        elif isinstance(msg, StateMsg):
            self._state(msg)

    def _state(self, msg: StateMsg) -> None:
        counts = {uid: st.moves for uid, st in msg.users.items()}
        for prop, (user, before) in list(self.claims.items()):
            if prop not in self.held and counts.get(user, 0) > before:
                del self.claims[prop]  # its placement is in the server's scene: a state may move it again
        placed_away = any(n > self.moves.get(uid, 0) for uid, n in counts.items() if uid not in self.users)
        if not self.synced or placed_away:
            for pid, pos in msg.props.items():
                if pid not in self.claims and pid not in self.held:
                    self.props[pid] = np.array([pos[0], pos[1], 0.0], dtype=float)
        self.synced = True
        for uid, n in counts.items():
            self.moves[uid] = max(n, self.moves.get(uid, 0))
        self.away_holding = {uid for uid, st in msg.users.items() if uid not in self.users and st.phase in HOLDING}


class MockTracker:
    def __init__(self, user: str, config: MockConfig | None = None,
                 to_tracking: Callable[[np.ndarray], np.ndarray] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 free_moves: list[tuple[str, tuple[float, float]]] | None = None,
                 world: MockWorld | None = None, report_props: bool = True) -> None:
        self.user = user
        self.config = config or MockConfig()
        self.rate_hz = self.config.rate_hz
        self.to_tracking = to_tracking or (lambda p: p)
        self.clock = clock
        self.rng = np.random.default_rng(self.config.seed)
        self.person = ScriptedUser(user, "", free_moves=free_moves)
        """The plan-following logic: its steps are this mock's goals and actions."""
        self.hand: np.ndarray | None = None
        """True hand position (table frame, 3-D)."""
        self.world = world or MockWorld()
        self.world.users.add(user)
        self.report_props = report_props
        self.held: str | None = None
        self._plan: PlanMsg | None = None
        self._todo: deque = deque()
        """("go", goal (2,)) / ("do", message, plan) in order."""
        self._wait = 0.0
        self._t: float | None = None
        self._history: deque = deque()
        self._dropping = 0
        self._events: list[dict] = []

    # --- the server's messages ----------------------------------------------------------------

    def observe(self, msg: BaseModel) -> None:
        """A server message (the streamer passes every one): plans become goals."""
        if isinstance(msg, Welcome):
            if self.hand is None:
                me = next(u for u in msg.scene["users"] if u["id"] == self.user)
                start = me.get("hand") or me["reset_point"]
                self.hand = np.array([start[0], start[1], self.config.hand_height], dtype=float)
                self.person.hand = self.person.sent_hand = (float(start[0]), float(start[1]))
            if not self.world.props:  # to carry them before the first state says where they are now
                self.world.props.update({p["id"]: np.array([*p["position"], 0.0], dtype=float)
                                         for p in msg.scene["props"]})
            self._todo.clear()  # a new connection: what was planned before is said again by the server
            self.person.connection_lost()
        self.world.observe(msg)
        steps = self.person.receive(msg)
        if isinstance(msg, PlanMsg):
            self._plan = msg
        self._enqueue(steps)

    def _enqueue(self, steps) -> None:
        shift = np.zeros(2)
        for k, step in enumerate(steps):
            m = step.message
            if isinstance(m, PoseMsg):
                goal = np.array(m.hand[:2], dtype=float)
                if k + 1 < len(steps) and isinstance(steps[k + 1].message, PlacedMsg) and self.config.placement_noise:
                    shift = self.rng.normal(0.0, self.config.placement_noise, 2)
                self._todo.append(("go", goal + shift, step))
            else:
                self._todo.append(("do", m, self._plan, step))

    # --- the world ----------------------------------------------------------------------------

    def _advance(self, dt: float) -> None:
        cfg = self.config
        while dt > 0 and self._todo and self.hand is not None:
            if self._wait > 0:
                used = min(dt, self._wait)
                self._wait -= used
                dt -= used
                continue
            head = self._todo[0]
            if head[0] == "go":
                goal = head[1]
                d = goal - self.hand[:2]
                dist = math.hypot(d[0], d[1])
                step = cfg.speed * dt
                if dist - step > cfg.settle_radius:
                    self.hand[:2] += d * (step / dist)
                    dt = 0.0
                else:  # there, or close enough to be there at this frame
                    self.hand[:2] = goal
                    dt -= min(dt, dist / cfg.speed) if cfg.speed > 0 else dt
                    self._todo.popleft()
                    self.person.sent(head[2])
                    # The rest of the frame counts as dwell, and the frame ends here: however fast the
                    # hand, the tracker sees it on every goal, before what is done there.
                    self._wait = max(0.0, cfg.dwell - dt)
                    dt = 0.0
            else:
                self._todo.popleft()
                self._act(head[1], head[2])
                self.person.sent(head[3])
            if self.held is not None:
                self.world.props[self.held][:2] = self.hand[:2]

    def _act(self, msg: BaseModel, plan: PlanMsg | None) -> None:
        if isinstance(msg, GrabbedMsg):
            if plan is not None:
                self.held = plan.prop
                self.world.grab(self.user, plan.prop)
            self._events.append({"kind": "grabbed"})
        elif isinstance(msg, PlacedMsg):
            if self.held is not None:
                spot = self.world.props[self.held]
                spot[:2] = self.hand[:2]
                spot[2] = 0.0
                self.world.put(self.held)
                self._events.append({"kind": "placed", "position": [float(spot[0]), float(spot[1]), 0.0]})
            else:
                self._events.append({"kind": "placed"})
            self.held = None
        elif isinstance(msg, ResetDoneMsg):
            self._events.append({"kind": "reset_done"})
        elif isinstance(msg, PickMsg):
            self._events.append({"kind": "pick", "object": msg.object})
        elif isinstance(msg, PlaceMsg):
            self._events.append({"kind": "place", "target": list(msg.target)})

    def poses(self) -> TrackerFrame:
        now = self.clock()
        if self._t is not None:
            self._advance(now - self._t)
        self._t = now
        cfg = self.config
        truth = {}
        if self.hand is not None:
            truth[hand_serial(self.user)] = self.hand.copy()
            if self.report_props and self.world.reporting:
                truth.update({prop_serial(p): v.copy() for p, v in self.world.props.items()})
        self._history.append((now, truth))
        while len(self._history) > 1 and self._history[1][0] <= now - cfg.latency:
            self._history.popleft()
        seen = self._history[0][1]
        if self._dropping > 0:
            self._dropping -= 1
        elif cfg.dropout and self.rng.random() < cfg.dropout:
            self._dropping = cfg.dropout_frames
        devices = {}
        for serial, p in seen.items():
            noisy = p + (self.rng.normal(0.0, cfg.jitter, 3) if cfg.jitter else 0.0)
            valid = not (self._dropping and serial == hand_serial(self.user))
            devices[serial] = DevicePose(np.asarray(self.to_tracking(noisy), dtype=float), IDENTITY_Q, valid)
        events, self._events = self._events, []
        return TrackerFrame(now - cfg.latency, devices, events)

    @property
    def idle(self) -> bool:
        """Nothing left to do until the server sends more."""
        return not self._todo and self._wait <= 0

    def close(self) -> None:
        pass
