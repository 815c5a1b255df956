"""Random chess games in the simulator (server/study/simulator/chess_run.py, docs/chess.md)."""

from __future__ import annotations

import json
from pathlib import Path

import chess
import pytest

from pihr.clients.chess_players import RandomPlayer
from pihr.server.cli import main
from pihr.server.scenes.scene_file import load_scene
from pihr.server.study.simulator import RunConfig
from pihr.server.study.simulator.chess_run import RandomMover, run_chess, side_seed
from pihr.server.study.simulator.runner import SimulationError

ROOT = Path(__file__).resolve().parents[2]
SCENE = ROOT / "config/scenes/chess-free.toml"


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


def test_bench_quick_run(tmp_path, capsys):
    from pihr.bench import chess_study as bench
    out = tmp_path / "chess.json"
    assert bench.main(["--games", "2", "--max-plies", "4", "--workers", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    conditions = doc["summary"]["conditions"]
    assert list(conditions) == list(bench.CONDITIONS)
    assert all(c["games"] == 2 and c["plies_mean"] == 4 for c in conditions.values())
    assert "vs_pihr" not in conditions[bench.REFERENCE]["reset_rate"]
    for name, goal in doc["summary"]["goal"].items():
        met = (goal["fewer_resets_than_pihr"] or 0) >= 0.2 and (goal["fewer_resets_than_expected_uniform"] or 0) >= 0.1 \
            and goal["pooled_warm_p99_ms"] <= bench.P99_GOAL_MS
        assert goal["met"] == met, name
    text = capsys.readouterr().out
    for name, goal in doc["summary"]["goal"].items():
        line = next(ln for ln in text.splitlines() if ln.startswith(f"goal, {name}:"))
        assert line.endswith("MET" if goal["met"] else "NOT met")
