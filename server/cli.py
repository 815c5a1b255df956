"""The ``pihr`` command line."""

from __future__ import annotations

import argparse
import json
import secrets
import sys
from pathlib import Path

from .limits import Limits
from .retargeting import EngineSettings, Thresholds
from .retargeting.gains import ONE_SIDED, PRESETS, TRANSLATION_RULES
from .retargeting.methods import METHODS

SIM_METHODS = (*METHODS, "oracle")
"""What ``pihr simulate`` runs: the engine's methods and the oracle bound (never a live method)."""
from .retargeting.strategies import STRATEGIES


def _csv(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def _thresholds(args, rule: str = ONE_SIDED) -> Thresholds:
    """The thresholds the flags give; the translation rule is ``rule`` unless --translation-rule says."""
    rule = args.translation_rule or rule
    if args.angular is not None or args.translation is not None:
        if args.angular is None or args.translation is None:
            raise SystemExit("pihr: --angular and --translation go together")
        return Thresholds(args.angular, args.translation, f"{args.angular:g}°/{args.translation:g}", rule)
    return Thresholds.preset(args.threshold, rule)


def _add_translation_rule(p) -> None:
    p.add_argument("--translation-rule", choices=TRANSLATION_RULES, default=None,
                   help="how the translation gain is read (docs/design.md §2): one-sided |v|/|p| or two-sided "
                        "max(|v|/|p|, |p|/|v|) (default: the scene file's, one-sided when it says nothing)")


def _add_reset_aware(p, both: bool = False) -> None:
    p.add_argument("--reset-aware", choices=["on", "off", "both"] if both else ["on", "off"], default="on",
                   help="PIHR, beyond the paper: judge a candidate that needs a reset by its redirection from the "
                        "reset point (default on; off: the paper's PIHR" + ("; both: each PIHR condition both "
                        "ways, side by side" if both else "") + "; docs/ahead.md)")


def _settings(args) -> EngineSettings:
    return EngineSettings(reset_aware=args.reset_aware == "on")


def _with_rule(spec, args):
    """``spec`` with the --translation-rule given, if any."""
    if args.translation_rule is None:
        return spec
    return spec.with_thresholds(spec.thresholds.with_rule(args.translation_rule))


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="replay the paper's study offline with simulated users",
                       description="Replay a scripted study with simulated users on the same session "
                                   "state machine the server runs, and print the paper's kind of table.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scene", type=Path, help="scene file (TOML)")
    src.add_argument("--generate", type=str.upper, choices=["U", "C", "TWO-USER"],
                     help="the paper's random scene, laid out from the seed: U, C (single user) or two-user")
    p.add_argument("--threshold", default=None, choices=sorted(PRESETS),
                   help="gain thresholds preset (default: the scene's, T2 for generated scenes)")
    p.add_argument("--angular", type=float, help="custom angular threshold (degrees)")
    p.add_argument("--translation", type=float, help="custom translation-gain threshold")
    _add_translation_rule(p)
    p.add_argument("--methods", type=_csv, default=["pihr", "cc1", "cc2"],
                   help="comma list of " + ",".join(SIM_METHODS) + " (oracle: the bound of a beam search over "
                        "the whole known script; docs/ahead.md)")
    p.add_argument("--beam", type=int, default=64, help="oracle: beam width of its search (default 64)")
    _add_reset_aware(p, both=True)
    p.add_argument("--strategies", type=_csv, default=["equivalent"], help="comma list of " + ",".join(STRATEGIES))
    p.add_argument("--seeds", type=int, default=10, help="number of seeds (default 10)")
    p.add_argument("--seed-start", type=int, default=0)
    p.add_argument("--moves", type=int, default=None,
                   help="moves per user (default 50; 25 for two-user, as in the paper's study 2)")
    p.add_argument("--noise", type=float, default=0.0, help="placement noise σ of the simulated user (m)")
    p.add_argument("--json", type=Path, help="write runs and summary to this JSON file")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_simulate)


