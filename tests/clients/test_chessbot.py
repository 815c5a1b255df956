"""The chess bots, sans-I/O: a :class:`ChessBot` against a stand-in of the server's game messages
(``state.game``, ``task``, ``session_done``; protocol/messages.py), the players, and the shipped PGN games.

The stand-in follows the free mode as docs/protocol.md gives it: ``pick`` → ``plan`` (pick),
``grabbed``, ``place {target}`` → ``plan`` (place), ``placed``; a state to everybody on every change;
the move is the held piece's square to the square whose centre is the target; a castling's rook is
``pending`` with a ``task`` to its user. Every frame goes through JSON both ways."""

from __future__ import annotations

from collections import deque
from importlib.resources import files
from pathlib import Path

import chess
import chess.pgn
import pytest

from pihr.clients.chess_players import (
    EnginePlayer,
    GameFileError,
    RandomPlayer,
    ReplayPlayer,
    find_stockfish,
    make_player,
    read_game,
    skill_pick,
)
from pihr.clients.chessbot import BoardGeometry, ChessBot, ChessBotError
from pihr.protocol import (
    PROTOCOL_VERSION,
    ErrorMsg,
    GameStatus,
    GrabbedMsg,
    Hello,
    Phase,
    PickMsg,
    PlacedMsg,
    PlaceMsg,
    PlanMsg,
    SessionDoneMsg,
    StateMsg,
    TaskMsg,
    Thresholds,
    UserFigures,
    UserStatus,
    Welcome,
    parse_client,
    parse_server,
)
from pihr.server.scenes.chess import OPERA_GAME, chess_free_scene, square_centre
from pihr.server.sync.manager import public_scene

SCENE = public_scene(chess_free_scene())
"""The free chess scene as ``welcome`` gives it: 32 pieces on their starting squares, ``[game]`` u1 white,
u2 black."""
START = {o["id"]: tuple(o["position"]) for o in SCENE["objects"]}
USERS = {chess.WHITE: "u1", chess.BLACK: "u2"}
GAMES = sorted(Path(str(files("pihr.config").joinpath("games"))).glob("*.pgn"))
KNOWN_FINAL = {  # the final positions as the literature gives them, of the three mates the bots first replayed
    "opera-1858.pgn": "1n1Rkb1r/p4ppp/4q3/4p1B1/4P3/8/PPP2PPP/2K5 b k - 1 17",
    "immortal-1851.pgn": "r1bk3r/p2pBpNp/n4n2/1p1NP2P/6P1/3P4/P1P1K3/q5b1 b - - 1 23",
    "evergreen-1852.pgn": "1r3kr1/pbpBBp1p/1b3P2/8/8/2P2q2/P4PPP/3R2K1 b - - 0 24",
}
MATES = [p for p in GAMES if p.name in KNOWN_FINAL]
"""Every shipped score is checked against its own result in tests/study/test_chess_movers.py; these three are
also checked against their known final positions, and replayed through a server."""


def _square_of(target) -> chess.Square:
    """The square whose centre (server/scenes/chess.py) ``target`` is, exactly (to a micrometre)."""
    for sq in chess.SQUARES:
        c = square_centre(chess.square_name(sq))
        if abs(c[0] - target[0]) < 1e-6 and abs(c[1] - target[1]) < 1e-6:
            return sq
    raise AssertionError(f"target {target} is no square's centre")


