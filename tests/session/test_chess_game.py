"""A chess game the session follows (``[game] kind = "chess"``, free mode; docs/design.md §10), driven through the
session's events as a client drives free mode (pick → plan → grabbed → place → plan → placed): the turns, every
refusal (an error that changes nothing), captures, castling's rook task, en passant, promotion, the end of the
game (mate, stalemate, the automatic draws) ending the session, the snapshot round trip mid-game, determinism,
``legal_tasks``, and the game in ``state``, ``session_done`` and the live view over the SyncManager."""

from __future__ import annotations

import json

import chess
import numpy as np
import pytest

from pihr.protocol import ErrorMsg, SessionDoneMsg, StateMsg, TaskMsg, parse_server
from pihr.server.engine import make_planner
from pihr.server.scenes.chess import chess_free_scene
from pihr.server.session import (Error, Grabbed, MoveDone, Pick, Place, Placed, Plan, Planning, ResetDone, Session,
                                 SessionConfig, SessionDone, StateChanged, Task)
from pihr.server.session.snapshot import SnapshotMismatch, restore, snapshot
from pihr.server.sync.manager import SyncManager
from pihr.server.sync.view import view_state
from tests.support.outputs import of, one

COMBINED = "r3k3/1P6/8/8/3p4/8/4P3/R3K2R w KQq - 0 1"
"""White may castle on both sides, e2-e4 lets black's d4 pawn take en passant, b7 promotes."""


def game_session(fen: str = chess.STARTING_FEN, method: str = "cc1", **kw) -> Session:
    """A session on the free chess scene from ``fen``; its timer stands still (decision times are 0 ms), so that
    two sessions given the same events are equal in everything."""
    spec = chess_free_scene(fen=fen, **kw)
    return Session(spec, make_planner(method, spec.thresholds), SessionConfig(mode="free", detect_from_pose=False),
                   timer=lambda: 0.0)


def centre(s: Session, square: str) -> tuple[float, float]:
    return s.spec.game.centre(chess.parse_square(square))


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1.0
        return self.t


def pick(s: Session, user: str, piece: str, clock: Clock) -> list:
    """``pick`` and the grab of its prop (after the reset, when the plan wants one). Returns all the session said."""
    out = s.handle(Pick(user, clock(), piece))
    assert not of(out, Error), out
    plan = one(out, Plan)
    assert (plan.phase, plan.object) == ("pick", piece)
    if plan.reset:
        out += s.handle(ResetDone(user, clock()))
    out += s.handle(Grabbed(user, clock()))
    assert s.users[user].phase == "holding"
    return out


def place(s: Session, user: str, target, clock: Clock, promotion: str | None = None) -> list:
    """``place`` at ``target`` and the placement. Returns all the session said."""
    out = s.handle(Place(user, clock(), tuple(target), promotion))
    assert not of(out, Error), out
    plan = one(out, Plan)
    assert plan.phase == "place"
    if plan.reset:
        out += s.handle(ResetDone(user, clock()))
    out += s.handle(Placed(user, clock()))
    assert s.users[user].phase == "idle"
    return out


def move(s: Session, uci: str, clock: Clock, promotion: str | None = None) -> list:
    """One move by the user whose turn it is: the piece on the move's first square to its second's centre."""
    game = s.game
    user = game.to_move()
    piece = game.at[chess.parse_square(uci[:2])]
    return pick(s, user, piece, clock) + place(s, user, centre(s, uci[2:4]), clock, promotion)


def state_of(s: Session) -> str:
    """Everything the session would resume from (its snapshot), as text: equal means nothing changed."""
    return json.dumps(snapshot(s), sort_keys=True)


# --- a legal game ---------------------------------------------------------------------------------

