"""Another user's pose → offset round trip while a decision is being made, decisions made apart
(``--decisions process``, the default; ``--modes`` adds ``thread``) against inline (on the event
loop), in the same run.

Each case starts ``pihr serve`` in its own process, in script mode, once per mode. Bots follow
their tasks: they stream poses at 120 Hz, move to the
reset point when prompted, to the plan's physical target otherwise, at 1 m/s (the server detects
the grab, the placement and the reset from the pose), and back to their rest point; every pose is timed
until its ``offset`` comes back. A user's decision is under way from its task (a pick) or from
its first pose on the pick's target (the placement, planned at the grab) until its ``plan``
arrives. Each pose is counted as *overlapping* when another user's decision was under way when
it was sent, *idle* when nobody's was.

Cases (issue 17): the 100-object, 20-prop, 3 m table scene with pihr and with lookahead3 (a
scripted user and a second one that only streams), and chess with lookahead3 (both play).
Goal: overlapping p99 ≤ 2 × idle p99, and ≥ 99% of overlapping offsets within a 90 Hz frame.

    python bench/during_decisions.py --json runs/bench/during_decisions.json
    python bench/during_decisions.py --quick
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import websockets

from pihr.bench.serving import wait_healthy
from pihr.server.scenes.scenario import UserSpec, generate
from pihr.server.scenes.scene_file import dump_scene, load_scene
from pihr.server.scenes.shipped import shipped_scenes

REPO = Path(__file__).resolve().parent.parent
FRAME_MS = 1000.0 / 90.0
RATE_HZ = 120.0
SPEED_M_S = 2.0
"""How fast a bot's hand moves (a reach of 1 m takes half a second)."""
WATCHERS = 2
"""Users with nothing to move, who only stream beside the players: more poses overlap each
decision, so the overlapping percentiles rest on more samples."""
ADMIN = "admin-token-of-the-decisions-bench"


def _watchers(spec, n: int) -> tuple[UserSpec, ...]:
    lo, size = np.zeros(2), np.asarray(spec.table.size, dtype=float)
    return tuple(UserSpec(f"w{i + 1}", (float(size[0]) - 0.05, 0.05 + 0.1 * i),
                          hand=(float(size[0]) - 0.2, float(lo[1]) + 0.2 + 0.1 * i), token=f"token-of-w{i + 1}-0123456789")
                 for i in range(n))


def large_scene(seed: int = 0, moves: int = 400) -> str:
    """100 objects, 20 props, 3 m table: u1 scripted, ``WATCHERS`` users streaming beside it."""
    base = generate("U", seed, moves, n_objects=100, n_props=20, table_size=(3.0, 3.0))
    u1 = replace(base.users[0], token="token-of-u1-0123456789")
    return dump_scene(replace(base, name="large-100-20", users=(u1, *_watchers(base, WATCHERS))))


def chess_scene() -> str:
    """The shipped chess game (both players follow it), and ``WATCHERS`` users streaming."""
    spec = load_scene(shipped_scenes()["chess"])
    users = tuple(replace(u, token=f"token-of-{u.id}-0123456789") for u in spec.users)
    return dump_scene(replace(spec, users=(*users, *_watchers(spec, WATCHERS))))


CASES = {"large/pihr": (large_scene, "pihr"), "large/lookahead3": (large_scene, "lookahead3"),
         "chess/lookahead3": (chess_scene, "lookahead3")}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(scene: Path, db: Path, port: int, method: str, decisions: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(scene), "--port", str(port),
                             "--db", str(db), "--mode", "script", "--method", method, "--decisions", decisions],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PIHR_ADMIN_TOKEN": ADMIN})
    return wait_healthy(proc, f"http://127.0.0.1:{port}/health", 60.0)