class StandIn:
    """The server's side of a free-mode chess game, as small as the bots need."""

    def __init__(self, board: chess.Board | None = None, objects: dict | None = None, task_first: bool = False) -> None:
        self.task_first = task_first
        """A castling's ``task`` before the ``state`` that names its rook pending (else after it)."""
        self.board = board or chess.Board()
        self.objects = dict(objects or START)
        self.phase = {u: Phase.IDLE for u in USERS.values()}
        self.holding: dict[str, str | None] = {u: None for u in USERS.values()}
        self.move: dict[str, chess.Move | None] = {u: None for u in USERS.values()}
        self.pending: dict | None = None
        self.sans: list[str] = []
        self.picks: list[tuple[str, str, str]] = []
        """(user, object, the position's FEN when picked)."""
        self.places: list[tuple[str, str, tuple, str | None]] = []
        self.done = False

    def to_move(self) -> str | None:
        if self.board.is_game_over():
            return None
        return self.pending["user"] if self.pending else USERS[self.board.turn]

    def status(self) -> GameStatus:
        outcome = self.board.outcome()
        return GameStatus(kind="chess", position=self.board.fen(), to_move=self.to_move(),
                          last_move=self.sans[-1] if self.sans else None, moves=len(self.sans),
                          check=self.board.is_check(), result=outcome.result() if outcome else None,
                          termination=outcome.termination.name.lower() if outcome else None, pending=self.pending)

    def state(self) -> StateMsg:
        users = {u: UserStatus(phase=self.phase[u], connected=True, hand_real=(0, 0, 0), hand_virtual=(0, 0, 0),
                               moves=0, resets=0, redirections=0,
                               holding=self.holding[u] if self.phase[u] in (Phase.HOLDING, Phase.CARRYING) else None)
                 for u in USERS.values()}
        return StateMsg(props={}, objects={o: (p[0], p[1], 0.0) for o, p in self.objects.items()}, users=users,
                        game=self.status())

    def welcome(self, user: str) -> Welcome:
        return Welcome(protocol=PROTOCOL_VERSION, user=user, scene=SCENE,
                       thresholds=Thresholds(angular_deg=10, translation=1.2, name="T2"))

    def _plan(self, phase: str, obj: str, target) -> PlanMsg:
        t = (target[0], target[1], 0.0)
        return PlanMsg(phase=phase, object=obj, prop="R1", physical_target=t, virtual_target=t, origin_real=t,
                       origin_virtual=t, reset=False, reset_point=(1.0, 0.05, 0.0))

    def handle(self, user: str, msg) -> list[tuple[str | None, object]]:
        """The answers to ``msg`` from ``user``: (user, message), None for everybody."""
        if isinstance(msg, Hello):
            return [(user, self.welcome(user)), (user, self.state())]
        if isinstance(msg, PickMsg):
            if self.to_move() != user:
                return [(user, ErrorMsg(code="not_your_turn", message=""))]
            self.picks.append((user, msg.object, self.board.fen()))
            self.phase[user], self.holding[user] = Phase.REACHING, msg.object
            return [(user, self._plan("pick", msg.object, self.objects[msg.object])), (None, self.state())]
        if isinstance(msg, GrabbedMsg):
            self.phase[user] = Phase.HOLDING
            return [(None, self.state())]
        if isinstance(msg, PlaceMsg):
            return self._place(user, msg)
        if isinstance(msg, PlacedMsg):
            return self._placed(user)
        return []  # poses: nothing the bots need

    def _place(self, user: str, msg: PlaceMsg):
        obj, dst = self.holding[user], _square_of(msg.target)
        self.places.append((user, obj, msg.target, msg.promotion))
        src = _square_of(self.objects[obj])
        if self.pending is not None:
            assert (obj, chess.square_name(dst)) == (self.pending["object"], self.pending["square"])
            move = None
        else:
            piece = self.board.piece_at(src)
            last = 7 if self.board.turn == chess.WHITE else 0
            promo = None
            if piece.piece_type == chess.PAWN and chess.square_rank(dst) == last:
                promo = chess.Piece.from_symbol(msg.promotion or "q").piece_type
            move = chess.Move(src, dst, promo)
            if move not in self.board.legal_moves:
                return [(user, ErrorMsg(code="illegal_move", message=move.uci()))]
        self.move[user], self.phase[user] = move, Phase.CARRYING
        return [(user, self._plan("place", obj, msg.target)), (None, self.state())]

    def _placed(self, user: str):
        obj, move = self.holding[user], self.move[user]
        dst = chess.square_name(_square_of(self.places[-1][2]))
        out: list = []
        if move is None:  # the castling's rook
            self.pending = None
        else:
            taken = move.to_square
            if self.board.is_en_passant(move):
                taken = move.to_square + (-8 if self.board.turn == chess.WHITE else 8)
            for o, p in list(self.objects.items()):
                if o != obj and _square_of(p) == taken:
                    del self.objects[o]
            if self.board.is_castling(move):
                rank = "1" if self.board.turn == chess.WHITE else "8"
                kingside = chess.square_file(move.to_square) == 6
                rook_from, rook_to = ("h" if kingside else "a") + rank, ("f" if kingside else "d") + rank
                rook = next(o for o, p in self.objects.items() if _square_of(p) == chess.parse_square(rook_from))
                self.pending = {"user": user, "object": rook, "square": rook_to}
                out.append((user, TaskMsg(object=rook, target=(*square_centre(rook_to), 0.0))))
            self.sans.append(self.board.san(move))
            self.board.push(move)
        self.objects[obj] = square_centre(dst)
        self.phase[user], self.holding[user], self.move[user] = Phase.IDLE, None, None
        out = out + [(None, self.state())] if self.task_first else [(None, self.state())] + out
        if self.board.is_game_over():
            self.done = True
            done = SessionDoneMsg(ended_at="2025-01-01T00:00:00+00:00", completion_time_s=1.0, reset_rate=0.0,
                                  users={u: UserFigures(moves=0, redirections=0, resets=0, reset_rate=0.0,
                                                        hand_distance_m=0.0) for u in USERS.values()},
                                  game=self.status())
            out.append((None, done))
        return out


