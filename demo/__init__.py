"""``pihr demo``: the server and two bot users playing the chess scene over real WebSockets on
loopback, one line per move, then the summary table beside the simulator's run of the same
session and whether both made the same decisions.

``pihr demo --game chess``: two chess bots (``clients.chessbot``) play a game of their own on the free
chess scene (``chess-free``), choosing their moves with a player each (``--white``/``--black``: random,
engine[:SKILL], replay:GAME), one line per move (its SAN and resets), then the result.

The one module that runs both sides in one process: the server (``pihr.server``) and the bots
(``pihr.clients``). It belongs to neither, so that the server never imports a client."""

from __future__ import annotations

import argparse
import json
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from pihr.server.cli.options import (DEFAULT_METHOD, DEFAULT_STRATEGY, add_reset_aware, add_translation_rule,
                                     settings_from, with_rule)
from pihr.server.engine.methods import METHODS
from pihr.server.engine.strategies import STRATEGIES
from pihr.server.scenes.shipped import DEMO_SCENE, scene_path

if TYPE_CHECKING:
    from pydantic import BaseModel


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the server and two bot users playing chess over WebSockets (make demo)",
                       description="Start the server on loopback and two scripted users that play the chess "
                                   "scene over real WebSockets, one line per move, then the summary table of "
                                   "`pihr simulate` beside the simulator's run of the same session.")
    p.add_argument("--scene", type=scene_path, default=DEMO_SCENE,  # a str default goes through scene_path too
                   help="scene file, or the name of a shipped one")
    p.add_argument("--method", default=DEFAULT_METHOD, choices=sorted(METHODS))
    p.add_argument("--strategy", default=DEFAULT_STRATEGY, choices=STRATEGIES)
    add_translation_rule(p)
    add_reset_aware(p)
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the script when the scene file has none; with --game, of white's player "
                        "(black's is seed + 1)")
    p.add_argument("--game", choices=["chess"], default=None,
                   help="play a game instead of the script: two chess bots on a [game] scene (by default "
                        "chess-free), free mode")
    p.add_argument("--white", default="random", metavar="PLAYER",
                   help="with --game: white's player: random, engine[:SKILL] (Stockfish, skill 0-20), "
                        "replay:GAME[#N] (a PGN file or a shipped game: " + ", ".join(sorted(shipped_games())) + ")")
    p.add_argument("--black", default="random", metavar="PLAYER", help="with --game: black's player (as --white)")
    p.add_argument("--moves", type=int, default=25, help="moves per user of a generated script")
    p.add_argument("--speed", type=float, default=8.0,
                   help="how much faster than a person the bots move (1: real time)")
    p.add_argument("--rate", type=float, default=60.0, help="poses per second (bot time) while a hand moves")
    p.add_argument("--port", type=int, default=0, help="port (0: any free one)")
    p.add_argument("--viewer-token", default=None, help="token of the live view (by default a random one, printed)")
    p.add_argument("--db", type=Path, default=Path("runs") / "demo.db", help="session log (started afresh)")
    p.add_argument("--json", type=Path, help="write the live run and the simulated ones to this JSON file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from pihr.server.scenes.scenario import generate_script
    from pihr.server.scenes.scene_file import load_scene

    if args.speed <= 0 or args.rate <= 0:
        raise SystemExit("pihr: --speed and --rate must be positive")
    if args.game is not None:
        return _run_game(args)
    spec = with_rule(load_scene(args.scene), args)
    if not spec.script:
        spec = spec.with_script(generate_script(spec, args.seed, args.moves))
    for suffix in ("", "-wal", "-shm"):
        Path(str(args.db) + suffix).unlink(missing_ok=True)
    return asyncio.run(_demo(spec, args))


@dataclass
class Move:
    """One user's move as its bot heard of it: the task, then the pick and the place plans."""

    move: int | None
    object: str
    prop: str = "?"
    target: tuple[float, float] | None = None
    resets: dict[str, bool] = field(default_factory=dict)
    """Plan phase → whether its plan needs a reset (a plan sent again replaces its phase's entry)."""


def move_line(m: Move, user: str, n: int, total: int, t: float) -> str:
    """The live line of a move done: its pick and place resets and the running total over moves done."""
    label = f"{m.move + 1:>3}/{n}" if m.move is not None else "  ?/" + str(n)
    to = f"({m.target[0]:.2f}, {m.target[1]:.2f})" if m.target is not None else "(?, ?)"
    pick, place = int(m.resets.get("pick", False)), int(m.resets.get("place", False))
    return (f"  move {label}  {user}  {m.object:<6} prop {m.prop:<4} to {to}  "
            f"resets pick {pick} place {place}  (total {total:>3})  t {t:6.1f} s")


class MoveLines:
    """The demo's per-move lines from the messages each bot gets (sans-I/O: messages and times in, lines
    out). A move's line is made when its user's ``state`` counts the move done, so that it has both the
    pick's and the place's reset; the total is that of the moves done so far."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.open: dict[str, list[Move]] = {}
        """Per user, the moves begun and not yet done, oldest first (a task may come before the
        ``state`` that ends the move before it)."""
        self.done: dict[str, int] = {}
        """Per user, the moves done as its last ``state`` counted them."""
        self.total = 0

    def feed(self, user: str, msg: BaseModel, t: float) -> str | None:
        """``msg`` came to ``user``'s bot at ``t`` s: the line of the move it ends, if it ends one."""
        kind = getattr(msg, "type", None)
        moves = self.open.setdefault(user, [])
        if kind == "task":
            if not moves or moves[-1].move != msg.move:
                moves.append(Move(msg.move, msg.object))
        elif kind == "plan":
            if not moves or moves[-1].object != msg.object:
                moves.append(Move(None, msg.object))
            m = moves[-1]
            m.prop, m.resets[msg.phase] = msg.prop, bool(msg.reset)
            if msg.phase == "place":
                m.target = (float(msg.virtual_target[0]), float(msg.virtual_target[1]))
        elif kind == "state" and user in msg.users:
            count, before = msg.users[user].moves, self.done.get(user)
            self.done[user] = count
            if before is not None and count > before and moves:
                return self._line(user, moves.pop(0), t)
        return None

    def finish(self, t: float) -> list[str]:
        """The session is over: the lines of the moves whose end no ``state`` has told yet (they all
        have their place plan; a move without one was never made)."""
        out = []
        for user, moves in self.open.items():
            out += [self._line(user, m, t) for m in moves if "place" in m.resets]
            moves.clear()
        return out

    def _line(self, user: str, m: Move, t: float) -> str:
        self.total += sum(m.resets.values())
        return move_line(m, user, self.n, self.total, t)


async def _start_session(spec, args, mode: str):
    """The session of ``spec`` in ``mode`` with its log (``--db``, started afresh) and its app on loopback
    (``--port``, 0: any free one), as a task of the running loop: (sync, the users' tokens, the log, the
    server, its task, the port, the live view's token)."""
    from pihr.server.store.eventlog import EventLog
    from pihr.server.store.journal import identity, open_log
    from pihr.server.sync.build import build_sync

    sync, tokens = build_sync(spec, args.method, args.strategy, mode, settings=settings_from(args))
    log = EventLog(args.db)
    open_log(log, sync, identity(sync, args.method, args.strategy, mode))
    return (sync, tokens, log, *await _start_server(sync, log, args))


async def _start_server(sync, log, args):
    """The app on loopback (``--port``, 0: any free one), as a task of the running loop: (server, its task,
    the port, the live view's token)."""
    import asyncio

    import uvicorn

    from pihr.server.net.app import create_app
    from pihr.server.net.guard import uvicorn_settings

    viewer = args.viewer_token or secrets.token_urlsafe(12)
    app = create_app(sync, log, viewer_token=viewer)
    config = uvicorn.Config(app, host="127.0.0.1", port=args.port, log_level="warning",
                            **uvicorn_settings(sync.limits, app.state.pace))
    server = uvicorn.Server(config)
    serving = asyncio.create_task(server.serve())
    while not server.started:
        if serving.done():
            serving.result()
            raise SystemExit("pihr: the server did not start")
        await asyncio.sleep(0.01)
    return server, serving, server.servers[0].sockets[0].getsockname()[1], viewer


async def _demo(spec, args) -> int:
    import time

    from pihr.clients.bot import ScriptedUser
    from pihr.clients.netbot import play
    from pihr.server.study.simulator.table import format_table
    from pihr.server.study.simulator import RunConfig, UserModel, run_one
    from pihr.server.study.simulator.runner import run_record
    from pihr.server.study.simulator.table import format_per_user

    settings = settings_from(args)
    sync, tokens, log, server, serving, port, viewer = await _start_session(spec, args, "script")
    url = f"ws://127.0.0.1:{port}/ws"
    n = len(spec.script)
    print(f"pihr demo: {spec.name!r}, {args.method}/{args.strategy}, {len(spec.users)} users, {n} moves; "
          f"server {url}, log {args.db}; bots at {args.speed:g}× a person's speed")
    print(f"pihr demo: live view http://127.0.0.1:{port}/view?token={viewer}", flush=True)
    model = UserModel()
    bots = [ScriptedUser(u.id, tokens[u.id], movement_time=model.movement_time, reset_pause=model.reset_pause,
                         rate_hz=args.rate) for u in spec.users]
    lines = MoveLines(n)
    t_start = time.monotonic()

    def live(bot, msg) -> None:
        line = lines.feed(bot.user, msg, time.monotonic() - t_start)
        if line is not None:
            print(line, flush=True)

    try:
        nets = await play(url, bots, lambda: sync.session.done, speed=args.speed, on_message=live,
                          timeout=max(600.0, 20.0 * n / args.speed))
    finally:
        server.should_exit = True
        await serving
        log.close()
    if sync.session.done:  # the bots stop at once: the last move's state may not have reached its bot
        for line in lines.finish(time.monotonic() - t_start):
            print(line, flush=True)
    ms = [i.decision_ms for i in sync.session.interactions]
    live_run = run_record(sync.session, RunConfig(args.method, args.strategy, named_strategy=True,
                                                  settings=settings).condition + " (wire)", args.seed, ms)
    sim = run_one(spec, RunConfig(args.method, args.strategy, named_strategy=True, settings=settings), args.seed)
    sim["method"] += " (sim)"
    base = run_one(spec, RunConfig("cc1"), args.seed)
    base["method"] += " (sim)"
    same = live_run["decisions"] == sim["decisions"]
    print()
    print(format_table([live_run, sim, base], reference=live_run["method"],
                         title=f"scene {spec.name}, thresholds {spec.thresholds.name} "
                               f"({spec.thresholds.translation_rule}), {n} moves, one session "
                               f"(completion time: live at {args.speed:g}× speed; simulated at a person's speed)"))
    print("\n" + format_per_user([live_run, sim, base]))
    offsets = sum(len(b.offsets) for b in nets)
    in_order = all(b.offsets_in_order for b in nets)
    print(f"\nover the wire: {offsets} poses answered, each once and in order: {'yes' if in_order else 'NO'}; "
          f"decision time warm p50 {live_run['decision_ms']['p50']:.2f} ms, "
          f"p99 {live_run['decision_ms']['p99']:.2f} ms, first {live_run['decision_ms']['first']:.2f} ms")
    print(f"same decisions as `pihr simulate` on this scene, method and seed: {'yes' if same else 'NO'} "
          f"({len(live_run['decisions'])} redirections, {live_run['resets']} resets)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": " ".join(["pihr"] + args.argv), "runs": [live_run, sim, base]},
                                        indent=1))
        print(f"wrote {args.json}")
    return 0 if same and in_order else 1


