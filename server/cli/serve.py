"""``pihr serve``: serve one session over WebSocket, with its durable log."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pihr.server.cli.options import (DEFAULT_METHOD, DEFAULT_STRATEGY, add_decision_budget, add_limits,
                                     add_reset_aware, add_translation_rule,
                                     limits_from, settings_from, with_rule)
from pihr.server.engine.methods import METHODS
from pihr.server.engine.strategies import STRATEGIES
from pihr.server.scenes.shipped import scene_path


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the haptic server for a session (WebSocket /ws)",
                       description="Serve one session: users connect over WebSocket at /ws, say hello with "
                                   "their token, and get plans, offsets and reset prompts.")
    p.add_argument("--scene", type=scene_path, required=True, help="scene file (TOML), or the name of a shipped one")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1: loopback only)")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--method", default=DEFAULT_METHOD, choices=sorted(METHODS))
    p.add_argument("--strategy", default=DEFAULT_STRATEGY, choices=STRATEGIES)
    p.add_argument("--mode", default=None, choices=["script", "free"],
                   help="script: the scene's script, turn by turn; free: users choose their moves (default: free for "
                        "a scene with a [game], else script)")
    add_translation_rule(p)
    add_reset_aware(p)
    add_decision_budget(p)
    from pihr.server.session.task_models import TASK_MODELS
    p.add_argument("--task-model", default="uniform", choices=sorted(TASK_MODELS),
                   help="what the look-ahead planners (expected, lookahead1..3) assume of the next pick: uniform (each "
                        "object a user may move alike), script (the script's next task), chess (the legal moves of the "
                        "side to move); other methods ignore it (docs/design.md §11)")
    p.add_argument("--seed", type=int, default=0, help="seed of the script when the scene file has none")
    p.add_argument("--moves", type=int, default=25, help="moves per user of a generated script")
    p.add_argument("--participant", default=None, type=participant_id, metavar="ID",
                   help="the participant this session is run for (e.g. P07): kept in the log, shown in the view, "
                        "and what `pihr report` pairs conditions by")
    p.add_argument("--db", type=Path, default=None,
                   help="SQLite session log; by default a new file per start, "
                        "runs/<scene>[-<participant>]-<YYYYmmdd-HHMMSS>.db. Given an unfinished log, the server "
                        "resumes its session (after a crash); a finished log is refused")
    p.add_argument("--exit-when-done", action="store_true",
                   help="exit once the session is over (every user has had session_done); by default the server "
                        "stays up, read-only, for the view and the experimenter's API")
    p.add_argument("--echo", action="store_true", help="also serve /echo, a bare echo WebSocket (latency baseline)")
    p.add_argument("--decisions", default="process", choices=["process", "thread", "inline"],
                   help="where decisions are made: a planner process or thread, poses answered meanwhile; "
                        "or inline on the event loop, every pose waiting (the comparison of bench/during_decisions.py)")
    p.add_argument("--viewer-token", default=None,
                   help="token of the read-only live view at /view (by default $PIHR_VIEWER_TOKEN, else made at "
                        "start and printed; never stored)")
    p.add_argument("--admin-token", default=None,
                   help="the experimenter's token, sent as 'Authorization: Bearer …' to /session, /events, /metrics, "
                        "/docs, /openapi.json (by default $PIHR_ADMIN_TOKEN, else made at start and printed; never "
                        "stored)")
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



PARTICIPANT_MAX = 64


def participant_id(text: str) -> str:
    """``--participant``: letters, digits, '_', '.', '-' (it goes into a file name), at most 64."""
    import re
    if not re.fullmatch(r"[A-Za-z0-9_.-]{1,%d}" % PARTICIPANT_MAX, text) or text.startswith("."):
        raise argparse.ArgumentTypeError(f"{text!r}: a participant id is 1-{PARTICIPANT_MAX} letters, digits, "
                                         "'_', '.' or '-', not starting with '.'")
    return text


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
    from pihr.server.sync.manager import token_hash

    spec = with_rule(load_scene(args.scene), args)
    args.mode = args.mode or ("free" if spec.game is not None else "script")
    if spec.game is not None and args.mode != "free":
        print(f"pihr serve: {args.scene}: a scene with a [game] is played in free mode (the players choose their "
              "moves); leave out --mode script", file=sys.stderr)
        return 2
    if args.mode == "script" and not spec.script:
        spec = spec.with_script(generate_script(spec, args.seed, args.moves))
    db = args.db or new_log_path(Path("runs"), spec.name, args.participant)
    scores = engine_scores(args.task_model)
    log = EventLog(db)
    try:
        limits = limits_from(args)
        sync, tokens = build_sync(spec, args.method, args.strategy, args.mode, known_hashes=stored_token_hashes(log),
                                  settings=settings_from(args), limits=limits,
                                  task_model=args.task_model, move_scores=scores)
    except ValueError as e:
        log.close()
        print(f"pihr: {e}", file=sys.stderr)
        return 2
    meta = log.meta()
    if args.participant is not None and meta.get("participant", args.participant) != args.participant:
        log.close()
        print(f"pihr: {db} is participant {meta['participant']}'s log, not {args.participant}'s; use another --db",
              file=sys.stderr)
        return 2
    sync.participant = args.participant or meta.get("participant")
    try:
        resumed = open_log(log, sync, {**identity(sync, args.method, args.strategy, args.mode),
                                       "task_model": args.task_model})
    except LogMismatch as e:
        log.close()
        print(f"pihr: {e}", file=sys.stderr)
        return 2
    if sync.session.done:
        ended = next((e["data"].get("ended_at") for e in log.events(kind="session_done", limit=1)), None)
        log.close()
        print(f"pihr: {db} is a finished session (ended {ended or 'before this pihr logged the end'}); a finished log "
              f"is never continued. Start without --db for a new log, or give a new file with --db; "
              f"`pihr report {db}` analyses it", file=sys.stderr)
        return 2
    log.set_meta({"source": "live", **({"participant": sync.participant} if sync.participant else {})})
    s = sync.session
    progress = (f"move {s.cursor + 1} of {len(spec.script)}, " if args.mode == "script" else
                f"{s.game.status()['moves']} plies played, " if s.game is not None else "")
    print(f"pihr: session log {db}" + (f" (resumed: {progress}{len(s.interactions)} redirections so far)"
                                        if resumed else ""))
    what = f"a {spec.game.kind} game" if spec.game is not None else \
        f"{len(spec.script)} scripted moves" if args.mode == "script" else "moves chosen by the users"
    print(f"pihr: session {spec.name!r}, {args.method}/{args.strategy}, {args.mode} mode, {what}"
          + (f", participant {sync.participant}" if sync.participant else ""))
    if not resumed and args.db is None:
        print(f"pihr: after a crash, resume this session with --db {db}")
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
    admin = args.admin_token or os.environ.get("PIHR_ADMIN_TOKEN") or new_token()
    users_tokens = {token_hash(t) for t in (viewer, admin)} & set(sync.token_hashes.values())
    if users_tokens or viewer == admin:
        log.close()
        print("pihr: the viewer's and the experimenter's tokens must differ from each other and from every "
              "user's token", file=sys.stderr)
        return 2
    print(f"pihr: live view (read-only) {http_scheme}://{args.host}:{args.port}/view?token={viewer}")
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
    server: list = []

    def finished(done) -> None:
        """The session is over: its summary on the console; with --exit-when-done, the server stops
        (uvicorn finishes sending what is queued, then closes every connection)."""
        print(summary_table(done), flush=True)
        if args.exit_when_done and server:
            server[0].should_exit = True
        else:
            print("pihr: the session is over; the server stays up read-only (view, /session, /events). Ctrl-C ends it.",
                  flush=True)

    app = create_app(sync, log, echo=args.echo, viewer_token=viewer, admin_token=admin, decisions=args.decisions,
                     allow_hosts=default_hosts(args.host) | set(args.allow_host), allow_origins=args.allow_origin,
                     on_session_done=finished)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level="warning",
                            **uvicorn_settings(limits, app.state.pace), **tls)
    server.append(uvicorn.Server(config))
    try:
        server[0].run()
    finally:
        log.close()
    return 0


def engine_scores(task_model: str):
    """For ``--task-model chess-engine``, Stockfish's light scores (closed at exit); where Stockfish is not
    installed, None, said once: the moves are then weighed alike (docs/design.md §11)."""
    if task_model != "chess-engine":
        return None
    import atexit

    from pihr.server.stockfish import EngineScores
    scores = EngineScores.open()
    if scores is None:
        print("pihr serve: --task-model chess-engine: Stockfish is not installed (apt-get install stockfish); the "
              "legal moves are weighed alike, as with --task-model chess", file=sys.stderr)
        return None
    atexit.register(scores.close)
    return scores


def new_log_path(folder: Path, scene: str, participant: str | None, now=None) -> Path:
    """``folder/<scene>[-<participant>]-<YYYYmmdd-HHMMSS>.db``, a file that does not exist yet (``-2``,
    ``-3`` … added within one second): a new start never continues an old log by default."""
    import datetime
    stamp = (now or datetime.datetime.now()).strftime("%Y%m%d-%H%M%S")
    stem = "-".join([scene] + ([participant] if participant else []) + [stamp])
    path, n = folder / f"{stem}.db", 1
    while path.exists():
        n += 1
        path = folder / f"{stem}-{n}.db"
    return path


def summary_table(done) -> str:
    """The console's summary of ``session_done``: a line per user and the totals."""
    rows = [("user", "moves", "redirections", "resets", "reset rate", "hand distance (m)")]
    for uid, f in done.users.items():
        rows.append((uid, str(f.moves), str(f.redirections), str(f.resets), f"{f.reset_rate:.3f}",
                     f"{f.hand_distance_m:.2f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    who = f" for participant {done.participant}" if done.participant else ""
    return "\n".join([f"pihr: session done{who} at {done.ended_at}: reset rate {done.reset_rate:.3f}, "
                      f"completion {done.completion_time_s:.1f} s", *lines])

