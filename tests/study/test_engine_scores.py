"""The ``chess-engine`` task model's engine at the edge (``server.stockfish.EngineScores``, docs/design.md §11):
Stockfish's light score of the best legal moves, remembered per position; the simulator refuses the model without
Stockfish, and ``pihr serve`` says so and weighs the moves alike."""

from __future__ import annotations

import chess
import pytest

from pihr.server import stockfish
from pihr.server.cli import serve
from pihr.server.scenes.chess import chess_free_scene
from pihr.server.study.simulator import RunConfig
from pihr.server.study.simulator.chess_run import run_chess
from pihr.server.study.simulator.runner import SimulationError
from tests.support.stockfish import needs_stockfish


@needs_stockfish
def test_every_legal_move_is_scored_and_a_position_is_asked_once():
    scores = stockfish.EngineScores.open()
    try:
        board = chess.Board()
        first = scores(board)
        assert len(first) == stockfish.SCORE_LINES and set(first) <= set(board.legal_moves)  # the best 8 of 20
        assert all(abs(v) < 1000 for v in first.values())  # the start: no move wins or loses outright
        sent = []
        scores.engine.analyse = lambda *a, **k: sent.append(a) or []  # a second ask must not reach the engine
        assert scores(board) == first and not sent
        mate = chess.Board("6k1/5ppp/8/8/8/8/8/R5K1 w - - 0 1")
        del scores.engine.analyse
        got = scores(mate)
        assert got[chess.Move.from_uci("a1a8")] == max(got.values()) >= 9000  # the mate in one, as ±10 000
    finally:
        scores.close()


@needs_stockfish
def test_a_game_with_the_engine_model_is_the_same_game_twice():
    spec = chess_free_scene()
    config = RunConfig("expected", task_model="chess-engine")
    a, b = (run_chess(spec, config, 3, 10) for _ in range(2))
    assert a["plies"] == 10 and a["resets"] == b["resets"]
    assert a["decisions"] == b["decisions"]  # every prop and placement, with the engine's weights, again


def test_the_simulator_refuses_the_engine_model_without_stockfish(monkeypatch):
    monkeypatch.setattr(stockfish.EngineScores, "open", classmethod(lambda cls, depth=1: None))
    with pytest.raises(SimulationError, match="apt-get install stockfish"):
        run_chess(chess_free_scene(), RunConfig("expected", task_model="chess-engine"), 0, 4)


def test_serve_without_stockfish_says_so_and_weighs_the_moves_alike(monkeypatch, capsys):
    monkeypatch.setattr(stockfish.EngineScores, "open", classmethod(lambda cls, depth=1: None))
    assert serve.engine_scores("chess-engine") is None
    assert "Stockfish is not installed" in capsys.readouterr().err
    assert serve.engine_scores("chess") is None and capsys.readouterr().err == ""