def run(server: StandIn, bots: dict[str, ChessBot], plies: int | None = None,
        max_frames: int = 200_000) -> dict[str, list]:
    """Every bot says hello; frames go round (through JSON) until nobody has anything to send (or
    ``plies`` are played and nothing is pending). Returns what each user received."""
    heard: dict[str, list] = {u: [] for u in bots}
    queue = deque((u, b.hello()) for u, b in bots.items())
    for _ in range(max_frames):
        if not queue or (plies is not None and len(server.sans) >= plies and server.pending is None):
            return heard
        user, step = queue.popleft()
        msg = parse_client(step.message.model_dump_json(exclude_none=True))
        bots[user].sent(step)
        for to, answer in server.handle(user, msg):
            for u in ([to] if to else list(bots)):
                got = parse_server(answer.model_dump_json())
                heard[u].append(got)
                queue.extend((u, s) for s in bots[u].receive(got))
    raise AssertionError("the game did not end")


def bots_for(white, black, **kw) -> dict[str, ChessBot]:
    return {"u1": ChessBot("u1", "token-u1", white, **kw), "u2": ChessBot("u2", "token-u2", black, **kw)}


def offline(white, black, board: chess.Board | None = None, max_plies: int = 2000) -> list[str]:
    """The game two players play with no bot and no wire: the SANs (python-chess's game-over rules)."""
    board = board or chess.Board()
    sans = []
    while not board.is_game_over() and len(sans) < max_plies:
        player = white if board.turn == chess.WHITE else black
        move = player.choose(chess.Board(board.fen()))  # as a bot sees it: from the FEN, no history
        sans.append(board.san(move))
        board.push(move)
    return sans


class Fixed:
    """A player that plays the UCI moves it is given, in order, then the first legal move by UCI."""

    name = "fixed"

    def __init__(self, *uci: str) -> None:
        self.moves = list(uci)

    def choose(self, board):
        if self.moves:
            return chess.Move.from_uci(self.moves.pop(0))
        return min(board.legal_moves, key=chess.Move.uci)

    def close(self):
        pass


def _steps(bot: ChessBot, msg) -> list:
    return [s.message for s in bot.receive(parse_server(msg.model_dump_json()))]


# --- the bot ---------------------------------------------------------------------------------

@pytest.mark.parametrize("square, origin", [(0.12, None), (0.10, (0.3, 0.45))])
@pytest.mark.parametrize("source", ["game", "fitted"])
def test_the_board_the_bot_sees_is_the_scenes(source, square, origin):
    spec = chess_free_scene(square, origin)
    scene = public_scene(spec)
    if source == "fitted":  # no [game] table: fitted to the pieces' starting squares
        scene.pop("game")
    geo = BoardGeometry.from_scene(scene)
    for sq in chess.SQUARES:
        assert geo.centre(sq) == pytest.approx(spec.game.centre(sq), abs=1e-6)
        assert geo.square_at(*spec.game.centre(sq)) == sq
    assert geo.square_at(0.05, 0.05) is None  # off the board
    assert geo.square_at(spec.game.origin[0] + square, spec.game.origin[1] + square) is None  # on a corner
    with pytest.raises(ChessBotError, match="no chess board"):
        BoardGeometry.from_scene({"objects": [{"id": "R1", "position": [0.1, 0.1]}]})


def test_it_picks_only_on_its_turn_once_per_position_and_places_at_the_square_centre():
    server = StandIn()
    bot = ChessBot("u2", "token-u2", RandomPlayer(0))
    assert _steps(bot, server.welcome("u2")) == []
    assert _steps(bot, server.state()) == []  # white to move: black waits
    server.board.push_san("e4")
    server.objects["wPe2"] = square_centre("e4")
    picks = [m for m in _steps(bot, server.state()) if isinstance(m, PickMsg)]
    assert len(picks) == 1 and picks[0].object.startswith("b")
    assert _steps(bot, server.state()) == []  # the same position again: no second move
    src = _square_of(START[picks[0].object])
    steps = _steps(bot, server._plan("pick", picks[0].object, START[picks[0].object]))
    place = next(m for m in steps if isinstance(m, PlaceMsg))
    assert isinstance(steps[-2], GrabbedMsg) and steps[-1] is place
    move = chess.Move(src, _square_of(place.target))
    assert move in server.board.legal_moves and bot.played == [server.board.san(move)]
    assert place.target[:2] == pytest.approx(square_centre(chess.square_name(move.to_square)), abs=1e-9)
    assert place.promotion is None


