"""Task models: what the look-ahead planners (``expected``, ``lookahead1..3``) assume of the pick after
the moves they know (docs/design.md §11).

A model is a function of a :class:`TaskContext` (the session's users, the objects on the board with their
owners, the script and its cursor, the game) that returns :class:`NextTasks`: per (user, object) a weight,
normalised per user, and the chance of each user being the next to pick; or None, which keeps the
planners' own assumption (the turn order, each object a user may move equally likely). A lab adds its own
by putting it in :data:`TASK_MODELS` before the session is made. Pure: no I/O.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class TaskContext:
    """What a model may read. Users and objects are in the order of the planner's arrays (the objects: those
    on the board, in the planner's view)."""

    users: tuple[str, ...]
    objects: tuple[str, ...]
    owners: tuple[str | None, ...]
    """Per object, its owner (None: anyone's)."""
    may_move: np.ndarray
    """(U, M) bool: ownership (a user's own and the unowned objects)."""
    user: str
    """Who makes the move being planned."""
    script: Sequence[Any] = ()
    """The scene's script (``.user``, ``.object``, ``.target`` per move), in script mode; else empty."""
    move: int | None = None
    """The script's index of the move being planned (None in free mode)."""
    known: int = 0
    """How many tasks after this move the planner already knows: the modelled pick is the one after them."""
    game: Any = None
    """The game the session follows (``game.ChessGame``), or None."""


@dataclass(frozen=True)
class NextTasks:
    """The modelled next pick: ``weights`` (U, M), each user's row summing to 1 (or all 0: that user does not
    pick next); ``next_user`` (U,) the chance of each user picking next, or None for the turn order."""

    weights: np.ndarray
    next_user: np.ndarray | None = None


TaskModel = Callable[[TaskContext], NextTasks | None]


def uniform(ctx: TaskContext) -> NextTasks | None:
    """Today's free-mode assumption, left to the planner: each object a user may move equally likely."""
    return None


def script(ctx: TaskContext) -> NextTasks | None:
    """The script's known next task: all weight on its user and object. None past the script's end, outside
    script mode, or when its object is off the board."""
    if ctx.move is None:
        return None
    i = ctx.move + 1 + ctx.known
    if i >= len(ctx.script):
        return None
    nxt = ctx.script[i]
    if nxt.user not in ctx.users or nxt.object not in ctx.objects:
        return None
    u, m = ctx.users.index(nxt.user), ctx.objects.index(nxt.object)
    weights = np.zeros((len(ctx.users), len(ctx.objects)))
    weights[u, m] = 1.0
    return NextTasks(weights, _one_hot(len(ctx.users), u))


def chess(ctx: TaskContext) -> NextTasks | None:
    """The legal moves of the side to move, each equally likely: that side picks next, each piece with the
    share of the legal moves that move it. While a move is being placed (``game.moving`` chosen), the
    position after it: what the pick after this move sees. None without a game, or once it is over."""
    game = ctx.game
    if game is None:
        return None
    if game.moving is not None:
        piece = game.at.get(game.moving.from_square)
        game = copy.deepcopy(game, {id(game.spec): game.spec})
        game.put_down(piece)
    return from_tasks(ctx, game.legal_tasks())


def from_tasks(ctx: TaskContext, tasks: Sequence[tuple[str, str, Any]]) -> NextTasks | None:
    """Equally likely (user, object, target) tasks as :class:`NextTasks`: per user, each object's share of
    that user's tasks; each user's chance, its share of all. None when no task is on the board."""
    weights = np.zeros((len(ctx.users), len(ctx.objects)))
    col = {o: j for j, o in enumerate(ctx.objects)}
    row = {u: i for i, u in enumerate(ctx.users)}
    for user, obj, _target in tasks:
        if user in row and obj in col:
            weights[row[user], col[obj]] += 1.0
    counts = weights.sum(axis=1)
    if counts.sum() == 0:
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        weights = np.where(counts[:, None] > 0, weights / counts[:, None], 0.0)
    return NextTasks(weights, counts / counts.sum())


def ask(name: str, ctx: TaskContext) -> NextTasks | None:
    """The model ``name``'s answer for ``ctx``, its arrays checked: (U, M) weights, a (U,) next-user chance (a
    lab's model of the wrong shape is a clear error, not an index error deep in the search)."""
    nxt = get(name)(ctx)
    if nxt is None:
        return None
    u, m = len(ctx.users), len(ctx.objects)
    weights = np.asarray(nxt.weights, dtype=float)
    if weights.shape != (u, m):
        raise ValueError(f"task_model {name!r}: weights of shape {weights.shape}, not (users, objects) = {(u, m)}")
    users = None if nxt.next_user is None else np.asarray(nxt.next_user, dtype=float)
    if users is not None and users.shape != (u,):
        raise ValueError(f"task_model {name!r}: next_user of shape {users.shape}, not (users,) = {(u,)}")
    return NextTasks(weights, users)


def _one_hot(n: int, i: int) -> np.ndarray:
    out = np.zeros(n)
    out[i] = 1.0
    return out


TASK_MODELS: dict[str, TaskModel] = {"uniform": uniform, "script": script, "chess": chess}
"""The models by name (``SessionConfig.task_model``, ``--task-model``). A lab adds its own here."""


def get(name: str) -> TaskModel:
    """The model called ``name``; a ValueError listing the known ones otherwise."""
    try:
        return TASK_MODELS[name]
    except KeyError:
        raise ValueError(f"task_model: unknown {name!r}; known: {', '.join(sorted(TASK_MODELS))}") from None


__all__ = ["TASK_MODELS", "NextTasks", "TaskContext", "TaskModel", "ask", "chess", "from_tasks", "get", "script",
           "uniform"]