def cmd_simulate(args) -> int:
    from .scene_file import load_scene
    from .simulator import RunConfig, UserModel, run_many, summarise
    from .simulator.report import format_per_user, format_table
    from .simulator.runner import FixedScene, GeneratedScene

    for m in args.methods:
        if m not in SIM_METHODS:
            raise SystemExit(f"pihr: unknown method {m!r}; choose from {', '.join(SIM_METHODS)}")
    if args.beam < 1:
        raise SystemExit("pihr: --beam must be at least 1")
    for s in args.strategies:
        if s not in STRATEGIES:
            raise SystemExit(f"pihr: unknown strategy {s!r}; choose from {', '.join(STRATEGIES)}")
    if args.moves is None:
        args.moves = 25 if (args.generate or "").upper() == "TWO-USER" else 50
    if args.seeds < 1 or args.moves < 1:
        raise SystemExit("pihr: --seeds and --moves must be at least 1")
    if args.scene:
        spec = load_scene(args.scene)
        if args.threshold or args.angular is not None:
            spec = spec.with_thresholds(_thresholds(args, spec.thresholds.translation_rule))
        spec = _with_rule(spec, args)
        factory = FixedScene(spec, args.moves)
        label = f"scene {spec.name}"
        if spec.script:
            args.moves = len(spec.script)  # the file's own script, for the title and the JSON
        thresholds = spec.thresholds
    else:
        kind = (args.generate or "U").upper()
        args.threshold = args.threshold or "T2"
        thresholds = _thresholds(args)
        factory = GeneratedScene(kind, args.moves, thresholds)
        label = f"scene {kind}"
    model = UserModel(placement_noise=args.noise)
    several = len(factory(args.seed_start).users) > 1 or len(args.strategies) > 1
    configs = []
    ways = {"off": [False], "on": [True], "both": [False, True]}[args.reset_aware]
    for m in args.methods:
        for s in (args.strategies if m == "pihr" else ["equivalent"]):
            for aware in (ways if m == "pihr" else [False]):
                configs.append(RunConfig(method=m, strategy=s, user_model=model, named_strategy=several,
                                         beam=args.beam, settings=EngineSettings(reset_aware=aware)))
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    runs = run_many(factory, configs, seeds, workers=args.workers, progress=False if args.no_progress else None)
    summary = summarise(runs)
    title = f"{label}, thresholds {thresholds.name} ({thresholds.angular_deg:g}°, {thresholds.translation:g}, " \
            f"{thresholds.translation_rule}), " \
            f"{args.seeds} seeds from {args.seed_start}, {args.moves} moves" + ("" if args.scene else " per user")
    conditions = [c.condition for c in configs]
    reference = next((c for c in ("pihr/weighted+reset-aware", "pihr/weighted") if c in conditions), None)
    print(format_table(runs, title=title, reference=reference))
    if len(runs[0]["users"]) > 1:
        print("\n" + format_per_user(runs))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"command": " ".join(["pihr"] + args.argv), "scene": label, "threshold": thresholds.name,
               "thresholds": {"angular_deg": thresholds.angular_deg, "translation": thresholds.translation,
                              "translation_rule": thresholds.translation_rule},
               "seeds": list(seeds), "moves": args.moves, "runs": runs, "summary": summary}
        args.json.write_text(json.dumps(doc, indent=1))
        print(f"\nwrote {args.json}")
    return 0