def test_a_move_is_pick_grab_place_placed_and_the_turn_passes():
    s, clock = game_session(), Clock()
    assert s.game_status()["to_move"] == "u1" and s.game_status()["moves"] == 0
    pick(s, "u1", "wPe2", clock)
    assert s.game_status()["moves"] == 0  # in hand: no move yet
    e4 = centre(s, "e4")
    off_centre = (e4[0] + 0.04, e4[1] - 0.05)  # inside e4, far from its centre
    out = s.handle(Place("u1", clock(), off_centre))
    plan = one(out, Plan)
    assert np.array_equal(plan.virtual_target, e4)  # decided for the square's centre
    if plan.reset:
        s.handle(ResetDone("u1", clock()))
    out = s.handle(Placed("u1", clock()))
    assert one(out, MoveDone).object == "wPe2" and of(out, StateChanged) and not of(out, Task)
    assert np.array_equal(s.scene.objects[s.object_index["wPe2"]], e4)
    status = s.game_status()
    assert status == {"kind": "chess", "position": "rnbqkbnr/pppppppp/8/8/4P3/8/PPPP1PPP/RNBQKBNR b KQkq - 0 1",
                      "to_move": "u2", "last_move": "e4", "moves": 1, "check": False, "result": None,
                      "termination": None, "pending": None}
    move(s, "e7e5", clock)
    assert s.game_status()["to_move"] == "u1" and s.game_status()["last_move"] == "e5"


def test_fools_mate_ends_the_session_with_black_winning():
    s, clock = game_session(method="pihr"), Clock()
    outs = []
    for uci in ("f2f3", "e7e5", "g2g4"):
        outs += move(s, uci, clock)
        assert not s.done
    assert not of(outs, SessionDone)
    last = move(s, "d8h4", clock)
    assert one(last, SessionDone) and isinstance(last[-1], SessionDone)  # after the move's state
    assert s.done and s.ended_t == clock.t
    status = s.game_status()
    assert (status["result"], status["termination"], status["check"], status["to_move"], status["last_move"]) == \
        ("0-1", "checkmate", True, None, "Qh4#")
    before = state_of(s)
    for user, piece in (("u1", "wPa2"), ("u2", "bPa7")):  # nothing more can be picked
        err = one(s.handle(Pick(user, clock(), piece)), Error)
        assert err.code == "game_over" and "0-1" in err.message
    assert state_of(s) == before


# --- refusals: a clear error, nothing changed -------------------------------------------------------

def test_picks_refused_out_of_turn_of_the_other_side_or_with_no_legal_move():
    s, clock = game_session(), Clock()
    before = state_of(s)
    err = one(s.handle(Pick("u2", clock(), "bPe7")), Error)
    assert (err.user, err.code) == ("u2", "not_your_turn") and "u1's move" in err.message
    err = one(s.handle(Pick("u1", clock(), "bPe7")), Error)
    assert err.code == "not_owner" and "black" in err.message
    err = one(s.handle(Pick("u1", clock(), "wRa1")), Error)
    assert err.code == "no_legal_move" and "no legal move" in err.message and "a1" in err.message
    assert state_of(s) == before
    assert s.users["u1"].phase == "idle" and s.held == {}
    one(s.handle(Pick("u1", clock(), "wNb1")), Plan)  # a piece with a move: fine


def test_a_place_on_an_illegal_square_is_refused_and_the_piece_stays_in_hand():
    s, clock = game_session(), Clock()
    pick(s, "u1", "wPe2", clock)
    before = state_of(s)
    err = one(s.handle(Place("u1", clock(), centre(s, "d5"))), Error)
    assert err.code == "illegal_move" and "e2 can go to e3, e4" in err.message
    err = one(s.handle(Place("u1", clock(), centre(s, "e2"))), Error)  # its own square is no move
    assert err.code == "illegal_move"
    ox, oy = s.spec.game.origin
    err = one(s.handle(Place("u1", clock(), (ox - 0.06, oy + 0.3))), Error)  # beside the board, on the table
    assert err.code == "illegal_move" and "off the board" in err.message and "e3, e4" in err.message
    assert state_of(s) == before and s.users["u1"].phase == "holding"
    place(s, "u1", centre(s, "e3"), clock)  # placed again, legally
    assert s.game_status()["last_move"] == "e3"


def test_a_captured_piece_leaves_the_table_and_cannot_be_picked():
    s, clock = game_session(), Clock()
    for uci in ("e2e4", "d7d5"):
        move(s, uci, clock)
    assert s.removed == set()
    move(s, "e4d5", clock)
    assert s.removed == {s.object_index["bPd7"]}  # the pawn that stood on d5
    assert s.game_status()["last_move"] == "exd5"
    view, kept = s._view()
    assert s.object_index["bPd7"] not in kept and view.n_objects == 31  # gone from the engine's view
    before = state_of(s)
    assert one(s.handle(Pick("u2", clock(), "bPd7")), Error).code == "removed"
    assert state_of(s) == before


