"""Screenshots of the live view during a chess session (docs/view-*.png).

Runs `pihr serve` on the chess scene for a participant (P07) and two scripted users (the bots of
`pihr demo`) that play it over WebSockets slowly enough to watch; opens its live view in Debian's
headless Chromium through Playwright, and takes a picture at four moments: the first reset
prompt, a move in progress after a placement (its candidates shown), late in the game, and the
session finished. `pihr serve`, unlike `pihr demo`, stays up once the session is over, so the
view's last state is the finished one. Then u1's hand is taken off the table (one pose sent as
u1): a fifth picture shows how the view draws a hand off the table.

    python bench/view_screenshots.py --out docs
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PARTICIPANT = "P07"
MOMENTS = [
    ("view-reset.png", "v.users.some(u => u.reset_prompt)"),
    ("view-move.png", "v.candidates && v.figures.cursor >= 3 && v.users.some(u => u.plan && u.plan.phase === 'place')"),
    ("view-late.png", "v.figures.cursor >= 26 && v.users.some(u => u.plan)"),
    ("view-finished.png", "v.finished && document.getElementById('status').classList.contains('finished')"),
]
"""Each picture's name and the condition on the view state ``v`` (``window.pihrView``) it waits for."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, server: subprocess.Popen, timeout: float = 30.0) -> None:
    """`pihr serve` prints its links before uvicorn listens: wait until it does."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return
        except OSError:
            if server.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"pihr serve is not listening on port {port}") from None
            time.sleep(0.1)


def play(url: str, tokens: dict[str, str], speed: float, failed: list[BaseException]) -> None:
    """The users, as `pihr demo`'s bots, until every one has had ``session_done`` (run in a thread)."""
    from pihr.clients.bot import ScriptedUser
    from pihr.clients.netbot import play as play_bots
    from pihr.protocol import SessionDoneMsg
    from pihr.server.study.simulator import UserModel

    model = UserModel()
    bots = [ScriptedUser(u, t, movement_time=model.movement_time, reset_pause=model.reset_pause, rate_hz=60.0)
            for u, t in tokens.items()]
    ended: set[str] = set()

    def seen(bot, msg) -> None:
        if isinstance(msg, SessionDoneMsg):
            ended.add(bot.user)

    try:
        asyncio.run(play_bots(url, bots, lambda: len(ended) == len(bots), speed=speed, on_message=seen, timeout=900.0))
    except BaseException as e:  # noqa: BLE001 - said by the main thread, which is waiting in the browser
        failed.append(e)


def hand_off_table(url: str, user: str, token: str, at: tuple[float, float]) -> None:
    """Connect as ``user`` once more and put its hand at ``at`` (off the table)."""
    from websockets.sync.client import connect

    with connect(url) as ws:
        ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": user, "token": token}))
        ws.recv(timeout=10)  # welcome
        ws.send(json.dumps({"type": "pose", "seq": 1, "t": 0.0, "hand": [at[0], at[1], 0.0]}))
        ws.recv(timeout=10)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=REPO / "docs")
    p.add_argument("--speed", type=float, default=2.0, help="bots' speed (× a person's)")
    p.add_argument("--method", default="pihr")
    p.add_argument("--strategy", default="weighted")
    args = p.parse_args(argv)
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("needs Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    port, viewer = free_port(), "screenshots"
    db = Path("/tmp/pihr-screenshots.db")
    for suffix in ("", "-wal", "-shm"):  # a new session: a finished log is refused, an unfinished one resumed
        Path(str(db) + suffix).unlink(missing_ok=True)
    env = dict(os.environ, PIHR_VIEWER_TOKEN=viewer, PIHR_ADMIN_TOKEN="screenshots-admin")
    server = subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", "chess", "--port", str(port),
                               "--method", args.method, "--strategy", args.strategy, "--participant", PARTICIPANT,
                               "--db", str(db)], cwd=REPO, stdout=subprocess.PIPE, text=True, env=env)
    shots, failed = [], []
    try:
        tokens = {}
        for line in server.stdout:
            if m := re.match(r"pihr: user (\S+) token (\S+)", line):
                tokens[m[1]] = m[2]
            if "live view" in line:
                break
        else:
            raise SystemExit(f"pihr serve stopped (exit code {server.wait()})")
        wait_listening(port, server)
        url = f"ws://127.0.0.1:{port}/ws"
        args.out.mkdir(parents=True, exist_ok=True)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.goto(f"http://127.0.0.1:{port}/view?token={viewer}")
            page.wait_for_selector("#status.live", timeout=20_000)
            bots = threading.Thread(target=play, args=(url, tokens, args.speed, failed), daemon=True)
            bots.start()

            def shoot(name: str) -> None:
                page.screenshot(path=str(args.out / name), animations="disabled")
                shots.append(args.out / name)
                print(f"wrote {args.out / name}", flush=True)

            for name, condition in MOMENTS:
                page.wait_for_function(f"(v => v && ({condition}))(window.pihrView)", timeout=600_000, polling=50)
                shoot(name)
            bots.join(30)
            if failed:
                raise failed[0]
            v = page.evaluate("window.pihrView")
            (x0, y0), h = v["table"]["origin"], v["table"]["size"][1]
            hand_off_table(url, "u1", tokens["u1"], (x0 - 0.15, y0 + 0.3 * h))
            page.wait_for_function("document.querySelector(\"#table .hand-real[data-user='u1'].off-table\")",
                                   timeout=20_000, polling=50)
            shoot("view-off-table.png")
            browser.close()
    finally:
        server.send_signal(signal.SIGINT)  # as Ctrl-C: SIGTERM ends it by the signal, before its clean-up at exit
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()
    return 0 if len(shots) == len(MOMENTS) + 1 else 1


if __name__ == "__main__":
    raise SystemExit(main())
