"""The session: the one global scene state and each user's interaction state machine.

Per user: idle → (pick planned) → [reset_pick] → reaching → holding → (place planned) →
[reset_place] → carrying → idle. A pick or place plan that needs a reset (docs/design.md §2, §4) first
sends the hand to the user's reset point, the offset unwinding on the way; the redirection then
starts from (reset, reset). Grab, place and reset are detected from the hand's pose (within the
configured radii) or from the client's event, whichever comes first; the late duplicate of a
detection is ignored. A user with a rest point goes back to it after each move (its virtual hand
within ``reset_radius`` of it, seen from the pose): only then does the script go on, so that the
next plan of every user starts from a known place (docs/design.md §8).

A scene with a ``[game]`` (free mode only) is a game the session follows (``game.ChessGame``, docs/design.md
§10): a pick or a place the game's rules refuse is an error that changes nothing, a place goes to its square's
centre, and putting a piece down makes its move (captures leave the table, a castling's rook follows as a
task); the session is done when the game is over.

Every change of phase is one row of :data:`TRANSITIONS`; an event the table does not allow in the
user's phase is refused (or, for the late duplicate of a detection, ignored).

Pure: no clock, no I/O. Times come in with the events; the only side channel is ``timer``, used
to measure how long each decision took, which never changes a decision.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Callable

import numpy as np

from pihr.protocol import Phase, PlanPhase
from pihr.server.engine import Decision, Planner, Redirection, Scene, gains, needs_reset
from pihr.server.engine.ahead import Task as NextTask
from pihr.server.engine.ahead import Upcoming
from pihr.server.engine.strategies import WeightedParams, object_weights
from pihr.server.scenes.scenario import SceneSpec
from pihr.server.engine.geometry import footprint_fits
from pihr.server.session import task_models
from pihr.server.session.events import (Error, Grabbed, MoveDone, Offset, Pick, Place, Placed, Plan, Planning, Pose,
                                        ResetClear, ResetDone, ResetPrompt, SessionDone, StateChanged, Task)
from pihr.server.session.figures import new_stats, stats_metrics, user_figures
from pihr.server.session.game import ChessGame, GameError

Out = Task | Plan | Planning | ResetPrompt | ResetClear | Offset | StateChanged | MoveDone | SessionDone | Error


@dataclass(frozen=True)
class SessionConfig:
    strategy: str = "equivalent"
    mode: str = "script"
    """``script``: the session hands out the scene's script, turn by turn; ``free``: users say
    what to pick and where to place it."""
    reset_radius: float = 0.05
    """A reset is done when the real hand comes this close to the reset point (docs/design.md §4)."""
    grab_radius: float = 0.02
    """A grab (or a placement) is detected when the real hand comes this close to the planned
    prop (or location); clients may also say so."""
    detect_from_pose: bool = True
    prop_deadband: float = 0.005
    """A tracked prop's reported position replaces the scene's only when it is this far from it
    (m): tracker jitter must not rewrite the scene (and broadcast it) on every pose."""
    weighted: WeightedParams = field(default_factory=WeightedParams)
    """w1, w2, w3 of the weighted strategy."""
    task_model: str = "uniform"
    """What a look-ahead planner (``uses_upcoming``) assumes of the next pick: a name in
    ``task_models.TASK_MODELS`` (docs/design.md §11); other planners ignore it."""

    def __post_init__(self) -> None:
        task_models.get(self.task_model)  # an unknown name: a ValueError listing the known ones


@dataclass
class Interaction:
    """One redirection, as recorded for the metrics and the log."""

    user: str
    move: int
    phase: PlanPhase
    object: str
    prop: str
    needs_reset: bool
    theta: float
    gain: float
    theta_from_reset: float | None
    gain_from_reset: float | None
    decision_ms: float
    over_from_reset: bool | None = None
    """A reset redirection still over the thresholds from the reset point (docs/design.md §4):
    a warp the user can notice although a reset was made. None when no reset was needed."""
    cut: bool = False
    """The decision was cut at its budget (``EngineSettings.decision_budget_ms``): the best of what
    it had scored, not of everything it would have."""


@dataclass
class UserState:
    id: str
    reset_point: np.ndarray
    rest_point: np.ndarray | None
    hand_real: np.ndarray
    hand_virtual: np.ndarray
    phase: Phase = Phase.IDLE
    redirection: Redirection | None = None
    obj: int | None = None
    prop: int | None = None
    target: np.ndarray | None = None
    plan: Decision | None = None
    move: int | None = None
    move_start_t: float | None = None
    move_distance: float = 0.0
    move_resets: int = 0
    idle_offset: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """Virtual − real carried while no redirection runs (holding, idle)."""
    plan_ms: float = 0.0
    late_event_ok: str | None = None
    """``grabbed``/``placed`` when the pose already detected it: the client's late event is ignored."""
    last_pose_t: float | None = None
    stats: dict = field(default_factory=new_stats)
    pending: DecisionJob | None = None
    """The decision being made for this user off the event loop (``Session.deferred``)."""

    @property
    def offset(self) -> np.ndarray:
        return self.hand_virtual - self.hand_real


