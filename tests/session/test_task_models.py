"""Task models (``session.task_models``, docs/design.md §11): what the look-ahead planners assume of
the next pick. ``uniform`` keeps today's decisions to the bit (and so do equal weights through the weighted
path); ``script`` is one-hot on the script's next task; ``chess`` gives each piece its share of the legal
moves (of the position after the move in hand, when one is being placed) and changes an ``expected`` decision;
an unknown name is refused by the config, the simulator and the CLI."""

from __future__ import annotations

import chess
import numpy as np
import pytest

from pihr.server.cli import parser as build_parser
from pihr.server.engine import make_planner
from pihr.server.scenes.chess import chess_free_scene
from pihr.server.scenes.scenario import generate
from pihr.server.session import Grabbed, Pick, Place, Placed, Plan, ResetDone, Session, SessionConfig, task_models
from pihr.server.session.task_models import TASK_MODELS, NextTasks, TaskContext
from pihr.server.study.simulator import RunConfig, run_one


def untimed(run: dict) -> dict:
    return {k: v for k, v in run.items() if k != "decision_ms"}


def equal_weights(ctx: TaskContext) -> NextTasks:
    """Through the weighted path, today's assumption: each object a user may move alike."""
    w = ctx.may_move.astype(float)
    return NextTasks(w / np.maximum(w.sum(axis=1, keepdims=True), 1.0))


@pytest.mark.parametrize("method", ["expected", "lookahead2"])
def test_uniform_and_equal_weights_decide_exactly_as_today(monkeypatch, method):
    spec = generate("U", 3, 6)
    today = untimed(run_one(spec, RunConfig(method=method), 3))
    assert untimed(run_one(spec, RunConfig(method=method, task_model="uniform"), 3)) == today
    monkeypatch.setitem(TASK_MODELS, "equal", equal_weights)
    asked = []
    monkeypatch.setitem(TASK_MODELS, "spy", lambda ctx: asked.append(ctx) or equal_weights(ctx))
    assert untimed(run_one(spec, RunConfig(method=method, task_model="equal"), 3)) == today
    assert untimed(run_one(spec, RunConfig(method=method, task_model="spy"), 3)) == today
    assert asked and all(c.known == (2 if method == "lookahead2" else 0) or c.move >= len(spec.script) - 3
                         for c in asked)


def test_a_model_reaches_the_search(monkeypatch):
    """A model with all weight on one far object changes what ``expected`` does over a run."""
    spec = generate("U", 3, 8)
    today = untimed(run_one(spec, RunConfig(method="expected"), 3))

    def far(ctx: TaskContext) -> NextTasks:
        w = np.zeros(ctx.may_move.shape)
        w[:, -1] = 1.0
        return NextTasks(w)

    monkeypatch.setitem(TASK_MODELS, "far", far)
    assert untimed(run_one(spec, RunConfig(method="expected", task_model="far"), 3)) != today


def _script_session(method: str, model: str) -> Session:
    spec = generate("U", 2, 6)
    return Session(spec, make_planner(method, spec.thresholds),
                   SessionConfig(detect_from_pose=False, task_model=model), timer=lambda: 0.0)


@pytest.mark.parametrize("method,known", [("expected", 0), ("lookahead1", 1)])
def test_script_model_is_one_hot_on_the_scripts_next_task(method, known):
    s = _script_session(method, "script")
    s.start(0.0)
    user = s.users[s.spec.script[0].user]
    _, kept = s._view(user)
    up = s._upcoming(user, kept, s.spec.script[0].target, 0)["upcoming"]
    nxt = s.spec.script[1 + known]
    want = np.zeros((len(s.users), len(kept)))
    u = list(s.users).index(nxt.user)
    want[u, s.object_index[nxt.object]] = 1.0
    np.testing.assert_array_equal(up.next_weights, want)
    np.testing.assert_array_equal(up.next_user_probs, np.eye(len(s.users))[u])
    past = task_models.script(TaskContext(("u1",), ("a",), (None,), np.ones((1, 1), bool), "u1",
                                          s.spec.script, len(s.spec.script) - 1))
    assert past is None  # nothing after the script's end: the planner's own assumption