class Bot:
    """One user following its tasks; its poses' send and answer times, and its decision windows."""

    def __init__(self, user: UserSpec) -> None:
        self.user = user
        self.hand = np.asarray(user.start_hand, dtype=float)
        self.goal: np.ndarray | None = None
        self.plan: dict | None = None
        self.offset = np.zeros(2)
        self.sent: dict[int, float] = {}
        self.rtt: list[tuple[float, float]] = []
        """(send time, round trip ms) of each answered pose."""
        self.windows: list[list[float]] = []
        self.returning = False
        self.plans = 0

    def open_window(self, now: float) -> None:
        if not self.windows or len(self.windows[-1]) == 2:
            self.windows.append([now])

    def close_window(self, now: float) -> None:
        if self.windows and len(self.windows[-1]) == 1:
            self.windows[-1].append(now)

    def on(self, frame: dict, now: float) -> None:
        kind = frame["type"]
        if kind == "offset":
            sent = self.sent.pop(frame["seq"], None)
            if sent is not None:
                self.rtt.append((sent, (now - sent) * 1e3))
            self.offset = np.asarray(frame["offset"][:2], dtype=float)
        elif kind == "task":
            self.open_window(now)  # its pick is being decided
            self.returning = False
        elif kind == "plan":
            self.close_window(now)
            self.plan, self.plans = frame, self.plans + 1
            self.goal = np.asarray(frame["reset_point" if frame["reset"] else "physical_target"][:2], dtype=float)
        elif kind == "reset_clear" and self.plan is not None:
            self.goal = np.asarray(self.plan["physical_target"][:2], dtype=float)

    def next_hand(self, now: float) -> np.ndarray:
        """The hand moves towards where it is going at ``SPEED_M_S`` (the server sees the grab,
        the placement and the reset on arrival); a user with a rest point goes back to it."""
        plan = self.plan or {}
        where = self.goal
        if self.returning and self.user.rest_point is not None:
            where = np.asarray(self.user.rest_point, dtype=float) - self.offset  # the virtual hand at rest
        if where is None:
            return self.hand
        step = where - self.hand
        dist = float(np.hypot(*step))
        self.hand = where.copy() if dist <= SPEED_M_S / RATE_HZ else self.hand + step * (SPEED_M_S / RATE_HZ / dist)
        if self.goal is not None and np.allclose(self.hand, self.goal):
            at_target = np.allclose(self.goal, np.asarray(plan.get("physical_target", [np.nan] * 3)[:2], dtype=float))
            self.goal = None
            if at_target and plan.get("phase") == "pick":
                self.open_window(now)  # the grab: its placement is being decided
            elif at_target and plan.get("phase") == "place":
                self.returning = True
        return self.hand


async def run_bot(bot: Bot, port: int, seconds: float, start: asyncio.Event) -> None:
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws", max_size=2**20) as ws:
        await ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": bot.user.id, "token": bot.user.token}))

        async def reader() -> None:
            async for text in ws:
                bot.on(json.loads(text), time.perf_counter())

        task = asyncio.create_task(reader())
        await start.wait()
        t0 = time.perf_counter()
        period = 1.0 / RATE_HZ
        seq = 0
        while (now := time.perf_counter()) - t0 < seconds:
            seq += 1
            hand = bot.next_hand(now)
            bot.sent[seq] = time.perf_counter()
            await ws.send(json.dumps({"type": "pose", "seq": seq, "t": now - t0, "hand": [float(hand[0]), float(hand[1]), 0.0]}))
            await asyncio.sleep(max(0.0, t0 + seq * period - time.perf_counter()))
        await asyncio.sleep(0.2)
        task.cancel()


def _stats(ms: list[float]) -> dict:
    if not ms:
        return {"n": 0}
    a = np.asarray(ms)
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "in_frame": float(np.mean(a <= FRAME_MS))}


