"""Chess players for the chess bots (:mod:`clients.chessbot`): given a position, the move to make.

Each is deterministic given its seed and the positions it is shown, so that a game between two bots
can be played again (and a test can play it offline to know what the wire must give):

- :class:`RandomPlayer`: uniform over the legal moves (sorted by UCI, so the choice does not depend on
  python-chess's move order).
- :class:`EnginePlayer`: Stockfish (UCI, through ``chess.engine``) at a low skill. Stockfish's own
  ``Skill Level`` draws its randomness from a generator seeded with the clock (its search.cpp: "PRNG
  sequence should be non-deterministic"), so this player asks the engine for its best few lines at a
  fixed depth, one thread, a fresh hash each move, and picks among them with Stockfish's own skill rule
  on a generator of its seed. Where Stockfish is not installed it says so once and plays at random.
- :class:`ReplayPlayer`: the moves of a game of a PGN file; once the game is left (the opponent deviates,
  or the PGN's moves run out), it says so once and plays at random.

Players import python-chess only (clients import ``pihr.protocol`` and third-party libraries).
"""

from __future__ import annotations

import logging
import os
import random
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import chess
import chess.engine
import chess.pgn

_log = logging.getLogger(__name__)

Say = Callable[[str], None]
"""Where a player says what it had to do instead (no engine, a game left): a line, once."""


class Player(Protocol):
    name: str

    def choose(self, board: chess.Board) -> chess.Move:
        """The move to make in ``board`` (the side to move's); ``board`` has a legal move."""
        ...

    def close(self) -> None:
        """Let go of what the player holds (an engine process)."""
        ...


class RandomPlayer:
    """Uniform over the legal moves, sorted by UCI, from ``random.Random(seed)``."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.name = f"random (seed {seed})"
        self.rng = random.Random(seed)

    def choose(self, board: chess.Board) -> chess.Move:
        moves = sorted(board.legal_moves, key=chess.Move.uci)
        if not moves:
            raise ValueError(f"no legal move in {board.fen()}")
        return self.rng.choice(moves)

    def close(self) -> None:
        pass


STOCKFISH_FALLBACK = Path("/usr/games/stockfish")
"""Where Debian's ``stockfish`` package puts the engine (``/usr/games`` is often not on PATH)."""


def find_stockfish(path: str | os.PathLike | None = None) -> str | None:
    """The engine to run: ``path`` if given, else ``stockfish`` on PATH, else Debian's; None when none is there."""
    if path is not None:
        return str(path)
    found = shutil.which("stockfish")
    if found:
        return found
    return str(STOCKFISH_FALLBACK) if os.access(STOCKFISH_FALLBACK, os.X_OK) else None


PAWN_CP = 100
"""Stockfish's skill rule caps the spread of scores it draws over at one pawn."""


def skill_pick(scores: list[int], skill: int, rng: random.Random) -> int:
    """Stockfish's ``Skill::pick_best`` (its search.cpp) on ``scores`` (centipawns, best first): the index
    of the line to play. Each line's score gets a push that grows with the weakness (120 − 2·skill): a
    share of how far it is below the best, and a random share of the spread (at most a pawn)."""
    if not scores:
        raise ValueError("no line to pick from")
    top = scores[0]
    spread = min(top - scores[-1], PAWN_CP)
    weakness = 120 - 2 * skill
    best, best_score = 0, None
    for i, s in enumerate(scores):
        push = (weakness * (top - s) + spread * rng.randrange(weakness)) // 128
        if best_score is None or s + push >= best_score:
            best, best_score = i, s + push
    return best


class EnginePlayer:
    """Stockfish at ``skill`` (0–20, like its ``Skill Level``), searching ``depth`` plies (or ``time`` s,
    which is not reproducible: a loaded machine searches less) over ``lines`` best lines."""

    MATE_CP = 100_000

    def __init__(self, skill: int = 3, depth: int = 6, seed: int = 0, path: str | os.PathLike | None = None, *,
                 time: float | None = None, lines: int = 4, say: Say | None = None) -> None:
        if not 0 <= skill <= 20:
            raise ValueError(f"skill must be 0 to 20, not {skill}")
        if depth < 1 or lines < 1:
            raise ValueError("depth and lines must be at least 1")
        self.skill, self.depth, self.time, self.lines, self.seed = skill, depth, time, lines, seed
        self.rng = random.Random(seed)
        self.say = say or _log.warning
        self.engine: chess.engine.SimpleEngine | None = None
        self.fallback: RandomPlayer | None = None
        exe = find_stockfish(path)
        if exe is None:
            self._fall_back("no Stockfish found (install it: apt-get install stockfish, or give its path)")
            return
        try:
            self.engine = chess.engine.SimpleEngine.popen_uci(exe)
            self.engine.configure({"Threads": 1, "Hash": 16})
        except (OSError, chess.engine.EngineError) as e:
            self.engine = None
            self._fall_back(f"cannot run the engine {exe}: {e}")
            return
        self.name = f"stockfish skill {skill}, depth {depth} (seed {seed})"

    def _fall_back(self, why: str) -> None:
        self.fallback = RandomPlayer(self.seed)
        self.name = f"random (seed {self.seed}; no engine)"
        self.say(f"engine player: {why}; playing at random instead")

    def choose(self, board: chess.Board) -> chess.Move:
        if self.engine is None:
            return self.fallback.choose(board)
        limit = chess.engine.Limit(time=self.time) if self.time is not None else chess.engine.Limit(depth=self.depth)
        # A new game object each move: the engine clears its hash, so that a move depends on its position alone.
        infos = self.engine.analyse(board, limit, multipv=self.lines, game=object())
        lines = [(i["pv"][0], i["score"].pov(board.turn).score(mate_score=self.MATE_CP))
                 for i in infos if i.get("pv")]
        if not lines:
            raise RuntimeError(f"the engine gave no move in {board.fen()}")
        return lines[skill_pick([s for _, s in lines], self.skill, self.rng)][0]

    def close(self) -> None:
        if self.engine is not None:
            self.engine.quit()
            self.engine = None


