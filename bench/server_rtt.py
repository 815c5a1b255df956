"""Pose → offset round trip over the real server, against a bare echo WebSocket on the same stack.

``pihr serve --echo`` runs in its own process (with its SQLite log, as in a study); this process
plays N users, each streaming poses at ``--rate`` Hz on a fixed schedule and timing every pose
until its ``offset`` comes back (matched by ``seq``). The baseline is the same clients sending the
same frames to ``/echo`` of the same server: uvicorn, websockets and FastAPI without pihr. The
two alternate in blocks of ``--block`` seconds so that both see the same machine load.

Every user first picks an object in free mode where a prop is free for it, so its poses are
answered mid-redirection (the warp is computed for each); users beyond the props stream idle.

    python bench/server_rtt.py --users 2 16 --duration 30 --json runs/bench/server_rtt.json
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

REPO = Path(__file__).resolve().parent.parent

from pihr.bench.serving import wait_healthy
from pihr.server.scenes.scenario import ObjectSpec, UserSpec, generate
from pihr.server.scenes.scene_file import dump_scene


def scene_for(n_users: int) -> str:
    """The two-user study's table, props and objects, with ``n_users`` users around the table
    (objects shared, so that any user may pick any)."""
    base = generate("two-user", 0, 1)
    users = []
    for i in range(n_users):
        a = 2 * np.pi * i / n_users
        corner = (float(np.clip(1.0 + 0.95 * np.cos(a), 0.05, 1.95)), float(np.clip(1.0 + 0.95 * np.sin(a), 0.05, 1.95)))
        users.append(UserSpec(f"u{i + 1}", corner, token=f"token-u{i + 1}-0123456789"))
    objects = tuple(ObjectSpec(o.id, o.position, None) for o in base.objects)
    return dump_scene(replace(base, name=f"rtt-{n_users}-users", users=tuple(users), objects=objects, script=()))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(scene: Path, db: Path, port: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(scene), "--port", str(port),
                             "--db", str(db), "--mode", "free", "--echo"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return wait_healthy(proc, f"http://127.0.0.1:{port}/health", 30.0)


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


class User:
    def __init__(self, uid: str, hand: tuple[float, float], objects: list[str]) -> None:
        self.uid, self.hand, self.objects = uid, hand, objects
        self.seq = 0
        self.ws = None
        self.echo = None

    async def connect(self, port: int) -> None:
        self.ws = await websockets.connect(f"ws://127.0.0.1:{port}/ws", max_size=2 ** 20)
        await self.ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": self.uid,
                                       "token": f"token-{self.uid}-0123456789"}))
        self.echo = await websockets.connect(f"ws://127.0.0.1:{port}/echo", max_size=2 ** 20)

    async def pick(self, obj: str) -> bool:
        """Free mode: start a redirection (True when the server planned one)."""
        await self.ws.send(json.dumps({"type": "pick", "object": obj}))
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            msg = json.loads(await asyncio.wait_for(self.ws.recv(), 5))
            if msg["type"] == "plan":
                return True
            if msg["type"] == "error":
                return False
        return False

    async def stream(self, which: str, rate: float, until: float, times: list[float], lost: list[int],
                     rng: np.random.Generator, answered: list[int] | None = None) -> None:
        """Poses at ``rate`` Hz on a fixed schedule until ``until``; the round trip of each (and,
        with ``answered``, the seq of every answer in the order it came)."""
        ws = self.ws if which == "pihr" else self.echo
        sent: dict[int, float] = {}
        done = asyncio.Event()

        async def reader() -> None:
            while True:
                text = await ws.recv()
                t = time.perf_counter()
                if '"offset"' not in text and '"pose"' not in text:
                    continue  # state broadcasts and the like
                msg = json.loads(text)
                if msg.get("type") in ("offset", "pose"):
                    if answered is not None:
                        answered.append(msg["seq"])
                    t0 = sent.pop(msg["seq"], None)
                    if t0 is not None:
                        times.append(t - t0)
                    if done.is_set() and not sent:
                        return

        task = asyncio.create_task(reader())
        period = 1.0 / rate
        nxt = time.perf_counter() + rng.uniform(0, period)  # users out of phase, as real trackers
        while nxt < until:
            await asyncio.sleep(max(0.0, nxt - time.perf_counter()))
            self.seq += 1
            x = self.hand[0] + 0.1 * np.sin(self.seq / 50.0)
            frame = json.dumps({"type": "pose", "seq": self.seq, "t": 0.0, "hand": [x, self.hand[1], 0.05]})
            sent[self.seq] = time.perf_counter()
            await ws.send(frame)
            nxt += period
        done.set()
        try:
            await asyncio.wait_for(task, 2.0)
        except asyncio.TimeoutError:
            task.cancel()
        lost.append(len(sent))


def _stats(times: list[float]) -> dict:
    a = np.asarray(times) * 1e3
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()), "mean_ms": float(a.mean())}


async def start_users(scene: Path, db: Path) -> tuple[subprocess.Popen, list[User], int]:
    """``pihr serve --echo`` on ``scene`` in free mode, every user connected to /ws and /echo, and
    the first users that find a free prop picking an object (their poses are answered
    mid-redirection). Returns the server process, the users and how many are redirecting."""
    from pihr.server.scenes.scene_file import load_scene

    proc = start_server(scene, db, port := _free_port())
    spec = load_scene(scene)
    users = [User(u.id, tuple(u.reset_point), [o.id for o in spec.objects]) for u in spec.users]
    for u in users:
        await u.connect(port)
    await asyncio.sleep(0.2)
    redirecting = 0
    for i, u in enumerate(users):
        if i < len(spec.props) and await u.pick(spec.objects[i].id):
            redirecting += 1
    return proc, users, redirecting


async def close_users(users: list[User]) -> None:
    for u in users:
        await u.ws.close()
        await u.echo.close()


async def measure(n_users: int, duration: float, rate: float, block: float, seed: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "scene.toml"
        scene.write_text(scene_for(n_users))
        proc, users, redirecting = await start_users(scene, Path(tmp) / "rtt.db")
        try:
            rss0 = _rss_kb(proc.pid)
            rng = np.random.default_rng(seed)
            times = {"pihr": [], "echo": []}
            lost = {"pihr": [], "echo": []}
            blocks = max(1, int(round(duration / block)))
            for b in range(2 * blocks):
                which = ("echo", "pihr")[b % 2]
                until = time.perf_counter() + duration / blocks
                await asyncio.gather(*(u.stream(which, rate, until, times[which], lost[which], rng) for u in users))
            rss1 = _rss_kb(proc.pid)
            await close_users(users)
        finally:
            proc.terminate()
            proc.wait(10)
    pihr, echo = _stats(times["pihr"]), _stats(times["echo"])
    return {"users": n_users, "rate_hz": rate, "duration_s": duration, "redirecting_users": redirecting,
            "pihr": pihr, "echo": echo, "unanswered": {k: int(sum(v)) for k, v in lost.items()},
            "p50_ratio": pihr["p50_ms"] / echo["p50_ms"], "p99_ratio": pihr["p99_ms"] / echo["p99_ms"],
            "server_rss_growth_kb": rss1 - rss0}


def chart(results: list[dict], path: Path) -> None:
    from pihr.bench.charts import pyplot, save
    plt = pyplot()

    users = [r["users"] for r in results]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for key, color, label in (("pihr", "tab:blue", "pihr /ws (pose → offset)"), ("echo", "tab:gray", "bare echo")):
        ax.plot(users, [r[key]["p50_ms"] for r in results], "o-", color=color, label=f"{label} p50")
        ax.plot(users, [r[key]["p99_ms"] for r in results], "s--", color=color, alpha=0.6, label=f"{label} p99")
    ax.set_xscale("log", base=2)
    ax.set_xticks(users, [str(u) for u in users])
    ax.set_xlabel(f"users, each at {results[0]['rate_hz']:g} Hz")
    ax.set_ylabel("round trip (ms)")
    ax.set_title("Pose → offset round trip on loopback")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    save(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--users", type=int, nargs="+", default=[2, 16])
    p.add_argument("--duration", type=float, default=30.0, help="seconds of pihr (and as many of echo) per count")
    p.add_argument("--rate", type=float, default=120.0, help="poses per second per user")
    p.add_argument("--block", type=float, default=5.0, help="seconds per alternating echo/pihr block")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--png", type=Path, default=None, help="chart of p50/p99 against users")
    args = p.parse_args(argv)
    results = []
    for n in args.users:
        r = asyncio.run(measure(n, args.duration, args.rate, args.block, args.seed))
        results.append(r)
        print(f"{n:>3} users @ {args.rate:g} Hz, {args.duration:g} s ({r['redirecting_users']} mid-redirection): "
              f"pihr p50 {r['pihr']['p50_ms']:.3f} ms p99 {r['pihr']['p99_ms']:.3f} ms  |  "
              f"echo p50 {r['echo']['p50_ms']:.3f} ms p99 {r['echo']['p99_ms']:.3f} ms  |  "
              f"p50 ×{r['p50_ratio']:.2f}, p99 ×{r['p99_ratio']:.2f}; unanswered {r['unanswered']['pihr']}; "
              f"server RSS {r['server_rss_growth_kb']:+d} kB", flush=True)
    doc = {"benchmark": "server_rtt", "command": " ".join(["python", "bench/server_rtt.py"] + (argv or sys.argv[1:])),
           "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
           "results": results}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.json}")
    if args.png:
        chart(results, args.png)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
