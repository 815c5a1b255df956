"""``pihr track``: stream one user's tracker poses to a pihr server (OpenVR, or the mock)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("track", help="stream a user's tracker poses to the server (OpenVR or mock)",
                       description="Stream the hand and prop trackers of one user to a pihr server at the "
                                   "tracker rate, show the offsets and prompts that come back, and reconnect "
                                   "with backoff when the server goes away.")
    p.add_argument("--server", required=True, help="ws://HOST:PORT/ws, or wss://… for a server started with --tls-cert")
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
    t = p.add_argument_group("TLS (wss://)").add_mutually_exclusive_group()
    t.add_argument("--tls-fingerprint", metavar="SHA256", default=None,
                   help="trust exactly the certificate with this SHA-256 (what `pihr cert` printed); no hostname check")
    t.add_argument("--tls-ca", metavar="FILE", type=Path, default=None,
                   help="trust certificates signed by this CA file (e.g. the server's cert.pem); hostname checked")
    m = p.add_argument_group("mock backend")
    m.add_argument("--speed", type=float, default=1.0, help="hand speed (m/s)")
    m.add_argument("--latency", type=float, default=0.0, help="tracker latency (s)")
    m.add_argument("--jitter", type=float, default=0.0, help="tracking noise σ (m)")
    m.add_argument("--dropout", type=float, default=0.0, help="chance per frame of a dropout")
    m.add_argument("--placement-noise", type=float, default=0.0, help="σ of the placement (m)")
    m.add_argument("--no-props", action="store_true", help="do not report prop trackers (another mock does)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from pihr.clients.track import GiveUp, MockRoles, Streamer, print_status
    from pihr.clients.trackers.base import TrackerError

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
            backend = OpenVRBackend(args.rate or 90.0, args.app_type)
        else:
            from pihr.clients.trackers.mock import MockConfig, MockTracker
            to_tracking = roles.transform.inverse() if getattr(roles, "transform", None) is not None else None
            backend = MockTracker(args.user, MockConfig(rate_hz=args.rate or 120.0, speed=args.speed,
                                                        latency=args.latency, jitter=args.jitter, dropout=args.dropout,
                                                        placement_noise=args.placement_noise, seed=args.seed),
                                  to_tracking=to_tracking, report_props=not args.no_props)
    except TrackerError as e:
        print(f"pihr track: {e}", file=sys.stderr)
        return 2
    try:
        ssl_context = _tls(args)
    except (ValueError, OSError) as e:
        backend.close()
        print(f"pihr track: {e}", file=sys.stderr)
        return 2
    streamer = Streamer(args.server, args.user, args.token, backend, roles, session=args.session,
                        max_attempts=args.max_attempts, status=print_status, ssl_context=ssl_context,
                        tls_fingerprint=args.tls_fingerprint)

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


def _tls(args: argparse.Namespace):
    """The SSL context of ``--tls-fingerprint`` / ``--tls-ca``; ValueError when they do not fit the URL."""
    from pihr.clients.tls import client_context
    wss = args.server.startswith("wss://")
    if (args.tls_fingerprint or args.tls_ca) and not wss:
        raise ValueError("--tls-fingerprint and --tls-ca need a wss:// --server")
    if args.tls_ca is not None and not args.tls_ca.is_file():
        raise ValueError(f"--tls-ca: no such file: {args.tls_ca}")
    return client_context(fingerprint=args.tls_fingerprint, ca_file=args.tls_ca) if wss else None