def _chess_session(model: str, method: str = "expected") -> Session:
    spec = chess_free_scene()
    return Session(spec, make_planner(method, spec.thresholds),
                   SessionConfig(mode="free", detect_from_pose=False, task_model=model), timer=lambda: 0.0)


def _context(s: Session) -> TaskContext:
    ids = tuple(o.id for o in s.spec.objects)
    owners = tuple(o.owner for o in s.spec.objects)
    may = np.array([[o is None or o == u for o in owners] for u in s.users], dtype=bool)
    return TaskContext(tuple(s.users), ids, owners, may, "u1", game=s.game)


def test_chess_model_gives_the_legal_move_shares_of_the_start_position():
    s = _chess_session("chess")
    nxt = task_models.chess(_context(s))
    ids = [o.id for o in s.spec.objects]
    white = dict(zip(ids, nxt.weights[0]))
    movers = {p for p, w in white.items() if w > 0}
    assert movers == {"wNb1", "wNg1"} | {f"wP{f}2" for f in "abcdefgh"}
    assert all(white[p] == 2 / 20 for p in movers)
    assert nxt.weights[0].sum() == pytest.approx(1.0) and not nxt.weights[1].any()
    np.testing.assert_array_equal(nxt.next_user, [1.0, 0.0])


def test_chess_model_while_placing_looks_at_the_position_after_the_move():
    """After 1. e4 (being placed): black's movers by their share of black's legal moves, and white's own
    next pick (as if black passed) with ``OWN_NEXT`` of the chance; the moves carry their squares' centres."""
    s = _chess_session("chess")
    game = s.game
    move, _ = game.destination("wPe2", game.spec.centre(chess.E4))
    game.choose(move)
    before = game.board.fen()
    nxt = task_models.chess(_context(s))
    assert game.board.fen() == before and game.moving == move  # the session's game untouched
    ids = [o.id for o in s.spec.objects]
    black = dict(zip(ids, nxt.weights[1]))
    assert {p for p, w in black.items() if w > 0} == {"bNb8", "bNg8"} | {f"bP{f}7" for f in "abcdefgh"}
    after = chess.Board()
    after.push(move)
    after.push(chess.Move.null())
    at = dict(game.at)
    at[chess.E4] = at.pop(chess.E2)
    white = {p for p, w in zip(ids, nxt.weights[0]) if w > 0}
    assert white == {at[m.from_square] for m in after.legal_moves}
    assert {"wBf1", "wQd1", "wKe1", "wPe2"} <= white  # e4 opened the bishop, queen and king; the pawn goes on
    np.testing.assert_allclose(nxt.next_user, [task_models.OWN_NEXT, 1 - task_models.OWN_NEXT])
    np.testing.assert_allclose(nxt.weights.sum(axis=1), [1.0, 1.0])
    moves = nxt.moves
    assert moves is not None and moves.weights.shape == (2, moves.obj.size)
    np.testing.assert_allclose(moves.weights.sum(axis=1), [1.0, 1.0])
    centres = {tuple(game.spec.centre(sq)) for sq in chess.SQUARES}
    assert all(tuple(t) in centres for t in moves.targets)
    black_moves = moves.weights[1] > 0
    assert black_moves.sum() == 20  # black's 20 first moves, each once
    f6 = np.array(game.spec.centre(chess.F6))
    g8 = ids.index("bNg8")
    assert any(np.allclose(t, f6) and o == g8 for t, o in zip(moves.targets[black_moves], moves.obj[black_moves]))


def test_chess_model_at_a_pick_gives_the_pieces_destinations_as_scenarios():
    """A free-mode pick of g1's knight: its two squares, each half, each with the pick after it."""
    s = _chess_session("chess")
    ctx = _context(s)
    ctx = TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=s.game, picking="wNg1")
    nxt = task_models.chess(ctx)
    got = sorted((tuple(sc.target), sc.weight) for sc in nxt.scenarios)
    spec = s.game.spec
    assert got == sorted([(tuple(spec.centre(chess.F3)), 0.5), (tuple(spec.centre(chess.H3)), 0.5)])
    for sc in nxt.scenarios:
        assert sc.next_moves is not None and (sc.next_moves.weights[1] > 0).sum() == 20
        np.testing.assert_allclose(sc.next_user_probs, [task_models.OWN_NEXT, 1 - task_models.OWN_NEXT])
    # a pawn that cannot move has no scenario; the other side's piece neither
    for piece in ("wRa1", "bNg8"):
        ctx2 = TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=s.game, picking=piece)
        assert task_models.chess(ctx2) is None