def test_two_random_bots_play_the_game_the_players_play_offline():
    server = StandIn()
    bots = bots_for(RandomPlayer(11), RandomPlayer(12))
    heard = run(server, bots)
    assert server.done and server.sans == offline(RandomPlayer(11), RandomPlayer(12))
    assert bots["u1"].played == server.sans[0::2] and bots["u2"].played == server.sans[1::2]
    for user, msgs in heard.items():  # each stops at session_done: nothing comes from it after
        assert isinstance(msgs[-1], SessionDoneMsg) and bots[user].finished is not None
        assert bots[user].receive(server.state()) == []
    # every pick was of the picker's colour, in a position with its colour to move, and one per position
    assert all(obj[0] == ("w" if u == "u1" else "b") for u, obj, _ in server.picks)
    assert all(chess.Board(fen).turn == (chess.WHITE if u == "u1" else chess.BLACK) for u, _, fen in server.picks)
    assert len({fen for _, _, fen in server.picks}) == len(server.picks) == len(server.sans)


@pytest.mark.parametrize("pgn", MATES, ids=lambda p: p.name)
def test_replay_bots_play_the_known_mates_through_the_server_castling_included(pgn):
    game = read_game(pgn)
    server = StandIn()
    run(server, bots_for(ReplayPlayer(pgn), ReplayPlayer(pgn)))
    board = game.board()
    expected = []
    for m in game.mainline_moves():
        expected.append(board.san(m))
        board.push(m)
    assert server.sans == expected and server.board.fen() == KNOWN_FINAL[pgn.name]
    # each castling is the king's placement, then the rook's (as its task said): one placement more each
    places = iter(server.places)
    for ply, san in enumerate(expected):
        user, obj, _, _ = next(places)
        assert user == ("u1" if ply % 2 == 0 else "u2")
        if san.startswith("O-O"):
            rank = "1" if ply % 2 == 0 else "8"
            rook_user, rook, to, _ = next(places)
            assert obj[1] == "K" and (rook_user, rook[1]) == (user, "R")
            assert chess.square_name(_square_of(to)) == ("f" if san == "O-O" else "d") + rank
    assert next(places, None) is None


@pytest.mark.parametrize("task_first", [False, True], ids=["state-first", "task-first"])
def test_it_answers_the_castling_rooks_task_once_and_waits_while_pending(task_first):
    board = chess.Board("r3k2r/pppq1ppp/2npbn2/2b1p3/2B1P3/2NPBN2/PPPQ1PPP/R3K2R w KQkq - 0 8")
    objects = {"wKe1": square_centre("e1"), "wRh1": square_centre("h1"), "wRa1": square_centre("a1"),
               "bKe8": square_centre("e8"), "bRh8": square_centre("h8")}
    for sq in chess.SQUARES:  # the rest: a stand-in object per piece, named by colour, kind and square
        piece = board.piece_at(sq)
        name = chess.square_name(sq)
        if piece and not any(abs(p[0] - square_centre(name)[0]) < 1e-9 and abs(p[1] - square_centre(name)[1]) < 1e-9
                             for p in objects.values()):
            objects[("w" if piece.color else "b") + piece.symbol().upper() + name] = square_centre(name)
    server = StandIn(board, objects, task_first=task_first)
    bots = bots_for(Fixed("e1g1"), Fixed("e8c8"))
    run(server, bots, plies=2)
    assert server.sans == ["O-O", "O-O-O"]
    placed = [(u, o, chess.square_name(_square_of(t))) for u, o, t, _ in server.places]
    assert placed == [("u1", "wKe1", "g1"), ("u1", "wRh1", "f1"), ("u2", "bKe8", "c8"), ("u2", "bRa8", "d8")]
    assert server.objects["wRh1"] == square_centre("f1") and server.pending is None
    # the rook is moved once, though both its task and the state that names it pending ask for it
    assert [p[1] for p in server.picks] == ["wKe1", "wRh1", "bKe8", "bRa8"]


