"""Sweep the weighted strategy's w1, w2, w3 on the two-user study (docs/design.md §8: the paper gives no
values: sweep them, keep the best, publish the sweep).

    python bench/sweep_weights.py [--seeds 30] [--threshold T2] [--json runs/bench/sweep_weights.json]
                                  [--markdown docs/weights-sweep.md] [--dask tcp://10.0.0.5:8786]

Every cell runs the same seeds (scene and script) as every other; cells are ranked by the mean
reset rate over seeds, ties by hand distance per move. Equivalent and ownership run beside them
on the same seeds as references.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

from pihr.server.engine import Thresholds
from pihr.server.engine.strategies import WeightedParams
from pihr.server.runtime import tune_allocator
from pihr.server.study.simulator import RunConfig, cluster, run_many
from pihr.server.study.simulator.runner import GeneratedScene

W1 = (0.3, 0.5, 0.8)
W2 = (0.05, 0.2, 0.3)
W3 = (1.25, 1.5, 2.5)
"""The paper requires w3 > 1; w3 = 1 (no balancing) runs beside the best cell as a reference."""
CONFIRM_TOP = 3


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--moves", type=int, default=25)
    ap.add_argument("--threshold", default="T2")
    ap.add_argument("--json", type=Path, default=Path("runs/bench/sweep_weights.json"))
    ap.add_argument("--markdown", type=Path, default=None)
    ap.add_argument("--confirm-seeds", type=int, default=100,
                    help="re-run the best cells and the design's defaults on this many fresh seeds")
    cluster.add_argument(ap)
    args = ap.parse_args()

    def sweep(cfgs: list[RunConfig], on: range) -> list[dict]:
        try:
            return run_many(factory, cfgs, on, progress=False, dask=args.dask)
        except cluster.ClusterError as e:
            raise SystemExit(f"sweep_weights.py: {e}") from None

    tune_allocator()
    factory = GeneratedScene("TWO-USER", args.moves, Thresholds.preset(args.threshold))
    seeds = range(args.seeds)
    cells = [WeightedParams(w1, w2, w3) for w1, w2, w3 in itertools.product(W1, W2, W3) if w2 <= w1]
    configs = [RunConfig("pihr", "weighted", weighted=c, named_strategy=True) for c in cells]
    refs = [RunConfig("pihr", s, named_strategy=True) for s in ("equivalent", "ownership")]
    t0 = time.perf_counter()
    runs = sweep(configs + refs, seeds)
    elapsed = time.perf_counter() - t0
    per = len(seeds)
    rows = []
    for i, cfg in enumerate(configs + refs):
        rs = runs[i * per:(i + 1) * per]
        rr = np.array([r["reset_rate"] for r in rs])
        hd = np.array([r["hand_distance_per_move_m"] for r in rs])
        ct = np.array([r["completion_time_s"] for r in rs])
        row = {"condition": cfg.condition, "reset_rate": float(rr.mean()), "reset_rate_std": float(rr.std(ddof=1)),
               "hand_distance_per_move_m": float(hd.mean()), "completion_time_s": float(ct.mean())}
        if cfg.strategy == "weighted":
            row.update(w1=cfg.weighted.w1, w2=cfg.weighted.w2, w3=cfg.weighted.w3)
        rows.append(row)
    weighted = sorted([r for r in rows if "w1" in r], key=lambda r: (r["reset_rate"], r["hand_distance_per_move_m"]))
    # Confirmation on fresh seeds: the top cells, the design's defaults, and the best without balance.
    fresh = range(args.seeds, args.seeds + args.confirm_seeds)
    picks = [WeightedParams(r["w1"], r["w2"], r["w3"]) for r in weighted[:CONFIRM_TOP]]
    top = weighted[0]
    extra = [WeightedParams(), WeightedParams(top["w1"], top["w2"], 1.0)]
    confirm_cfgs = [RunConfig("pihr", "weighted", weighted=c, named_strategy=True) for c in picks + extra] + refs
    confirm_runs = sweep(confirm_cfgs, fresh)
    confirm = []
    n = len(fresh)
    for i, cfg in enumerate(confirm_cfgs):
        rs = confirm_runs[i * n:(i + 1) * n]
        rr = np.array([r["reset_rate"] for r in rs])
        entry = {"condition": cfg.condition, "reset_rate": float(rr.mean()),
                 "reset_rate_sem": float(rr.std(ddof=1) / np.sqrt(len(rr))),
                 "hand_distance_per_move_m": float(np.mean([r["hand_distance_per_move_m"] for r in rs])),
                 "completion_time_s": float(np.mean([r["completion_time_s"] for r in rs]))}
        if cfg.strategy == "weighted":
            entry.update(w1=cfg.weighted.w1, w2=cfg.weighted.w2, w3=cfg.weighted.w3,
                         role="top" if i < len(picks) else ("design_default" if i == len(picks) else "no_balance"))
        confirm.append(entry)
    # The default: among the confirmed cells that keep the paper's 0 < w2 < w1 < 1 < w3, the
    # lowest mean reset rate over all the seeds it ran on (sweep and fresh seeds together).
    by_key = {(r["w1"], r["w2"], r["w3"]): r for r in weighted}
    for c in confirm:
        first = by_key.get((c.get("w1"), c.get("w2"), c.get("w3")))
        if first is not None:
            c["reset_rate_all_seeds"] = (first["reset_rate"] * len(seeds) + c["reset_rate"] * len(fresh)) / (
                len(seeds) + len(fresh))
    eligible = [c for c in confirm if "reset_rate_all_seeds" in c and 0 < c["w2"] < c["w1"] < 1 < c["w3"]]
    best = min(eligible, key=lambda c: (c["reset_rate_all_seeds"], c["hand_distance_per_move_m"]))
    elapsed = time.perf_counter() - t0
    doc = {"command": "python bench/sweep_weights.py " + " ".join(sys.argv[1:]), "threshold": args.threshold,
           "seeds": args.seeds, "moves_per_user": args.moves, "elapsed_s": elapsed, "best": best,
           "cells": weighted, "references": [r for r in rows if "w1" not in r],
           "confirmation": {"seeds": [fresh.start, fresh.stop - 1], "rows": confirm}}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=1))
    lines = [f"Two-user study (generated two-user scene), {args.threshold}, {args.seeds} seeds × "
             f"{args.moves} moves per user; sorted by mean reset rate.", "",
             "| w1 | w2 | w3 | reset rate | sd | hand distance / move (m) | time (s) |", "|---|---|---|---|---|---|---|"]
    for r in weighted:
        lines.append(f"| {r['w1']:g} | {r['w2']:g} | {r['w3']:g} | {r['reset_rate']:.4f} | {r['reset_rate_std']:.3f} | "
                     f"{r['hand_distance_per_move_m']:.3f} | {r['completion_time_s']:.1f} |")
    for r in doc["references"]:
        lines.append(f"| {r['condition']} | | | {r['reset_rate']:.4f} | {r['reset_rate_std']:.3f} | "
                     f"{r['hand_distance_per_move_m']:.3f} | {r['completion_time_s']:.1f} |")
    lines += ["", f"Confirmation on {len(fresh)} fresh seeds ({fresh.start}–{fresh.stop - 1}): the top "
              f"{CONFIRM_TOP} cells, the design's defaults, and the best cell without balancing (w3 = 1).", "",
              "| condition | w1 | w2 | w3 | role | reset rate ± sem | all seeds | hand distance / move (m) | time (s) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in confirm:
        all_seeds = f"{r['reset_rate_all_seeds']:.4f}" if "reset_rate_all_seeds" in r else ""
        lines.append(f"| {r['condition']} | {r.get('w1', '')} | {r.get('w2', '')} | {r.get('w3', '')} | "
                     f"{r.get('role', '')} | {r['reset_rate']:.4f} ± {r['reset_rate_sem']:.4f} | {all_seeds} | "
                     f"{r['hand_distance_per_move_m']:.3f} | {r['completion_time_s']:.1f} |")
    lines += ["", f"Default chosen: w1 = {best['w1']:g}, w2 = {best['w2']:g}, w3 = {best['w3']:g} (the lowest "
              "reset rate over all its seeds among the confirmed cells with 0 < w2 < w1 < 1 < w3)."]
    table = "\n".join(lines)
    print(table)
    print(f"\nbest (on the fresh seeds, among the top cells): w1={best['w1']:g} w2={best['w2']:g} w3={best['w3']:g}"
          f"  ({elapsed:.0f} s); wrote {args.json}")
    if args.markdown:
        args.markdown.write_text(table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
