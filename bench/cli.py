"""``pihr bench``: run the benchmarks of this package, with their JSON and charts."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from pihr.server.cli.options import csv_list


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="speed against accuracy: benchmarks, JSON and charts",
                       description="Run the benchmarks in bench/ and write their JSON and PNG charts under --out: "
                                   "decision latency against reset rate (the Pareto chart), decision time against "
                                   "scene size, the server's round trip against users, and the engine against the "
                                   "plain-loop Algorithm 3; with --stability, where each method fails.")
    p.add_argument("--out", type=Path, default=Path("runs/bench"))
    p.add_argument("--stability", action="store_true", help="run only the stability sweep")
    p.add_argument("--only", type=csv_list, default=None, help="comma list of pareto,scaling,server,reference,ahead")
    p.add_argument("--seeds", type=int, default=None, help="seeds per point (default: each benchmark's own)")
    p.add_argument("--quick", action="store_true", help="a small run of everything (for a smoke test)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pihr.server.extras import require
    require("study", "bench")  # the charts

    out = str(args.out)
    q = args.quick
    seeds = [] if args.seeds is None else ["--seeds", str(args.seeds)]
    jobs = {
        "pareto": ["pareto.py", "--out", out, *(["--seeds", "2", "--moves", "5"] if q else seeds)],
        "scaling": ["scaling.py", "--out", out, *(["--decisions", "3"] if q else [])],
        "server": ["server_rtt.py", "--users", *(["1", "2"] if q else ["1", "2", "4", "8", "16", "32"]),
                   "--duration", "1" if q else "10", "--block", "0.5" if q else "5",
                   "--json", f"{out}/server_rtt.json", "--png", f"{out}/server_rtt.png"],
        "reference": ["decisions.py", "--json", f"{out}/decisions.json", *(["--repeats", "20", "--ref-repeats", "2"] if q else [])],
        "ahead": ["ahead.py", "--out", out, *(["--quick"] if q else seeds)],
    }
    if args.stability:
        chosen = {"stability": ["stability.py", "--out", out, *(["--seeds", "1", "--moves", "4"] if q else seeds)]}
    else:
        names = args.only or list(jobs)
        unknown = [n for n in names if n not in jobs]
        if unknown:
            raise SystemExit(f"pihr: unknown benchmark {', '.join(unknown)}; choose from {', '.join(jobs)}")
        chosen = {n: jobs[n] for n in names}
    failed = []
    for name, cmd in chosen.items():
        print(f"pihr bench: {name}: {' '.join(['python', 'bench/' + cmd[0]] + cmd[1:])}", flush=True)
        module = "pihr.bench." + cmd[0].removesuffix(".py")
        if subprocess.run([sys.executable, "-m", module, *cmd[1:]]).returncode != 0:
            failed.append(name)
    if failed:
        print(f"pihr bench: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    print(f"pihr bench: results in {out}")
    return 0

