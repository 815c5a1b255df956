"""Play chess games on a ``[game]`` scene with bots that follow every plan (docs/chess.md).

The simulator's scripted runs (``runner.run_one``) know every move in advance; a game does not: each ply
the side to move chooses a legal move, picks the piece (free mode ``Pick``), follows the pick plan,
grabs, puts it on the destination square's centre (``Place``), follows the place plan and puts it down.
A castling's rook is carried the same way, as the session asks (its ``Task``). The players (random, a
low-skill engine, or a replay of a PGN game) are the server-side twins of ``clients.chess_players``' in
``chess_movers`` (a server module may not import clients).
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass

import chess
import numpy as np

from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import SceneSpec
from pihr.server.session import (
    Error,
    Grabbed,
    MoveDone,
    Pick,
    Place,
    Placed,
    Plan,
    Pose,
    ResetDone,
    Session,
    SessionConfig,
    SessionDone,
)
from pihr.server.stockfish import EngineScores
from pihr.server.study.simulator.chess_movers import (
    ENGINE_DEPTH,
    ENGINE_SKILL,
    RandomMover,
    check_engine,
    check_kind,
    find_stockfish,
    make_sides,
    pgn_games,
    side_seed,
)
from pihr.server.study.simulator.runner import RunConfig, SimulationError, _check_legal, run_record, warm_session

__all__ = ["MAX_PLIES", "ChessJob", "RandomMover", "check_players", "run_chess", "run_games", "side_seed"]

MAX_PLIES = 80
"""Plies per game by default: random games are long, and their endgames (few pieces, far apart) would
dominate the figures otherwise."""


@dataclass
class _Bot:
    """The bots' shared clock and the session they drive."""

    session: Session
    config: RunConfig
    clock: float = 0.0

    def send(self, event) -> list:
        out = self.session.handle(event)
        for o in out:
            if isinstance(o, Error):
                raise SimulationError(f"{o.user}: {o.code}: {o.message}")
        return out

    def follow(self, outs: list, decision_ms: list[float]) -> bool:
        """Follow the plans in ``outs`` (and what following them gives) like ``run_one``; True at SessionDone."""
        model, session = self.config.user_model, self.session
        queue, done = deque(outs), False
        while queue:
            out = queue.popleft()
            if isinstance(out, Error):
                raise SimulationError(f"{out.user}: {out.code}: {out.message}")
            if isinstance(out, SessionDone):
                done = True
                continue
            events = []
            if isinstance(out, Plan):
                decision_ms.append(out.decision_ms)
                if self.config.check_legal:
                    _check_legal(session, out)
                hand = session.users[out.user].hand_real
                if out.reset:
                    self.clock += model.reset_pause + model.movement_time(float(np.linalg.norm(out.reset_point - hand)))
                    hand = out.reset_point
                    events += [Pose(out.user, self.clock, tuple(hand)), ResetDone(out.user, self.clock)]
                dest = np.asarray(out.physical_target, dtype=float)
                self.clock += model.movement_time(float(np.linalg.norm(dest - hand)))
                events.append(Pose(out.user, self.clock, tuple(dest)))
                events.append(Grabbed(out.user, self.clock) if out.phase == "pick"
                              else Placed(out.user, self.clock, tuple(dest)))
            elif isinstance(out, MoveDone):
                user = session.users[out.user]
                if user.rest_point is not None:  # back to rest, keeping the offset (docs/design.md §8)
                    rest_real = user.rest_point - user.idle_offset
                    self.clock += model.movement_time(float(np.linalg.norm(rest_real - user.hand_real)))
                    events.append(Pose(out.user, self.clock, tuple(rest_real)))
            for ev in events:
                queue.extend(self.send(ev))
        return done


def check_players(players: str, skill: int = ENGINE_SKILL, depth: int = ENGINE_DEPTH,
                  pgn: str | os.PathLike | None = None) -> int | None:
    """Whether games of kind ``players`` can be played here (before a pool starts): the kind, an engine's
    settings and that Stockfish is installed, a replay's PGN files. Returns how many games a replay has."""
    check_kind(players)
    if players == "engine":
        check_engine(skill, depth)
        find_stockfish()
    return len(pgn_games(pgn)) if players == "replay" else None