def _add_serve(sub) -> None:
    p = sub.add_parser("serve", help="run the haptic server for a session (WebSocket /ws)",
                       description="Serve one session: users connect over WebSocket at /ws, say hello with "
                                   "their token, and get plans, offsets and reset prompts.")
    p.add_argument("--scene", type=Path, required=True, help="scene file (TOML)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback only)")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--method", default="pihr", choices=sorted(METHODS))
    p.add_argument("--strategy", default="weighted", choices=STRATEGIES)
    p.add_argument("--mode", default="script", choices=["script", "free"])
    _add_translation_rule(p)
    _add_reset_aware(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the script when the scene file has none")
    p.add_argument("--moves", type=int, default=25, help="moves per user of a generated script")
    p.add_argument("--db", type=Path, default=None,
                   help="SQLite session log (default runs/<scene name>.db); a server started again on the "
                        "same log resumes its session")
    p.add_argument("--echo", action="store_true", help="also serve /echo, a bare echo WebSocket (latency baseline)")
    p.add_argument("--viewer-token", default=None,
                   help="token of the read-only live view at /view (default: made once and kept in the log)")
    lim = p.add_argument_group("limits (docs/reliability.md)")
    d = Limits()
    lim.add_argument("--max-connections", type=int, default=d.max_connections)
    lim.add_argument("--rate-limit", type=float, default=d.messages_per_second, help="messages per second per connection")
    lim.add_argument("--burst", type=float, default=d.burst, help="messages a connection may send at once")
    lim.add_argument("--hello-timeout", type=float, default=d.hello_timeout_s, help="s to join before being closed")
    lim.add_argument("--idle-timeout", type=float, default=d.idle_timeout_s, help="s of silence before being closed")
    lim.add_argument("--ping-interval", type=float, default=d.ping_interval_s, help="s between WebSocket pings")
    lim.add_argument("--ping-timeout", type=float, default=d.ping_timeout_s, help="s to answer a ping")
    p.set_defaults(func=cmd_serve)


def limits_from(args) -> "Limits":
    return Limits(messages_per_second=args.rate_limit, burst=args.burst, max_connections=args.max_connections,
                  hello_timeout_s=args.hello_timeout, idle_timeout_s=args.idle_timeout,
                  ping_interval_s=args.ping_interval, ping_timeout_s=args.ping_timeout)


def build_sync(spec, method: str, strategy: str, mode: str, token_factory=None, known_tokens=None, limits=None,
               settings=None):
    """The SyncManager for ``spec``: each user's token from the scene file, else the one the log
    remembers (``known_tokens``), else a new random one."""
    import secrets

    from .retargeting import make_planner
    from .session import Session, SessionConfig
    from .sync import SyncManager

    make = token_factory or (lambda: secrets.token_urlsafe(12))
    known = known_tokens or {}
    tokens = {u.id: u.token or known.get(u.id) or make() for u in spec.users}
    session = Session(spec, make_planner(method, spec.thresholds, settings), SessionConfig(strategy=strategy, mode=mode))
    return SyncManager(session, tokens, limits=limits), tokens


def cmd_serve(args) -> int:
    import uvicorn

    from .app import create_app
    from .scenario import generate_script
    from .scene_file import load_scene

    from .eventlog import EventLog
    from .journal import LogMismatch, identity, open_log, stored_tokens

    spec = _with_rule(load_scene(args.scene), args)
    if args.mode == "script" and not spec.script:
        spec = spec.with_script(generate_script(spec, args.seed, args.moves))
    db = args.db or Path("runs") / f"{spec.name}.db"
    log = EventLog(db)
    try:
        limits = limits_from(args)
        sync, tokens = build_sync(spec, args.method, args.strategy, args.mode, known_tokens=stored_tokens(log),
                                  settings=_settings(args),
                                  limits=limits)
    except ValueError as e:
        log.close()
        print(f"pihr: {e}", file=sys.stderr)
        return 2
    try:
        resumed = open_log(log, sync, identity(sync, args.method, args.strategy, args.mode))
    except LogMismatch as e:
        log.close()
        print(f"pihr: {e}", file=sys.stderr)
        return 2
    s = sync.session
    print(f"pihr: session log {db}" + (f" (resumed: move {s.cursor + 1} of {len(spec.script)}, "
                                        f"{len(s.interactions)} redirections so far)" if resumed else ""))
    print(f"pihr: session {spec.name!r}, {args.method}/{args.strategy}, {args.mode} mode, "
          f"{len(spec.script)} scripted moves")
    print(f"pihr: listening on ws://{args.host}:{args.port}/ws  (health: http://{args.host}:{args.port}/health)")
    for user, token in tokens.items():
        print(f"pihr: user {user} token {token}")
    viewer = args.viewer_token or log.meta().get("viewer_token") or secrets.token_urlsafe(12)
    log.set_meta({"viewer_token": viewer})  # the same view link after a restart
    print(f"pihr: live view (read-only) http://{args.host}:{args.port}/view?token={viewer}")
    sys.stdout.flush()
    try:
        uvicorn.run(create_app(sync, log, echo=args.echo, viewer_token=viewer), host=args.host, port=args.port,
                    log_level="warning", **limits.uvicorn_settings())
    finally:
        log.close()
    return 0


DEMO_SCENE = Path(__file__).resolve().parent.parent / "config" / "scenes" / "chess.toml"


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="the server and two bot users playing chess over WebSockets (make demo)",
                       description="Start the server on loopback and two scripted users that play the chess "
                                   "scene over real WebSockets, one line per move, then the summary table of "
                                   "`pihr simulate` beside the simulator's run of the same session.")
    p.add_argument("--scene", type=Path, default=DEMO_SCENE, help="scene file (default: the chess scene)")
    p.add_argument("--method", default="pihr", choices=sorted(METHODS))
    p.add_argument("--strategy", default="weighted", choices=STRATEGIES)
    _add_translation_rule(p)
    _add_reset_aware(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the script when the scene file has none")
    p.add_argument("--moves", type=int, default=25, help="moves per user of a generated script")
    p.add_argument("--speed", type=float, default=8.0,
                   help="how much faster than a person the bots move (default 8; 1 = real time)")
    p.add_argument("--rate", type=float, default=60.0, help="poses per second (bot time) while a hand moves")
    p.add_argument("--port", type=int, default=0, help="port (default: any free one)")
    p.add_argument("--viewer-token", default=None, help="token of the live view (default: a random one, printed)")
    p.add_argument("--db", type=Path, default=Path("runs") / "demo.db", help="session log (started afresh)")
    p.add_argument("--json", type=Path, help="write the live run and the simulated ones to this JSON file")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args) -> int:
    import asyncio

    from .scenario import generate_script
    from .scene_file import load_scene

    if args.speed <= 0 or args.rate <= 0:
        raise SystemExit("pihr: --speed and --rate must be positive")
    spec = _with_rule(load_scene(args.scene), args)
    if not spec.script:
        spec = spec.with_script(generate_script(spec, args.seed, args.moves))
    for suffix in ("", "-wal", "-shm"):
        Path(str(args.db) + suffix).unlink(missing_ok=True)
    return asyncio.run(_demo(spec, args))