# --- pihr demo --game chess --------------------------------------------------------------------

GAME_SCENE = "chess-free"
"""The shipped scene ``pihr demo --game chess`` plays when no other ``--scene`` is given."""


def shipped_games() -> dict[str, Path]:
    """Name → file of every shipped PGN game (``config/games``, installed as ``pihr.config``)."""
    from importlib.resources import files

    folder = files("pihr.config").joinpath("games")
    if not folder.is_dir():
        return {}
    return {Path(t.name).stem: Path(str(t)) for t in folder.iterdir() if t.name.endswith(".pgn")}


def player_spec(value: str) -> str:
    """A ``--white``/``--black`` value with a shipped game's name (``replay:opera-1858``) made its file's path."""
    kind, _, arg = value.partition(":")
    if kind != "replay" or not arg:
        return value
    name, hash_, index = arg.partition("#")
    path = Path(name)
    if not (path.suffix or len(path.parts) > 1 or path.exists()):
        games = shipped_games()
        if name not in games:
            raise ValueError(f"player {value!r}: no file {name!r} and no shipped game of that name "
                             f"(shipped: {', '.join(sorted(games))})")
        path = games[name]
    return f"replay:{path}{hash_}{index}"


class GameLines:
    """The chess demo's per-move lines from the messages a bot gets (sans-I/O: messages and times in, lines
    out). A ply's line comes once it is complete (a castling's rook down too): its SAN, the resets its mover
    made over it and the running total of everybody's."""

    def __init__(self, players: dict[str, str]) -> None:
        self.players = players
        """Side (``white``/``black``) → user."""
        self.plies = 0
        self.sans: list[str] = []
        self.counted: dict[str, int] = {}
        """Per user, its resets when its last line was made."""

    def feed(self, msg: BaseModel, t: float) -> list[str]:
        import chess

        game = getattr(msg, "game", None)
        if game is None or game.pending is not None or game.moves <= self.plies or not hasattr(msg, "users"):
            return []
        self.plies = game.moves
        san = game.last_move or "?"
        self.sans.append(san)
        after = chess.Board(game.position)
        side = "black" if after.turn == chess.WHITE else "white"
        user = self.players.get(side, "?")
        now = {u: s.resets for u, s in msg.users.items()}
        resets = now.get(user, 0) - self.counted.get(user, 0)
        self.counted[user] = now.get(user, 0)
        number = f"{after.fullmove_number}." if side == "white" else f"{after.fullmove_number - 1}..."
        line = (f"  ply {game.moves:>3}  {number:<6} {side:<5} {user:<4} {san:<8} resets {resets} "
                f"(total {sum(now.values()):>3})  t {t:6.1f} s")
        return [line]