# --- castling, en passant, promotion -----------------------------------------------------------------

@pytest.mark.parametrize("king, rook, rook_to, san", [("g1", "wRh1", "f1", "O-O"), ("c1", "wRa1", "d1", "O-O-O")])
def test_castling_is_the_king_then_the_rook_as_a_task_of_its_own(king, rook, rook_to, san):
    s, clock = game_session("r3k2r/8/8/8/8/8/8/R3K2R w KQkq - 0 1"), Clock()
    pick(s, "u1", "wKe1", clock)
    out = place(s, "u1", centre(s, king), clock)
    task = one(out, Task)
    assert (task.user, task.object, task.target) == ("u1", rook, centre(s, rook_to))
    status = s.game_status()
    assert status["pending"] == {"user": "u1", "object": rook, "square": rook_to}
    assert status["to_move"] == "u1" and status["last_move"] == san and status["moves"] == 1
    assert s.game.legal_tasks() == [("u1", rook, centre(s, rook_to))]
    before = state_of(s)
    assert one(s.handle(Pick("u2", clock(), "bKe8")), Error).code == "not_your_turn"
    err = one(s.handle(Pick("u1", clock(), "wKe1" if rook == "wRa1" else "wRa1")), Error)
    assert err.code == "castling" and rook in err.message and rook_to in err.message
    assert state_of(s) == before
    pick(s, "u1", rook, clock)
    wrong = "g1" if rook_to == "f1" else "b1"
    err = one(s.handle(Place("u1", clock(), centre(s, wrong))), Error)
    assert err.code == "illegal_move" and f"can go to {rook_to}" in err.message
    out = place(s, "u1", centre(s, rook_to), clock)
    assert not of(out, Task)
    status = s.game_status()
    assert status["pending"] is None and status["to_move"] == "u2" and status["moves"] == 1
    assert np.array_equal(s.scene.objects[s.object_index[rook]], centre(s, rook_to))
    assert np.array_equal(s.scene.objects[s.object_index["wKe1"]], centre(s, king))
    assert s.game.at[chess.parse_square(rook_to)] == rook


def test_en_passant_takes_the_pawn_beside_off_the_table():
    s, clock = game_session("4k3/3p4/8/4P3/8/8/8/4K3 b - - 0 1"), Clock()
    move(s, "d7d5", clock)
    assert s.game_status()["position"].split()[3] == "d6"  # en passant possible
    move(s, "e5d6", clock)
    assert s.removed == {s.object_index["bPd7"]}  # the pawn on d5, not anything on d6
    assert s.game_status()["last_move"] == "exd6"
    assert np.array_equal(s.scene.objects[s.object_index["wPe5"]], centre(s, "d6"))
    assert s.game.at.get(chess.parse_square("d5")) is None


@pytest.mark.parametrize("promotion, kind", [(None, "Q"), ("q", "Q"), ("n", "N"), ("r", "R"), ("b", "B")])
def test_promotion_keeps_the_id_and_changes_the_kind(promotion, kind):
    s, clock = game_session("4k3/P7/8/8/8/8/8/4K3 w - - 0 1"), Clock()
    assert s.game.kinds["wPa7"] == "P"
    assert [t for t in s.game.legal_tasks() if t[1] == "wPa7"] == [("u1", "wPa7", centre(s, "a8"))]  # once
    move(s, "a7a8", clock, promotion)
    assert s.game.kinds["wPa7"] == kind
    assert s.game_status()["position"].startswith(f"{kind}3k3/")
    assert s.game_status()["last_move"].startswith(f"a8={kind}")
    assert s.game.at[chess.parse_square("a8")] == "wPa7"
    assert np.array_equal(s.scene.objects[s.object_index["wPa7"]], centre(s, "a8"))


# --- the end: mate and the draws end the session ------------------------------------------------------

@pytest.mark.parametrize("fen, uci, result, termination", [
    ("7k/8/6K1/5Q2/8/8/8/8 w - - 0 1", "f5f7", "1/2-1/2", "stalemate"),
    ("4k3/8/8/8/8/8/3p4/4K3 w - - 0 1", "e1d2", "1/2-1/2", "insufficient_material"),
    ("4k3/8/8/8/8/8/8/R3K3 w - - 149 80", "e1e2", "1/2-1/2", "seventyfive_moves"),
    ("6k1/5ppp/8/8/8/8/8/R3K3 w - - 0 1", "a1a8", "1-0", "checkmate"),
])
def test_the_game_over_ends_the_session(fen, uci, result, termination):
    s, clock = game_session(fen), Clock()
    out = move(s, uci, clock)
    assert one(out, SessionDone) and s.done and s.ended_t is not None
    status = s.game_status()
    assert (status["result"], status["termination"], status["to_move"]) == (result, termination, None)
    assert s.game.legal_tasks() == []


