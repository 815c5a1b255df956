"""Task models: what the look-ahead planners (``expected``, ``lookahead1..3``) assume of the pick after
the moves they know (docs/design.md §11).

A model is a function of a :class:`TaskContext` (the session's users, the objects on the board with their
owners, the script and its cursor, the game, and in a free-mode pick the object picked) that returns
:class:`NextTasks`: per (user, object) a weight, normalised per user, and the chance of each user being the
next to pick; for a free-mode pick, also the ways the move may go (its targets, each with its chance and
the next pick after it); or None, which keeps the planners' own assumption (the turn order, each object a
user may move equally likely, the pick judged by itself). A lab adds its own by putting it in
:data:`TASK_MODELS` before the session is made. Pure: no I/O.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import chess as pychess
import numpy as np

from pihr.server.engine.ahead import Scenario, sample_scenarios
from pihr.server.engine.search import NextMoves
from pihr.server.engine.settings import EngineSettings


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
    max_scenarios: int = EngineSettings().scenarios
    """Most scenarios the planner judges a pick over (``EngineSettings.scenarios``): a model with more may
    sample them down itself (``ahead.sample_scenarios``), saving the work of the rest."""
    move_scores: Callable[[Any], dict] | None = None
    """``chess-engine``: an engine's score of each legal move of a board for its side to move (centipawns),
    handed in at the edge (``server.stockfish.EngineScores``: the session does no I/O); None: not there."""
    picking: str | None = None
    """A free-mode pick, planned before its target is known: the object picked (the model may then say where
    it may go, ``NextTasks.scenarios``); None otherwise."""


@dataclass(frozen=True)
class NextTasks:
    """The modelled next pick: ``weights`` (U, M), each user's row summing to 1 (or all 0: that user does not
    pick next); ``next_user`` (U,) the chance of each user picking next, or None for the turn order."""

    weights: np.ndarray
    next_user: np.ndarray | None = None
    moves: NextMoves | None = None
    """The next pick's moves with their targets (object indices into ``TaskContext.objects``), when the model
    knows them: the planners then judge the next move's placement too; None: not said."""
    scenarios: tuple[Scenario, ...] = ()
    """With ``TaskContext.picking``: where the picked object may go, each target with its chance and the
    model's next pick after it (``Scenario.next_weights`` (U, M), ``next_user_probs`` (U,)); empty: not
    said."""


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


OWN_NEXT = 0.5
"""The chess model: the chance it gives the mover's own next pick, beside the opponent's (1 − this). The
heuristic looks one pick past the move; in a game of turns the pick after the opponent's is the mover's,
and a placement judged for the opponent's pick alone leaves the props where the mover's side needs none
(docs/chess.md, "Why the mover's own next pick")."""


def chess(ctx: TaskContext) -> NextTasks | None:
    """The legal moves, each equally likely: see :func:`_chess`."""
    return _chess(ctx, None)


ENGINE_TEMPERATURE_CP = 70.0
"""``chess-engine``: a move's weight is exp(score / this) (centipawns for the side to move), normalised. Fitted to
the moves of the shipped master games, not to resets: the highest mean log-likelihood of the move made over a
grid of temperatures (``bench/chess_temperature.py``; each of 3 folds fitted on the other two: 70, 70, 50)."""


def chess_engine(ctx: TaskContext) -> NextTasks | None:
    """``chess`` with the moves weighted by an engine's light score (``ctx.move_scores``, Stockfish through
    ``server.stockfish.EngineScores`` where it is installed, handed in at the edge): the picked piece's
    destinations, and the opponent's next pick once a move is placed. The mover's own next pick, and the pick
    after each of a pick's scenarios, stay uniform (an engine's score costs about a millisecond a position). Without
    scores, ``chess``."""
    return _chess(ctx, ctx.move_scores)


