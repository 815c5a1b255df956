"""Reset-aware PIHR against plain PIHR (docs/ahead.md): scenes U, C and two-user at T1–T3, the
same seeds for both, the default (one-sided) translation rule. Two-user runs use the weighted
strategy. Reports the reset rate and the post-reset over-threshold rate with paired p-values.

    python bench/reset_aware.py [--seeds 50] [--out runs/reset-aware] [--markdown docs/results/reset-aware.md]
    python bench/reset_aware.py --sweep 0,1,2,3,5,10 --seeds 30 --markdown docs/results/reset-aware-sweep.md

``--sweep`` instead runs plain PIHR and reset-aware PIHR with each readiness weight (``weight_ready``)
on U/T2 and two-user/T2 (the weight's choice)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from pihr.bench.tables import paired_p, publish
from pihr.server.cli import main as pihr

SCENES = ("U", "C", "two-user")
THRESHOLDS = ("T1", "T2", "T3")


def _series(doc: dict, method: str, metric: str) -> np.ndarray:
    rs = sorted((r for r in doc["runs"] if r["method"] == method), key=lambda r: r["seed"])
    return np.array([r[metric] for r in rs], dtype=float)


def sweep(args, weights: list[float]) -> int:
    from pihr.server.engine import EngineSettings, Thresholds
    from pihr.server.study.simulator.runner import GeneratedScene, RunConfig, run_many
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    lines = [f"Made by `python bench/reset_aware.py --sweep {args.sweep} --seeds {args.seeds} --seed-start "
             f"{args.seed_start}`: reset-aware PIHR by its readiness weight against the paper's PIHR (first row), "
             "T2, one-sided; p of the paired t-test on the reset rate against the paper's PIHR.", "",
             "| scene | weight_ready | reset rate | p | post-reset over-threshold | hand distance per move (m) |",
             "|---|---:|---:|---:|---:|---:|"]
    out = []
    for kind, moves, strategy in (("U", 50, "equivalent"), ("TWO-USER", 25, "weighted")):
        cfgs = [RunConfig("pihr", strategy)] + [
            RunConfig("pihr", strategy, settings=EngineSettings(reset_aware=True, weight_ready=w)) for w in weights]
        runs = run_many(GeneratedScene(kind, moves, Thresholds.preset("T2")), cfgs, seeds, progress=False)
        n = len(seeds)
        base = np.array([r["reset_rate"] for r in runs[:n]])
        for i, label in enumerate(["paper's PIHR", *map(str, weights)]):
            rs = runs[i * n:(i + 1) * n]
            rr = np.array([r["reset_rate"] for r in rs])
            po = np.mean([r["post_reset_over_threshold_rate"] for r in rs])
            hd = np.mean([r["hand_distance_per_move_m"] for r in rs])
            p = paired_p(rr, base) if i else ""
            lines.append(f"| {kind} | {label} | {rr.mean():.3f} | {p} | {po:.3f} | {hd:.2f} |")
            out.append({"scene": kind, "weight_ready": None if i == 0 else weights[i - 1],
                        "reset_rate": float(rr.mean()), "post_reset_over_threshold_rate": float(po),
                        "hand_distance_per_move_m": float(hd)})
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sweep.json").write_text(json.dumps(out, indent=1))
    return publish(lines, args.markdown)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/reset-aware"))
    ap.add_argument("--markdown", type=Path, default=Path("docs/results/reset-aware.md"))
    ap.add_argument("--sweep", default=None, help="comma list of readiness weights to sweep instead")
    args = ap.parse_args(argv)
    if args.sweep:
        return sweep(args, [float(w) for w in args.sweep.split(",")])
    rows = []
    for scene in SCENES:
        for t in THRESHOLDS:
            path = args.out / f"{scene}-{t}.json"
            extra = ["--strategies", "weighted"] if scene == "two-user" else []
            pihr(["simulate", "--generate", scene, "--threshold", t, "--methods", "pihr", "--reset-aware", "both",
                  "--seeds", str(args.seeds), "--seed-start", str(args.seed_start), "--no-progress",
                  "--json", str(path), *extra])
            doc = json.loads(path.read_text())
            plain, aware = list(dict.fromkeys(r["method"] for r in doc["runs"]))
            row = {"scene": scene, "threshold": t, "plain": plain, "aware": aware}
            for metric in ("reset_rate", "post_reset_over_threshold_rate"):
                a, b = _series(doc, plain, metric), _series(doc, aware, metric)
                row[metric] = {"plain": float(a.mean()), "aware": float(b.mean()), "p": paired_p(a, b)}
            rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(rows, indent=1))
    lines = [f"Made by `python bench/reset_aware.py --seeds {args.seeds} --seed-start {args.seed_start}` "
             "(each row also by `pihr simulate --generate SCENE --threshold T --methods pihr --reset-aware both "
             f"--seeds {args.seeds}`; two-user with `--strategies weighted`). Means over seeds; p of the paired "
             "t-test over seeds.", "",
             "| scene | T | reset rate: PIHR | reset-aware | p | post-reset over-threshold: PIHR | reset-aware | p |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        rr, po = r["reset_rate"], r["post_reset_over_threshold_rate"]
        lines.append(f"| {r['scene']} | {r['threshold']} | {rr['plain']:.3f} | {rr['aware']:.3f} | {rr['p']} | "
                     f"{po['plain']:.3f} | {po['aware']:.3f} | {po['p']} |")
    return publish(lines, args.markdown)


if __name__ == "__main__":
    sys.exit(main())