def test_a_claimable_draw_is_not_claimed():
    """Threefold repetition may be claimed, never automatically: the game goes on."""
    s, clock = game_session("4k3/8/8/8/8/8/8/R3K3 w - - 0 1"), Clock()
    for _ in range(2):
        for uci in ("a1a2", "e8d8", "a2a1", "d8e8"):
            move(s, uci, clock)
    assert s.game.board.can_claim_threefold_repetition()  # precondition: a claim is possible
    assert not s.done and s.game_status()["result"] is None and s.game_status()["to_move"] == "u1"


def test_a_game_scene_is_refused_in_script_mode():
    spec = chess_free_scene()
    with pytest.raises(ValueError, match="free mode"):
        Session(spec, make_planner("cc1", spec.thresholds), SessionConfig(mode="script"))


# --- legal tasks, determinism ---------------------------------------------------------------------------

def test_legal_tasks_are_every_legal_move_of_the_side_to_move_sorted_by_uci():
    s = game_session()
    tasks = s.game.legal_tasks()
    assert len(tasks) == 20 and {u for u, _, _ in tasks} == {"u1"}
    assert tasks[0] == ("u1", "wPa2", centre(s, "a3")) and tasks[-1] == ("u1", "wPh2", centre(s, "h4"))
    assert ("u1", "wNb1", centre(s, "a3")) in tasks
    ucis = [chess.square_name(s.game.where[p]) + chess.square_name(s.spec.game.square_at(c)) for _, p, c in tasks]
    assert ucis == sorted(ucis) == sorted(m.uci() for m in chess.Board().legal_moves)
    castle = game_session("r3k2r/8/8/8/8/8/8/R3K2R w KQkq - 0 1").game.legal_tasks()
    king = [c for _, p, c in castle if p == "wKe1"]
    assert centre(s, "g1") in king and centre(s, "c1") in king  # castling as the king's task


def play_moves(ucis, method="pihr") -> tuple[Session, list]:
    s, clock = game_session(COMBINED, method), Clock()
    plans = []
    for uci in ucis:
        out = move(s, uci, clock, "n" if uci == "b7b8" else None)
        plans.append([(p.phase, p.prop, tuple(p.physical_target), p.reset) for p in of(out, Plan)])
        for t in of(out, Task):  # the castling's rook
            out = pick(s, t.user, t.object, clock) + place(s, t.user, t.target, clock)
            plans.append([(p.phase, p.prop, tuple(p.physical_target), p.reset) for p in of(out, Plan)])
    return s, plans


def test_the_same_moves_give_the_same_decisions():
    ucis = ["e2e4", "d4e3", "e1g1", "e8d8", "b7b8"]
    a, plans_a = play_moves(ucis)
    b, plans_b = play_moves(ucis)
    assert plans_a == plans_b and state_of(a) == state_of(b)
    assert a.game_status()["position"] == "rN1k4/8/8/8/8/4p3/8/R4RK1 b - - 0 3"


# --- resuming: the snapshot round trip mid-game -----------------------------------------------------------

def fresh_from(s: Session) -> Session:
    data = json.loads(json.dumps(snapshot(s)))  # through JSON, as the log stores it
    return restore(game_session(COMBINED), data)


def assert_same_game(a: Session, b: Session) -> None:
    assert a.game_status() == b.game_status()
    assert a.game.kinds == b.game.kinds and a.game.where == b.game.where and a.game.moving == b.game.moving
    assert a.game.legal_tasks() == b.game.legal_tasks() and a.removed == b.removed
    assert state_of(a) == state_of(b)


