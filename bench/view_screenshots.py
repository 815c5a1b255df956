"""Screenshots of the live view during the chess demo (docs/view-*.png).

Runs `pihr demo` (server and two bots over WebSockets) slowly enough to watch, opens its live view
in Debian's headless Chromium through Playwright, and takes a picture at three moments: the first
reset prompt, a move in progress after a placement (its candidates shown), and late in the game.

    python bench/view_screenshots.py --out docs
"""

from __future__ import annotations

import argparse
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=REPO / "docs")
    p.add_argument("--speed", type=float, default=2.0, help="bots' speed (× a person's)")
    p.add_argument("--method", default="pihr")
    args = p.parse_args(argv)
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("needs Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    port, token = free_port(), "screenshots"
    demo = subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "demo", "--speed", str(args.speed), "--port", str(port),
                             "--viewer-token", token, "--method", args.method, "--db", "/tmp/pihr-screenshots.db"],
                            cwd=REPO, stdout=subprocess.PIPE, text=True)
    shots = []
    try:
        for line in demo.stdout:
            if re.search(r"live view http", line):
                break
        args.out.mkdir(parents=True, exist_ok=True)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 860})
            page.goto(f"http://127.0.0.1:{port}/view?token={token}")
            page.wait_for_selector("#status.live", timeout=20_000)
            moments = [
                ("view-reset.png", "window.pihrView && window.pihrView.users.some(u => u.reset_prompt)"),
                ("view-move.png", "window.pihrView && window.pihrView.candidates && window.pihrView.figures.cursor >= 3 "
                                  "&& window.pihrView.users.some(u => u.plan && u.plan.phase === 'place')"),
                ("view-late.png", "window.pihrView && window.pihrView.figures.cursor >= 26 "
                                  "&& window.pihrView.users.some(u => u.plan)"),
            ]
            for name, condition in moments:
                page.wait_for_function(condition, timeout=300_000, polling=50)
                page.screenshot(path=str(args.out / name))
                shots.append(args.out / name)
                print(f"wrote {args.out / name}", flush=True)
            browser.close()
    finally:
        demo.terminate()
        try:
            demo.wait(10)
        except subprocess.TimeoutExpired:
            demo.kill()
    return 0 if len(shots) == 3 else 1


if __name__ == "__main__":
    time.sleep(0)
    raise SystemExit(main())