def _run_game(args: argparse.Namespace) -> int:
    import asyncio

    from pihr.clients.chess_players import make_player
    from pihr.server.scenes.scene_file import load_scene

    default = args.scene == scene_path(DEMO_SCENE)
    spec = with_rule(load_scene(scene_path(GAME_SCENE) if default else args.scene), args)
    if spec.game is None or spec.game.kind != args.game:
        raise SystemExit(f"pihr demo: --game {args.game}: scene {spec.name!r} follows no {args.game} game "
                         "(a [game] table); give --scene chess-free or a scene of your own with one")
    if spec.game.white == spec.game.black:
        raise SystemExit(f"pihr demo: --game: in scene {spec.name!r} one user ({spec.game.white}) plays both sides; "
                         "the demo plays two bots")

    def say(line: str) -> None:
        print(f"pihr demo: {line}", flush=True)

    players = {}
    try:
        for side, value, seed in (("white", args.white, args.seed), ("black", args.black, args.seed + 1)):
            try:
                players[side] = make_player(player_spec(value), seed, say=say)
            except ValueError as e:  # a PGN file's GameFileError too: FILE: game N: PROBLEM
                raise SystemExit(f"pihr demo: --{side}: {e}") from None
        for suffix in ("", "-wal", "-shm"):
            Path(str(args.db) + suffix).unlink(missing_ok=True)
        return asyncio.run(_chess_demo(spec, args, players))
    finally:
        for p in players.values():
            p.close()