def test_a_game_restores_mid_game_mid_castling_after_en_passant_and_promotion_and_goes_on_alike():
    s, clock = game_session(COMBINED), Clock()
    move(s, "e2e4", clock)
    move(s, "d4e3", clock)  # en passant: wPe2 (on e4) gone
    checkpoints = {"after en passant": fresh_from(s)}
    pick(s, "u1", "wKe1", clock)
    place(s, "u1", centre(s, "g1"), clock)  # the king down: the rook to move
    checkpoints["mid-castling"] = fresh_from(s)
    pick(s, "u1", "wRh1", clock)
    checkpoints["rook in hand"] = fresh_from(s)
    if one(s.handle(Place("u1", clock(), centre(s, "f1"))), Plan).reset:
        s.handle(ResetDone("u1", clock()))
    checkpoints["rook being placed"] = fresh_from(s)
    s.handle(Placed("u1", clock()))
    move(s, "e8d8", clock)
    move(s, "b7b8", clock, "n")
    checkpoints["after promotion"] = fresh_from(s)
    # each restored session is the one it was taken from, at that point
    assert checkpoints["after en passant"].removed == {s.object_index["wPe2"]}
    assert checkpoints["after en passant"].game_status()["last_move"] == "dxe3"
    mid = checkpoints["mid-castling"].game_status()
    assert mid["pending"] == {"user": "u1", "object": "wRh1", "square": "f1"} and mid["to_move"] == "u1"
    assert checkpoints["rook in hand"].users["u1"].phase == "holding"
    assert checkpoints["rook being placed"].game.moving == chess.Move.from_uci("h1f1")
    assert checkpoints["after promotion"].game.kinds["wPb7"] == "N"
    assert_same_game(checkpoints["after promotion"], s)
    # and one restored mid-castling goes on exactly as the original did
    r, rclock = checkpoints["mid-castling"], Clock()
    rclock.t = 100.0
    r_out = pick(r, "u1", "wRh1", rclock) + place(r, "u1", centre(r, "f1"), rclock)
    assert r.game_status()["to_move"] == "u2" and r.game_status()["pending"] is None
    assert [p.prop for p in of(r_out, Plan)]  # it planned the rook's pick and place
    move(r, "e8d8", rclock)
    move(r, "b7b8", rclock, "n")
    assert r.game_status() == s.game_status() and r.game.kinds == s.game.kinds and r.removed == s.removed
    # the piece in hand restored: its place goes on from the stored move
    h = checkpoints["rook being placed"]
    h.handle(Placed("u1", 500.0))
    assert h.game_status()["pending"] is None and h.game.at[chess.parse_square("f1")] == "wRh1"


def test_a_place_being_decided_apart_resumes_for_the_square_centre():
    s, clock = game_session(COMBINED), Clock()
    s.deferred = True
    job = one(s.handle(Pick("u1", clock(), "wPe2")), Planning).job
    if one(s.complete(job, *job.compute()), Plan).reset:
        s.handle(ResetDone("u1", clock()))
    assert not of(s.handle(Grabbed("u1", clock())), Error)
    e4 = centre(s, "e4")
    job = one(s.handle(Place("u1", clock(), (e4[0] + 0.03, e4[1] + 0.03))), Planning).job
    assert np.array_equal(job.target, e4)
    r = fresh_from(s)
    assert r.game.moving == chess.Move.from_uci("e2e4") and r.to_resume["u1"]["target"] == list(e4)
    plan = one(r.resume_pending(), Plan)
    assert np.array_equal(plan.virtual_target, e4)


def test_snapshots_of_another_kind_of_session_are_refused():
    s = game_session(COMBINED)
    data = snapshot(s)
    older = {k: v for k, v in data.items() if k != "game"}  # no game's state (written before games)
    with pytest.raises(SnapshotMismatch, match="game"):
        restore(game_session(COMBINED), older)
    bad = json.loads(json.dumps(data))
    bad["game"]["moves"] = ["e2e5"]
    with pytest.raises(SnapshotMismatch, match="replay"):
        restore(game_session(COMBINED), bad)
    from pihr.server.scenes.scenario import generate

    spec = generate("two-user", 0, 1)
    plain = Session(spec, make_planner("cc1", spec.thresholds), SessionConfig())
    with pytest.raises(SnapshotMismatch, match="game"):  # a game's snapshot for a session without one
        restore(plain, dict(snapshot(plain), game=data["game"]))


# --- over the SyncManager: state.game, session_done.game, errors, and the view -----------------------------