def _at(s: Session, fen: str, pieces: dict) -> None:
    """Put ``s``'s game in ``fen`` with the given piece ids by square name."""
    game = s.game
    game.board.set_fen(fen)
    game.at = {chess.parse_square(sq): pid for sq, pid in pieces.items()}
    game.where = {v: k for k, v in game.at.items()}


def test_chess_model_samples_a_wide_piece_down_to_the_planners_scenarios():
    """The queen on an open board has many squares: at most ``max_scenarios``, their shares summing to 1."""
    s = _chess_session("chess")
    _at(s, "4k3/8/8/8/3Q4/8/8/4K3 w - - 0 1", {"d4": "wQd1", "e1": "wKe1", "e8": "bKe8"})
    game = s.game
    ctx = _context(s)
    for n in (1, 3, 4):
        ctx2 = TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=game, picking="wQd1",
                           max_scenarios=n)
        nxt = task_models.chess(ctx2)
        assert 1 <= len(nxt.scenarios) <= n
        assert sum(sc.weight for sc in nxt.scenarios) == pytest.approx(1.0)
        squares = {game.spec.square_at(sc.target) for sc in nxt.scenarios}
        legal = {m.to_square for m in game.board.legal_moves if m.from_square == chess.D4}
        assert squares <= legal


def test_chess_model_after_a_castling_king_is_sure_of_its_rook():
    s = _chess_session("chess")
    _at(s, "4k3/8/8/8/8/8/8/4K2R w K - 0 1", {"e1": "wKe1", "h1": "wRh1", "e8": "bKe8"})
    game = s.game
    ctx = _context(s)
    ctx = TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=game, picking="wKe1",
                      max_scenarios=64)
    nxt = task_models.chess(ctx)
    g1 = tuple(game.spec.centre(chess.G1))
    (castle,) = [sc for sc in nxt.scenarios if tuple(sc.target) == g1]
    np.testing.assert_array_equal(castle.next_user_probs, [1.0, 0.0])
    rook = [o.id for o in s.spec.objects].index("wRh1")
    np.testing.assert_array_equal(castle.next_moves.obj, [rook])
    np.testing.assert_allclose(castle.next_moves.targets, [game.spec.centre(chess.F1)])


OPENING = ["e2e4", "e7e5", "g1f3", "b8c6", "f1c4", "g8f6", "d2d3", "f8c5", "b1c3", "d7d6", "c1g5", "h7h6"]


def _play(model: str, method: str = "expected") -> list[Plan]:
    """The opening in a chess session with ``method``: every plan it made."""
    s, t, plans = _chess_session(model, method), [0.0], []

    def handle(ev):
        out = s.handle(ev)
        plan = [o for o in out if isinstance(o, Plan)]
        plans.extend(plan)
        if plan and plan[0].reset:
            s.handle(ResetDone(ev.user, ev.t + 0.5))
        return out

    for uci in OPENING:
        user, piece = s.game.to_move(), s.game.at[chess.parse_square(uci[:2])]
        t[0] += 1
        handle(Pick(user, t[0], piece))
        s.handle(Grabbed(user, t[0] + 0.7))
        handle(Place(user, t[0] + 0.8, tuple(s.spec.game.centre(chess.parse_square(uci[2:4])))))
        s.handle(Placed(user, t[0] + 0.9))
    assert s.game.board.fen().startswith("r1bqk2r/ppp2pp1/2np1n1p/2b1p1B1/2B1P3/2NP1N2/PPP2PPP/R2QK2R")
    return plans


def test_chess_model_changes_expected_decisions_in_the_opening():
    uniform, modelled = _play("uniform"), _play("chess")
    assert len(uniform) == len(modelled) == 2 * len(OPENING)
    same = [a.prop == b.prop and np.array_equal(a.physical_target, b.physical_target)
            for a, b in zip(uniform, modelled)]
    assert not all(same)
    # uniform knows no target at a free-mode pick; the chess model judges each pick over the piece's squares
    assert all("scenarios" not in p.decision.extra for p in uniform if p.phase == "pick")
    assert all(p.decision.extra["scenarios"] >= 1 for p in modelled if p.phase == "pick")


