"""Warm-up: one throwaway decision before the first real one.

The first decision after start runs cold: numpy's and scipy's code paths are not yet loaded and
touched, and the allocator has not yet grown the arenas that a scene of this size needs (the
issue measured 13.9–67.4 ms and ~2 000 page faults for a first placement, against 6–9 ms
afterwards). :func:`warm_up` makes one selection and one placement, as the session makes them,
on a copy of the scene, and throws both away.

It changes nothing anyone sees: the scene given is not touched (the planner works on a copy), the
planner is called through a deep copy of itself (whatever it keeps, a replay's cursor or a
recorder's list of calls, stays as it was), and no random stream is drawn from. What it warms is
the process: numpy's and scipy's code, and the allocator's memory. A planner's decisions after a warm-up are
those it makes without one (``tests/engine/test_warmup.py``).
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np

from pihr.server.engine.ahead import Task, Upcoming
from pihr.server.engine.scene import Scene


def _point(p, default: np.ndarray) -> np.ndarray:
    return default.copy() if p is None else np.asarray(p, dtype=float).reshape(2).copy()


def _copy(scene: Scene) -> Scene:
    """The same scene in arrays of its own (nothing a planner does to them reaches the caller's)."""
    return replace(scene, props=scene.props.copy(), objects=scene.objects.copy(),
                   prop_sizes=None if scene.prop_sizes is None else scene.prop_sizes.copy())


def default_tasks(scene: Scene, obj: int, horizon: int) -> tuple[Task, ...]:
    """``horizon`` made-up next tasks for a look-ahead planner's warm-up, when none are known: the
    objects after ``obj`` in turn, each to the point halfway between it and its mirror image
    through the table's centre (on the table, away from where it stands). Fixed by the scene: no
    random draw."""
    m = scene.n_objects
    if m < 2 or horizon <= 0:
        return ()
    centre = scene.table.lo + np.asarray(scene.table.size, dtype=float) / 2.0
    tasks = []
    for j in range(int(horizon)):
        k = (obj + 1 + j) % m
        if k == obj:
            break
        tasks.append(Task(0, k, centre + 0.5 * (centre - scene.objects[k])))
    return tuple(tasks)


def warm_up(planner, scene: Scene, obj: int | None = None, target=None, *, hand_real=None, hand_virtual=None,
            reset_point=None, rest_point=None, weights=None, available=None,
            upcoming: Upcoming | None = None) -> None:
    """One selection of ``obj`` (default: object 0) from the hand, then the chosen prop's
    placement at ``target`` (default: the table's centre), by ``planner`` on a copy of
    ``scene``; both decisions are thrown away. No clock here: a caller that reports the
    warm-up's time times the call.

    Pass what the session will pass for the first real decision where known (the first user's
    hand, reset and rest points, the object weights, the first task's object and target), so that
    the warm-up takes the same code paths at the same sizes. Defaults: the hand at the middle of
    the table's near edge (``lo`` y), the reset point at the hand, no rest point.

    A planner that ``uses_upcoming`` is given ``upcoming=`` as the session gives it: the one
    passed (with this move's target), or one user alone with ``planner.horizon`` made-up next
    tasks (:func:`default_tasks`), so that the look-ahead searches as deep as it will."""
    scene = _copy(scene)
    if scene.n_objects == 0 or scene.n_props == 0:
        return
    worker = copy.deepcopy(planner)
    obj = 0 if obj is None else int(obj)
    lo, size = scene.table.lo, np.asarray(scene.table.size, dtype=float)
    centre = lo + size / 2.0
    real = _point(hand_real, np.array([centre[0], lo[1]]))
    virtual = _point(hand_virtual, real)
    reset = _point(reset_point, real)
    rest = None if rest_point is None else _point(rest_point, real)
    goal = _point(target, centre)
    mask = None if available is None else np.asarray(available, dtype=bool).copy()
    w = weights.copy() if isinstance(weights, np.ndarray) else weights

    ahead: dict = {}
    if getattr(worker, "uses_upcoming", False):
        if upcoming is None:
            up = Upcoming.alone(scene, real, virtual, rest_point=rest, target=goal)
            tasks = default_tasks(scene, obj, int(getattr(worker, "horizon", 0)))
            up = replace(up, tasks=tasks, next_users=(0,) * (len(tasks) + 1))
        else:
            up = replace(upcoming, target=goal)
        ahead = {"upcoming": up}
    picked = worker.select(scene, obj, real, virtual, available=mask, weights=w, reset_point=reset, **ahead)
    if ahead:
        # At the placement the user's hands are at the prop and on the object (the session's view).
        up = ahead["upcoming"]
        hands_real, hands_virtual = np.array(up.hands_real, dtype=float), np.array(up.hands_virtual, dtype=float)
        hands_real[up.user], hands_virtual[up.user] = scene.props[picked.prop], scene.objects[obj]
        ahead = {"upcoming": replace(up, hands_real=hands_real, hands_virtual=hands_virtual)}
    worker.place(scene, picked.prop, obj, goal, origin_real=scene.props[picked.prop].copy(),
                 origin_virtual=scene.objects[obj].copy(), weights=w, next_from_virtual=rest, reset_point=reset,
                 **ahead)


__all__ = ["default_tasks", "warm_up"]
