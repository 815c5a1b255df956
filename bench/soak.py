"""Load and soak: N users streaming poses at 120 Hz for a long time against ``pihr serve``
(with its SQLite log), checking that every pose is answered once and in order, and watching the
server's memory.

The same clients as ``bench/server_rtt.py`` (users that find a free prop are mid-redirection).
Every ``--sample`` seconds the server's resident memory is read from /proc; the growth is the
last sample against the first one taken after a warm-up (``--warmup`` s: caches, the SQLite page
cache and the allocator's arenas fill in the first seconds).

    python bench/soak.py --users 16 --duration 600 --json runs/bench/soak.json     # the 10 min soak
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pihr.bench.charts import write_doc
from pihr.bench.server_rtt import _rss_kb, _stats, close_users, scene_for, start_users


def check_order(sent: int, answered: list[int]) -> dict:
    """Seqs 1..sent were sent; ``answered`` is what came back, in order."""
    seen = set(answered)
    return {"sent": sent, "answered": len(answered), "lost": sent - len(seen & set(range(1, sent + 1))),
            "duplicates": len(answered) - len(seen),
            "reordered": int(sum(1 for a, b in zip(answered, answered[1:]) if b <= a))}


async def soak(n_users: int, duration: float, rate: float = 120.0, sample: float = 5.0, warmup: float = 10.0,
               seed: int = 0) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "scene.toml"
        scene.write_text(scene_for(n_users))
        proc, users, redirecting = await start_users(scene, Path(tmp) / "soak.db")
        rss: list[tuple[float, int]] = []
        try:
            t0 = time.monotonic()

            async def watch() -> None:
                while True:
                    rss.append((time.monotonic() - t0, _rss_kb(proc.pid)))
                    await asyncio.sleep(sample)

            watcher = asyncio.create_task(watch())
            rng = np.random.default_rng(seed)
            times: list[float] = []
            lost: list[int] = []
            answered = [[] for _ in users]
            until = time.perf_counter() + duration
            await asyncio.gather(*(u.stream("pihr", rate, until, times, lost, rng, answered[k])
                                   for k, u in enumerate(users)))
            watcher.cancel()
            rss.append((time.monotonic() - t0, _rss_kb(proc.pid)))
            await close_users(users)
        finally:
            proc.terminate()
            proc.wait(10)
    order = [check_order(u.seq, a) for u, a in zip(users, answered)]
    after = [kb for t, kb in rss if t >= min(warmup, duration / 2)]
    return {"users": n_users, "rate_hz": rate, "duration_s": duration, "redirecting_users": redirecting,
            "rtt": _stats(times), "sent": sum(o["sent"] for o in order),
            "lost": sum(o["lost"] for o in order), "duplicates": sum(o["duplicates"] for o in order),
            "reordered": sum(o["reordered"] for o in order), "per_user": order,
            "rss_kb": rss, "rss_growth_kb": (after[-1] - after[0]) if len(after) > 1 else 0,
            "rss_max_kb": max(kb for _, kb in rss)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--users", type=int, default=16)
    p.add_argument("--duration", type=float, default=600.0)
    p.add_argument("--rate", type=float, default=120.0)
    p.add_argument("--sample", type=float, default=5.0)
    p.add_argument("--warmup", type=float, default=10.0)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    r = asyncio.run(soak(args.users, args.duration, args.rate, args.sample, args.warmup))
    print(f"{r['users']} users @ {r['rate_hz']:g} Hz for {r['duration_s']:g} s: {r['sent']} poses, lost {r['lost']}, "
          f"duplicated {r['duplicates']}, out of order {r['reordered']}; round trip p50 {r['rtt']['p50_ms']:.3f} ms "
          f"p99 {r['rtt']['p99_ms']:.3f} ms max {r['rtt']['max_ms']:.1f} ms; server memory growth "
          f"{r['rss_growth_kb'] / 1024:+.2f} MB after warm-up (max {r['rss_max_kb'] / 1024:.1f} MB)")
    if args.json:
        print(f"wrote {write_doc(r, args.json.parent, args.json.stem, 'soak.py', argv)}")
    return 0 if r["lost"] == r["duplicates"] == r["reordered"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
