"""``pihr serve``: serve one session over WebSocket, with its durable log."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pihr.server.cli.options import (add_decision_budget, add_limits, add_reset_aware, add_translation_rule,
                                     limits_from, settings_from, with_rule)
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
    add_decision_budget(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the script when the scene file has none")
    p.add_argument("--moves", type=int, default=25, help="moves per user of a generated script")
    p.add_argument("--db", type=Path, default=None,
                   help="SQLite session log (default runs/<scene name>.db); a server started again on the "
                        "same log resumes its session")
    p.add_argument("--echo", action="store_true", help="also serve /echo, a bare echo WebSocket (latency baseline)")
    p.add_argument("--decisions", default="process", choices=["process", "thread", "inline"],
                   help="where decisions are made: a planner process (default) or thread, poses answered meanwhile; "
                        "or inline on the event loop, every pose waiting (the comparison of bench/during_decisions.py)")
    p.add_argument("--viewer-token", default=None,
                   help="token of the read-only live view at /view (default: $PIHR_VIEWER_TOKEN, else made at start and "
                        "printed; never stored)")
    p.add_argument("--admin-token", default=None,
                   help="the experimenter's token, sent as 'Authorization: Bearer …' to /session, /events, /metrics, "
                        "/docs, /openapi.json (default: $PIHR_ADMIN_TOKEN, else made at start and printed; never stored)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="a further name clients may reach the server by (Host header; repeatable; '*' for any); "
                        "by default the --host address, localhost, 127.0.0.1, ::1 and this machine's names")
    p.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                   help="a further browser origin (scheme://host:port) allowed on /ws and /view/ws (repeatable); "
                        "the server's own origin and native clients (no Origin) always are")
    p.add_argument("--tls-cert", type=Path, default=None, metavar="FILE",
                   help="serve wss:// and https:// with this certificate (PEM; `pihr cert` makes one); needs --tls-key")
    p.add_argument("--tls-key", type=Path, default=None, metavar="FILE", help="the certificate's private key (PEM)")
    add_limits(p)
    p.set_defaults(func=run)



def tls_settings(args: argparse.Namespace) -> dict[str, str]:
    """uvicorn's SSL settings of ``--tls-cert``/``--tls-key`` ({} without them); ValueError, in one line,
    when only one is given or they do not load (better said here than in uvicorn's traceback)."""
    cert, key = getattr(args, "tls_cert", None), getattr(args, "tls_key", None)
    if cert is None and key is None:
        return {}
    if cert is None or key is None:
        raise ValueError("--tls-cert and --tls-key go together (the certificate and its private key)")
    import ssl
    for flag, f in (("--tls-cert", cert), ("--tls-key", key)):
        if not f.is_file():
            raise ValueError(f"{flag}: no such file: {f}")
    try:
        ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(str(cert), str(key))
    except (ssl.SSLError, OSError) as e:
        raise ValueError(f"--tls-cert {cert} / --tls-key {key} do not load as a certificate and its key: {e}") from e
    return {"ssl_certfile": str(cert), "ssl_keyfile": str(key)}


def run(args: argparse.Namespace) -> int:
    try:
        tls = tls_settings(args)
    except ValueError as e:
        print(f"pihr serve: {e}", file=sys.stderr)
        return 2
    ws_scheme, http_scheme = ("wss", "https") if tls else ("ws", "http")
    import uvicorn

    from pihr.server.net.app import create_app
    from pihr.server.scenes.scenario import generate_script
    from pihr.server.scenes.scene_file import load_scene
    from pihr.server.store.eventlog import EventLog
    from pihr.server.store.journal import LogMismatch, identity, open_log, stored_token_hashes
    from pihr.server.sync.build import build_sync, new_token

    spec = with_rule(load_scene(args.scene), args)
    if args.mode == "script" and not spec.script:
        spec = spec.with_script(generate_script(spec, args.seed, args.moves))
    db = args.db or Path("runs") / f"{spec.name}.db"
    log = EventLog(db)
    try:
        limits = limits_from(args)
        sync, tokens = build_sync(spec, args.method, args.strategy, args.mode, known_hashes=stored_token_hashes(log),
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
    print(f"pihr: listening on {ws_scheme}://{args.host}:{args.port}/ws  (health: {http_scheme}://{args.host}:{args.port}/health)")
    for user, token in tokens.items():  # printed here once, never again
        if token is None:
            print(f"pihr: user {user} keeps the token issued at first start (kept hashed, cannot be shown again)")
        else:
            print(f"pihr: user {user} token {token}")
    for flag, value, variable in (("--viewer-token", args.viewer_token, "PIHR_VIEWER_TOKEN"),
                                  ("--admin-token", args.admin_token, "PIHR_ADMIN_TOKEN")):
        if value is not None:
            print(f"pihr: warning: {flag} on the command line is visible to every user of this machine (ps, shell "
                  f"history); set {variable} in the environment instead", file=sys.stderr)
    # Neither the viewer's nor the experimenter's token is written to the log: given (flag or
    # environment) it holds over restarts; else a new one is made at each start and printed once.
    log.delete_meta(["viewer_token"])  # a log of an older pihr kept it in clear
    viewer = args.viewer_token or os.environ.get("PIHR_VIEWER_TOKEN") or new_token()
    print(f"pihr: live view (read-only) {http_scheme}://{args.host}:{args.port}/view?token={viewer}")
    admin = args.admin_token or os.environ.get("PIHR_ADMIN_TOKEN") or new_token()
    if admin != args.admin_token and admin != os.environ.get("PIHR_ADMIN_TOKEN"):  # made here: say it once
        print(f"pihr: admin token {admin}  (Authorization: Bearer … on /session, /events, /metrics, /docs)")
    sys.stdout.flush()
    from pihr.server.net.guard import default_hosts, quiet_resource_errors, uvicorn_settings
    quiet_resource_errors()
    # Any other thread (a planner thread with --decisions thread, the threadpool of /events) holds
    # the interpreter between numpy's calls; the event loop waits for it at most this long
    # (CPython's default, 5 ms, would be half a 90 Hz frame).
    from pihr.server.net.app import SWITCH_INTERVAL_S
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    app = create_app(sync, log, echo=args.echo, viewer_token=viewer, admin_token=admin, decisions=args.decisions,
                     allow_hosts=default_hosts(args.host) | set(args.allow_host), allow_origins=args.allow_origin)
    try:
        uvicorn.run(app, host=args.host, port=args.port, log_level="warning", **uvicorn_settings(limits, app.state.pace), **tls)
    finally:
        log.close()
    return 0

