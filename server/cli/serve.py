"""``pihr serve``: serve one session over WebSocket, with its durable log."""

from __future__ import annotations

import argparse
import secrets
import sys
from pathlib import Path

from pihr.server.cli.options import (add_limits, add_reset_aware, add_translation_rule, limits_from, settings_from,
                                     with_rule)
from pihr.server.engine.methods import METHODS
from pihr.server.engine.strategies import STRATEGIES
from pihr.server.scenes.shipped import scene_path


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the haptic server for a session (WebSocket /ws)",
                       description="Serve one session: users connect over WebSocket at /ws, say hello with "
                                   "their token, and get plans, offsets and reset prompts.")
    p.add_argument("--scene", type=scene_path, required=True, help="scene file (TOML), or the name of a shipped one")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback only)")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--method", default="pihr", choices=sorted(METHODS))
    p.add_argument("--strategy", default="weighted", choices=STRATEGIES)
    p.add_argument("--mode", default="script", choices=["script", "free"])
    add_translation_rule(p)
    add_reset_aware(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the script when the scene file has none")
    p.add_argument("--moves", type=int, default=25, help="moves per user of a generated script")
    p.add_argument("--db", type=Path, default=None,
                   help="SQLite session log (default runs/<scene name>.db); a server started again on the "
                        "same log resumes its session")
    p.add_argument("--echo", action="store_true", help="also serve /echo, a bare echo WebSocket (latency baseline)")
    p.add_argument("--viewer-token", default=None,
                   help="token of the read-only live view at /view (default: made once and kept in the log)")
    add_limits(p)
    p.set_defaults(func=run)



def run(args: argparse.Namespace) -> int:
    import uvicorn

    from pihr.server.net.app import create_app
    from pihr.server.scenes.scenario import generate_script
    from pihr.server.scenes.scene_file import load_scene
    from pihr.server.store.eventlog import EventLog
    from pihr.server.store.journal import LogMismatch, identity, open_log, stored_tokens
    from pihr.server.sync.build import build_sync

    spec = with_rule(load_scene(args.scene), args)
    if args.mode == "script" and not spec.script:
        spec = spec.with_script(generate_script(spec, args.seed, args.moves))
    db = args.db or Path("runs") / f"{spec.name}.db"
    log = EventLog(db)
    try:
        limits = limits_from(args)
        sync, tokens = build_sync(spec, args.method, args.strategy, args.mode, known_tokens=stored_tokens(log),
                                  settings=settings_from(args), limits=limits)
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