class GameFileError(ValueError):
    """A PGN file that cannot be replayed; the message names the file and the problem."""


def read_game(pgn_path: str | os.PathLike, game_index: int = 0) -> chess.pgn.Game:
    """Game ``game_index`` (from 0) of a PGN file, every move legal, else a :class:`GameFileError`."""
    path = Path(pgn_path)
    if game_index < 0:
        raise GameFileError(f"{path}: game {game_index}: games are counted from 0")
    try:
        handle = path.open(encoding="utf-8")
    except OSError as e:
        raise GameFileError(f"{path}: cannot read: {e.strerror or e}") from None
    with handle:
        game = None
        for found in range(game_index + 1):
            try:
                game = chess.pgn.read_game(handle)
            except UnicodeDecodeError as e:
                raise GameFileError(f"{path}: not a UTF-8 text file (byte {e.start})") from None
            if game is None:
                raise GameFileError(f"{path}: game {game_index}: the file has {found} game(s) (counted from 0)")
    if game.errors:
        raise GameFileError(f"{path}: game {game_index}: {game.errors[0]}")
    if not any(True for _ in game.mainline_moves()):
        raise GameFileError(f"{path}: game {game_index}: no moves")
    return game


class ReplayPlayer:
    """The moves of game ``game_index`` of ``pgn_path`` for whichever side is to move; once the position is
    not the game's (the opponent deviated) or the game's moves run out, it says so once and plays at random."""

    def __init__(self, pgn_path: str | os.PathLike, game_index: int = 0, seed: int = 0,
                 say: Say | None = None) -> None:
        game = read_game(pgn_path, game_index)
        self.path, self.game_index = Path(pgn_path), game_index
        self.headers = dict(game.headers)
        board = game.board()
        self.book: dict[tuple[int, str], chess.Move] = {}
        """(ply, position) → the game's move there."""
        for ply, move in enumerate(game.mainline_moves()):
            self.book[ply, _key(board)] = move
            board.push(move)
        self.plies = len(self.book)
        self.start = game.board()
        self.say = say or _log.warning
        self.fallback = RandomPlayer(seed)
        self.left = False
        """Whether the game was left (from then on, the moves are random)."""
        self.name = f"replay of {self.headers.get('White', '?')} – {self.headers.get('Black', '?')} " \
                    f"{self.headers.get('Date', '?')[:4]} ({self.path.name})"

    def choose(self, board: chess.Board) -> chess.Move:
        if not self.left:
            ply = _ply(board, self.start)
            move = self.book.get((ply, _key(board)))
            if move is not None and move in board.legal_moves:
                return move
            self.left = True
            why = "its moves have run out" if ply >= self.plies else "the position is not the game's (a deviation)"
            self.say(f"replay player: at ply {ply + 1} {why}; playing at random from here")
        return self.fallback.choose(board)

    def close(self) -> None:
        pass


def _key(board: chess.Board) -> str:
    """A position as play sees it: pieces, side to move, castling rights and a legal en passant square
    (EPD; a board made from a FEN and one made by moves agree on it)."""
    return board.epd()


def _ply(board: chess.Board, start: chess.Board) -> int:
    """How many plies ``board`` is from the game's start (from the move numbers; a FEN has no move stack)."""
    return 2 * (board.fullmove_number - start.fullmove_number) + (start.turn == chess.WHITE) - \
        (board.turn == chess.WHITE)


def make_player(spec: str, seed: int = 0, say: Say | None = None) -> Player:
    """A player from ``random``, ``engine[:SKILL]`` or ``replay:FILE[#N]`` (a PGN file; game N, from 0)."""
    kind, _, arg = spec.partition(":")
    if kind == "random" and not arg:
        return RandomPlayer(seed)
    if kind == "engine":
        try:
            skill = int(arg) if arg else 3
        except ValueError:
            raise ValueError(f"player {spec!r}: engine:SKILL needs a number 0 to 20") from None
        return EnginePlayer(skill=skill, seed=seed, say=say)
    if kind == "replay" and arg:
        path, _, index = arg.partition("#")
        try:
            n = int(index) if index else 0
        except ValueError:
            raise ValueError(f"player {spec!r}: replay:FILE#N needs a game number") from None
        return ReplayPlayer(path, n, seed=seed, say=say)
    raise ValueError(f"player {spec!r}: give random, engine[:SKILL] or replay:FILE[#N]")