def test_the_game_in_state_session_done_and_the_view():
    spec = chess_free_scene(fen="6k1/5ppp/8/8/8/8/8/R3K2R w K - 0 1")
    session = Session(spec, make_planner("cc1", spec.thresholds), SessionConfig(mode="free", detect_from_pose=False))
    sync = SyncManager(session, {"u1": "token-u1-0123456789", "u2": "token-u2-0123456789"})
    t = [0.0]

    def send(user: str, frame: dict) -> list:
        t[0] += 1.0
        received = sync.receive(f"c-{user}", json.dumps(frame), t[0])
        return [(f.user or f.conn, parse_server(f.message.model_dump_json())) for f in received.frames]

    for u in ("u1", "u2"):
        send(u, {"type": "hello", "protocol": "1.0", "user": u, "token": f"token-{u}-0123456789"})
    first = sync.state().game
    assert (first.kind, first.to_move, first.moves, first.result) == ("chess", "u1", 0, None)

    def play(user: str, piece: str, square: str) -> list:
        out = send(user, {"type": "pick", "object": piece})
        plan = next(m for _, m in out if m.type == "plan")
        if plan.reset:
            send(user, {"type": "reset_done"})
        send(user, {"type": "grabbed"})
        x, y = spec.game.centre(chess.parse_square(square))
        out = send(user, {"type": "place", "target": [x, y, 0.0]})
        plan = next(m for _, m in out if m.type == "plan")
        if plan.reset:
            send(user, {"type": "reset_done"})
        return send(user, {"type": "placed"})

    out = send("u2", {"type": "pick", "object": "bKg8"})
    err = next(m for _, m in out if isinstance(m, ErrorMsg))
    assert err.code == "not_your_turn"
    out = play("u1", "wKe1", "g1")  # castling
    task = next(m for to, m in out if isinstance(m, TaskMsg))
    assert task.object == "wRh1" and tuple(task.target[:2]) == spec.game.centre(chess.parse_square("f1"))
    state = [m for _, m in out if isinstance(m, StateMsg)][-1]
    assert state.game.pending == {"user": "u1", "object": "wRh1", "square": "f1"} and state.game.last_move == "O-O"
    view = view_state(session)
    assert view["game"]["pending"]["object"] == "wRh1" and view["game"]["square"] == spec.game.square
    assert view["game"]["origin"] == list(spec.game.origin) and view["game"]["kinds"]["wKe1"] == "K"
    play("u1", "wRh1", "f1")
    play("u2", "bKg8", "h8")
    out = play("u1", "wRa1", "a8")  # mate on the back rank
    state = [m for _, m in out if isinstance(m, StateMsg)][-1]
    assert state.game.check and state.game.result == "1-0" and state.game.to_move is None
    done = [m for _, m in out if isinstance(m, SessionDoneMsg)]
    assert len(done) == 1 and done[0].game.result == "1-0" and done[0].game.termination == "checkmate"
    assert done[0].game.last_move == "Ra8#" and done[0].game.moves == 3  # castling is one ply
    assert sync.session_done().game == done[0].game
    assert view_state(session)["finished"] is True and view_state(session)["game"]["result"] == "1-0"
    json.dumps(view_state(session))


def test_a_session_without_a_game_says_none():
    from pihr.server.scenes.scenario import generate

    spec = generate("two-user", 0, 1)
    session = Session(spec, make_planner("cc1", spec.thresholds), SessionConfig())
    sync = SyncManager(session, {"u1": "token-u1-0123456789", "u2": "token-u2-0123456789"})
    assert sync.state().game is None and sync.session_done().game is None and view_state(session)["game"] is None
    older = {k: v for k, v in snapshot(session).items() if k != "game"}  # written before games: still restores
    again = restore(Session(spec, make_planner("cc1", spec.thresholds), SessionConfig()), older)
    assert again.game is None and json.dumps(snapshot(again), sort_keys=True) == json.dumps(snapshot(session),
                                                                                             sort_keys=True)


def test_an_unknown_promotion_is_refused_and_the_pawn_stays_in_hand():
    s, clock = game_session("4k3/P7/8/8/8/8/8/4K3 w - - 0 1"), Clock()
    pick(s, "u1", "wPa7", clock)
    before = state_of(s)
    err = one(s.handle(Place("u1", clock(), centre(s, "a8"), "k")), Error)
    assert err.code == "illegal_move" and "q, r, b or n" in err.message
    assert state_of(s) == before and s.users["u1"].phase == "holding"