def test_a_promotion_says_its_piece():
    board = chess.Board("8/P6k/8/8/8/8/8/K7 w - - 0 1")
    objects = {"wPa2": square_centre("a7"), "wKe1": square_centre("a1"), "bKe8": square_centre("h7")}
    server = StandIn(board, objects)
    bot = ChessBot("u1", "token-u1", Fixed("a7a8n"))
    _steps(bot, server.welcome("u1"))
    pick = _steps(bot, server.state())
    assert [m.object for m in pick if isinstance(m, PickMsg)] == ["wPa2"]
    place = [m for m in _steps(bot, server._plan("pick", "wPa2", objects["wPa2"])) if isinstance(m, PlaceMsg)]
    assert len(place) == 1 and place[0].promotion == "n" and _square_of(place[0].target) == chess.A8
    assert bot.played == ["a8=N"]
    # through the stand-in, the position gets the knight
    server2 = StandIn(chess.Board("8/P6k/8/8/8/8/8/K7 w - - 0 1"), objects)
    run(server2, {"u1": ChessBot("u1", "t", Fixed("a7a8r")), "u2": ChessBot("u2", "t", Fixed("h7g6"))}, plies=2)
    assert server2.sans[:2] == ["a8=R", "Kg6"] and server2.board.piece_at(chess.A8) == chess.Piece.from_symbol("R")


def test_a_reconnected_bot_places_the_piece_its_user_holds():
    server = StandIn()
    bot = ChessBot("u1", "token-u1", RandomPlayer(0))
    server.phase["u1"], server.holding["u1"] = Phase.HOLDING, "wNg1"
    _steps(bot, server.welcome("u1"))
    steps = _steps(bot, server.state())
    assert len(steps) == 1 and isinstance(steps[0], PlaceMsg)
    assert chess.square_name(_square_of(steps[0].target)) in ("f3", "h3") and bot.played == ["Nf3"]


def test_a_reconnected_bot_holding_a_castling_rook_puts_it_on_the_rooks_square():
    server = StandIn(chess.Board("r3k2r/8/8/8/8/8/8/R4RK1 b kq - 1 1"),
                     {"wKe1": square_centre("g1"), "wRh1": square_centre("h1"), "wRa1": square_centre("a1"),
                      "bKe8": square_centre("e8"), "bRh8": square_centre("h8"), "bRa8": square_centre("a8")})
    server.pending = {"user": "u1", "object": "wRh1", "square": "f1"}  # the king is down, the rook in hand
    server.phase["u1"], server.holding["u1"] = Phase.HOLDING, "wRh1"
    bot = ChessBot("u1", "token-u1", RandomPlayer(0))
    _steps(bot, server.welcome("u1"))
    steps = _steps(bot, server.state())
    assert len(steps) == 1 and isinstance(steps[0], PlaceMsg) and _square_of(steps[0].target) == chess.F1
    assert _steps(bot, TaskMsg(object="wRh1", target=(*square_centre("f1"), 0.0))) == []  # not moved twice


def test_a_position_that_disagrees_with_the_scene_is_a_clear_error():
    server = StandIn()
    server.objects.pop("wPe2")  # the position has a pawn on e2, the scene no piece there
    bot = ChessBot("u1", "token-u1", Fixed("e2e4"))
    _steps(bot, server.welcome("u1"))
    with pytest.raises(ChessBotError, match="0 objects stand on e2"):
        _steps(bot, server.state())
    bad = ChessBot("u1", "token-u1", Fixed("e2e5"))
    _steps(bad, server.welcome("u1"))
    with pytest.raises(ChessBotError, match="not a legal move"):
        _steps(bad, StandIn().state())


# --- the players -----------------------------------------------------------------------------

def test_the_random_player_is_the_same_for_a_seed_and_another_for_another():
    a, b, c = offline(RandomPlayer(5), RandomPlayer(6), max_plies=40), \
        offline(RandomPlayer(5), RandomPlayer(6), max_plies=40), offline(RandomPlayer(7), RandomPlayer(6), max_plies=40)
    assert a == b and a != c
    board = chess.Board()
    assert RandomPlayer(1).choose(board) in board.legal_moves


