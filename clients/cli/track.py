"""``pihr track``: stream a user's tracker poses to a pihr server (OpenVR, or the mock); with the
mock, several users on one mock table (a two-user study rehearsed in one process)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("track", help="stream a user's tracker poses to the server (OpenVR or mock)",
                       description="Stream the hand and prop trackers of one user to a pihr server at the "
                                   "tracker rate, show the plans, offsets and prompts that come back, reconnect "
                                   "with backoff when the server goes away, and stop when the server says the "
                                   "session is done. With --backend mock, --user may be given several times: "
                                   "those users share one mock table (a two-user study rehearsed in one process).")
    p.add_argument("--server", required=True, help="ws://HOST:PORT/ws, or wss://… for a server started with --tls-cert")
    p.add_argument("--user", required=True, action="append",
                   help="the user (as in the scene); with --backend mock, once per user to rehearse several")
    tokens = p.add_mutually_exclusive_group()
    tokens.add_argument("--token", action="append", help="the user's token (as `pihr serve` printed it); "
                                                         "once per --user, in the same order")
    tokens.add_argument("--tokens-file", type=Path, metavar="FILE",
                        help='TOML file of the users\' tokens, one line per user: u1 = "TOKEN"')
    p.add_argument("--session", default=None)
    p.add_argument("--backend", choices=["openvr", "mock"], default="openvr")
    p.add_argument("--roles", type=Path, help="roles file: tracker serials → roles, and the calibration "
                                              "(required with openvr)")
    p.add_argument("--rate", type=float, default=None, help="poses per second (default: openvr 90, mock 120)")
    p.add_argument("--app-type", choices=["background", "other"], default="background",
                   help="OpenVR application type (background: no compositor)")
    p.add_argument("--max-attempts", type=int, default=8, help="failed connections in a row before giving up")
    t = p.add_argument_group("TLS (wss://)").add_mutually_exclusive_group()
    t.add_argument("--tls-fingerprint", metavar="SHA256", default=None,
                   help="trust exactly the certificate with this SHA-256 (what `pihr cert` printed); no hostname check")
    t.add_argument("--tls-ca", metavar="FILE", type=Path, default=None,
                   help="trust certificates signed by this CA file (e.g. the server's cert.pem); hostname checked")
    m = p.add_argument_group("mock backend")
    m.add_argument("--speed", type=float, default=1.0, help="hand speed (m/s)")
    m.add_argument("--dwell", type=float, default=0.1, help="pause at each goal before the grasp, release or touch (s)")
    m.add_argument("--latency", type=float, default=0.0, help="tracker latency (s)")
    m.add_argument("--jitter", type=float, default=0.0, help="tracking noise σ (m)")
    m.add_argument("--dropout", type=float, default=0.0, help="chance per frame of a dropout")
    m.add_argument("--placement-noise", type=float, default=0.0, help="σ of the placement (m)")
    m.add_argument("--settle-radius", type=float, default=0.06,
                   help="a hand this close to its goal (m) is on it at the next frame, so that the server detects "
                        "each grab, placement and reset at the goal, as in `pihr simulate` (0: the hand glides in)")
    m.add_argument("--no-props", action="store_true",
                   help="do not report prop trackers (with one process per user: another one does)")
    m.add_argument("--seed", type=int, default=0, help="seed of the noise (the n-th --user's is SEED + n - 1)")
    m.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from pihr.clients.track import GiveUp, MockRoles, StatusBoard, Streamer, done_lines, print_status, run_all
    from pihr.clients.trackers.base import TrackerError

    try:
        tokens = _tokens(args)
    except ValueError as e:
        print(f"pihr track: {e}", file=sys.stderr)
        return 2
    users = args.user
    bad = _bad_numbers(args)
    if bad:
        print(f"pihr track: {bad}", file=sys.stderr)
        return 2
    if len(users) > 1 and args.backend != "mock":
        print("pihr track: several --user need --backend mock (with OpenVR, run one pihr track per user)",
              file=sys.stderr)
        return 2
    try:
        if args.roles is not None:
            from pihr.clients.calibration.checks import CalibrationError
            from pihr.clients.calibration.roles import load_roles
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
            from pihr.clients.trackers.openvr_backend import OpenVRBackend
            backends = [OpenVRBackend(args.rate or 90.0, args.app_type)]
        else:
            from pihr.clients.trackers.mock import MockConfig, MockTracker, MockWorld
            to_tracking = roles.transform.inverse() if getattr(roles, "transform", None) is not None else None
            world = MockWorld()  # one table for every user of this process
            backends = [MockTracker(user, MockConfig(rate_hz=args.rate or 120.0, speed=args.speed, dwell=args.dwell,
                                                     latency=args.latency, jitter=args.jitter, dropout=args.dropout,
                                                     placement_noise=args.placement_noise,
                                                     settle_radius=args.settle_radius, seed=args.seed + i),
                                    to_tracking=to_tracking, world=world, report_props=not args.no_props)
                        for i, user in enumerate(users)]
    except TrackerError as e:
        print(f"pihr track: {e}", file=sys.stderr)
        return 2
    try:
        ssl_context = _tls(args)
    except (ValueError, OSError) as e:
        for b in backends:
            b.close()
        print(f"pihr track: {e}", file=sys.stderr)
        return 2
    board = StatusBoard(print_status) if len(users) > 1 else None
    streamers = [Streamer(args.server, user, token, backend, roles, session=args.session,
                          max_attempts=args.max_attempts, status=board.for_user(user) if board else print_status,
                          ssl_context=ssl_context, tls_fingerprint=args.tls_fingerprint)
                 for user, token, backend in zip(users, tokens, backends)]

    async def go() -> list[str]:
        stop = asyncio.Event()
        if args.duration is not None:
            asyncio.get_running_loop().call_later(args.duration, stop.set)
        return await run_all(streamers, stop)

    try:
        results = asyncio.run(go())
    except GiveUp as e:
        print(f"\npihr track: {e}", file=sys.stderr)
        return 1
    finally:
        for b in backends:
            b.close()
    print()
    done = next((s.done for s in streamers if s.done is not None), None)
    if done is not None:
        for line in done_lines(done):
            print(f"pihr track: {line}")
    for s, result in zip(streamers, results):
        who = f"{s.user}: " if len(streamers) > 1 else ""
        why = "the session is done; " if result == "done" else ""
        print(f"pihr track: {who}{why}stopped after {s.seq} poses, {len(s.offsets)} offsets, "
              f"{s.skipped} frames without a valid hand pose")
    return 0


def _bad_numbers(args: argparse.Namespace) -> str | None:
    """The first number out of its range, said in one line (None: all fine)."""
    import math
    positive = {"--speed": args.speed, "--rate": 1.0 if args.rate is None else args.rate}
    at_least_zero = {"--dwell": args.dwell, "--latency": args.latency, "--jitter": args.jitter,
                     "--placement-noise": args.placement_noise, "--settle-radius": args.settle_radius}
    for flag, v in positive.items():
        if not (math.isfinite(v) and v > 0):
            return f"{flag} must be a positive number, not {v:g}"
    for flag, v in at_least_zero.items():
        if not (math.isfinite(v) and v >= 0):
            return f"{flag} must be a number ≥ 0, not {v:g}"
    if not 0 <= args.dropout < 1:
        return f"--dropout must be a chance in [0, 1), not {args.dropout:g}"
    if args.duration is not None and not args.duration > 0:
        return f"--duration must be positive, not {args.duration:g}"
    return None


def _tokens(args: argparse.Namespace) -> list[str]:
    """Each ``--user``'s token, in order: from ``--token`` (once per user) or ``--tokens-file``;
    ValueError with the one line to show when they do not fit."""
    users = args.user
    if len(set(users)) != len(users):
        twice = sorted({u for u in users if users.count(u) > 1})
        raise ValueError(f"--user {', '.join(twice)} given twice; each user streams once")
    if args.tokens_file is not None:
        return _tokens_file(args.tokens_file, users)
    if not args.token:
        raise ValueError("each --user needs its token: --token T (once per --user, in the same order) "
                         "or --tokens-file FILE")
    if len(args.token) != len(users):
        raise ValueError(f"{len(users)} --user but {len(args.token)} --token: give one --token per --user, "
                         "in the same order (or --tokens-file FILE)")
    return list(args.token)


def _tokens_file(path: Path, users: list[str]) -> list[str]:
    """The tokens of ``users`` from a TOML file of ``user = "token"`` lines (other users' lines may
    be there too: one file for a study, each process taking its own)."""
    import tomllib
    try:
        with path.open("rb") as f:
            table = tomllib.load(f)
    except OSError as e:
        raise ValueError(f"{path}: cannot be read: {e.strerror or e}") from e
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not a TOML file of user = \"token\" lines: {e}") from e
    tokens = []
    for user in users:
        if user not in table:
            raise ValueError(f"{path}: {user}: no token for this user (add a line {user} = \"TOKEN\")")
        token = table[user]
        if not isinstance(token, str) or not token.strip():
            raise ValueError(f"{path}: {user}: the token must be a non-empty string")
        tokens.append(token)
    return tokens


def _tls(args: argparse.Namespace):
    """The SSL context of ``--tls-fingerprint`` / ``--tls-ca``; ValueError when they do not fit the URL."""
    from pihr.clients.tls import client_context
    wss = args.server.startswith("wss://")
    if (args.tls_fingerprint or args.tls_ca) and not wss:
        raise ValueError("--tls-fingerprint and --tls-ca need a wss:// --server")
    if args.tls_ca is not None and not args.tls_ca.is_file():
        raise ValueError(f"--tls-ca: no such file: {args.tls_ca}")
    return client_context(fingerprint=args.tls_fingerprint, ca_file=args.tls_ca) if wss else None