def _softmax(scores: dict, moves) -> np.ndarray:
    """The moves' weights, exp(score / ``ENGINE_TEMPERATURE_CP``) normalised; a move the scores lack takes the
    least score."""
    least = min(scores.values()) if scores else 0.0
    x = np.array([scores.get(m, least) for m in moves], dtype=float) / ENGINE_TEMPERATURE_CP
    w = np.exp(x - x.max()) if x.size else x
    return w / w.sum() if w.size else w


def _chess(ctx: TaskContext, scores) -> NextTasks | None:
    """The legal moves, each equally likely, or by ``scores`` (``chess_engine``) (docs/design.md §11).

    The pick after a move: the opponent's, a piece by its share of the opponent's legal moves, and the mover's
    own next (as if the opponent passed), ``OWN_NEXT`` of the chance; with the moves' destination squares'
    centres as their targets (``moves``). While a move is placed (``game.moving`` chosen), the position after
    it. At a free-mode pick (``ctx.picking``), the piece's destination squares as scenarios (at most
    ``ctx.max_scenarios``, sampled by ``sample_scenarios``), each its share of the piece's legal moves, with the
    pick after it (a promotion's: the queen's). A castling's king is followed by its rook, the same user's.
    None without a game, or once it is over."""
    game = ctx.game
    if game is None or game.over:
        return None
    if game.moving is not None:
        return _next_picks(ctx, game, game.moving, scores)
    if ctx.picking is None:
        return from_tasks(ctx, game.legal_tasks())
    found = _destinations(game, ctx.picking, scores)
    if not found:
        return None
    chosen = sample_scenarios(tuple(Scenario(np.asarray(t, dtype=float), w) for t, _, w in found),
                              ctx.max_scenarios)
    by_target = {tuple(np.asarray(t, dtype=float)): next((x for x in m if x.promotion in (None, pychess.QUEEN)), m[0])
                 for t, m, _ in found}  # a promotion's position after it: the queen's, as the session's default
    scenarios = []
    for sc, share in chosen:
        after = _next_picks(ctx, game, by_target[tuple(sc.target)], None)
        scenarios.append(Scenario(sc.target, share, *(() if after is None else (after.weights, after.next_user,
                                                                               after.moves))))
    return NextTasks(np.zeros((len(ctx.users), len(ctx.objects))), scenarios=tuple(scenarios))


def _next_picks(ctx: TaskContext, game, move, scores=None) -> NextTasks | None:
    """The model's pick after ``move`` (the side to move's, or a castling's rook): see :func:`_chess`; the
    opponent's moves weighted by ``scores`` when given."""
    board, at, rook = _position_after(game, move)
    user = game.players[game.board.turn]
    if rook is not None:  # the king of a castling is down: its rook next, for sure
        return from_tasks(ctx, [(user, at[rook[0]], game.spec.centre(rook[1]))], True)
    if board.is_game_over(claim_draw=False):
        return None
    theirs = from_tasks(ctx, _tasks(game, board, at, scores), True)
    if board.is_check():
        return theirs
    board.push(pychess.Move.null())
    own = from_tasks(ctx, _tasks(game, board, at), True)
    if theirs is None or own is None:
        return theirs or own
    return NextTasks(theirs.weights + own.weights, (1 - OWN_NEXT) * theirs.next_user + OWN_NEXT * own.next_user,
                     NextMoves(np.r_[theirs.moves.obj, own.moves.obj],
                               np.r_[theirs.moves.targets, own.moves.targets],
                               np.c_[theirs.moves.weights, own.moves.weights]))


def _position_after(game, move) -> tuple[pychess.Board, dict[int, str], tuple[int, int] | None]:
    """The board and the pieces by square once ``move`` is down (light: no copy of the game), and for a
    castling's king its rook's (origin, square), still to carry. During a castling, ``move`` is the rook's."""
    board = game.board.copy(stack=False)
    at = dict(game.at)
    if game.pending is not None:  # the rook of a castling: the board has the castling made already
        at[move.to_square] = at.pop(move.from_square)
        return board, at, None
    piece = at.pop(move.from_square)
    if board.is_en_passant(move):
        at.pop(pychess.square(pychess.square_file(move.to_square), pychess.square_rank(move.from_square)), None)
    else:
        at.pop(move.to_square, None)
    rook = None
    if board.is_castling(move):
        rank = pychess.square_rank(move.from_square)
        rook = (pychess.square(7, rank), pychess.square(5, rank)) if board.is_kingside_castling(move) else \
            (pychess.square(0, rank), pychess.square(3, rank))
    board.push(move)
    at[move.to_square] = piece
    return board, at, rook


