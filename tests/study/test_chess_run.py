"""Chess games in the simulator (server/study/simulator/chess_run.py, docs/chess.md): random, engine and
replayed games."""

from __future__ import annotations

import json
from pathlib import Path

import chess
import chess.pgn
import pytest

from pihr.clients.chess_players import EnginePlayer, RandomPlayer
from pihr.server import stockfish
from pihr.server.cli import main
from pihr.server.scenes.scene_file import load_scene
from pihr.server.study.simulator import RunConfig
from pihr.server.study.simulator import chess_movers as movers
from pihr.server.study.simulator.chess_run import RandomMover, run_chess, run_games, side_seed
from pihr.server.study.simulator.runner import SimulationError
from tests.support.stockfish import needs_stockfish

ROOT = Path(__file__).resolve().parents[2]
SCENE = ROOT / "config/scenes/chess-free.toml"
GAMES = sorted((ROOT / "config/games").glob("*.pgn"))
RECORD = ("game", "decisions", "resets", "reset_rate", "hand_distance_per_move_m", "users", "plies", "result")



def mainline(path: Path) -> tuple[list[str], str]:
    """A PGN file's first game: its moves (UCI) and its result."""
    with path.open(encoding="utf-8") as f:
        game = chess.pgn.read_game(f)
    return [m.uci() for m in game.mainline_moves()], game.headers["Result"]


def legal(ucis: list[str]) -> chess.Board:
    """The board after ``ucis`` from the start, every move checked legal."""
    board = chess.Board()
    for uci in ucis:
        move = chess.Move.from_uci(uci)
        assert move in board.legal_moves, (uci, board.fen())
        board.push(move)
    return board


@pytest.fixture(scope="module")
def spec():
    return load_scene(SCENE)


def client_game(seed: int, plies: int) -> list[str]:
    """The game two ``clients.chess_players.RandomPlayer`` play, seeded as the simulator seeds its sides."""
    board = chess.Board()
    players = {chess.WHITE: RandomPlayer(side_seed(seed, 0)), chess.BLACK: RandomPlayer(side_seed(seed, 1))}
    while len(board.move_stack) < plies and not board.is_game_over(claim_draw=False):
        board.push(players[board.turn].choose(board))
    return [m.uci() for m in board.move_stack]


def castling_seed(plies: int = 40, tries: int = 200) -> tuple[int, int]:
    """A game seed whose first ``plies`` plies castle, and the ply that does (searched, not hard-coded)."""
    for seed in range(tries):
        board = chess.Board()
        movers = {chess.WHITE: RandomMover(side_seed(seed, 0)), chess.BLACK: RandomMover(side_seed(seed, 1))}
        while len(board.move_stack) < plies and not board.is_game_over(claim_draw=False):
            move = movers[board.turn].choose(board)
            if board.is_castling(move):
                return seed, len(board.move_stack)
            board.push(move)
    raise AssertionError(f"no seed below {tries} castles in its first {plies} plies")


def test_short_game_runs_with_legal_plans(spec):
    config = RunConfig(method="pihr", strategy="weighted", check_legal=True)
    r = run_chess(spec, config, seed=3, max_plies=12)
    assert r["plies"] == 12 and r["result"] == "*"
    assert r["game"] == client_game(3, 12)
    # One pick and one place decision per piece carried (a castling's rook is a move of its own).
    assert r["moves"] >= 12
    assert r["decision_ms"]["decisions"] == 2 * r["moves"]
    assert {u for u in r["users"]} == {"u1", "u2"}
    assert 0.0 <= r["reset_rate"] <= 1.0


def test_same_seed_same_record(spec):
    config = RunConfig(method="expected", task_model="chess")
    a, b = (run_chess(spec, config, seed=5, max_plies=12) for _ in range(2))
    for key in ("game", "decisions", "resets", "reset_rate", "hand_distance_per_move_m", "users", "plies"):
        assert a[key] == b[key], key
    other = run_chess(spec, config, seed=6, max_plies=12)
    assert other["game"] != a["game"]


@pytest.mark.parametrize("seed", [0, 7])
def test_server_player_equals_client_player(seed):
    ours, theirs = RandomMover(seed), RandomPlayer(seed)
    board = chess.Board()
    for _ in range(30):
        if board.is_game_over():
            break
        move = ours.choose(board)
        assert move == theirs.choose(board)
        board.push(move)
    assert len(board.move_stack) > 0


@pytest.mark.parametrize("seed", [1, 2])
def test_simulated_game_is_the_client_players_game(spec, seed):
    r = run_chess(spec, RunConfig(method="cc1"), seed=seed, max_plies=16)
    assert r["game"] == client_game(seed, 16)