def run_chess(spec: SceneSpec, config: RunConfig, seed: int, max_plies: int = MAX_PLIES, players: str = "random", *,
              skill: int = ENGINE_SKILL, depth: int = ENGINE_DEPTH, pgn: str | os.PathLike | None = None) -> dict:
    """One game on ``spec`` (a chess scene) under ``config``'s method, between players of kind ``players``
    (``random``, ``engine``: Stockfish at ``skill``/``depth``, ``replay``: game ``seed % n`` of ``pgn``'s games
    or the shipped ones; ``chess_movers.make_sides``): ``run_record``'s record, with ``players``, ``plies``
    (moves made), ``result`` (``1-0``, ``0-1``, ``1/2-1/2``; a replay's PGN result where its moves ran out; ``*``
    when stopped at ``max_plies``) and ``game`` (the moves, UCI); a replay's ``source`` (the PGN file's name)
    and ``source_game`` (its index there). Same seed, same game and same decisions."""
    if spec.game is None or spec.game.kind != "chess":
        raise SimulationError(f"scene {spec.name!r} has no chess game ([game] kind = \"chess\")")
    if max_plies < 1:
        raise SimulationError("max_plies must be at least 1")
    if config.method == "oracle":
        raise SimulationError("the oracle plans a known script; a game's moves are not known in advance")
    check_kind(players)
    planner = make_planner(config.method, spec.thresholds, config.settings)
    session = Session(spec, planner, SessionConfig(strategy=config.strategy, mode="free", detect_from_pose=False,
                                                   weighted=config.weighted, task_model=config.task_model))
    scores = None
    if config.task_model == "chess-engine":  # a study does not fall back quietly to the moves alike
        scores = EngineScores.open()
        if scores is None:
            raise SimulationError("task model chess-engine needs Stockfish: install it (apt-get install stockfish)")
        session.move_scores = scores
    game = session.game
    bot = _Bot(session, config)
    decision_ms: list[float] = []
    try:
        sides = make_sides(players, seed, skill, depth, pgn)
    except BaseException:
        if scores is not None:
            scores.close()
        raise
    ran_out = False
    try:  # an engine process is closed after its game, whatever happens
        warm_ms = warm_session(session) if config.warm_up else None
        session.start(bot.clock)
        done = False
        while not done:
            if game.pending is not None:  # the castling's rook: part of the ply just made
                p = game.pending
                user, piece, target, promotion = p.user, p.piece, game.spec.centre(p.square), None
            else:
                if len(game.board.move_stack) >= max_plies or game.to_move() is None:
                    break
                move = sides.choose(game.board)
                if move is None:  # a replay's moves have run out: its game ends there
                    ran_out = True
                    break
                if move not in game.board.legal_moves:
                    raise SimulationError(f"{sides.movers[game.board.turn].name}: {move.uci()} is not legal in "
                                          f"{game.board.fen()}")
                user, piece, target = game.to_move(), game.at[move.from_square], game.spec.centre(move.to_square)
                promotion = None if move.promotion is None else chess.piece_symbol(move.promotion)
            done = bot.follow(bot.send(Pick(user, bot.clock, piece)), decision_ms)
            if not done:
                done = bot.follow(bot.send(Place(user, bot.clock, target, promotion)), decision_ms)
    finally:
        sides.close()
        if scores is not None:
            scores.close()
    record = run_record(session, config.condition, seed, decision_ms, warm_ms)
    outcome = game.outcome
    record.update(sides.record)
    record["plies"] = len(game.board.move_stack)
    if outcome is not None:
        record["result"] = outcome.result()
    else:
        record["result"] = sides.result if ran_out else "*"
    record["game"] = [m.uci() for m in game.board.move_stack]
    if config.keep_times:
        record["decision_times_ms"] = [float(x) for x in decision_ms]
    return record


@dataclass(frozen=True)
class ChessJob:
    """Picklable: one game of a scene file, for ``run_many``-like pools (``pihr simulate --game chess``)."""

    spec: SceneSpec
    max_plies: int = MAX_PLIES
    players: str = "random"
    skill: int = ENGINE_SKILL
    depth: int = ENGINE_DEPTH
    pgn: str | None = None

    def __call__(self, args: tuple[RunConfig, int]) -> dict:
        config, seed = args
        return run_chess(self.spec, config, seed, self.max_plies, self.players, skill=self.skill, depth=self.depth,
                         pgn=self.pgn)


def run_games(spec: SceneSpec, configs: list[RunConfig], seeds, max_plies: int = MAX_PLIES,
              workers: int | None = None, progress: bool | None = None, players: str = "random", *,
              skill: int = ENGINE_SKILL, depth: int = ENGINE_DEPTH, pgn: str | os.PathLike | None = None) -> list[dict]:
    """Every config on every game (seed) of kind ``players``, in parallel; ordered by (config, seed) like
    ``run_many``. The kind is checked here first (``check_players``), not in every worker."""
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    from pihr.server.study.simulator.runner import _worker_setup
    check_players(players, skill, depth, pgn)
    jobs = [(c, s) for c in configs for s in seeds]
    job = ChessJob(spec, max_plies, players, skill, depth, None if pgn is None else str(pgn))
    disable = (not progress) if progress is not None else None
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    if workers <= 1:
        return [job(j) for j in tqdm(jobs, desc="chess", leave=False, disable=disable)]
    with ProcessPoolExecutor(max_workers=workers, initializer=_worker_setup) as pool:
        return list(tqdm(pool.map(job, jobs), total=len(jobs), desc="chess", leave=False, disable=disable))