@dataclass(eq=False)
class DecisionJob:
    """One pick or place decision, to be made apart from the session (``Session.deferred``).

    ``compute`` reads only what was taken from the session when the job was made (the engine's
    view, the weights, the look-ahead's context: new arrays, never changed in place), so a worker
    can run it while the event loop goes on answering poses; it is a ``functools.partial`` of a
    module function, so it pickles and the worker may be another process. It returns the
    decision, how long it took (ms) and whether its placement fitted among the other props then."""

    id: int
    user: str
    kind: PlanPhase
    obj: int
    t: float
    move: int | None
    target: np.ndarray | None
    compute: Callable[[], tuple[Decision, float, bool]] = field(repr=False)

    def spec(self) -> dict:
        """What a restarted server needs to make this job again (``snapshot``)."""
        return {"kind": self.kind, "obj": self.obj, "t": self.t, "move": self.move,
                "target": None if self.target is None else [float(x) for x in self.target]}


def _weighted(owners, user: str, hands, props, objects, params, rates, d_valid: float, r_region: float) -> np.ndarray:
    """The weighted strategy's weights once the planner knows D and R (a module function, so that a
    job pickles: it may be made in another process)."""
    return object_weights("weighted", owners, user, hands=hands, props=props, objects=objects, d_valid=d_valid,
                          r_region=r_region, params=params, reset_rates=rates)


def fits_at(view: Scene, prop: int, location, footprint: float) -> bool:
    """Whether ``prop`` fits at ``location`` among the other props of ``view`` (on the table)."""
    sizes = view.sizes(footprint)
    keep = np.arange(view.n_props) != prop
    return bool(footprint_fits(np.asarray(location, dtype=float)[None, :], float(sizes[prop]), view.table,
                               view.props[keep], sizes[keep])[0])


def _select_job(planner: Planner, timer, context_ms: float, view: Scene, obj: int, hand_real, hand_virtual,
                kwargs: dict) -> tuple[Decision, float, bool]:
    t1 = timer()
    decision = planner.select(view, obj, hand_real, hand_virtual, **kwargs)
    return decision, context_ms + (timer() - t1) * 1e3, True


def _place_job(planner: Planner, timer, context_ms: float, view: Scene, prop: int, obj: int, target,
               kwargs: dict) -> tuple[Decision, float, bool]:
    t1 = timer()
    decision = planner.place(view, prop, obj, target, **kwargs)
    return (decision, context_ms + (timer() - t1) * 1e3,
            fits_at(view, prop, decision.location, planner.settings.footprint))


def _dist(a, b) -> float:
    return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))


class Trigger(StrEnum):
    """What moves a user on to its next phase: a row of :data:`TRANSITIONS` each."""

    PLAN_PICK = "plan_pick"
    """A pick planned (the script's task, or the client's ``pick``) whose warp starts now."""
    PLAN_PICK_RESET = "plan_pick_reset"
    """A pick planned that needs a reset first."""
    PLAN_PLACE = "plan_place"
    """A placement planned (after the grab in script mode, or the client's ``place``)."""
    PLAN_PLACE_RESET = "plan_place_reset"
    RESET_DONE = "reset_done"
    """The hand at the reset point (seen from the pose, or the client says so)."""
    GRABBED = "grabbed"
    PLACED = "placed"
    """Placed, and the user may go on (free mode, or no rest point)."""
    PLACED_TO_REST = "placed_to_rest"
    """Placed in script mode by a user with a rest point: back to it before the script goes on."""
    AT_REST = "at_rest"

    @classmethod
    def plan(cls, phase: PlanPhase, reset: bool) -> Trigger:
        """The trigger of a ``phase`` plan (with or without its reset)."""
        return _PLAN_TRIGGERS[phase, bool(reset)]


_PLAN_TRIGGERS = {("pick", False): Trigger.PLAN_PICK, ("pick", True): Trigger.PLAN_PICK_RESET,
                  ("place", False): Trigger.PLAN_PLACE, ("place", True): Trigger.PLAN_PLACE_RESET}

