"""Random chess games on the chess scene (docs/chess.md): does a task model that knows the legal moves
(``--task-model chess``) save resets over PIHR and over the look-ahead's uniform assumption?

Conditions, the same games (seeds 0..N-1) for all: cc1; pihr/weighted (reset-aware, as ``pihr simulate``
runs it by default); expected with task model uniform; expected with chess; lookahead1 with chess. Per
condition: reset rate, hand distance per move, the users' reset-rate gap, the warm decision p99 (per game,
and pooled over every warm decision of every game); paired differences against pihr/weighted (paired t-test
over games). The issue's goal (19, item 4): the chess model ≥ 20 % fewer resets than PIHR and ≥ 10 % fewer
than expected/uniform, within 11 ms p99.

    python bench/chess_study.py [--games 30] [--max-plies 80] [--workers 2] [--json runs/bench/chess.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

from pihr.server.engine import EngineSettings
from pihr.server.scenes.scene_file import load_scene
from pihr.server.study.simulator import RunConfig
from pihr.server.study.simulator.chess_run import MAX_PLIES, run_games

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "config/scenes/chess-free.toml"
REFERENCE = "pihr/weighted"
CONDITIONS = {
    "cc1": RunConfig("cc1"),
    REFERENCE: RunConfig("pihr", "weighted", named_strategy=True, settings=EngineSettings(reset_aware=True)),
    "expected/uniform": RunConfig("expected", task_model="uniform"),
    "expected/chess": RunConfig("expected", task_model="chess"),
    "lookahead1/chess": RunConfig("lookahead1", task_model="chess"),
}
METRICS = ("reset_rate", "hand_distance_per_move_m", "reset_rate_gap")
P99_GOAL_MS = 11.0


def paired(a: np.ndarray, b: np.ndarray) -> dict:
    """Mean of ``a − b`` over games and the paired t-test's p (None when every difference is the same)."""
    d = a - b
    p = None if np.allclose(d, d[0]) else float(stats.ttest_rel(a, b).pvalue)
    return {"mean_diff": float(d.mean()), "p": p}


def reduction(cond: np.ndarray, ref: np.ndarray) -> float | None:
    """How many fewer resets (fraction of the reference's mean reset rate)."""
    return None if ref.mean() == 0 else float((ref.mean() - cond.mean()) / ref.mean())


def summarise(runs: dict[str, list[dict]]) -> dict:
    ref = runs[REFERENCE]
    out: dict = {}
    for name, rs in runs.items():
        e: dict = {"games": len(rs), "plies_mean": float(np.mean([r["plies"] for r in rs]))}
        for k in METRICS:
            v = np.array([r[k] for r in rs], dtype=float)
            e[k] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0}
            if name != REFERENCE:
                e[k]["vs_pihr"] = paired(v, np.array([r[k] for r in ref], dtype=float))
        p99s = np.array([r["decision_ms"]["p99"] for r in rs])
        pooled = np.concatenate([r["decision_times_ms"][1:] for r in rs])
        e["warm_p99_ms"] = {"median_of_games": float(np.median(p99s)), "max_of_games": float(p99s.max()),
                            "pooled": float(np.percentile(pooled, 99))}
        out[name] = e
    rate = {n: np.array([r["reset_rate"] for r in rs]) for n, rs in runs.items()}
    goal = {}
    for name in ("expected/chess", "lookahead1/chess"):
        if name not in runs:
            continue
        vs_pihr = reduction(rate[name], rate[REFERENCE])
        vs_uniform = reduction(rate[name], rate["expected/uniform"]) if "expected/uniform" in runs else None
        p99 = out[name]["warm_p99_ms"]["pooled"]
        goal[name] = {"fewer_resets_than_pihr": vs_pihr, "fewer_resets_than_expected_uniform": vs_uniform,
                      "pooled_warm_p99_ms": p99,
                      "met": bool(vs_pihr is not None and vs_pihr >= 0.20 and vs_uniform is not None
                                  and vs_uniform >= 0.10 and p99 <= P99_GOAL_MS)}
    return {"conditions": out, "goal": goal}


def table(summary: dict) -> str:
    head = (f"{'condition':20} {'reset rate':>15} {'Δ vs pihr (p)':>18} {'dist/move m':>12} {'gap':>13} "
            f"{'p99 med':>8} {'p99 max':>8} {'p99 pool':>8}")
    lines = [head]
    for name, e in summary["conditions"].items():
        rr = e["reset_rate"]
        vs = rr.get("vs_pihr")
        pv = "-" if vs is None or vs["p"] is None else f"{vs['p']:.3g}"
        d = "" if vs is None else f"{vs['mean_diff']:+.3f} ({pv})"
        p = e["warm_p99_ms"]
        lines.append(f"{name:20} {rr['mean']:7.3f} ± {rr['std']:.3f} {d:>18} "
                     f"{e['hand_distance_per_move_m']['mean']:12.2f} "
                     f"{e['reset_rate_gap']['mean']:6.3f} ± {e['reset_rate_gap']['std']:.3f} "
                     f"{p['median_of_games']:8.2f} {p['max_of_games']:8.2f} {p['pooled']:8.2f}")
    for name, g in summary["goal"].items():
        a, b = g["fewer_resets_than_pihr"], g["fewer_resets_than_expected_uniform"]
        a, b = (("n/a" if x is None else f"{x:+.1%}") for x in (a, b))
        lines.append(f"goal, {name}: {a} fewer resets than pihr (≥ 20%), {b} than expected/uniform "
                     f"(≥ 10%), pooled warm p99 {g['pooled_warm_p99_ms']:.2f} ms (≤ {P99_GOAL_MS:g}): "
                     f"{'MET' if g['met'] else 'NOT met'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--games", type=int, default=30, help="games (the seeds 0..N-1); 5 for a quick run")
    ap.add_argument("--max-plies", type=int, default=MAX_PLIES)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", type=Path, default=None, help="write the runs and summary here")
    args = ap.parse_args(argv)
    if args.games < 2:
        raise SystemExit("bench/chess_study.py: --games must be at least 2 (paired tests)")
    spec = load_scene(SCENE)
    configs = [replace(c, keep_times=True) for c in CONDITIONS.values()]
    t0 = time.perf_counter()
    flat = run_games(spec, configs, range(args.games), max_plies=args.max_plies, workers=args.workers,
                     progress=False)
    runs = {name: flat[i * args.games:(i + 1) * args.games] for i, name in enumerate(CONDITIONS)}
    for name, rs in runs.items():
        for r in rs:
            r["method"] = name
    summary = summarise(runs)
    print(f"chess-free, random games 0..{args.games - 1}, at most {args.max_plies} plies, "
          f"{time.perf_counter() - t0:.0f} s\n" + table(summary))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        for rs in runs.values():
            for r in rs:
                r.pop("decision_times_ms", None)
        args.json.write_text(json.dumps({"command": " ".join(["python", "bench/chess_study.py", *(argv or sys.argv[1:])]),
                                         "games": args.games, "max_plies": args.max_plies, "summary": summary,
                                         "runs": runs}, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
