"""Planners that look past the current redirection (beyond the paper: its §6 names looking only at
the current step, with hand-set weights, as PIHR's first limitation).

- ``expected``: the prop and the placement that minimise the resets now plus the expected resets
  of the next pick, its user by the turn order and its object drawn uniformly from what that user
  may move (or as a task model says: ``Upcoming.next_weights``, docs/design.md §11), its
  prop the best one then (``search``). Knows nothing of the future tasks.
- ``lookahead`` (k = 1, 2, 3): the same with the next k tasks known, as in script mode where the
  server draws the script: a beam search over this move and the next k, the expected next pick
  after them.

Both choose by counting resets, a principled replacement for PIHR's weighted sum; a metre of the
real hand's travel breaks ties (``EngineSettings.tie_travel``). What comes next reaches them as
an :class:`Upcoming` from the session; without one they plan for a single user who goes on alone.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pihr.server.engine.gains import gains, needs_reset
from pihr.server.engine.planners import _available, _Base
from pihr.server.engine.scene import Scene
from pihr.server.engine.search import FALLBACKS, Beam, NextMoves, NextPick, Problem, Step, expand, search
from pihr.server.engine.settings import Budget


@dataclass(frozen=True)
class Task:
    """A known next move: ``user`` (index into the Upcoming's users) moves object ``obj`` (index in
    the scene the planner is given) to ``target``."""

    user: int
    obj: int
    target: np.ndarray


@dataclass(frozen=True)
class Scenario:
    """One way the move being picked may go (free mode, where the target comes with the placement): its
    ``target``, its ``weight``, and what the task model says of the pick after it (as
    ``Upcoming.next_weights`` and ``next_user_probs``; None: the planner's own assumption)."""

    target: np.ndarray
    weight: float
    next_weights: np.ndarray | None = None
    next_user_probs: np.ndarray | None = None
    next_moves: NextMoves | None = None


def sample_scenarios(scenarios: tuple[Scenario, ...], n: int) -> list[tuple[Scenario, float]]:
    """At most ``n`` of ``scenarios`` with their share of the weight: all of them (normalised) when they are
    few; else a systematic sample by weight, in the given order (points (i + ½) / n on the cumulative
    weight), each drawn one ``1 / n``: a fixed midpoint rule, each weight's share kept to within 1 / n, the same every
    time (no generator to seed; the same list always gives the same items)."""
    w = np.array([max(float(sc.weight), 0.0) for sc in scenarios])
    total = float(w.sum())
    if total <= 0 or not np.isfinite(total):
        raise ValueError("scenarios: the weights must be finite, non-negative, and not all 0")
    if len(scenarios) <= n:
        return [(sc, float(x) / total) for sc, x in zip(scenarios, w) if x > 0]
    picks = np.searchsorted(np.cumsum(w) / total, (np.arange(n) + 0.5) / n, side="right")
    picks = np.minimum(picks, len(scenarios) - 1)
    idx, counts = np.unique(picks, return_counts=True)
    return [(scenarios[int(i)], float(c) / n) for i, c in zip(idx, counts)]


@dataclass(frozen=True)
class Upcoming:
    """What a planner may know beyond the scene: every user's hands, reset and rest points and the
    objects each may move; this move's target when the pick is planned (script mode), and in
    script mode the next tasks and who plays next. Users are indices into these arrays."""

    user: int
    hands_real: np.ndarray
    """(U, 2)."""
    hands_virtual: np.ndarray
    reset_points: np.ndarray
    rest_points: np.ndarray
    """(U, 2), NaN rows for users without one."""
    may_move: np.ndarray
    """(U, M) bool."""
    target: np.ndarray | None = None
    tasks: tuple[Task, ...] = ()
    next_users: tuple[int, ...] = ()
    """Who picks after this move, then after each of ``tasks``, as far as it is known."""
    next_weights: np.ndarray | None = None
    """(U, M) a task model's chance of each object for the pick after ``tasks``, per user (docs/design.md
    §11); None: uniform over what the user may move."""
    next_user_probs: np.ndarray | None = None
    """(U,) the model's chance of each user making that pick; None: the turn order (``next_users``) or
    uniform."""
    next_moves: NextMoves | None = None
    """The model's moves for that pick with their targets (docs/design.md §11): the heuristic then judges
    their placements too; None: not known."""
    scenarios: tuple[Scenario, ...] = ()
    """A free-mode pick (no ``target``): the ways this move may go, as a task model sees them; empty: not
    known (the pick is then judged by its own reset and travel)."""

    @classmethod
    def alone(cls, scene: Scene, hand_real, hand_virtual, rest_point=None, target=None) -> Upcoming:
        """One user who goes on alone and may move every object; no reset point known (the travel
        tie-break then counts the direct path)."""
        real = np.asarray(hand_real, dtype=float).reshape(1, 2)
        rest = np.full((1, 2), np.nan) if rest_point is None else np.asarray(rest_point, dtype=float).reshape(1, 2)
        return cls(0, real, np.asarray(hand_virtual, dtype=float).reshape(1, 2), real.copy(), rest,
                   np.ones((1, scene.n_objects), dtype=bool), None if target is None else np.asarray(target, dtype=float))


class _Ahead(_Base):
    uses_upcoming = True

    def _widths(self) -> tuple[int, int]:
        return 1, 1

    def _search(self, scene: Scene, up: Upcoming, first: Step, props, real, virtual):
        """The search in a frame centred on this move's target, so that translating the whole
        scene translates the decision exactly (ties included), as PIHR's; the path comes back in
        the scene's frame."""
        ref = np.asarray(first.target, dtype=float).copy()
        problem = Problem(scene.table.translated(-ref), scene.sizes(self.settings.footprint), up.reset_points - ref,
                          up.rest_points - ref, up.may_move, self.thresholds, self.settings)
        objects = first.objects - ref
        steps = [Step(first.user, first.obj, first.target - ref, objects.copy(), first.kept, first.prop,
                      first.available)]
        objects[first.obj] = steps[0].target
        for task in up.tasks[:self.horizon]:
            t = np.asarray(task.target, dtype=float) - ref
            steps.append(Step(task.user, task.obj, t, objects.copy(), first.kept))
            objects[task.obj] = t
        n_users = up.reset_points.shape[0]
        tail = np.full(n_users, 1.0 / n_users)
        if up.next_user_probs is not None:
            tail = np.asarray(up.next_user_probs, dtype=float)
        elif len(up.next_users) >= len(steps):
            tail = np.zeros(n_users)
            tail[up.next_users[len(steps) - 1]] = 1.0
        width, per_prop = self._widths()
        start = Beam.start(np.asarray(props, dtype=float) - ref, np.asarray(real, dtype=float) - ref,
                           np.asarray(virtual, dtype=float) - ref)
        path = search(problem, start, steps, tail, width, per_prop, keep_candidates=True,
                      future_cell=self.settings.future_cell, budget=Budget.of(self.settings, self.timer),
                      tail_weights=up.next_weights,
                      tail_moves=None if up.next_moves is None else up.next_moves.translated(-ref))
        first_choice = path.choices[0]
        path = replace(path, choices=(replace(first_choice, location=first_choice.location + ref),) + path.choices[1:],
                       candidates=None if path.candidates is None else path.candidates + ref)
        return path, path.levels - 1

    def select(self, scene, obj, hand_real, hand_virtual, *, available=None, weights=None, upcoming=None,
               reset_point=None, object_index=None):
        mask = _available(scene, available)
        up = upcoming or Upcoming.alone(scene, hand_real, hand_virtual)
        real = np.asarray(up.hands_real, dtype=float).copy()
        virtual = np.asarray(up.hands_virtual, dtype=float).copy()
        real[up.user], virtual[up.user] = hand_real, hand_virtual
        if up.target is None and up.scenarios:
            prop, extra = self._select_over(scene, obj, up, mask, real, virtual)
            return self._selected(scene, obj, prop, hand_real, hand_virtual, object_index, extra=extra)
        if up.target is None:
            # Free mode: the target comes with the placement. The pick's own reset, then travel.
            theta, g = gains(real[up.user], virtual[up.user], scene.props, scene.objects[obj],
                             self.thresholds.translation_rule)
            key = needs_reset(theta, g, self.thresholds) + self.settings.tie_travel * np.hypot(
                *(scene.props - real[up.user]).T)
            prop = int(np.argmin(np.where(mask, key, np.inf)))
            return self._selected(scene, obj, prop, hand_real, hand_virtual, object_index, extra={"looked_ahead": 0})
        first = Step(up.user, obj, np.asarray(up.target, dtype=float), scene.objects.copy(),
                     np.ones(scene.n_objects, dtype=bool), available=mask)
        path, ahead = self._search(scene, up, first, scene.props, real, virtual)
        return self._selected(scene, obj, path.choices[0].prop, hand_real, hand_virtual, object_index,
                              extra=_extra(path, ahead))

    def _select_over(self, scene: Scene, obj: int, up: Upcoming, mask, real, virtual) -> tuple[int, dict]:
        """A free-mode pick judged over the move's target scenarios: per prop, the expected resets of this
        move's pick and placement (each scenario's best placement for that prop, on the ``scenario_cell``
        grid: what a prop's placements could be, not where it goes) plus the next pick's expected resets
        after it, travel breaking ties; the least. In a frame centred on the object, so that translating
        the scene translates the decision."""
        ref = np.asarray(scene.objects[obj], dtype=float).copy()
        problem = Problem(scene.table.translated(-ref), scene.sizes(self.settings.footprint), up.reset_points - ref,
                          up.rest_points - ref, up.may_move, self.thresholds, self.settings)
        objects = scene.objects - ref
        kept = np.ones(scene.n_objects, dtype=bool)
        start = Beam.start(scene.props - ref, np.asarray(real, dtype=float) - ref,
                           np.asarray(virtual, dtype=float) - ref)
        k, n_users, cell = scene.n_props, up.reset_points.shape[0], self.settings.scenario_cell
        total = np.zeros(k)
        for sc, share in sample_scenarios(up.scenarios, self.settings.scenarios):
            target = np.asarray(sc.target, dtype=float) - ref
            after = objects.copy()
            after[obj] = target
            tail = (np.full(n_users, 1.0 / n_users) if sc.next_user_probs is None
                    else np.asarray(sc.next_user_probs, dtype=float))
            moves = None if sc.next_moves is None else sc.next_moves.translated(-ref)
            nxt = NextPick(tail, after, kept, weights=sc.next_weights, moves=moves)
            beam, level = expand(problem, start, Step(up.user, obj, target, objects, kept, available=mask), nxt, k, 1,
                                 cell=cell, reset_cell=max(cell, self.settings.future_cell))
            key = np.full(k, np.inf)
            key[level.prop] = beam.key
            total += share * key
        total = np.where(mask, total, np.inf)
        prop = int(np.argmin(total))
        return prop, {"looked_ahead": 1, "expected_resets": round(float(total[prop]), 6), "cut": False,
                      "scenarios": len(up.scenarios)}

    def place(self, scene, prop, obj, target, *, origin_real=None, origin_virtual=None, weights=None,
              next_from_virtual=None, upcoming=None, reset_point=None, object_index=None):
        real0, virt0 = self._origin(scene, prop, obj, origin_real, origin_virtual)
        target = np.asarray(target, dtype=float)
        up = upcoming or Upcoming.alone(scene, real0, virt0, rest_point=next_from_virtual)
        props = scene.props.copy()
        props[prop] = real0
        objects = scene.objects.copy()
        objects[obj] = virt0
        first = Step(up.user, obj, target, objects, np.ones(scene.n_objects, dtype=bool), prop=prop)
        if self.horizon >= 1 and not up.tasks and up.next_moves is not None:
            return self._place_sampled(scene, up, first, props, real0, virt0, object_index)
        path, ahead = self._search(scene, up, first, props, up.hands_real, up.hands_virtual)
        return self._placed(scene, prop, obj, path.choices[0].location, target, real0, virt0, object_index,
                            candidates=path.candidates, fallback=path.choices[0].fallback,
                            extra=_extra(path, ahead))

    def _place_sampled(self, scene: Scene, up: Upcoming, first: Step, props, real0, virt0, object_index):
        """A placement looked past with the next move unknown but modelled (free mode, a task model's
        ``next_moves``): the ``sampled_width`` best placements by the one-step key, each judged by the mean,
        over ``scenarios`` next moves sampled by weight (``sample_scenarios``), of the best that move can
        then do (its pick and placement, and the expected next pick after it); the least. In a frame
        centred on the target, as ``_search``."""
        s = self.settings
        ref = np.asarray(first.target, dtype=float).copy()
        problem = Problem(scene.table.translated(-ref), scene.sizes(s.footprint), up.reset_points - ref,
                          up.rest_points - ref, up.may_move, self.thresholds, s)
        objects = first.objects - ref
        step = Step(first.user, first.obj, first.target - ref, objects, first.kept, first.prop)
        after = objects.copy()
        after[first.obj] = step.target
        n_users, k = up.reset_points.shape[0], scene.n_props
        tail = (np.full(n_users, 1.0 / n_users) if up.next_user_probs is None
                else np.asarray(up.next_user_probs, dtype=float))
        moves = up.next_moves.translated(-ref)
        nxt = NextPick(tail, after, first.kept, weights=up.next_weights, moves=moves)
        start = Beam.start(np.asarray(props, dtype=float) - ref, np.asarray(up.hands_real, dtype=float) - ref,
                           np.asarray(up.hands_virtual, dtype=float) - ref)
        width = s.sampled_width
        beam, level = expand(problem, start, step, nxt, width, width, keep_candidates=True,
                             reset_cell=s.future_cell)
        chance = tail[:, None] * moves.weights  # (U, T) each next move's chance
        users, which = np.nonzero(chance > 0)
        drawn = tuple(Scenario(moves.targets[t], float(chance[u, t])) for u, t in zip(users, which))
        task = {id(sc): (int(u), int(moves.obj[t])) for sc, u, t in zip(drawn, users, which)}
        budget = Budget.of(s, self.timer)
        pairs = k * max(scene.n_objects, 1)
        total, seen, cut, drew = np.zeros(beam.size), 0.0, False, 0
        for sc, share in (sample_scenarios(drawn, s.scenarios) if drawn else ()):
            if seen > 0 and budget.over():
                cut = True
                break
            user, obj = task[id(sc)]
            later = after.copy()
            later[obj] = sc.target
            nxt2 = NextPick(tail, later, first.kept, weights=up.next_weights, moves=moves)
            beam2, level2 = expand(problem, beam, Step(user, obj, sc.target, after, first.kept), nxt2, beam.size * k,
                                   1, reset_cell=s.future_cell)
            best = np.full(beam.size, np.inf)
            np.minimum.at(best, level2.parent, beam2.key)
            total += share * best
            seen += share
            drew += 1
            budget.spend(level2.children * pairs)
        j = int(np.argmin(total / seen)) if seen > 0 else 0
        extra = {"looked_ahead": 2 if seen > 0 else 1, "planned_resets": int(level.place_reset[j]),
                 "expected_resets": round(float(total[j] / seen) if seen > 0 else float(beam.key[j]), 6), "cut": cut,
                 "sampled": drew}
        return self._placed(scene, first.prop, first.obj, level.location[j] + ref, first.target, real0, virt0,
                            object_index, candidates=None if level.candidates is None else level.candidates + ref,
                            fallback=FALLBACKS[int(level.fallback[j])], extra=extra)


def _extra(path, ahead: int) -> dict:
    return {"looked_ahead": ahead, "planned_resets": path.resets, "expected_resets": round(path.key, 6),
            "cut": path.cut}


class Expected(_Ahead):
    """Resets now + expected resets of the next pick (no knowledge of the future)."""

    name = "expected"


class Lookahead(_Ahead):
    """Resets of this move and of the next k known ones, then the expected next pick: a beam search
    of ``beam_width`` states (``beam_per_prop`` placements per state and prop)."""

    name = "lookahead"

    def __init__(self, thresholds, settings=None, horizon: int | None = None, timer=None) -> None:
        super().__init__(thresholds, settings, timer)
        self.horizon = self.settings.horizon if horizon is None else int(horizon)
        if horizon is not None:
            self.name = f"lookahead{self.horizon}"

    def _widths(self) -> tuple[int, int]:
        return self.settings.beam_width, self.settings.beam_per_prop


__all__ = ["Expected", "Lookahead", "Scenario", "Task", "Upcoming", "sample_scenarios"]