def classify(bots: list[Bot]) -> dict:
    """Each pose: overlapping another user's decision, or idle (nobody's under way)."""
    windows = {b.user.id: [(w[0], w[1]) for w in b.windows if len(w) == 2] for b in bots}
    over, idle = [], []
    for b in bots:
        others = [w for u, ws in windows.items() if u != b.user.id for w in ws]
        mine = windows[b.user.id]
        for sent, ms in b.rtt:
            if any(a <= sent <= z for a, z in others):
                over.append(ms)
            elif not any(a <= sent <= z for a, z in mine):
                idle.append(ms)
    decision_ms = [(z - a) * 1e3 for ws in windows.values() for a, z in ws]
    return {"idle": _stats(idle), "overlapping": _stats(over), "decisions": _stats(decision_ms)}


async def _case(scene_text: str, method: str, decisions: str, seconds: float, tmp: Path) -> dict:
    scene = tmp / f"scene-{decisions}.toml"
    scene.write_text(scene_text)
    spec = load_scene(scene)
    port = _free_port()
    proc = start_server(scene, tmp / f"{decisions}.db", port, method, decisions)
    try:
        bots = [Bot(u) for u in spec.users]
        start = asyncio.Event()
        runs = [asyncio.create_task(run_bot(b, port, seconds, start)) for b in bots]
        await asyncio.sleep(1.0)  # everybody joined: the script starts
        start.set()
        await asyncio.gather(*runs)
    finally:
        proc.terminate()
        proc.wait(10)
    r = classify(bots)
    r["plans"] = sum(b.plans for b in bots)
    o, i = r["overlapping"], r["idle"]
    r["p99_ratio"] = o["p99_ms"] / i["p99_ms"] if o.get("n") and i.get("n") else None
    return r


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    p.add_argument("--seconds", type=float, default=30.0, help="per case and mode")
    p.add_argument("--quick", action="store_true", help="5 s per case and mode")
    p.add_argument("--modes", default="inline,process", help="--decisions modes to compare (inline first: the baseline)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    seconds = 5.0 if args.quick else args.seconds
    results: dict[str, dict] = {}
    met_all = True
    for name in [c for c in args.cases.split(",") if c]:
        if name not in CASES:
            p.error(f"no case {name!r}")
        make, method = CASES[name]
        results[name] = {}
        with tempfile.TemporaryDirectory(prefix="pihr-decisions-") as tmp:
            for decisions in [m for m in args.modes.split(",") if m]:
                r = asyncio.run(_case(make(), method, decisions, seconds, Path(tmp)))
                results[name][decisions] = r
                o, i = r["overlapping"], r["idle"]
                met = decisions == "inline" or (r["p99_ratio"] is not None and r["p99_ratio"] <= 2.0
                                               and o.get("in_frame", 0) >= 0.99)
                r["met"] = met
                met_all &= met
                print(f"{name} {decisions:6s}: idle p50/p99/max {i.get('p50_ms', 0):.2f}/{i.get('p99_ms', 0):.2f}/"
                      f"{i.get('max_ms', 0):.1f} ms (n {i['n']}); overlapping {o.get('p50_ms', 0):.2f}/"
                      f"{o.get('p99_ms', 0):.2f}/{o.get('max_ms', 0):.1f} ms (n {o['n']}, "
                      f"{100 * o.get('in_frame', 0):.1f}% in a 90 Hz frame); p99 ×{r['p99_ratio'] or float('nan'):.2f}; "
                      f"decisions p50/p99 {r['decisions'].get('p50_ms', 0):.1f}/{r['decisions'].get('p99_ms', 0):.1f} ms "
                      f"({r['plans']} plans)" + ("" if decisions == "inline" else f" — goal {'met' if met else 'NOT MET'}"),
                      flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"cases": results, "seconds": seconds, "rate_hz": RATE_HZ,
                                         "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                                     "platform": platform.platform()}}, indent=2))
        print(f"wrote {args.json}")
    return 0 if met_all else 1


if __name__ == "__main__":
    raise SystemExit(main())