async def _demo(spec, args) -> int:
    import asyncio
    import time

    import uvicorn

    from clients.bot import ScriptedUser
    from clients.netbot import play
    from protocol import PlanMsg, TaskMsg

    from .app import UVICORN_WS_SETTINGS, create_app
    from .eventlog import EventLog
    from .journal import identity, open_log
    from .simulator import RunConfig, UserModel, run_one
    from .simulator.report import format_per_user, format_table
    from .simulator.runner import run_record

    settings = _settings(args)
    sync, tokens = build_sync(spec, args.method, args.strategy, "script", settings=settings)
    log = EventLog(args.db)
    open_log(log, sync, identity(sync, args.method, args.strategy, "script"))
    viewer = args.viewer_token or secrets.token_urlsafe(12)
    config = uvicorn.Config(create_app(sync, log, viewer_token=viewer), host="127.0.0.1", port=args.port,
                            log_level="warning", **UVICORN_WS_SETTINGS)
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
          f"decision time p50 {live_run['decision_ms']['p50']:.2f} ms, p99 {live_run['decision_ms']['p99']:.2f} ms")
    print(f"same decisions as `pihr simulate` on this scene, method and seed: {'yes' if same else 'NO'} "
          f"({len(live_run['decisions'])} redirections, {live_run['resets']} resets)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": " ".join(["pihr"] + args.argv), "runs": [live_run, sim, base]},
                                        indent=1))
        print(f"wrote {args.json}")
    return 0 if same and in_order else 1


