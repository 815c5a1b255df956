"""The ``chess-engine`` task model's temperature (docs/chess.md), fitted to the shipped master games' moves.

Each position of each game in config/games/*.pgn (its first ``--plies``) is scored as the model scores it
(``server.stockfish.EngineScores``: depth 1, the best 8 lines, a move past them at the least score), and the
game's move is scored by its log-likelihood under exp(score / T), normalised over the legal moves. Per T of a
grid: the mean log-likelihood over all moves; and a k-fold check, the best T on the other folds' games.
The temperature is fitted to the moves the masters made, not to the resets the study counts.

    python bench/chess_temperature.py [--plies 80] [--folds 3] [--json runs/bench/chess-temperature.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import chess.pgn
import numpy as np

from pihr.server.stockfish import EngineScores
from pihr.server.study.simulator.chess_movers import pgn_games

GRID = (25.0, 35.0, 50.0, 70.0, 100.0, 150.0, 200.0, 300.0)


def log_likelihood(rows: list[tuple[np.ndarray, int]], t: float) -> float:
    """Σ over (scores of the legal moves, index of the move made) of log softmax(scores / t)[index]."""
    total = 0.0
    for x, i in rows:
        z = np.asarray(x, dtype=float) / t
        z -= z.max()
        total += float(z[i] - np.log(np.exp(z).sum()))
    return total


def best(rows: list[tuple[np.ndarray, int]], grid=GRID) -> float:
    """The grid's temperature of the highest log-likelihood (the lower of ties)."""
    return max(grid, key=lambda t: (log_likelihood(rows, t), -t))


def folds(games: list[list[tuple[np.ndarray, int]]], k: int, grid=GRID) -> list[float]:
    """Per fold f (the games whose index is f mod k), the best temperature on the other folds' moves."""
    return [best([r for i, g in enumerate(games) if i % k != f for r in g], grid) for f in range(k)]


def score_games(scores, plies: int) -> tuple[list[str], list[list[tuple[np.ndarray, int]]]]:
    """Per shipped game (``pgn_games``' order, the replays' seeds), (legal moves' scores, the move's index)."""
    names, games = [], []
    for path, index in pgn_games():
        with open(path, encoding="utf-8") as f:
            for _ in range(index):
                chess.pgn.read_game(f)
            game = chess.pgn.read_game(f)
        board, rows = game.board(), []
        for move in list(game.mainline_moves())[:plies]:
            legal = list(board.legal_moves)
            got = scores(board)
            least = min(got.values())
            rows.append((np.array([got.get(m, least) for m in legal]), legal.index(move)))
            board.push(move)
        names.append(path.name)
        games.append(rows)
    return names, games


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plies", type=int, default=80, help="moves per game looked at (the study's max plies)")
    p.add_argument("--folds", type=int, default=3)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    scores = EngineScores.open()
    if scores is None:
        print("chess_temperature: needs Stockfish (apt-get install stockfish)", file=sys.stderr)
        return 2
    try:
        names, games = score_games(scores, args.plies)
    finally:
        scores.close()
    rows = [r for g in games for r in g]
    mean = {t: log_likelihood(rows, t) / len(rows) for t in GRID}
    by_fold = folds(games, args.folds)
    print(f"{len(names)} games, {len(rows)} moves; mean log-likelihood of the move made, per temperature (cp):")
    for t, v in mean.items():
        print(f"  {t:6.0f}  {v:8.4f}")
    print(f"  alike   {float(np.mean([-np.log(len(x)) for x, _ in rows])):8.4f}")
    print(f"best: {best(rows):g} cp; per fold (fitted on the other {args.folds - 1}): {', '.join(f'{t:g}' for t in by_fold)}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"games": names, "moves": len(rows), "mean_log_likelihood": mean,
                                         "best": best(rows), "folds": by_fold}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