TRANSITIONS: dict[tuple[Phase, Trigger], Phase] = {
    (Phase.IDLE, Trigger.PLAN_PICK): Phase.REACHING,
    (Phase.IDLE, Trigger.PLAN_PICK_RESET): Phase.RESET_PICK,
    (Phase.RESET_PICK, Trigger.RESET_DONE): Phase.REACHING,
    (Phase.REACHING, Trigger.GRABBED): Phase.HOLDING,
    (Phase.HOLDING, Trigger.PLAN_PLACE): Phase.CARRYING,
    (Phase.HOLDING, Trigger.PLAN_PLACE_RESET): Phase.RESET_PLACE,
    (Phase.RESET_PLACE, Trigger.RESET_DONE): Phase.CARRYING,
    (Phase.CARRYING, Trigger.PLACED): Phase.IDLE,
    (Phase.CARRYING, Trigger.PLACED_TO_REST): Phase.RETURNING,
    (Phase.RETURNING, Trigger.AT_REST): Phase.IDLE,
}
"""(phase, trigger) → the next phase: every change of a user's phase, and nothing else."""

REFUSALS: dict[Trigger, tuple[str, str]] = {
    Trigger.PLAN_PICK: ("busy", "idle"),
    Trigger.PLAN_PLACE: ("not_holding", "holding"),
    Trigger.GRABBED: ("not_reaching", "reaching a prop"),
    Trigger.PLACED: ("not_carrying", "carrying a prop"),
}
"""The error code, and what the user should have been, for a client's request in a phase that
:data:`TRANSITIONS` has no row for (``user u1 is holding, not idle``)."""


def allowed(phase: Phase, trigger: Trigger) -> bool:
    """Whether :data:`TRANSITIONS` moves a user in ``phase`` on by ``trigger``."""
    return (phase, trigger) in TRANSITIONS


_HANDLERS = {Pose: "_pose", Pick: "_pick", Place: "_place", Grabbed: "_grabbed", Placed: "_placed",
             ResetDone: "_reset_done"}
"""Event type → the Session method that handles it (built once, not per pose)."""

_NO_MOVE = frozenset({Phase.IDLE, Phase.RETURNING})
"""Phases between moves: the hand's travel is not the move's."""
_WARPING = frozenset(p for p in Phase if allowed(p, Trigger.GRABBED) or allowed(p, Trigger.PLACED))
"""Phases whose warp ends at the plan's location: a grab (reaching) or a placement (carrying) there."""


