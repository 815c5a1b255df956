"""The simulator's chess players (server/study/simulator/chess_movers.py) are twins of the clients' players
(clients/chess_players.py): the same moves on the same seeds; and unlike those, they never fall back to random."""

from __future__ import annotations

import inspect
import random
from pathlib import Path

import chess
import chess.pgn
import pytest

from pihr.clients import chess_players as clients
from pihr.server import stockfish
from pihr.server.study.simulator import chess_movers as movers
from pihr.server.study.simulator import chess_run
from pihr.server.study.simulator.runner import SimulationError
from tests.support.stockfish import needs_stockfish

ROOT = Path(__file__).resolve().parents[2]
GAMES = sorted((ROOT / "config/games").glob("*.pgn"))



def mainline(path: Path) -> list[str]:
    with path.open(encoding="utf-8") as f:
        return [m.uci() for m in chess.pgn.read_game(f).mainline_moves()]


def test_chess_run_still_exports_the_random_mover_and_side_seed():
    assert chess_run.RandomMover is movers.RandomMover and chess_run.side_seed is movers.side_seed


def test_engine_defaults_are_the_client_players():
    params = inspect.signature(clients.EnginePlayer).parameters
    assert (params["skill"].default, params["depth"].default, params["lines"].default) == \
        (movers.ENGINE_SKILL, movers.ENGINE_DEPTH, movers.ENGINE_LINES)


@pytest.mark.parametrize("seed", [0, 7])
def test_random_mover_is_the_client_random_player(seed):
    ours, theirs, board = movers.RandomMover(seed), clients.RandomPlayer(seed), chess.Board()
    for _ in range(30):
        move = ours.choose(board)
        assert move == theirs.choose(board)
        board.push(move)
    assert len(board.move_stack) == 30


def test_skill_pick_is_the_client_skill_pick():
    gen = random.Random(1)
    picked = set()
    for _ in range(300):
        scores = sorted((gen.randrange(-400, 400) for _ in range(gen.randrange(1, 6))), reverse=True)
        skill, seed = gen.randrange(0, 21), gen.randrange(1000)
        ours = movers.skill_pick(scores, skill, random.Random(seed))
        assert ours == clients.skill_pick(scores, skill, random.Random(seed))
        picked.add(ours)
    assert len(picked) > 1  # the rule does not always take the best line: the comparison above means something


def engine_game(make, seed: int, plies: int) -> list[str]:
    """``plies`` plies between two players made by ``make(side_seed)``, closed after."""
    players = {side: make(movers.side_seed(seed, i)) for i, side in enumerate((chess.WHITE, chess.BLACK))}
    board = chess.Board()
    try:
        while len(board.move_stack) < plies and not board.is_game_over():
            board.push(players[board.turn].choose(board))
    finally:
        for p in players.values():
            p.close()
    return [m.uci() for m in board.move_stack]


@needs_stockfish
@pytest.mark.parametrize("skill", [0, 3])
def test_engine_mover_is_the_client_engine_player(skill):
    games = set()
    for seed in (0, 1):
        ours = engine_game(lambda s: movers.EngineMover(s, skill, 4), seed, 10)
        theirs = engine_game(lambda s: clients.EnginePlayer(skill=skill, depth=4, seed=s, say=pytest.fail), seed, 10)
        assert ours == theirs and len(ours) == 10
        games.add(tuple(ours))
    assert len(games) == 2  # the seed matters, so the two players' generators agree, not only their engines


@needs_stockfish
def test_one_engine_serves_both_sides_as_two_would():
    sides = movers.make_sides("engine", 4, depth=4)
    try:
        assert sides.movers[chess.WHITE].engine is sides.movers[chess.BLACK].engine
        board = chess.Board()
        for _ in range(6):
            board.push(sides.choose(board))
    finally:
        sides.close()
    assert [m.uci() for m in board.move_stack] == engine_game(lambda s: movers.EngineMover(s, depth=4), 4, 6)


def test_no_stockfish_is_an_error_not_random_moves(monkeypatch, tmp_path):
    monkeypatch.setattr(stockfish.shutil, "which", lambda name: None)
    monkeypatch.setattr(stockfish, "DEBIAN", tmp_path / "stockfish")
    for make in (movers.find_stockfish, lambda: movers.EngineMover(0), lambda: movers.make_sides("engine", 0)):
        with pytest.raises(SimulationError, match="apt-get install stockfish"):
            make()


def test_engine_settings_are_checked():
    with pytest.raises(SimulationError, match="skill must be 0 to 20"):
        movers.make_sides("engine", 0, skill=21)
    with pytest.raises(SimulationError, match="depth"):
        movers.check_engine(3, 0)


@pytest.mark.parametrize("path", GAMES, ids=lambda p: p.stem)
def test_replay_mover_is_the_client_replay_player_until_the_game_ends(path):
    ours, theirs = movers.ReplayMover(path), clients.ReplayPlayer(path, say=pytest.fail)
    board = chess.Board()
    while (move := ours.choose(board)) is not None:
        assert move == theirs.choose(board)
        board.push(move)
    assert [m.uci() for m in board.move_stack] == mainline(path)
    with path.open(encoding="utf-8") as f:
        assert ours.result == chess.pgn.read_headers(f)["Result"] != "*"


def test_shipped_games_are_counted_in_name_order():
    games = movers.pgn_games()
    assert [p.name for p, _ in games] == [p.name for p in GAMES] and all(i == 0 for _, i in games)
    assert len(GAMES) == 21


def test_a_replay_refuses_a_position_not_of_its_game():
    mover = movers.ReplayMover(GAMES[0])
    board = chess.Board()
    board.push(next(m for m in board.legal_moves if m != mover.moves[0]))  # any first move but the game's
    with pytest.raises(SimulationError, match=f"{GAMES[0].name}: game 0: at ply 2 the position is not the game's"):
        mover.choose(board)


