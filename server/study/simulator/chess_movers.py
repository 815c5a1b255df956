"""The simulator's chess players (docs/chess.md): given a position, the move to make.

Server-side twins of ``clients.chess_players``' players, since a server module may not import a client;
tests/study/test_chess_movers.py checks that they choose the same moves on the same seeds. Unlike the
clients', a twin never falls back to random moves: a study must not silently change its games, so a missing
engine is an error, and a replay ends where its game's moves end.

- :class:`RandomMover`: uniform over the legal moves sorted by UCI (``RandomPlayer``).
- :class:`EngineMover`: Stockfish's best few lines at a fixed depth, one thread, a fresh hash each move,
  one of them picked by Stockfish's skill rule on a generator of the seed (``EnginePlayer``).
- :class:`ReplayMover`: the moves of a game of a PGN file, then None (``ReplayPlayer`` within the game).
"""

from __future__ import annotations

import os
import random
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Protocol

import chess
import chess.engine
import chess.pgn
import numpy as np

from pihr.server import stockfish
from pihr.server.study.simulator.runner import SimulationError

KINDS = ("random", "engine", "replay")
"""The kinds of players a simulated game has (both sides the same kind)."""
ENGINE_SKILL, ENGINE_DEPTH, ENGINE_LINES = 3, 6, 4
"""``clients.chess_players.EnginePlayer``'s defaults (a test checks they agree)."""
PAWN_CP = 100
"""Stockfish's skill rule caps the spread of scores it draws over at one pawn."""
MATE_CP = 100_000
RESULTS = ("1-0", "0-1", "1/2-1/2", "*")


def games_dir() -> Path:
    """The shipped PGN games (``config/games``, installed as ``pihr.config``)."""
    return Path(str(files("pihr.config").joinpath("games")))


class Mover(Protocol):
    name: str

    def choose(self, board: chess.Board) -> chess.Move | None:
        """The move to make in ``board``, or None where the player has no more moves (a replay's end)."""
        ...


def side_seed(seed: int, side: int) -> int:
    """The seed of side ``side``'s player (0 white, 1 black) in game ``seed``: independent streams."""
    return int(np.random.SeedSequence([int(seed), int(side)]).generate_state(1)[0])


class RandomMover:
    """Uniform over the legal moves sorted by UCI, from ``random.Random(seed)`` (the same choices as
    ``clients.chess_players.RandomPlayer(seed)``)."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.name = f"random (seed {seed})"

    def choose(self, board: chess.Board) -> chess.Move:
        moves = sorted(board.legal_moves, key=chess.Move.uci)
        if not moves:
            raise ValueError(f"no legal move in {board.fen()}")
        return self.rng.choice(moves)


def find_stockfish() -> str:
    """Stockfish's path (``server.stockfish.locate``: on PATH, else Debian's); a SimulationError when neither is
    there."""
    found = stockfish.locate()
    if found is None:
        raise SimulationError(f"engine games need Stockfish, which is neither on PATH nor at {stockfish.DEBIAN}: "
                              "install it (apt-get install stockfish)")
    return found


def open_stockfish() -> chess.engine.SimpleEngine:
    """A Stockfish process on one thread with a fixed hash (so that a move depends on its position alone)."""
    exe = find_stockfish()
    try:
        engine = chess.engine.SimpleEngine.popen_uci(exe)
        engine.configure({"Threads": 1, "Hash": 16})
    except (OSError, chess.engine.EngineError) as e:
        raise SimulationError(f"cannot run the engine {exe}: {e}") from None
    return engine


def close_engine(engine: chess.engine.SimpleEngine) -> None:
    """Quit ``engine``; kill it if it does not answer."""
    try:
        engine.quit()
    except (chess.engine.EngineError, TimeoutError):
        engine.close()


def skill_pick(scores: list[int], skill: int, rng: random.Random) -> int:
    """Stockfish's ``Skill::pick_best`` on ``scores`` (centipawns, best first), as the client's ``skill_pick``:
    the index of the line to play. Each line gets a push growing with the weakness (120 − 2·skill): a share
    of how far it is below the best, and a random share of the spread (at most a pawn)."""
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


def check_engine(skill: int, depth: int, lines: int = ENGINE_LINES) -> None:
    """An engine player's settings, checked before a process is started."""
    if not 0 <= skill <= 20:
        raise SimulationError(f"engine skill must be 0 to 20, not {skill}")
    if depth < 1 or lines < 1:
        raise SimulationError(f"engine depth and lines must be at least 1, not {depth} and {lines}")


class EngineMover:
    """Stockfish at ``skill`` (0–20) searching ``depth`` plies over ``lines`` best lines, picking on
    ``random.Random(seed)`` (the same choices as ``clients.chess_players.EnginePlayer`` with a fixed depth).
    ``engine``: a process to share (each move starts a fresh hash, so sharing does not change a choice; its
    opener closes it); else the mover opens its own and ``close`` quits it."""

    def __init__(self, seed: int, skill: int = ENGINE_SKILL, depth: int = ENGINE_DEPTH, lines: int = ENGINE_LINES,
                 engine: chess.engine.SimpleEngine | None = None) -> None:
        check_engine(skill, depth, lines)
        self.skill, self.depth, self.lines = skill, depth, lines
        self.rng = random.Random(seed)
        self.owned = engine is None
        self.engine = open_stockfish() if engine is None else engine
        self.name = f"stockfish skill {skill}, depth {depth} (seed {seed})"

    def choose(self, board: chess.Board) -> chess.Move:
        try:  # a new game object each move: the engine clears its hash
            infos = self.engine.analyse(board, chess.engine.Limit(depth=self.depth), multipv=self.lines,
                                        game=object())
        except chess.engine.EngineError as e:
            raise SimulationError(f"the engine failed in {board.fen()}: {e}") from None
        lines = [(i["pv"][0], i["score"].pov(board.turn).score(mate_score=MATE_CP)) for i in infos if i.get("pv")]
        if not lines:
            raise SimulationError(f"the engine gave no move in {board.fen()}")
        return lines[skill_pick([s for _, s in lines], self.skill, self.rng)][0]

    def close(self) -> None:
        if self.owned and self.engine is not None:
            close_engine(self.engine)
            self.engine = None


