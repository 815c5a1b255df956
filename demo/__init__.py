"""``pihr demo``: the server and two bot users playing the chess scene over real WebSockets on
loopback, one line per move, then the summary table beside the simulator's run of the same
session and whether both made the same decisions.

The one module that runs both sides in one process: the server (``pihr.server``) and the bots
(``pihr.clients``). It belongs to neither, so that the server never imports a client."""

from __future__ import annotations

import argparse
import json
import secrets
from pathlib import Path

from pihr.server.cli.options import add_reset_aware, add_translation_rule, settings_from, with_rule
from pihr.server.engine.methods import METHODS
from pihr.server.engine.strategies import STRATEGIES
from pihr.server.scenes.shipped import DEMO_SCENE, scene_path


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the server and two bot users playing chess over WebSockets (make demo)",
                       description="Start the server on loopback and two scripted users that play the chess "
                                   "scene over real WebSockets, one line per move, then the summary table of "
                                   "`pihr simulate` beside the simulator's run of the same session.")
    p.add_argument("--scene", type=scene_path, default=scene_path(DEMO_SCENE),
                   help="scene file, or the name of a shipped one (default: chess)")
    p.add_argument("--method", default="pihr", choices=sorted(METHODS))
    p.add_argument("--strategy", default="weighted", choices=STRATEGIES)
    add_translation_rule(p)
    add_reset_aware(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the script when the scene file has none")
    p.add_argument("--moves", type=int, default=25, help="moves per user of a generated script")
    p.add_argument("--speed", type=float, default=8.0,
                   help="how much faster than a person the bots move (default 8; 1 = real time)")
    p.add_argument("--rate", type=float, default=60.0, help="poses per second (bot time) while a hand moves")
    p.add_argument("--port", type=int, default=0, help="port (default: any free one)")
    p.add_argument("--viewer-token", default=None, help="token of the live view (default: a random one, printed)")
    p.add_argument("--db", type=Path, default=Path("runs") / "demo.db", help="session log (started afresh)")
    p.add_argument("--json", type=Path, help="write the live run and the simulated ones to this JSON file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from pihr.server.scenes.scenario import generate_script
    from pihr.server.scenes.scene_file import load_scene

    if args.speed <= 0 or args.rate <= 0:
        raise SystemExit("pihr: --speed and --rate must be positive")
    spec = with_rule(load_scene(args.scene), args)
    if not spec.script:
        spec = spec.with_script(generate_script(spec, args.seed, args.moves))
    for suffix in ("", "-wal", "-shm"):
        Path(str(args.db) + suffix).unlink(missing_ok=True)
    return asyncio.run(_demo(spec, args))


async def _demo(spec, args) -> int:
    import asyncio
    import time

    import uvicorn

    from pihr.clients.bot import ScriptedUser
    from pihr.clients.netbot import play
    from pihr.protocol import PlanMsg, TaskMsg
    from pihr.server.net.app import create_app
    from pihr.server.net.guard import uvicorn_settings
    from pihr.server.store.eventlog import EventLog
    from pihr.server.store.journal import identity, open_log
    from pihr.server.study.simulator import RunConfig, UserModel, run_one
    from pihr.server.study.simulator.runner import run_record
    from pihr.server.study.simulator.table import format_per_user, format_table
    from pihr.server.sync.build import build_sync

    settings = settings_from(args)
    sync, tokens = build_sync(spec, args.method, args.strategy, "script", settings=settings)
    log = EventLog(args.db)
    open_log(log, sync, identity(sync, args.method, args.strategy, "script"))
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
    port = server.servers[0].sockets[0].getsockname()[1]
    url = f"ws://127.0.0.1:{port}/ws"
    n = len(spec.script)
    print(f"pihr demo: {spec.name!r}, {args.method}/{args.strategy}, {len(spec.users)} users, {n} moves; "
          f"server {url}, log {args.db}; bots at {args.speed:g}× a person's speed")
    print(f"pihr demo: live view http://127.0.0.1:{port}/view?token={viewer}", flush=True)
    model = UserModel()
    bots = [ScriptedUser(u.id, tokens[u.id], movement_time=model.movement_time, reset_pause=model.reset_pause,
                         rate_hz=args.rate) for u in spec.users]
    tasks: dict[str, TaskMsg] = {}
    t_start = time.monotonic()

    def live(bot, msg) -> None:
        if isinstance(msg, TaskMsg):
            tasks[bot.user] = msg
        elif isinstance(msg, PlanMsg) and msg.phase == "place":
            task = tasks.get(bot.user)
            rec = bot.moves[-1]
            move = task.move if task is not None else None
            label = f"{(move or 0) + 1:>3}/{n}" if move is not None else "  ?"
            print(f"  move {label}  {bot.user}  {msg.object:<6} prop {msg.prop:<4} "
                  f"to ({msg.virtual_target[0]:.2f}, {msg.virtual_target[1]:.2f})  "
                  f"resets {rec.resets}  (total {sum(u.stats['resets'] for u in sync.session.users.values())})  "
                  f"t {time.monotonic() - t_start:6.1f} s", flush=True)

    try:
        nets = await play(url, bots, lambda: sync.session.done, speed=args.speed, on_message=live,
                          timeout=max(600.0, 20.0 * n / args.speed))
    finally:
        server.should_exit = True
        await serving
        log.close()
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
                       title=f"scene {spec.name}, thresholds {spec.thresholds.name} ({spec.thresholds.translation_rule}), "
                             f"{n} moves, one session "
                             f"(completion time: live at {args.speed:g}× speed; simulated at a person's speed)"))
    print("\n" + format_per_user([live_run, sim, base]))
    offsets = sum(len(b.offsets) for b in nets)
    in_order = all(b.offsets_in_order for b in nets)
    print(f"\nover the wire: {offsets} poses answered, each once and in order: {'yes' if in_order else 'NO'}; "
          f"decision time warm p50 {live_run['decision_ms']['p50']:.2f} ms, p99 {live_run['decision_ms']['p99']:.2f} ms, "
          f"first {live_run['decision_ms']['first']:.2f} ms")
    print(f"same decisions as `pihr simulate` on this scene, method and seed: {'yes' if same else 'NO'} "
          f"({len(live_run['decisions'])} redirections, {live_run['resets']} resets)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": " ".join(["pihr"] + args.argv), "runs": [live_run, sim, base]},
                                        indent=1))
        print(f"wrote {args.json}")
    return 0 if same and in_order else 1