def test_the_look_ahead_samples_the_next_move_in_free_mode_and_plays_the_same_twice():
    """lookahead1 with the chess model: no task is known past a move, so each placement is judged over sampled
    next moves (``looked_ahead`` 2); ``expected`` judges it by the one-step key alone (nothing past it searched).
    Deterministic."""
    ahead, again, expected = _play("chess", "lookahead1"), _play("chess", "lookahead1"), _play("chess")
    places = [p for p in ahead if p.phase == "place"]
    assert all(p.decision.extra["looked_ahead"] == 2 and p.decision.extra["sampled"] >= 1 for p in places)
    assert all(p.decision.extra["looked_ahead"] == 0 and "sampled" not in p.decision.extra
               for p in expected if p.phase == "place")
    assert [(p.prop, tuple(p.physical_target)) for p in ahead] == [(p.prop, tuple(p.physical_target)) for p in again]


def test_a_model_of_the_wrong_shape_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(TASK_MODELS, "short", lambda ctx: NextTasks(np.ones((len(ctx.users), 1))))
    with pytest.raises(ValueError, match=r"task_model 'short': weights of shape \(1, 1\), not \(users, objects\)"):
        run_one(generate("U", 1, 3), RunConfig(method="expected", task_model="short"), 1)


@pytest.mark.parametrize("bad, why", [
    (lambda ctx: NextTasks(np.zeros((2, len(ctx.objects))), scenarios=(task_models.Scenario(np.zeros(3), 1.0),)),
     "a scenario's target must be 2 finite numbers"),
    (lambda ctx: NextTasks(np.zeros((2, len(ctx.objects))), scenarios=(task_models.Scenario(np.zeros(2), 0.0),)),
     "the scenarios' weights are all 0"),
    (lambda ctx: NextTasks(np.zeros((2, len(ctx.objects))), moves=task_models.NextMoves(
        np.array([len(ctx.objects)]), np.zeros((1, 2)), np.ones((2, 1)))), "moves must be T object indices"),
])
def test_a_models_bad_scenarios_or_moves_are_a_clear_error(monkeypatch, bad, why):
    monkeypatch.setitem(TASK_MODELS, "bad", bad)
    s = _chess_session("bad")
    with pytest.raises(ValueError, match=f"task_model 'bad': {why}"):
        s.handle(Pick("u1", 1.0, "wNg1"))


def test_a_promotions_scenario_is_the_queens_and_a_check_leaves_no_own_next_pick():
    """b7–b8 promotes: the session makes a queen by default, which checks the king on h8 along the rank (a
    bishop would not): the pick after it is black's alone, out of check."""
    s = _chess_session("chess")
    _at(s, "7k/1P6/8/8/8/8/8/K7 w - - 0 1", {"b7": "wPb2", "a1": "wKe1", "h8": "bKe8"})
    ctx = _context(s)
    ctx = TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=s.game, picking="wPb2")
    (sc,) = task_models.chess(ctx).scenarios
    assert s.game.spec.square_at(sc.target) == chess.B8
    np.testing.assert_array_equal(sc.next_user_probs, [0.0, 1.0])  # in check: no own next pick
    ids = [o.id for o in s.spec.objects]
    black = {ids[o] for o, w in zip(sc.next_moves.obj, sc.next_moves.weights[1]) if w > 0}
    assert black == {"bKe8"}
    board = chess.Board("7k/1P6/8/8/8/8/8/K7 w - - 0 1")
    board.push(chess.Move.from_uci("b7b8q"))
    assert sc.next_moves.obj.size == board.legal_moves.count()  # the king's ways out of the queen's check