def pgn_games(pgn: str | os.PathLike | None = None) -> list[tuple[Path, int]]:
    """Every game a replay can play: (file, index in it) of ``pgn``, or of the shipped ``config/games/*.pgn``
    sorted by name; a SimulationError where a file cannot be read or has no game."""
    paths = [Path(pgn)] if pgn is not None else sorted(games_dir().glob("*.pgn"), key=lambda p: p.name)
    if not paths:
        raise SimulationError(f"{games_dir()}: no PGN file")
    out = []
    for path in paths:
        try:
            with path.open(encoding="utf-8") as handle:
                n = 0
                while chess.pgn.read_headers(handle) is not None:
                    n += 1
        except OSError as e:
            raise SimulationError(f"{path}: cannot read: {e.strerror or e}") from None
        except UnicodeDecodeError as e:
            raise SimulationError(f"{path}: not a UTF-8 text file (byte {e.start})") from None
        if n == 0:
            raise SimulationError(f"{path}: no game in the file")
        out += [(path, i) for i in range(n)]
    return out


class ReplayMover:
    """The moves of game ``index`` (from 0) of ``path``, for either side; None once they run out. A position
    that is not the game's (another start position) is a SimulationError, never a move of another game."""

    def __init__(self, path: str | os.PathLike, index: int = 0) -> None:
        self.path, self.index = Path(path), index
        if index < 0:
            raise SimulationError(f"{self.path}: game {index}: games are counted from 0")
        try:
            with self.path.open(encoding="utf-8") as handle:
                for found in range(index + 1):
                    game = chess.pgn.read_game(handle)
                    if game is None:
                        raise SimulationError(f"{self.path}: game {index}: the file has {found} game(s)")
        except OSError as e:
            raise SimulationError(f"{self.path}: cannot read: {e.strerror or e}") from None
        except UnicodeDecodeError as e:
            raise SimulationError(f"{self.path}: not a UTF-8 text file (byte {e.start})") from None
        if game.errors:
            raise SimulationError(f"{self.path}: game {index}: {game.errors[0]}")
        self.moves = list(game.mainline_moves())
        if not self.moves:
            raise SimulationError(f"{self.path}: game {index}: no moves")
        board, self.keys = game.board(), []
        for move in self.moves:
            self.keys.append(board.epd())
            board.push(move)
        result = game.headers.get("Result", "*")
        self.result = result if result in RESULTS else "*"
        self.name = f"replay of {game.headers.get('White', '?')} – {game.headers.get('Black', '?')} " \
                    f"({self.path.name})"

    def choose(self, board: chess.Board) -> chess.Move | None:
        ply = len(board.move_stack)
        if ply >= len(self.moves):
            return None
        if board.epd() != self.keys[ply]:
            raise SimulationError(f"{self.path}: game {self.index}: at ply {ply + 1} the position is not the "
                                  f"game's ({board.fen()}; does the scene start from the game's position?)")
        return self.moves[ply]


@dataclass
class Sides:
    """The two players of one game, what the record says of them, the game's result should they run out of
    moves (a replay's PGN result), and the engine to close after it."""

    movers: dict[bool, Mover]
    record: dict
    result: str = "*"
    engine: chess.engine.SimpleEngine | None = field(default=None, repr=False)

    def choose(self, board: chess.Board) -> chess.Move | None:
        return self.movers[board.turn].choose(board)

    def close(self) -> None:
        if self.engine is not None:
            close_engine(self.engine)
            self.engine = None


def check_kind(players: str) -> None:
    if players not in KINDS:
        raise SimulationError(f"players {players!r}: choose from {', '.join(KINDS)}")


def make_sides(players: str, seed: int, skill: int = ENGINE_SKILL, depth: int = ENGINE_DEPTH,
               pgn: str | os.PathLike | None = None) -> Sides:
    """Game ``seed``'s players of kind ``players``: random and engine sides seeded by :func:`side_seed`; a
    replay of game ``seed % n`` of :func:`pgn_games` (``pgn``'s, else the shipped ones). One engine process
    serves both sides; the caller closes it (``Sides.close``)."""
    check_kind(players)
    if players == "random":
        return Sides({chess.WHITE: RandomMover(side_seed(seed, 0)), chess.BLACK: RandomMover(side_seed(seed, 1))},
                     {"players": players})
    if players == "replay":
        games = pgn_games(pgn)
        path, index = games[int(seed) % len(games)]
        mover = ReplayMover(path, index)
        return Sides({chess.WHITE: mover, chess.BLACK: mover},
                     {"players": players, "source": path.name, "source_game": index}, mover.result)
    check_engine(skill, depth)
    engine = open_stockfish()
    try:
        movers = {side: EngineMover(side_seed(seed, i), skill, depth, engine=engine)
                  for i, side in enumerate((chess.WHITE, chess.BLACK))}
    except BaseException:
        close_engine(engine)
        raise
    return Sides(movers, {"players": players, "engine": {"skill": skill, "depth": depth, "lines": ENGINE_LINES}},
                 engine=engine)
