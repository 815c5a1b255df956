"""How far off the rendered virtual hand is, against one-way network latency, for two clients:
one that applies the last ``offset`` it received, and one that warps locally from ``plan``.

``pihr serve`` runs in its own process on a single-user scene (the paper's U, script mode); the
mock tracker's user follows the plans with its hand at ``--speed`` m/s (no tracker noise), and
the streamer delays every frame by the one-way latency in both directions. For every pose the
truth is the server's own answer for that very pose (its ``offset``, matched by ``seq``, whenever
it comes back); the first client shows the hand with the newest offset it had when the pose was
taken, the second with its local warp (``clients.local_warp``). The error is the distance between
what a client shows and the truth, in mm, over the frames in which the hand moves.

    python bench/latency_error.py --json runs/bench/latency_error.json --png docs/latency-error.png
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import secrets
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

from pihr.clients.track import MockRoles, Streamer
from pihr.clients.trackers.mock import MockConfig, MockTracker
from pihr.server.scenes.scenario import generate
from pihr.server.scenes.scene_file import dump_scene


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


ADMIN_TOKEN = secrets.token_urlsafe(16)
"""The experimenter's token of the servers this benchmark starts (``/session`` needs it)."""


def _session(port: int) -> dict:
    request = urllib.request.Request(f"http://127.0.0.1:{port}/session",
                                     headers={"Authorization": f"Bearer {ADMIN_TOKEN}"})
    return json.loads(urllib.request.urlopen(request, timeout=5).read())


async def one_run(scene: Path, latency: float, speed: float, moves: int, rate: float, timeout: float) -> dict:
    port = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(scene), "--port",
                                 str(port), "--db", str(Path(tmp) / "s.db"), "--strategy", "equivalent",
                                 "--admin-token", ADMIN_TOKEN],
                                cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 30
            while True:
                try:
                    _session(port)
                    break
                except OSError:
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise SystemExit(f"pihr serve did not start: {proc.stderr.read() if proc.poll() else ''}")
                    await asyncio.sleep(0.05)
            mock = MockTracker("u1", MockConfig(rate_hz=rate, speed=speed, dwell=0.15))
            streamer = Streamer(f"ws://127.0.0.1:{port}/ws", "u1", "token-u1-0123456789", mock, MockRoles(),
                                net_delay=latency, trace=True)
            stop = asyncio.Event()
            task = asyncio.create_task(streamer.run(stop))
            t0 = time.monotonic()
            while True:
                state = await asyncio.to_thread(_session, port)
                if state["cursor"] >= moves or state["done"] or time.monotonic() - t0 > timeout:
                    break
                if task.done():
                    task.result()
                await asyncio.sleep(0.1)
            await asyncio.sleep(2 * latency + 0.1)  # the last answers come back
            stop.set()
            await task
        finally:
            proc.terminate()
            proc.wait(10)
    return _errors(streamer, latency, speed)


def _errors(streamer: Streamer, latency: float, speed: float) -> dict:
    rows = [r for r in streamer.trace if r.seq in streamer.offsets]
    hands = np.array([r.hand for r in rows])
    times = np.array([r.t for r in rows])
    v = np.zeros(len(rows))
    v[1:] = np.linalg.norm(np.diff(hands, axis=0), axis=1) / np.maximum(np.diff(times), 1e-9)
    moving = v > 0.5 * speed
    truth = np.array([streamer.offsets[r.seq] for r in rows])
    local = np.array([r.local_offset for r in rows])
    last = np.array([r.last_offset if r.last_offset is not None else (np.nan, np.nan) for r in rows])
    e_last = np.linalg.norm(last - truth, axis=1) * 1e3
    e_local = np.linalg.norm(local - truth, axis=1) * 1e3

    def stats(e, mask):
        e = e[mask & np.isfinite(e)]
        return {"n": int(e.size), "mean_mm": float(e.mean()), "p95_mm": float(np.percentile(e, 95)),
                "max_mm": float(e.max())}

    return {"latency_ms": latency * 1e3, "poses": len(rows), "moving_frames": int(moving.sum()),
            "last_offset": stats(e_last, moving), "local_warp": stats(e_local, moving),
            "last_offset_all_frames": stats(e_last, np.ones_like(moving)),
            "local_warp_all_frames": stats(e_local, np.ones_like(moving))}


def chart(results: list[dict], path: Path, speed: float) -> None:
    from pihr.bench.charts import pyplot, save
    plt = pyplot()

    lat = [r["latency_ms"] for r in results]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for key, label, color in (("last_offset", "applies the last received offset", "tab:red"),
                              ("local_warp", "warps locally from plan", "tab:blue")):
        mean = [r[key]["mean_mm"] for r in results]
        p95 = [r[key]["p95_mm"] for r in results]
        ax.plot(lat, mean, "o-", color=color, label=f"{label} (mean)")
        ax.plot(lat, p95, "s--", color=color, alpha=0.6, label=f"{label} (p95)")
    ax.set_xlabel("one-way network latency (ms)")
    ax.set_ylabel("virtual hand error (mm)")
    ax.set_title(f"Virtual hand error while the hand moves at {speed:g} m/s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--latencies", type=float, nargs="+", default=[0, 5, 10, 20, 30, 40, 50], help="ms, one way")
    p.add_argument("--speed", type=float, default=1.0, help="hand speed (m/s)")
    p.add_argument("--moves", type=int, default=6, help="scripted moves per run")
    p.add_argument("--rate", type=float, default=120.0)
    p.add_argument("--seed", type=int, default=0, help="seed of scene U")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds per run at most")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--png", type=Path, default=None)
    args = p.parse_args(argv)
    spec = generate("U", args.seed, args.moves)
    text = dump_scene(spec).replace('id = "u1"\n', 'id = "u1"\ntoken = "token-u1-0123456789"\n', 1)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "scene.toml"
        scene.write_text(text)
        for ms in args.latencies:
            r = asyncio.run(one_run(scene, ms / 1e3, args.speed, args.moves, args.rate, args.timeout))
            results.append(r)
            print(f"latency {ms:5.1f} ms: last offset mean {r['last_offset']['mean_mm']:6.2f} mm "
                  f"p95 {r['last_offset']['p95_mm']:6.2f} max {r['last_offset']['max_mm']:6.2f}  |  local warp mean "
                  f"{r['local_warp']['mean_mm']:6.3f} mm p95 {r['local_warp']['p95_mm']:6.3f} "
                  f"max {r['local_warp']['max_mm']:6.3f}  ({r['moving_frames']} moving frames)", flush=True)
    doc = {"benchmark": "latency_error", "command": " ".join(["python", "bench/latency_error.py"] +
                                                              (argv if argv is not None else sys.argv[1:])),
           "speed_m_s": args.speed, "moves": args.moves, "scene": f"U seed {args.seed}",
           "machine": {"python": platform.python_version(), "cpus": os.cpu_count()}, "results": results}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.json}")
    if args.png:
        chart(results, args.png, args.speed)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