def test_a_castlings_rook_at_its_pick_is_one_sure_scenario():
    s = _chess_session("chess")
    _at(s, "4k3/8/8/8/8/8/8/4K2R w K - 0 1", {"e1": "wKe1", "h1": "wRh1", "e8": "bKe8"})
    game = s.game
    move, _ = game.destination("wKe1", game.spec.centre(chess.G1))
    game.choose(move)
    game.put_down("wKe1")
    assert game.pending is not None
    ctx = _context(s)
    ctx = TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=game, picking="wRh1")
    (sc,) = task_models.chess(ctx).scenarios
    assert game.spec.square_at(sc.target) == chess.F1 and sc.weight == 1.0
    np.testing.assert_allclose(sc.next_user_probs, [task_models.OWN_NEXT, 1 - task_models.OWN_NEXT])
    ctx2 = TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=game, picking="wKe1")
    assert task_models.chess(ctx2) is None  # during the castling only the rook has a square to go to


def test_unknown_task_model_is_refused_with_the_known_ones():
    with pytest.raises(ValueError, match=r"task_model: unknown 'engine'; known: chess, chess-engine, script, uniform"):
        SessionConfig(task_model="engine")
    with pytest.raises(ValueError, match="known: chess, chess-engine, script, uniform"):
        run_one(generate("U", 1, 2), RunConfig(method="expected", task_model="engine"), 1)
    parser = build_parser()
    for cmd in (["simulate"], ["serve", "--scene", "chess-free"]):
        with pytest.raises(SystemExit):
            parser.parse_args([*cmd, "--task-model", "engine"])
        assert parser.parse_args([*cmd, "--task-model", "chess"]).task_model == "chess"


def test_pihr_serve_passes_its_task_model_to_the_session():
    from pihr.server.scenes.scenario import generate as _generate
    from pihr.server.sync.build import build_sync
    spec = _generate("two-user", 0, 1)
    sync, _ = build_sync(spec, "expected", "weighted", "free", task_model="script")
    assert sync.session.config.task_model == "script"
    sync, _ = build_sync(spec, "expected", "weighted", "free")
    assert sync.session.config.task_model == "uniform"


def _scores_favouring(best: set[str]):
    """Fake engine scores (a pure stand-in for Stockfish): 300 cp for the moves in ``best`` (UCI), 0 for the rest."""
    calls = []

    def scores(board: chess.Board) -> dict:
        calls.append(board.fen())
        return {m: (300.0 if m.uci() in best else 0.0) for m in board.legal_moves}

    scores.calls = calls
    return scores


def test_chess_engine_weighs_a_pieces_destinations_by_the_scores():
    s = _chess_session("chess-engine")
    ctx = _context(s)
    scores = _scores_favouring({"g1f3"})
    ctx = TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=s.game, picking="wNg1",
                      move_scores=scores)
    nxt = task_models.chess_engine(ctx)
    spec = s.game.spec
    got = {spec.square_at(sc.target): sc.weight for sc in nxt.scenarios}
    e = np.exp(300.0 / task_models.ENGINE_TEMPERATURE_CP)
    assert got[chess.F3] == pytest.approx(e / (e + 1)) and got[chess.H3] == pytest.approx(1 / (e + 1))
    assert scores.calls  # the scores were asked; without them the model is ``chess``
    plain = task_models.chess(TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=s.game,
                                          picking="wNg1"))
    same = task_models.chess_engine(TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=s.game,
                                                picking="wNg1"))
    assert [(tuple(a.target), a.weight) for a in plain.scenarios] == \
        [(tuple(b.target), b.weight) for b in same.scenarios]


def test_chess_engine_weighs_the_opponents_next_pick_by_the_scores_once_a_move_is_placed():
    s = _chess_session("chess-engine")
    game = s.game
    move, _ = game.destination("wPe2", game.spec.centre(chess.E4))
    game.choose(move)
    ctx = _context(s)
    ctx = TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=game,
                      move_scores=_scores_favouring({"e7e5"}))
    nxt = task_models.chess_engine(ctx)
    ids = [o.id for o in s.spec.objects]
    e = np.exp(300.0 / task_models.ENGINE_TEMPERATURE_CP)
    black = nxt.weights[1]
    assert black[ids.index("bPe7")] == pytest.approx((e + 1) / (e + 19))  # e7's two moves, one favoured
    assert black[ids.index("bNg8")] == pytest.approx(2 / (e + 19))
    plain = task_models.chess(TaskContext(ctx.users, ctx.objects, ctx.owners, ctx.may_move, "u1", game=game))
    np.testing.assert_allclose(nxt.weights[0], plain.weights[0])  # the mover's own next stays alike