class Session:
    def __init__(self, spec: SceneSpec, planner: Planner, config: SessionConfig | None = None,
                 timer: Callable[[], float] = time.perf_counter, move_scores: Callable | None = None) -> None:
        self.spec = spec
        self.move_scores = move_scores
        """The ``chess-engine`` task model's engine scores (``task_models.TaskContext.move_scores``), handed in
        at the edge, or None."""
        self.planner = planner
        self.config = config or SessionConfig()
        self.timer = timer
        self.scene: Scene = spec.engine_scene(planner.settings.footprint)
        self.owners = [o.owner for o in spec.objects]
        self.object_index = {o.id: i for i, o in enumerate(spec.objects)}
        self.prop_index = {p.id: i for i, p in enumerate(spec.props)}
        self.held: dict[int, str] = {}
        """prop index → the user holding it (or reaching for it)."""
        self.removed: set[int] = set()
        self.users: dict[str, UserState] = {}
        for u in spec.users:
            hand = np.asarray(u.start_hand, dtype=float)
            self.users[u.id] = UserState(u.id, np.asarray(u.reset_point, dtype=float),
                                         None if u.rest_point is None else np.asarray(u.rest_point, dtype=float),
                                         hand.copy(), hand.copy())
        self.interactions: list[Interaction] = []
        self.cursor = 0
        self.started = False
        self.done = False
        self.ended_t: float | None = None
        """Session time at which the last scripted move was done (None while it goes on)."""
        self.last_place: Decision | None = None
        """The last placement decided, with its candidates and scores (for the live view)."""
        self.last_place_user: str | None = None
        self.deferred = False
        """False: each decision is made at once, inside ``handle`` (the simulator, the tests).
        True (the server): ``handle`` returns a :class:`Planning` for it instead, the caller runs
        the job in a worker and hands the result to :meth:`complete`; poses, the other users'
        events and the pending user's own poses are answered meanwhile, on its current warp."""
        self._job_ids = itertools.count(1)
        self.to_resume: dict[str, dict] = {}
        """Set by ``snapshot.restore``: the decisions under way when the restored state was written
        (``DecisionJob.spec`` by user), for :meth:`resume_pending`."""
        self.game: ChessGame | None = None
        """The game the session follows (a scene with ``[game]``), else None."""
        if spec.game is not None:
            if self.config.mode != "free":
                raise ValueError(f"scene {spec.name!r} follows a {spec.game.kind} game ([game]): it is played in "
                                 f"free mode (pihr serve --mode free), not {self.config.mode} mode")
            try:
                self.game = ChessGame(spec.game, spec.objects)
            except GameError as e:
                raise ValueError(f"scene {spec.name!r}: game: {e}") from None

    # --- driving --------------------------------------------------------------------------

    def start(self, t: float = 0.0) -> list[Out]:
        """Script mode: hand out the first task."""
        self.started = True
        if self.config.mode != "script":
            return []
        return self._next_task(t)

    def handle(self, event) -> list[Out]:
        user = self.users.get(event.user)
        if user is None:
            return [Error(event.user, "unknown_user", f"no user {event.user!r} in this session")]
        name = _HANDLERS.get(type(event))
        if name is None:
            return [Error(event.user, "bad_event", f"unknown event {type(event).__name__}")]
        if user.pending is not None and isinstance(event, (Pick, Place)):
            return [Error(user.id, "planning", f"a decision for user {user.id} is being made; wait for its plan")]
        return getattr(self, name)(user, event)

    # --- decisions made apart ---------------------------------------------------------------

    def complete(self, job: DecisionJob, decision: Decision, decision_ms: float, fitted: bool = True) -> list[Out]:
        """The result of ``job`` (made by ``job.compute()``): applied if it still holds (the prop is
        still free; the placement, if it fitted among the props then, still does), else the
        decision is made again on the session as it is now. A job that is no longer the user's
        pending one (made again after a restart) is dropped."""
        user = self.users[job.user]
        if user.pending is not job:
            return []
        user.pending = None
        if job.kind == "pick":
            if not self._pick_holds(job.obj, decision):
                return self._plan_pick(user, job.obj, job.t, move=job.move, target=job.target)
            return self._apply_pick(user, job, decision, decision_ms)
        if fitted and not self._place_holds(user, decision):
            return self._plan_place(user, job.target, job.t)
        return self._apply_place(user, job, decision, decision_ms)

    def abandon(self, job: DecisionJob, reason: str) -> list[Out]:
        """``job`` could not be made (the planner failed): the user is told, and may ask again."""
        user = self.users[job.user]
        if user.pending is not job:
            return []
        user.pending = None
        return [Error(user.id, "planning_failed", f"the {job.kind} decision failed: {reason}")]

    def resume_pending(self) -> list[Out]:
        """After a restart: the decisions that were being made when the server stopped
        (``to_resume``), made again from the restored state."""
        out: list[Out] = []
        pending, self.to_resume = self.to_resume, {}
        for uid, spec in pending.items():
            user = self.users[uid]
            target = None if spec["target"] is None else np.asarray(spec["target"], dtype=float)
            if spec["kind"] == "pick":
                out += self._decide(user, self._pick_job(user, int(spec["obj"]), float(spec["t"]), spec["move"], target))
            else:
                out += self._decide(user, self._place_job(user, target, float(spec["t"])))
        return out

    def _decide(self, user: UserState, job: DecisionJob) -> list[Out]:
        """Make ``job`` now (not deferred), or hand it out to be made apart."""
        user.pending = job
        if self.deferred:
            return [Planning(job)]
        return self.complete(job, *job.compute())

    def _pick_holds(self, obj: int, decision: Decision) -> bool:
        """What may have changed since the job was made: the prop taken by another user, the object
        taken off the board. (No other user can have picked the object: a pending one is busy.)"""
        return obj not in self.removed and self.held.get(decision.prop) is None

    def _place_holds(self, user: UserState, decision: Decision) -> bool:
        view, _ = self._view(user)
        return bool(self._fits(view, user.prop, decision.location))

    def _fits(self, view: Scene, prop: int, location) -> bool:
        return fits_at(view, prop, location, self.planner.settings.footprint)

    # --- phases ---------------------------------------------------------------------------

    @staticmethod
    def _refused(user: UserState, trigger: Trigger) -> list[Out] | None:
        """The error for a client's request (``trigger``) that the table does not allow in the
        user's phase; None when it does."""
        if allowed(user.phase, trigger):
            return None
        code, wanted = REFUSALS[trigger]
        return [Error(user.id, code, f"user {user.id} is {user.phase}, not {wanted}")]

    @staticmethod
    def _advance(user: UserState, trigger: Trigger) -> None:
        """The user's next phase, by the table (the session moves a user on only where it has
        checked, or knows, that the table allows it)."""
        user.phase = TRANSITIONS[user.phase, trigger]

    # --- script ---------------------------------------------------------------------------

    def _next_task(self, t: float) -> list[Out]:
        script = self.spec.script
        if self.cursor >= len(script):
            self.done, self.ended_t = True, t
            return [SessionDone()]
        move = script[self.cursor]
        user = self.users[move.user]
        out: list[Out] = [Task(move.user, move.object, move.target, self.cursor)]
        out += self._plan_pick(user, self.object_index[move.object], t, move=self.cursor,
                               target=np.asarray(move.target, dtype=float))
        return out

    # --- planning -------------------------------------------------------------------------

    def _view(self, user: UserState | None = None) -> tuple[Scene, np.ndarray]:
        """The engine's view for ``user``'s decision: a prop another user is carrying to a planned
        placement stands there already (its spot is reserved; its pick-up spot is free), and the
        objects taken off the board are gone. Returns the view and the indices of the objects it
        keeps."""
        scene = self.scene
        for other in self.users.values():
            if other is not user and other.phase.plan == "place" and other.plan is not None:
                scene = scene.with_prop(other.prop, other.plan.location)
        if not self.removed:
            return scene, np.arange(scene.n_objects)
        keep = np.ones(scene.n_objects, dtype=bool)
        keep[list(self.removed)] = False
        return scene.only_objects(keep), np.flatnonzero(keep)

    def _weights(self, user: UserState, kept: np.ndarray):
        """This user's object weights for the objects in the engine's view (docs/design.md §8): an
        array, or for the weighted strategy a function of this interaction's D and R."""
        owners = [self.owners[i] for i in kept]
        if self.config.strategy != "weighted":
            return object_weights(self.config.strategy, owners, user.id)
        hands = {u.id: (u.hand_real.copy(), u.hand_virtual.copy()) for u in self.users.values()}
        view, _ = self._view(user)
        props, objects = view.props.copy(), self.scene.objects[kept]

        rates = ({u.id: user_figures(u.stats)["reset_rate"] for u in self.users.values()}
                 if self.config.weighted.balance == "resets" else None)

        return functools.partial(_weighted, owners, user.id, hands, props, objects, self.config.weighted, rates)

    def _upcoming(self, user: UserState, kept: np.ndarray, target, move: int | None, picking: int | None = None
                  ) -> dict:
        """For a planner that looks ahead (``uses_upcoming``): every user's hands and points, the
        objects each may move (in the view's indices), this move's target when known, in script
        mode the next ``planner.horizon`` tasks and who plays after this move and each of them (the
        turn order), and the task model's answer (docs/design.md §11): the next pick's weights, and for
        a free-mode pick (``picking``, the object, its target unknown) the ways the move may go. Other
        planners get nothing."""
        if not self.planner.uses_upcoming:
            return {}
        users = list(self.users.values())
        order = {u.id: i for i, u in enumerate(users)}
        owners = [self.owners[i] for i in kept]
        may_move = np.array([[o is None or o == u.id for o in owners] for u in users], dtype=bool)
        tasks: list[NextTask] = []
        next_users: list[int] = []
        if self.config.mode == "script" and move is not None:
            horizon = int(self.planner.horizon)
            view_of = {int(j): i for i, j in enumerate(kept)}
            future = self.spec.script[move + 1:move + 2 + horizon]
            next_users = [order[m.user] for m in future]
            for nxt in future[:horizon]:
                obj = view_of.get(self.object_index[nxt.object])
                if obj is None:  # a piece off the board now: what is known stops there
                    break
                tasks.append(NextTask(order[nxt.user], obj, np.asarray(nxt.target, dtype=float)))
        nxt = None
        if target is not None or picking is not None:
            nxt = task_models.ask(self.config.task_model, task_models.TaskContext(
                tuple(u.id for u in users), tuple(self.spec.objects[int(j)].id for j in kept), tuple(owners),
                may_move, user.id, self.spec.script if self.config.mode == "script" else (),
                move if self.config.mode == "script" else None, len(tasks), self.game,
                max_scenarios=self.planner.settings.scenarios, move_scores=self.move_scores,
                picking=None if picking is None else self.spec.objects[picking].id))
        nan = np.full(2, np.nan)
        return {"upcoming": Upcoming(
            order[user.id], np.array([u.hand_real for u in users]), np.array([u.hand_virtual for u in users]),
            np.array([u.reset_point for u in users]),
            np.array([nan if u.rest_point is None else u.rest_point for u in users]), may_move,
            None if target is None else np.asarray(target, dtype=float), tuple(tasks), tuple(next_users),
            None if nxt is None else nxt.weights, None if nxt is None else nxt.next_user,
            None if nxt is None else nxt.moves, () if nxt is None else nxt.scenarios)}

    def _available(self, user: UserState) -> np.ndarray:
        mask = np.ones(self.scene.n_props, dtype=bool)
        for prop, holder in self.held.items():
            if holder != user.id:
                mask[prop] = False
        return mask

    def _start_redirection(self, user: UserState, decision: Decision, phase: PlanPhase, t: float) -> list[Out]:
        """Record the redirection, and start it (or the reset before it)."""
        user.stats["redirections"] += 1
        theta_r = gain_r = over = None
        real1, virt1 = decision.location, decision.virtual_target
        if decision.needs_reset:
            user.stats["resets"] += 1
            user.move_resets += 1
            th, g = gains(user.reset_point, user.reset_point, real1, virt1,
                         self.spec.thresholds.translation_rule)
            theta_r, gain_r = float(th), float(g)
            over = bool(needs_reset(th, g, self.spec.thresholds))
            user.stats["post_reset_over"] += over
            user.redirection = Redirection.between(user.hand_real, user.hand_virtual,
                                                   user.reset_point, user.reset_point)
        else:
            user.redirection = Redirection.between(user.hand_real, user.hand_virtual, real1, virt1)
        self._advance(user, Trigger.plan(phase, decision.needs_reset))
        self.interactions.append(Interaction(
            user.id, -1 if user.move is None else user.move, phase, self.spec.objects[decision.obj].id,
            self.spec.props[decision.prop].id, decision.needs_reset, decision.theta, decision.gain,
            theta_r, gain_r, user.plan_ms, over, bool(decision.extra.get("cut", False))))
        plan = Plan(user.id, phase, self.spec.objects[decision.obj].id, self.spec.props[decision.prop].id,
                    real1, virt1, decision.origin_real, decision.origin_virtual, decision.needs_reset,
                    user.reset_point, decision, user.plan_ms, user.redirection.origin,
                    user.redirection.origin + user.redirection.origin_offset)
        out: list[Out] = [plan]
        if decision.needs_reset:
            out.append(ResetPrompt(user.id, user.reset_point))
        return out

    def _plan_pick(self, user: UserState, obj: int, t: float, move: int | None, target=None) -> list[Out]:
        refused = self._refused(user, Trigger.PLAN_PICK)
        if refused:
            return refused
        owner = self.owners[obj]
        if owner not in (None, user.id):
            return [Error(user.id, "not_owner", f"object {self.spec.objects[obj].id} belongs to {owner}")]
        if obj in self.removed:
            return [Error(user.id, "removed", f"object {self.spec.objects[obj].id} is off the board")]
        if any(u.obj == obj or (u.pending is not None and u.pending.obj == obj)
               for u in self.users.values() if u is not user):
            return [Error(user.id, "object_busy", f"object {self.spec.objects[obj].id} is being moved")]
        if not self._available(user).any():
            return [Error(user.id, "no_free_prop", "every prop is held by another user")]
        return self._decide(user, self._pick_job(user, obj, t, move, target))

    def _pick_job(self, user: UserState, obj: int, t: float, move: int | None, target) -> DecisionJob:
        available = self._available(user)
        view, kept = self._view(user)
        t0 = self.timer()  # the look-ahead's context is part of its decision's time
        ahead = self._upcoming(user, kept, target, move, obj if target is None else None)
        weights = self._weights(user, kept)
        context_ms = (self.timer() - t0) * 1e3
        compute = functools.partial(_select_job, self.planner, self.timer, context_ms, view,
                                    int(np.searchsorted(kept, obj)), user.hand_real, user.hand_virtual,
                                    dict(available=available, weights=weights, reset_point=user.reset_point,
                                         object_index=kept, **ahead))
        return DecisionJob(next(self._job_ids), user.id, "pick", obj, t, move,
                           None if target is None else np.asarray(target, dtype=float), compute)

    def _apply_pick(self, user: UserState, job: DecisionJob, decision: Decision, decision_ms: float) -> list[Out]:
        obj, t, target = job.obj, job.t, job.target
        user.move = job.move
        user.plan_ms = decision_ms
        user.obj, user.prop, user.plan, user.target = obj, decision.prop, decision, target
        user.move_start_t, user.move_distance, user.move_resets = t, 0.0, 0
        if user.stats["first_t"] is None:
            user.stats["first_t"] = t
        self.held[decision.prop] = user.id
        return self._start_redirection(user, decision, "pick", t) + [StateChanged()]

    def _plan_place(self, user: UserState, target: np.ndarray, t: float) -> list[Out]:
        return self._decide(user, self._place_job(user, target, t))

    def _place_job(self, user: UserState, target: np.ndarray, t: float) -> DecisionJob:
        view, kept = self._view(user)
        t0 = self.timer()
        ahead = self._upcoming(user, kept, target, user.move)
        weights = self._weights(user, kept)
        context_ms = (self.timer() - t0) * 1e3
        compute = functools.partial(_place_job, self.planner, self.timer, context_ms, view, user.prop,
                                    int(np.searchsorted(kept, user.obj)), target,
                                    dict(origin_real=self.scene.props[user.prop],
                                         origin_virtual=self.scene.objects[user.obj], weights=weights,
                                         next_from_virtual=user.rest_point, reset_point=user.reset_point,
                                         object_index=kept, **ahead))
        return DecisionJob(next(self._job_ids), user.id, "place", user.obj, t, user.move,
                           np.asarray(target, dtype=float), compute)

    def _apply_place(self, user: UserState, job: DecisionJob, decision: Decision, decision_ms: float) -> list[Out]:
        t, target = job.t, job.target
        user.plan_ms = decision_ms
        user.plan, user.target = decision, target
        self.last_place, self.last_place_user = decision, user.id
        return self._start_redirection(user, decision, "place", t)

    # --- events ---------------------------------------------------------------------------

    def _pick(self, user: UserState, ev: Pick) -> list[Out]:
        if self.config.mode != "free":
            return [Error(user.id, "script_mode", "pick is for free mode; follow the task")]
        obj = self.object_index.get(ev.object)
        if obj is None:
            return [Error(user.id, "unknown_object", f"no object {ev.object!r}")]
        if self.game is not None:  # the game's rules first: a refusal changes nothing
            refused = self._refused(user, Trigger.PLAN_PICK)
            if refused:
                return refused
            why = self.game.refuse_pick(user.id, ev.object)
            if why is not None:
                return [Error(user.id, *why)]
        return self._plan_pick(user, obj, ev.t, move=None)

    def _place(self, user: UserState, ev: Place) -> list[Out]:
        if self.config.mode != "free":
            return [Error(user.id, "script_mode", "place is for free mode; follow the task")]
        refused = self._refused(user, Trigger.PLAN_PLACE)
        if refused:
            return refused
        target = np.asarray(ev.target, dtype=float)
        if self.game is not None:  # a legal destination, decided for its square's centre
            move, why = self.game.destination(self.spec.objects[user.obj].id, target, ev.promotion)
            if move is None:
                return [Error(user.id, "illegal_move", why)]
            self.game.choose(move)
            target = np.asarray(self.spec.game.centre(move.to_square), dtype=float)
        half = 0.05
        if np.any(target - half < self.scene.table.lo) or np.any(target + half > self.scene.table.hi):
            return [Error(user.id, "off_table", f"target {tuple(target)} is off the table")]
        return self._plan_place(user, target, ev.t)

    def _move_hand(self, user: UserState, x: float, y: float, t: float) -> None:
        """Plain floats, no numpy call but the two small arrays stored: this runs for every pose."""
        if user.phase not in _NO_MOVE:
            user.move_distance += math.hypot(x - float(user.hand_real[0]), y - float(user.hand_real[1]))
        if user.redirection is None:
            ox, oy = float(user.idle_offset[0]), float(user.idle_offset[1])
        else:
            ox, oy = user.redirection.offset_at(x, y)
        user.hand_real = np.array((x, y))
        user.hand_virtual = np.array((x + ox, y + oy))
        user.last_pose_t = t

    def _pose(self, user: UserState, ev: Pose) -> list[Out]:
        x, y = float(ev.hand[0]), float(ev.hand[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            return [Error(user.id, "bad_pose", "hand position must be finite")]
        out: list[Out] = []
        self._move_hand(user, x, y, ev.t)
        changed = False
        if ev.props:
            for pid, pos in ev.props.items():
                i = self.prop_index.get(pid)
                if i is None or self.held.get(i) is not None:
                    continue
                p = np.asarray(pos, dtype=float)[:2]
                if np.all(np.isfinite(p)) and _dist(p, self.scene.props[i]) > self.config.prop_deadband:
                    self.scene = self.scene.with_prop(i, p)
                    changed = True
        after: list[Out] = []
        if allowed(user.phase, Trigger.AT_REST):
            if _dist(user.hand_virtual, user.rest_point) <= self.config.reset_radius:
                after += self._at_rest(user, ev.t)
        elif self.config.detect_from_pose:
            if allowed(user.phase, Trigger.RESET_DONE) and _dist((x, y), user.reset_point) <= self.config.reset_radius:
                after += self._finish_reset(user, ev.t)
            elif user.phase in _WARPING and _dist((x, y), user.plan.location) <= self.config.grab_radius:
                kind = "grabbed" if allowed(user.phase, Trigger.GRABBED) else "placed"
                after += self._grab(user, ev.t) if kind == "grabbed" else self._put(user, ev.t, None)
                user.late_event_ok = kind
        # The offset answers this pose in the state it left: after a reset, grab or placement.
        out.append(Offset(user.id, ev.seq, user.hand_virtual - user.hand_real, user.hand_virtual))
        out += after
        if changed:
            out.append(StateChanged())
        return out

    def _reset_done(self, user: UserState, ev: ResetDone) -> list[Out]:
        if not allowed(user.phase, Trigger.RESET_DONE):
            return []  # already detected from the pose
        return self._finish_reset(user, ev.t)

    def _finish_reset(self, user: UserState, t: float) -> list[Out]:
        self._advance(user, Trigger.RESET_DONE)
        # From the reset point the offset is zero (docs/design.md §4): the redirection starts at (reset, reset).
        user.redirection = Redirection.between(user.reset_point, user.reset_point,
                                               user.plan.location, user.plan.virtual_target)
        user.hand_virtual = user.hand_real + user.redirection.offset(user.hand_real)
        return [ResetClear(user.id)]

    def _grabbed(self, user: UserState, ev: Grabbed) -> list[Out]:
        if user.late_event_ok == "grabbed":
            user.late_event_ok = None
            return []
        if user.phase == Phase.HOLDING:
            return []  # the grab is done already
        refused = self._refused(user, Trigger.GRABBED)
        if refused:
            return refused
        return self._grab(user, ev.t)

    def _grab(self, user: UserState, t: float) -> list[Out]:
        user.late_event_ok = None
        self._advance(user, Trigger.GRABBED)
        # The redirection ends here: carry its end offset (object − prop) while holding.
        user.idle_offset = self.scene.objects[user.obj] - self.scene.props[user.prop]
        user.hand_virtual = user.hand_real + user.idle_offset
        user.redirection = None
        out: list[Out] = [StateChanged()]
        if self.config.mode == "script" and user.target is not None:
            out += self._plan_place(user, user.target, t)
        return out

    def _placed(self, user: UserState, ev: Placed) -> list[Out]:
        if user.late_event_ok == "placed":
            user.late_event_ok = None
            return []
        if user.phase in _NO_MOVE and user.obj is None:
            return []  # the placement is done already
        refused = self._refused(user, Trigger.PLACED)
        if refused:
            return refused
        pos = None if ev.position is None else np.asarray(ev.position, dtype=float)[:2]
        if pos is not None and not np.all(np.isfinite(pos)):
            return [Error(user.id, "bad_position", "placed position must be finite")]
        return self._put(user, ev.t, pos)

    def _put(self, user: UserState, t: float, position) -> list[Out]:
        loc = user.plan.location if position is None else position
        self.scene = self.scene.with_prop(user.prop, loc).with_object(user.obj, user.plan.virtual_target)
        user.idle_offset = user.plan.virtual_target - np.asarray(loc, dtype=float)
        user.hand_virtual = user.hand_real + user.idle_offset
        user.redirection = None
        self.held.pop(user.prop, None)
        user.stats["moves"] += 1
        user.stats["hand_distance"] += user.move_distance
        user.stats["last_t"] = t
        done = MoveDone(user.id, -1 if user.move is None else user.move, self.spec.objects[user.obj].id,
                        self.spec.props[user.prop].id, user.move_resets, user.move_distance,
                        t - (user.move_start_t or t))
        move = user.move
        scripted = self.config.mode == "script" and move is not None
        # With a rest point the script goes on once the user is back at rest.
        self._advance(user, Trigger.PLACED_TO_REST if scripted and user.rest_point is not None else Trigger.PLACED)
        user.obj, user.prop, user.plan, user.target, user.move = None, None, None, None, None
        user.late_event_ok = None
        out: list[Out] = [done, StateChanged()]
        if self.game is not None:
            out += self._game_move(user, done.object, t)
        if scripted:
            for idx, oid in self.spec.captures:
                if idx == move and oid in self.object_index:
                    self.removed.add(self.object_index[oid])
            self.cursor += 1
            if user.rest_point is None:
                out += self._next_task(t)
        return out

    def _game_move(self, user: UserState, piece: str, t: float) -> list[Out]:
        """``piece`` is down: its move is made; what it captured leaves the table, a castling's rook is the
        user's next task, and a game over ends the session."""
        made = self.game.put_down(piece)
        for gone in made.captured:
            self.removed.add(self.object_index[gone])
        out: list[Out] = []
        if made.task is not None:
            uid, rook, centre = made.task
            out.append(Task(uid, rook, centre, self.game.status()["moves"] - 1))
        if made.over:
            self.done, self.ended_t = True, t
            out.append(SessionDone())
        return out

    def game_status(self) -> dict | None:
        """Where the game stands (``GameStatus``'s fields), or None when the session follows no game."""
        return None if self.game is None else self.game.status()

    def _at_rest(self, user: UserState, t: float) -> list[Out]:
        self._advance(user, Trigger.AT_REST)
        if self.config.mode == "script" and self.started and not self.done:
            return self._next_task(t)
        return []

    # --- views ----------------------------------------------------------------------------

    def metrics(self) -> dict:
        return stats_metrics({uid: u.stats for uid, u in self.users.items()})
