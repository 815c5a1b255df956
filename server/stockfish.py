"""Stockfish at the edge (docs/design.md §11): where it is, and an engine's score of the best legal moves for the
``chess-engine`` task model. The session is pure; the process lives here, and the model is handed only a
function of a board (``EngineScores.__call__``)."""

from __future__ import annotations

import os
import shutil
from collections import OrderedDict
from pathlib import Path

import chess
import chess.engine

DEBIAN = Path("/usr/games/stockfish")
"""Where Debian's ``stockfish`` package puts the engine (``/usr/games`` is often not on PATH)."""
SCORE_DEPTH = 1
"""The task model's light score: a one-ply search."""
SCORE_LINES = 8
"""Lines scored per position (the best 8 moves; the rest take the least of their scores): about 1 ms a position
here, against 3–9 ms for every legal move, and a move past the best 8 weighs little anyway."""
CACHE = 64
"""Positions kept: a placement scores the position after its move, and the pick after it reads it again."""


def locate() -> str | None:
    """``stockfish`` on PATH, else Debian's, else None."""
    found = shutil.which("stockfish")
    if found:
        return found
    return str(DEBIAN) if os.access(DEBIAN, os.X_OK) else None


class EngineScores:
    """The best ``lines`` legal moves' scores for the side to move (centipawns, a mate as ±10 000), from
    Stockfish on one thread at ``depth``, its (1 MB) hash cleared per position so that a score depends on the
    position alone; the last ``CACHE`` positions remembered."""

    def __init__(self, path: str, depth: int = SCORE_DEPTH, lines: int = SCORE_LINES) -> None:
        self.depth, self.lines = depth, lines
        self.engine = chess.engine.SimpleEngine.popen_uci(path)
        try:
            self.engine.configure({"Threads": 1, "Hash": 1})
        except BaseException:
            self.close()
            raise
        self.cache: OrderedDict[str, dict[chess.Move, float]] = OrderedDict()

    @classmethod
    def open(cls, depth: int = SCORE_DEPTH, lines: int = SCORE_LINES) -> EngineScores | None:
        """The scores from the Stockfish found by ``locate``; None where there is none or it does not start."""
        path = locate()
        if path is None:
            return None
        try:
            return cls(path, depth, lines)
        except (OSError, chess.engine.EngineError):
            return None

    def __call__(self, board: chess.Board) -> dict[chess.Move, float]:
        """The scores of ``board``'s position (its FEN alone: the moves that led to it are not sent, so that
        the same position always scores the same, whichever way it was reached)."""
        board = board.copy(stack=False)
        key = board.fen()
        got = self.cache.get(key)
        if got is not None:
            self.cache.move_to_end(key)
            return got
        n = board.legal_moves.count()
        if n == 0:
            return {}
        # a new game object each position: python-chess sends ucinewgame, and the engine clears its hash
        infos = self.engine.analyse(board, chess.engine.Limit(depth=self.depth), multipv=min(n, self.lines),
                                    game=object())
        got = {i["pv"][0]: float(i["score"].relative.score(mate_score=10_000)) for i in infos if i.get("pv")}
        self.cache[key] = got
        if len(self.cache) > CACHE:
            self.cache.popitem(last=False)
        return got

    def close(self) -> None:
        try:
            self.engine.quit()
        except (chess.engine.EngineError, TimeoutError):
            self.engine.close()