def test_bad_pgn_files_are_clear_errors(tmp_path):
    two = tmp_path / "two.pgn"
    two.write_text('[Result "*"]\n\n1. e4 e5 *\n\n[Result "1/2-1/2"]\n\n1. d4 d5 2. c4 1/2-1/2\n')
    assert movers.pgn_games(two) == [(two, 0), (two, 1)]
    second = movers.ReplayMover(two, 1)
    assert [m.uci() for m in second.moves] == ["d2d4", "d7d5", "c2c4"] and second.result == "1/2-1/2"
    with pytest.raises(SimulationError, match="two.pgn: game 2: the file has 2 game"):
        movers.ReplayMover(two, 2)
    illegal = tmp_path / "illegal.pgn"
    illegal.write_text("1. e4 e5 2. Ke3 *\n")
    with pytest.raises(SimulationError, match="illegal.pgn: game 0: .*Ke3"):
        movers.ReplayMover(illegal)
    empty = tmp_path / "empty.pgn"
    empty.write_text("")
    with pytest.raises(SimulationError, match="empty.pgn: no game in the file"):
        movers.pgn_games(empty)
    with pytest.raises(SimulationError, match="missing.pgn: cannot read"):
        movers.pgn_games(tmp_path / "missing.pgn")


def test_sides_by_kind(tmp_path):
    with pytest.raises(SimulationError, match="players 'human': choose from random, engine, replay"):
        movers.make_sides("human", 0)
    random_sides = movers.make_sides("random", 2)
    assert random_sides.record == {"players": "random"}
    assert random_sides.movers[chess.WHITE].rng.random() == random.Random(movers.side_seed(2, 0)).random()
    for seed in range(5):
        sides = movers.make_sides("replay", seed)
        assert sides.record == {"players": "replay", "source": GAMES[seed % len(GAMES)].name, "source_game": 0}


HEADERS = ("Event", "Site", "Date", "Round", "White", "Black", "Result", "Annotator")
"""The seven-tag roster and the Annotator line that says why the score is public domain."""


def score_problems(path: Path) -> list[str]:
    """What is wrong with the first game of ``path`` as a shipped score (empty where nothing is): it parses
    cleanly, every move is legal, its headers are all there, its Annotator names the year the score became public
    domain (the Date's year, also the file's name's end), and its Result agrees with the final position (the
    mated side lost; a position that ended the game otherwise is a draw)."""
    with path.open(encoding="utf-8") as f:
        game = chess.pgn.read_game(f)
    if game is None:
        return ["no game"]
    problems = [f"parse: {e}" for e in game.errors]
    problems += [f"header {h} missing" for h in HEADERS if not game.headers.get(h, "").strip()]
    year = game.headers.get("Date", "")[:4]
    if not year.isdigit() or f"public domain ({year})" not in game.headers.get("Annotator", ""):
        problems.append(f"Annotator does not say public domain ({year})")
    if not path.stem.endswith(f"-{year}"):
        problems.append(f"file name does not end with the game's year {year}")
    board = game.board()
    for ply, move in enumerate(game.mainline_moves(), 1):
        if move not in board.legal_moves:
            problems.append(f"ply {ply}: {move.uci()} is illegal")
            break
        board.push(move)
    result = game.headers.get("Result")
    if board.ply() == 0:
        problems.append("no moves")
    elif result not in ("1-0", "0-1", "1/2-1/2"):
        problems.append(f"Result {result!r} is not a finished game's")
    elif board.is_checkmate() and result != ("0-1" if board.turn == chess.WHITE else "1-0"):
        problems.append(f"the game ends in mate but the Result is {result}")
    elif not board.is_checkmate() and board.is_game_over() and result != "1/2-1/2":
        problems.append(f"the game ends drawn ({board.outcome().termination.name}) but the Result is {result}")
    return problems


@pytest.mark.parametrize("path", GAMES, ids=lambda p: p.stem)
def test_every_shipped_game_is_a_clean_public_domain_score(path):
    assert score_problems(path) == []


def test_the_shipped_games_are_distinct_games():
    assert len({tuple(mainline(p)) for p in GAMES}) == len(GAMES)


def test_a_bad_score_is_reported(tmp_path):
    head = '[Event "E"]\n[Site "S"]\n[Date "1900.??.??"]\n[Round "?"]\n[White "W"]\n[Black "B"]\n'
    pd = '[Annotator "public domain (1900)"]\n'
    fools = "1. f3 e5 2. g4 Qh4#"
    cases = {
        "good-1900": (head + '[Result "0-1"]\n' + pd, f"{fools} 0-1", []),
        "wrong-winner-1900": (head + '[Result "1-0"]\n' + pd, f"{fools} 1-0", ["the game ends in mate"]),
        "unfinished-1900": (head + '[Result "*"]\n' + pd, "1. e4 e5 *", ["is not a finished game's"]),
        "illegal-1900": (head + '[Result "1-0"]\n' + pd, "1. e4 e5 2. Ke3 1-0", ["parse: "]),
        "no-annotator-1900": (head + '[Result "0-1"]\n', f"{fools} 0-1",
                              ["header Annotator missing", "Annotator does not say public domain (1900)"]),
        "wrong-year-1901": (head + '[Result "0-1"]\n' + pd, f"{fools} 0-1", ["file name does not end"]),
    }
    for stem, (headers, moves, expected) in cases.items():
        path = tmp_path / f"{stem}.pgn"
        path.write_text(f"{headers}\n{moves}\n", encoding="utf-8")
        problems = score_problems(path)
        assert len(problems) == len(expected) and all(p.startswith(e) or e in p for p, e in zip(problems, expected)), \
            (stem, problems)