def _tasks(game, board: pychess.Board, at: dict[int, str], scores=None) -> list[tuple]:
    """(user, piece, destination centre) of the side to move in ``board``, once per (from, to) square, in
    python-chess's order of generation (fixed for a board); with ``scores``, each with its weight, the
    softmax share of its moves (``_softmax``)."""
    user, centres = game.players[board.turn], _centres(game.spec)
    if scores is None:
        squares = dict.fromkeys((m.from_square, m.to_square) for m in board.generate_legal_moves())
        return [(user, at[a], centres[b]) for a, b in squares]
    moves = list(board.generate_legal_moves())
    weight: dict[tuple[int, int], float] = {}
    for m, w in zip(moves, _softmax(scores(board), moves)):
        key = (m.from_square, m.to_square)
        weight[key] = weight.get(key, 0.0) + float(w)
    return [(user, at[a], centres[b], w) for (a, b), w in weight.items()]


@functools.lru_cache(maxsize=16)
def _centres(spec) -> tuple:
    """The 64 squares' centres of a board (``GameSpec.centre``), once per board."""
    return tuple(spec.centre(sq) for sq in range(64))


def _destinations(game, piece: str, scores=None) -> list[tuple[Any, list, float]]:
    """(target, its legal moves, its weight) per destination square of ``piece``, in square order (a
    promotion's four moves are one target): the weight, its count of moves, or with ``scores`` their softmax
    share; during a castling, the rook's own square alone."""
    if game.pending is not None:
        p = game.pending
        return [(game.spec.centre(p.square), [pychess.Move(p.origin, p.square)], 1.0)] if p.piece == piece else []
    square = game.where.get(piece)
    if square is None:
        return []
    by_square: dict[int, list] = {}
    for move in sorted(game.board.legal_moves, key=pychess.Move.uci):
        if move.from_square == square:
            by_square.setdefault(move.to_square, []).append(move)
    if scores is None:
        return [(game.spec.centre(sq), moves, float(len(moves))) for sq, moves in sorted(by_square.items())]
    legal = list(game.board.legal_moves)
    share = dict(zip(legal, _softmax(scores(game.board), legal)))
    return [(game.spec.centre(sq), moves, sum(float(share[m]) for m in moves))
            for sq, moves in sorted(by_square.items())]


def from_tasks(ctx: TaskContext, tasks: Sequence[tuple], targets: bool = False) -> NextTasks | None:
    """(user, object, target) tasks, equally likely, or (user, object, target, weight) each with its weight, as
    :class:`NextTasks`: per user, each object's share of that user's weight; each user's chance, its share of
    the tasks; with ``targets``, the tasks themselves as ``moves`` (each its share of its user's weight).
    None when no task is on the board."""
    col = {o: j for j, o in enumerate(ctx.objects)}
    row = {u: i for i, u in enumerate(ctx.users)}
    on = [(row[t[0]], col[t[1]], t[2], float(t[3]) if len(t) > 3 else 1.0) for t in tasks
          if t[0] in row and t[1] in col]
    if not on:
        return None
    users = np.array([r for r, _, _, _ in on])
    objs = np.array([c for _, c, _, _ in on])
    mass = np.array([w for _, _, _, w in on])
    weights = np.zeros((len(ctx.users), len(ctx.objects)))
    np.add.at(weights, (users, objs), mass)
    totals = weights.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        weights = np.where(totals[:, None] > 0, weights / totals[:, None], 0.0)
    counts = np.bincount(users, minlength=len(ctx.users)).astype(float)
    moves = None
    if targets:
        per = np.zeros((len(ctx.users), len(on)))
        per[users, np.arange(len(on))] = mass / totals[users]
        moves = NextMoves(objs, np.array([t for _, _, t, _ in on], dtype=float).reshape(-1, 2), per)
    return NextTasks(weights, counts / counts.sum(), moves)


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
    scenarios = tuple(_checked(name, sc, u, m) for sc in nxt.scenarios)
    if scenarios and not sum(sc.weight for sc in scenarios) > 0:
        raise ValueError(f"task_model {name!r}: the scenarios' weights are all 0")
    return NextTasks(weights, users, _checked_moves(name, nxt.moves, u, m), scenarios)