async def _chess_demo(spec, args, players: dict) -> int:
    import asyncio
    import time

    from pihr.clients.chessbot import ChessBot
    from pihr.clients.netbot import play
    from pihr.server.study.simulator import UserModel

    sync, tokens, log, server, serving, port, viewer = await _start_session(spec, args, "free")
    url = f"ws://127.0.0.1:{port}/ws"
    sides = {"white": spec.game.white, "black": spec.game.black}
    print(f"pihr demo: a chess game on {spec.name!r}, {args.method}/{args.strategy}; white {sides['white']}: "
          f"{players['white'].name}, black {sides['black']}: {players['black'].name}; server {url}, log {args.db}; "
          f"bots at {args.speed:g}× a person's speed")
    print(f"pihr demo: live view http://127.0.0.1:{port}/view?token={viewer}", flush=True)
    model = UserModel()
    bots = [ChessBot(sides[side], tokens[sides[side]], players[side], movement_time=model.movement_time,
                     reset_pause=model.reset_pause, rate_hz=args.rate) for side in ("white", "black")]
    lines = GameLines(sides)
    t_start = time.monotonic()

    def live(bot, msg) -> None:
        if bot is bots[0]:  # every state and the session's end come to both bots: one bot's say it all
            for line in lines.feed(msg, time.monotonic() - t_start):
                print(line, flush=True)

    try:
        await play(url, bots, lambda: all(b.finished is not None for b in bots), speed=args.speed, on_message=live,
                   timeout=max(3600.0, 36000.0 / args.speed))
        gone = time.monotonic() + 5.0  # the server sees the bots leave before it stops, not in its shutdown
        while sync.user_conn and time.monotonic() < gone:
            await asyncio.sleep(0.02)
    finally:
        server.should_exit = True
        await serving
        log.close()
    status = sync.session.game_status() or {}
    figures = sync.session.metrics()["users"]
    per_user = ", ".join(f"{u} {f['resets']} resets over {f['redirections']} redirections"
                         for u, f in figures.items())
    print(f"\nresult {status.get('result')} ({status.get('termination')}) after {status.get('moves')} plies; "
          f"{per_user}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": " ".join(["pihr"] + args.argv), "game": status,
                                         "moves": lines.sans, "players": {s: p.name for s, p in players.items()},
                                         "users": figures}, indent=1, default=str))
        print(f"wrote {args.json}")
    return 0 if sync.session.done and status.get("result") else 1
