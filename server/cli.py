"""The ``pihr`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .retargeting import EngineSettings, Thresholds
from .retargeting.gains import PRESETS
from .retargeting.planners import METHODS
from .retargeting.strategies import STRATEGIES


def _csv(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def _thresholds(args) -> Thresholds:
    if args.angular is not None or args.translation is not None:
        if args.angular is None or args.translation is None:
            raise SystemExit("pihr: --angular and --translation go together")
        return Thresholds(args.angular, args.translation, f"{args.angular:g}°/{args.translation:g}")
    return Thresholds.preset(args.threshold)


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
    p.add_argument("--methods", type=_csv, default=["pihr", "cc1", "cc2"], help="comma list of " + ",".join(METHODS))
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
        if m not in METHODS:
            raise SystemExit(f"pihr: unknown method {m!r}; choose from {', '.join(METHODS)}")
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
            spec = spec.with_thresholds(_thresholds(args))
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
    for m in args.methods:
        for s in (args.strategies if m == "pihr" else ["equivalent"]):
            configs.append(RunConfig(method=m, strategy=s, user_model=model, named_strategy=several))
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    runs = run_many(factory, configs, seeds, workers=args.workers, progress=False if args.no_progress else None)
    summary = summarise(runs)
    title = f"{label}, thresholds {thresholds.name} ({thresholds.angular_deg:g}°, {thresholds.translation:g}), " \
            f"{args.seeds} seeds from {args.seed_start}, {args.moves} moves" + ("" if args.scene else " per user")
    conditions = [c.condition for c in configs]
    reference = "pihr/weighted" if "pihr/weighted" in conditions else None
    print(format_table(runs, title=title, reference=reference))
    if len(runs[0]["users"]) > 1:
        print("\n" + format_per_user(runs))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"command": " ".join(["pihr"] + args.argv), "scene": label, "threshold": thresholds.name,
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
    p.add_argument("--seed", type=int, default=0, help="seed of the script when the scene file has none")
    p.add_argument("--moves", type=int, default=25, help="moves per user of a generated script")
    p.add_argument("--db", type=Path, default=None,
                   help="SQLite session log (default runs/<scene name>.db)")
    p.set_defaults(func=cmd_serve)


def build_sync(spec, method: str, strategy: str, mode: str, token_factory=None):
    """The SyncManager for ``spec``: each user's token from the scene file, else a new random one."""
    import secrets

    from .retargeting import make_planner
    from .session import Session, SessionConfig
    from .sync import SyncManager

    make = token_factory or (lambda: secrets.token_urlsafe(12))
    tokens = {u.id: u.token if u.token else make() for u in spec.users}
    session = Session(spec, make_planner(method, spec.thresholds), SessionConfig(strategy=strategy, mode=mode))
    return SyncManager(session, tokens), tokens


def cmd_serve(args) -> int:
    import uvicorn

    from .app import UVICORN_WS_SETTINGS, create_app
    from .scenario import generate_script
    from .scene_file import load_scene

    spec = load_scene(args.scene)
    if args.mode == "script" and not spec.script:
        spec = spec.with_script(generate_script(spec, args.seed, args.moves))
    sync, tokens = build_sync(spec, args.method, args.strategy, args.mode)
    from .eventlog import EventLog
    db = args.db or Path("runs") / f"{spec.name}.db"
    log = EventLog(db)
    print(f"pihr: session log {db}")
    print(f"pihr: session {spec.name!r}, {args.method}/{args.strategy}, {args.mode} mode, "
          f"{len(spec.script)} scripted moves")
    print(f"pihr: listening on ws://{args.host}:{args.port}/ws  (health: http://{args.host}:{args.port}/health)")
    for user, token in tokens.items():
        print(f"pihr: user {user} token {token}")
    sys.stdout.flush()
    try:
        uvicorn.run(create_app(sync, log), host=args.host, port=args.port, log_level="warning", **UVICORN_WS_SETTINGS)
    finally:
        log.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    from .runtime import tune_allocator
    from .scene_file import SceneFileError

    tune_allocator()
    parser = argparse.ArgumentParser(prog="pihr", description="Proxy-importance haptic retargeting server and tools.")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    _add_serve(sub)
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