def _checked(name: str, sc: Scenario, u: int, m: int) -> Scenario:
    """A scenario with its arrays' shapes checked (a target (2,), a finite weight ≥ 0, (U, M) and (U,))."""
    target = np.asarray(sc.target, dtype=float)
    if target.shape != (2,) or not np.all(np.isfinite(target)):
        raise ValueError(f"task_model {name!r}: a scenario's target must be 2 finite numbers, not {sc.target!r}")
    if not (np.isfinite(sc.weight) and sc.weight >= 0):
        raise ValueError(f"task_model {name!r}: a scenario's weight must be finite and ≥ 0, not {sc.weight!r}")
    weights = None if sc.next_weights is None else np.asarray(sc.next_weights, dtype=float)
    if weights is not None and weights.shape != (u, m):
        raise ValueError(f"task_model {name!r}: a scenario's next_weights of shape {weights.shape}, not {(u, m)}")
    users = None if sc.next_user_probs is None else np.asarray(sc.next_user_probs, dtype=float)
    if users is not None and users.shape != (u,):
        raise ValueError(f"task_model {name!r}: a scenario's next_user_probs of shape {users.shape}, not {(u,)}")
    return Scenario(target, float(sc.weight), weights, users, _checked_moves(name, sc.next_moves, u, m))


def _checked_moves(name: str, moves: NextMoves | None, u: int, m: int) -> NextMoves | None:
    """``moves`` with their shapes checked: T object indices in range, (T, 2) finite targets, (U, T) weights."""
    if moves is None:
        return None
    obj = np.asarray(moves.obj)
    targets = np.asarray(moves.targets, dtype=float)
    weights = np.asarray(moves.weights, dtype=float)
    t = obj.shape[0] if obj.ndim == 1 else -1
    if (t < 0 or not np.issubdtype(obj.dtype, np.integer) or (t and (obj.min() < 0 or obj.max() >= m))
            or targets.shape != (t, 2) or not np.all(np.isfinite(targets)) or weights.shape != (u, t)
            or not np.all(np.isfinite(weights)) or np.any(weights < 0)):
        raise ValueError(f"task_model {name!r}: moves must be T object indices in [0, {m}), (T, 2) finite targets "
                         f"and ({u}, T) finite weights ≥ 0")
    return NextMoves(obj.astype(np.intp), targets, weights)


def _one_hot(n: int, i: int) -> np.ndarray:
    out = np.zeros(n)
    out[i] = 1.0
    return out


TASK_MODELS: dict[str, TaskModel] = {"uniform": uniform, "script": script, "chess": chess,
                                     "chess-engine": chess_engine}
"""The models by name (``SessionConfig.task_model``, ``--task-model``). A lab adds its own here."""


def get(name: str) -> TaskModel:
    """The model called ``name``; a ValueError listing the known ones otherwise."""
    try:
        return TASK_MODELS[name]
    except KeyError:
        raise ValueError(f"task_model: unknown {name!r}; known: {', '.join(sorted(TASK_MODELS))}") from None


__all__ = ["TASK_MODELS", "NextTasks", "TaskContext", "TaskModel", "ask", "chess", "chess_engine", "from_tasks", "get",
           "script",
           "uniform"]