def _add_track(sub) -> None:
    p = sub.add_parser("track", help="stream a user's tracker poses to the server (OpenVR or mock)",
                       description="Stream the hand and prop trackers of one user to a pihr server at the "
                                   "tracker rate, show the offsets and prompts that come back, and reconnect "
                                   "with backoff when the server goes away.")
    p.add_argument("--server", required=True, help="ws://HOST:PORT/ws")
    p.add_argument("--user", required=True)
    p.add_argument("--token", required=True)
    p.add_argument("--session", default=None)
    p.add_argument("--backend", choices=["openvr", "mock"], default="openvr")
    p.add_argument("--roles", type=Path, help="roles file: tracker serials → roles, and the calibration "
                                              "(required with openvr)")
    p.add_argument("--rate", type=float, default=None, help="poses per second (default: openvr 90, mock 120)")
    p.add_argument("--app-type", choices=["background", "other"], default="background",
                   help="OpenVR application type (default background: no compositor)")
    p.add_argument("--max-attempts", type=int, default=8, help="failed connections in a row before giving up")
    m = p.add_argument_group("mock backend")
    m.add_argument("--speed", type=float, default=1.0, help="hand speed (m/s)")
    m.add_argument("--latency", type=float, default=0.0, help="tracker latency (s)")
    m.add_argument("--jitter", type=float, default=0.0, help="tracking noise σ (m)")
    m.add_argument("--dropout", type=float, default=0.0, help="chance per frame of a dropout")
    m.add_argument("--placement-noise", type=float, default=0.0, help="σ of the placement (m)")
    m.add_argument("--no-props", action="store_true", help="do not report prop trackers (another mock does)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.set_defaults(func=cmd_track)


def cmd_track(args) -> int:
    import asyncio

    from clients.track import GiveUp, MockRoles, Streamer, print_status
    from clients.trackers.base import TrackerError

    try:
        if args.roles is not None:
            from clients.calibration import CalibrationError, load_roles
            try:
                roles = load_roles(args.roles)
            except CalibrationError as e:
                print(f"pihr track: {e}", file=sys.stderr)
                return 2
        elif args.backend == "mock":
            roles = MockRoles()
        else:
            print("pihr track: --roles FILE is needed with the openvr backend (tracker serials and calibration)",
                  file=sys.stderr)
            return 2
        if args.backend == "openvr":
            from clients.trackers.openvr_backend import OpenVRBackend
            backend = OpenVRBackend(args.rate or 90.0, args.app_type)
        else:
            from clients.trackers.mock import MockConfig, MockTracker
            to_tracking = roles.transform.inverse() if getattr(roles, "transform", None) is not None else None
            backend = MockTracker(args.user, MockConfig(rate_hz=args.rate or 120.0, speed=args.speed,
                                                        latency=args.latency, jitter=args.jitter, dropout=args.dropout,
                                                        placement_noise=args.placement_noise, seed=args.seed),
                                  to_tracking=to_tracking, report_props=not args.no_props)
    except TrackerError as e:
        print(f"pihr track: {e}", file=sys.stderr)
        return 2
    streamer = Streamer(args.server, args.user, args.token, backend, roles, session=args.session,
                        max_attempts=args.max_attempts, status=print_status)

    async def go() -> str:
        stop = asyncio.Event()
        if args.duration is not None:
            asyncio.get_running_loop().call_later(args.duration, stop.set)
        return await streamer.run(stop)

    try:
        asyncio.run(go())
    except GiveUp as e:
        print(f"\npihr track: {e}", file=sys.stderr)
        return 1
    finally:
        backend.close()
    print(f"\npihr track: stopped after {streamer.seq} poses, {len(streamer.offsets)} offsets, "
          f"{streamer.skipped} frames without a valid hand pose")
    return 0


def _add_calibrate(sub) -> None:
    from clients import calibration
    p = sub.add_parser("calibrate", help="fit the tracking → table transform from recorded points",
                       description="Fit the transform from the tracking space to the table frame (least squares) "
                                   "from three or more tracker positions recorded at known table points, report "
                                   "the residual, and write it into the roles file.")
    calibration.add_arguments(p)
    p.set_defaults(func=calibration.run)


BENCH_DIR = Path(__file__).resolve().parent.parent / "bench"


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="speed against accuracy: benchmarks, JSON and charts",
                       description="Run the benchmarks in bench/ and write their JSON and PNG charts under --out: "
                                   "decision latency against reset rate (the Pareto chart), decision time against "
                                   "scene size, the server's round trip against users, and the engine against the "
                                   "plain-loop Algorithm 3; with --stability, where each method fails.")
    p.add_argument("--out", type=Path, default=Path("runs/bench"))
    p.add_argument("--stability", action="store_true", help="run only the stability sweep")
    p.add_argument("--only", type=_csv, default=None, help="comma list of pareto,scaling,server,reference,ahead")
    p.add_argument("--seeds", type=int, default=None, help="seeds per point (default: each benchmark's own)")
    p.add_argument("--quick", action="store_true", help="a small run of everything (for a smoke test)")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    import subprocess

    from .extras import require
    require("study", "bench")  # the charts

    out = str(args.out)
    q = args.quick
    seeds = [] if args.seeds is None else ["--seeds", str(args.seeds)]
    jobs = {
        "pareto": ["pareto.py", "--out", out, *(["--seeds", "2", "--moves", "5"] if q else seeds)],
        "scaling": ["scaling.py", "--out", out, *(["--decisions", "3"] if q else [])],
        "server": ["server_rtt.py", "--users", *(["1", "2"] if q else ["1", "2", "4", "8", "16", "32"]),
                   "--duration", "1" if q else "10", "--block", "0.5" if q else "5",
                   "--json", f"{out}/server_rtt.json", "--png", f"{out}/server_rtt.png"],
        "reference": ["decisions.py", "--json", f"{out}/decisions.json", *(["--repeats", "20", "--ref-repeats", "2"] if q else [])],
        "ahead": ["ahead.py", "--out", out, *(["--quick"] if q else seeds)],
    }
    if args.stability:
        chosen = {"stability": ["stability.py", "--out", out, *(["--seeds", "1", "--moves", "4"] if q else seeds)]}
    else:
        names = args.only or list(jobs)
        unknown = [n for n in names if n not in jobs]
        if unknown:
            raise SystemExit(f"pihr: unknown benchmark {', '.join(unknown)}; choose from {', '.join(jobs)}")
        chosen = {n: jobs[n] for n in names}
    failed = []
    for name, cmd in chosen.items():
        print(f"pihr bench: {name}: {' '.join(['python', 'bench/' + cmd[0]] + cmd[1:])}", flush=True)
        if subprocess.run([sys.executable, str(BENCH_DIR / cmd[0]), *cmd[1:]]).returncode != 0:
            failed.append(name)
    if failed:
        print(f"pihr bench: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    print(f"pihr bench: results in {out}")
    return 0


def _add_export(sub) -> None:
    p = sub.add_parser("export", help="a session log as CSV files (events, interactions, poses, users, meta)",
                       description="Write a session log's records as CSV files a pandas or R user reads "
                                   "directly; the columns are in docs/study.md. The log is opened read-only.")
    p.add_argument("db", type=Path, help="the session log (pihr serve --db)")
    p.add_argument("--out", type=Path, required=True, help="folder for the CSV files")
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from .export import ExportError, export
    try:
        counts = export(args.db, args.out)
    except ExportError as e:
        print(f"pihr export: {e}", file=sys.stderr)
        return 2
    for name, n in counts.items():
        print(f"{args.out / name}: {n} rows")
    return 0


def _add_report(sub) -> None:
    p = sub.add_parser("report", help="the paper's kind of results tables and box plots from logs and JSON",
                       description="Group runs (pihr simulate / pihr demo JSON, session logs) by condition, pair "
                                   "them by subject (seed or session), and write per metric mean ± sd, the "
                                   "reduction against each other condition, paired t-tests, Cohen's d, a "
                                   "repeated-measures ANOVA with sphericity check and Greenhouse-Geisser "
                                   "correction, and box plots: Markdown, CSV and PNG.")
    p.add_argument("inputs", nargs="+", type=Path, help="JSON files from pihr simulate --json, or session logs (.db)")
    p.add_argument("--out", type=Path, required=True, help="folder for report.md, the CSV tables and boxplots.png")
    p.add_argument("--title", default="Study report")
    p.set_defaults(func=cmd_report)


def cmd_report(args) -> int:
    from .extras import require
    require("study", "report")
    from .export import ExportError
    from .study_report import ReportError, report
    try:
        report(args.inputs, args.out, args.title)
    except (ReportError, ExportError) as e:
        print(f"pihr report: {e}", file=sys.stderr)
        return 2
    print((args.out / "report.md").read_text())
    print(f"wrote {args.out}/report.md, summary.csv, pairs.csv, anova.csv, boxplots.png")
    return 0


def main(argv: list[str] | None = None) -> int:
    from .runtime import limit_threads, tune_allocator
    from .scene_file import SceneFileError

    tune_allocator()
    limit_threads()
    parser = argparse.ArgumentParser(prog="pihr", description="Proxy-importance haptic retargeting server and tools.")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    _add_serve(sub)
    _add_demo(sub)
    _add_track(sub)
    _add_calibrate(sub)
    _add_bench(sub)
    _add_export(sub)
    _add_report(sub)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.argv = argv
    try:
        return args.func(args)
    except SceneFileError as e:
        print(f"pihr: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