def test_the_skill_rule_is_seeded_and_plays_the_best_line_when_the_rest_are_far_worse():
    import random
    scores = [50, 40, 30, -20]
    picks = [skill_pick(scores, 3, random.Random(9)) for _ in range(3)]
    assert picks[0] == picks[1] == picks[2]
    many = {skill_pick(scores, 0, r) for r in [random.Random(s) for s in range(50)]}
    assert len(many) > 1  # weak: not always the best line
    assert {skill_pick([0, -5000, -5000], 20, random.Random(s)) for s in range(50)} == {0}


def test_the_engine_player_without_an_engine_says_so_once_and_plays_at_random():
    said: list[str] = []
    player = EnginePlayer(seed=4, path="/nonexistent/stockfish", say=said.append)
    assert len(said) == 1 and "playing at random" in said[0]
    assert offline(player, RandomPlayer(1), max_plies=20) == offline(RandomPlayer(4), RandomPlayer(1), max_plies=20)
    assert len(said) == 1
    player.close()


@pytest.mark.skipif(find_stockfish() is None, reason="Stockfish is not installed (apt-get install stockfish)")
def test_the_engine_player_is_the_same_for_a_seed():
    games = []
    for _ in range(2):
        w, b = EnginePlayer(skill=2, depth=3, seed=1), EnginePlayer(skill=2, depth=3, seed=2)
        try:
            assert w.engine is not None
            games.append(offline(w, b, max_plies=16))
        finally:
            w.close()
            b.close()
    assert games[0] == games[1] and len(games[0]) == 16


def test_the_replay_player_leaves_the_game_when_the_opponent_does():
    pgn = next(p for p in GAMES if p.name == "opera-1858.pgn")
    said: list[str] = []
    player = ReplayPlayer(pgn, say=said.append)
    board = chess.Board()
    assert player.choose(board) == chess.Move.from_uci("e2e4")
    board.push_uci("e2e4")
    board.push_uci("d7d5")  # not the game's e5
    move = player.choose(chess.Board(board.fen()))
    assert move in board.legal_moves and len(said) == 1 and "ply 3" in said[0]
    board.push(move)
    board.push(next(iter(board.legal_moves)))
    player.choose(board)
    assert len(said) == 1  # said once


def test_make_player_reads_each_kind_and_refuses_others(tmp_path):
    assert isinstance(make_player("random", 3), RandomPlayer)
    assert isinstance(make_player(f"replay:{GAMES[0]}#0"), ReplayPlayer)
    for bad in ("randum", "engine:x", "replay:", f"replay:{GAMES[0]}#x"):
        with pytest.raises(ValueError, match="player"):
            make_player(bad)
    (tmp_path / "bad.pgn").write_text("1. e4 e5 2. Ke3 *\n")
    with pytest.raises(GameFileError, match="bad.pgn: game 0"):
        ReplayPlayer(tmp_path / "bad.pgn")
    with pytest.raises(GameFileError, match="game 3: the file has 1 game"):
        ReplayPlayer(GAMES[0], 3)
    with pytest.raises(GameFileError, match="cannot read"):
        ReplayPlayer(tmp_path / "missing.pgn")
    (tmp_path / "binary.pgn").write_bytes(b"\xff\xfe\x00[Event")
    with pytest.raises(GameFileError, match="binary.pgn: not a UTF-8 text file"):
        ReplayPlayer(tmp_path / "binary.pgn")
    with pytest.raises(GameFileError, match="counted from 0"):
        ReplayPlayer(GAMES[0], -1)
    with pytest.raises(TypeError, match="free_moves"):
        ChessBot("u1", "t", RandomPlayer(0), free_moves=[("wPe2", (0.0, 0.0))])


# --- the shipped games -----------------------------------------------------------------------

def test_the_known_mates_are_legal_and_end_where_the_literature_says():
    assert len(MATES) == len(KNOWN_FINAL) and len(GAMES) > len(MATES)
    for pgn in MATES:
        game = read_game(pgn)
        board = game.board()
        for move in game.mainline_moves():
            assert move in board.legal_moves
            board.push(move)
        assert board.fen() == KNOWN_FINAL[pgn.name], pgn.name
        assert board.is_checkmate() and board.result() == game.headers["Result"] == "1-0"
        assert int(game.headers["Date"][:4]) < 1900  # 19th century: public domain


def test_the_opera_game_is_the_chess_scenes_script():
    board = read_game(next(p for p in GAMES if p.name == "opera-1858.pgn")).board()
    game = read_game(next(p for p in GAMES if p.name == "opera-1858.pgn"))
    ucis = [m.uci() for m in game.mainline_moves()]
    assert [u.split("+")[0] for u in OPERA_GAME] == ucis
    assert board.fen() == chess.STARTING_FEN