def test_castling_rook_is_carried(spec):
    seed, ply = castling_seed()
    r = run_chess(spec, RunConfig(method="cc1"), seed=seed, max_plies=ply + 2)
    board = chess.Board()
    for uci in r["game"][:ply]:
        board.push_uci(uci)
    castle = chess.Move.from_uci(r["game"][ply])
    assert board.is_castling(castle)
    rank = chess.square_rank(castle.from_square)
    rook_from = chess.square(7 if board.is_kingside_castling(castle) else 0, rank)
    rook_id = next(o.id for o in spec.objects if o.id[2:] == chess.square_name(rook_from))
    # The rook was picked and placed (its own move), after the king, and the game went on past the castling.
    carried = [d[1] for d in r["decisions"]]
    assert rook_id in carried
    assert r["moves"] == r["plies"] + 1
    assert r["plies"] == ply + 2


def test_bad_runs_are_refused(spec):
    with pytest.raises(SimulationError, match="max_plies"):
        run_chess(spec, RunConfig(method="cc1"), seed=0, max_plies=0)
    with pytest.raises(SimulationError, match="no chess game"):
        run_chess(load_scene(ROOT / "config/scenes/paper-u-seed0.toml"), RunConfig(method="cc1"), seed=0)


def test_cli_plays_games(capsys, tmp_path):
    out = tmp_path / "chess.json"
    assert main(["simulate", "--scene", str(SCENE), "--game", "chess", "--games", "2", "--max-plies", "10",
                 "--methods", "cc1", "--workers", "1", "--no-progress", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2 games" in text and "cc1" in text and "Per user" in text
    doc = json.loads(out.read_text())
    assert [r["seed"] for r in doc["runs"]] == [0, 1]
    assert all(r["plies"] == 10 for r in doc["runs"])


def test_cli_refuses_a_game_scene_without_game():
    with pytest.raises(SystemExit, match="--game chess"):
        main(["simulate", "--scene", str(SCENE), "--seeds", "1", "--methods", "cc1", "--workers", "1",
              "--no-progress"])


@needs_stockfish
def test_engine_game_is_legal_repeatable_and_the_client_engine_players_game(spec):
    config = RunConfig(method="pihr", strategy="weighted", check_legal=True)
    a = run_chess(spec, config, seed=2, max_plies=8, players="engine", depth=4)
    b = run_chess(spec, config, seed=2, max_plies=8, players="engine", depth=4)
    for key in RECORD:
        assert a[key] == b[key], key
    assert a["players"] == "engine" and a["engine"] == {"skill": 3, "depth": 4, "lines": 4} and "source" not in a
    assert a["plies"] == 8 and a["result"] == "*" and a["decision_ms"]["decisions"] == 2 * a["moves"]
    legal(a["game"])
    players = {side: EnginePlayer(depth=4, seed=side_seed(2, i), say=pytest.fail)
               for i, side in enumerate((chess.WHITE, chess.BLACK))}
    board = chess.Board()
    try:
        while len(board.move_stack) < 8:
            board.push(players[board.turn].choose(board))
    finally:
        for p in players.values():
            p.close()
    assert a["game"] == [m.uci() for m in board.move_stack]


@needs_stockfish
def test_engine_games_in_worker_processes_are_the_serial_ones(spec):
    configs = [RunConfig(method="cc1")]
    serial = run_games(spec, configs, range(2), max_plies=6, workers=1, progress=False, players="engine", depth=3)
    pooled = run_games(spec, configs, range(2), max_plies=6, workers=2, progress=False, players="engine", depth=3)
    assert [r["game"] for r in pooled] == [r["game"] for r in serial]
    assert [r["decisions"] for r in pooled] == [r["decisions"] for r in serial]
    assert serial[0]["game"] != serial[1]["game"]


@needs_stockfish
def test_the_engine_is_closed_after_its_game_even_when_it_fails(spec, monkeypatch):
    closed = []
    real = movers.close_engine
    monkeypatch.setattr(movers, "close_engine", lambda e: (closed.append(e), real(e)))
    run_chess(spec, RunConfig(method="cc1"), seed=0, max_plies=2, players="engine", depth=2)
    assert len(closed) == 1

    def fail(self, board):
        raise SimulationError("the engine failed")

    monkeypatch.setattr(movers.EngineMover, "choose", fail)
    with pytest.raises(SimulationError, match="the engine failed"):
        run_chess(spec, RunConfig(method="cc1"), seed=0, max_plies=2, players="engine", depth=2)
    assert len(closed) == 2 and closed[0] is not closed[1]


@pytest.mark.parametrize("seed", [0, 1, 2, 4])
def test_replay_follows_the_pgn_exactly(spec, seed):
    path = GAMES[seed % len(GAMES)]
    moves, result = mainline(path)
    short = run_chess(spec, RunConfig(method="expected", task_model="chess", check_legal=True), seed, max_plies=10,
                      players="replay")
    assert short["game"] == moves[:10] and short["result"] == "*"
    assert short["players"] == "replay" and short["source"] == path.name and short["source_game"] == 0
    whole = run_chess(spec, RunConfig(method="cc1"), seed, max_plies=200, players="replay")
    assert whole["game"] == moves and whole["plies"] == len(moves) and whole["result"] == result
    again = run_chess(spec, RunConfig(method="cc1"), seed, max_plies=200, players="replay")
    for key in RECORD:
        assert whole[key] == again[key], key


def test_a_replay_ends_where_its_moves_end_with_the_pgn_result(spec, tmp_path):
    pgn = tmp_path / "draws.pgn"
    pgn.write_text('[Result "1/2-1/2"]\n\n1. e4 e5 2. Nf3 1/2-1/2\n\n[Result "0-1"]\n\n1. d4 d5 0-1\n')
    first = run_chess(spec, RunConfig(method="cc1"), 4, max_plies=80, players="replay", pgn=pgn)  # 4 % 2: game 0
    assert first["game"] == ["e2e4", "e7e5", "g1f3"] and first["result"] == "1/2-1/2"
    assert (first["source"], first["source_game"]) == ("draws.pgn", 0)
    second = run_chess(spec, RunConfig(method="cc1"), 1, max_plies=80, players="replay", pgn=pgn)
    assert second["game"] == ["d2d4", "d7d5"] and second["result"] == "0-1" and second["source_game"] == 1


def test_bad_kind_of_players_is_refused(spec):
    with pytest.raises(SimulationError, match="players 'humans': choose from random, engine, replay"):
        run_chess(spec, RunConfig(method="cc1"), seed=0, max_plies=4, players="humans")
    with pytest.raises(SimulationError, match="players 'humans'"):
        run_games(spec, [RunConfig(method="cc1")], range(1), max_plies=4, workers=1, progress=False, players="humans")


def test_cli_replays_each_pgn_game_once(capsys, tmp_path):
    out, n = tmp_path / "replay.json", len(GAMES)
    assert main(["simulate", "--scene", str(SCENE), "--game", "chess", "--players", "replay", "--games", str(n + 2),
                 "--max-plies", "6", "--methods", "cc1", "--workers", "1", "--no-progress", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "replays of config/games/*.pgn" in text
    assert f"{n} games (--games {n + 2} capped to the {n} PGN games)" in text
    doc = json.loads(out.read_text())
    assert doc["players"] == "replay" and [r["seed"] for r in doc["runs"]] == list(range(n))
    assert [r["source"] for r in doc["runs"]] == [p.name for p in GAMES]
    assert [r["game"] for r in doc["runs"]] == [mainline(p)[0][:6] for p in GAMES]


@needs_stockfish
def test_cli_plays_engine_games(capsys, tmp_path):
    out = tmp_path / "engine.json"
    assert main(["simulate", "--scene", str(SCENE), "--game", "chess", "--players", "engine", "--skill", "5",
                 "--depth", "3", "--games", "2", "--max-plies", "4", "--methods", "cc1", "--workers", "1",
                 "--no-progress", "--json", str(out)]) == 0
    assert "engine players (Stockfish skill 5, depth 3)" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["players"] == "engine" and doc["engine"] == {"skill": 5, "depth": 3}
    assert all(r["engine"]["skill"] == 5 and r["plies"] == 4 for r in doc["runs"])


def test_cli_refuses_bad_engine_settings_and_a_missing_engine(monkeypatch):
    args = ["simulate", "--scene", str(SCENE), "--game", "chess", "--players", "engine", "--games", "1",
            "--methods", "cc1", "--workers", "1", "--no-progress"]
    with pytest.raises(SystemExit, match="skill must be 0 to 20, not 30"):
        main([*args, "--skill", "30"])
    monkeypatch.setattr(stockfish.shutil, "which", lambda name: None)
    monkeypatch.setattr(stockfish, "DEBIAN", Path("/nonexistent/stockfish"))
    with pytest.raises(SystemExit, match="apt-get install stockfish"):
        main(args)
