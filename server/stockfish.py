"""Stockfish at the edge (docs/design.md §11): where it is, and an engine's score of every legal move for the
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
"""The task model's light score: a one-ply search of every legal move (4–10 ms a position here)."""
CACHE = 64
"""Positions kept: a placement scores the position after its move, and the pick after it reads it again."""


def locate() -> str | None:
    """``stockfish`` on PATH, else Debian's, else None."""
    found = shutil.which("stockfish")
    if found:
        return found
    return str(DEBIAN) if os.access(DEBIAN, os.X_OK) else None


class EngineScores:
    """Every legal move's score for the side to move (centipawns, a mate as ±10 000), from Stockfish on one
    thread at ``depth``, its hash cleared per position so that a score depends on the position alone; the
    last ``CACHE`` positions remembered."""

    def __init__(self, path: str, depth: int = SCORE_DEPTH) -> None:
        self.depth = depth
        self.engine = chess.engine.SimpleEngine.popen_uci(path)
        self.engine.configure({"Threads": 1, "Hash": 16})
        self.cache: OrderedDict[str, dict[chess.Move, float]] = OrderedDict()

    @classmethod
    def open(cls, depth: int = SCORE_DEPTH) -> EngineScores | None:
        """The scores from the Stockfish found by ``locate``; None where there is none or it does not start."""
        path = locate()
        if path is None:
            return None
        try:
            return cls(path, depth)
        except (OSError, chess.engine.EngineError):
            return None

    def __call__(self, board: chess.Board) -> dict[chess.Move, float]:
        key = board.fen()
        got = self.cache.get(key)
        if got is not None:
            self.cache.move_to_end(key)
            return got
        n = board.legal_moves.count()
        if n == 0:
            return {}
        self.engine.protocol.send_line("ucinewgame")  # a fresh hash: the position's score alone
        infos = self.engine.analyse(board, chess.engine.Limit(depth=self.depth), multipv=n)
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
