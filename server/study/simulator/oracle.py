"""The oracle bound: the fewest resets a beam search finds for a whole known script.

The yardstick for the planners, not a method users run: it knows every task in advance and
plans them all at once (``pihr.server.engine.search`` over the whole script, the engine's candidate
sets, resets as the cost, the next known pick as the heuristic). Its plan is then played on the
session like any other run (``Replay``), so that its reset rate is counted by the same code as
every method's, and a plan the session counts differently is an error, not a figure.
A wider beam usually finds fewer resets (not always: a beam search is not monotone in its width),
never provably the fewest: it bounds how well a planner could do from above. It assumes exact
placements: with placement noise its plan is stale from the first miss, so it refuses noise.
"""

from __future__ import annotations

import time

import numpy as np

from pihr.server.engine import EngineSettings
from pihr.server.engine.planners import _Base
from pihr.server.engine.search import Beam, Path, Problem, Step, search
from pihr.server.scenes.scenario import SceneSpec

DEFAULT_BEAM = 64
DEFAULT_PER_PROP = 1


def problem_of(spec: SceneSpec, settings: EngineSettings) -> Problem:
    scene = spec.engine_scene(settings.footprint)
    users = spec.users
    nan = (np.nan, np.nan)
    owners = [o.owner for o in spec.objects]
    may_move = np.array([[o is None or o == u.id for o in owners] for u in users], dtype=bool)
    return Problem(scene.table, scene.sizes(settings.footprint),
                   np.array([u.reset_point for u in users], dtype=float),
                   np.array([nan if u.rest_point is None else u.rest_point for u in users], dtype=float),
                   may_move, spec.thresholds, settings)


def script_steps(spec: SceneSpec) -> list[Step]:
    """The script as search steps: object positions and the pieces on the board before each move."""
    users = {u.id: i for i, u in enumerate(spec.users)}
    index = {o.id: i for i, o in enumerate(spec.objects)}
    objects = np.array([o.position for o in spec.objects], dtype=float)
    kept = np.ones(len(spec.objects), dtype=bool)
    steps = []
    for m, move in enumerate(spec.script):
        obj = index[move.object]
        steps.append(Step(users[move.user], obj, np.asarray(move.target, dtype=float), objects.copy(), kept.copy()))
        objects[obj] = move.target
        for idx, oid in spec.captures:
            if idx == m and oid in index:
                kept[index[oid]] = False
    return steps


def oracle_plan(spec: SceneSpec, settings: EngineSettings | None = None, beam: int = DEFAULT_BEAM,
                per_prop: int = DEFAULT_PER_PROP) -> tuple[Path, float]:
    """The best plan found for the whole script, and the seconds the search took."""
    settings = settings or EngineSettings()
    scene = spec.engine_scene(settings.footprint)
    starts = np.array([u.start_hand for u in spec.users], dtype=float)
    t0 = time.perf_counter()
    path = search(problem_of(spec, settings), Beam.start(scene.props, starts, starts), script_steps(spec), None,
                  beam, per_prop)
    return path, time.perf_counter() - t0


class Replay(_Base):
    """Plays a plan: the i-th pick takes the plan's i-th prop, the i-th placement its location."""

    name = "oracle"

    def __init__(self, thresholds, settings, path: Path) -> None:
        super().__init__(thresholds, settings)
        self.choices = list(path.choices)
        self.picks = 0
        self.places = 0

    def select(self, scene, obj, hand_real, hand_virtual, *, available=None, weights=None, reset_point=None,
               object_index=None):
        choice = self.choices[self.picks]
        self.picks += 1
        if available is not None and not np.asarray(available, dtype=bool)[choice.prop]:
            raise ValueError(f"the plan's prop {choice.prop} is held by another user")
        return self._selected(scene, obj, choice.prop, hand_real, hand_virtual, object_index)

    def place(self, scene, prop, obj, target, *, origin_real=None, origin_virtual=None, weights=None,
              next_from_virtual=None, reset_point=None, object_index=None):
        choice = self.choices[self.places]
        self.places += 1
        real, virt = self._origin(scene, prop, obj, origin_real, origin_virtual)
        return self._placed(scene, prop, obj, choice.location, target, real, virt, object_index)
