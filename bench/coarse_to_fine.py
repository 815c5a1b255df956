"""PIHR's coarse-to-fine placement and its scene-following cell against the full 3 cm grid (issue 17,
items 2 and 5): the reset rate on scene U at T2 (the same seeds for every condition, reset-aware
PIHR as ``pihr simulate`` runs it), and the placements' work and time, measured in the same run.

- Reset rate: ``--seeds`` runs of 50 moves per condition; the mean ± sd over seeds, and the
  paired difference to the full grid ± its standard error (with the paired t-test's p).
- Work and time: ``--placements`` placements per scene (a random object to a random target from
  its prop, as ``bench/scaling.py`` times them), every condition on the same inputs, interleaved
  so that the machine's load falls on all alike: the grid points scored, warm p50 / p99 (ms), and
  the ratios to the full grid. Cold apart: the first placement of a fresh process, per condition.

    python bench/coarse_to_fine.py --seeds 50 --json runs/bench/coarse_to_fine.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

from pihr.server.engine import EngineSettings, Thresholds, make_planner
from pihr.server.runtime import limit_threads, tune_allocator
from pihr.server.scenes.scenario import generate

BASE = EngineSettings(reset_aware=True)
CONDITIONS = {
    "full grid, 3 cm": BASE.full_grid(),
    "coarse-to-fine, 3 cm": BASE.with_(cell_rule="fixed"),
    "full grid, cell from D": BASE.with_(placement="full"),
    "coarse-to-fine, cell from D": BASE,
}
"""The first is the baseline (the engine before issue 17); the last the default now."""
SCENES = {"U": {}, "100 objects, 20 props, 3 m": {"n_objects": 100, "n_props": 20, "table_size": (3.0, 3.0)}}


def reset_rates(seeds: int, workers: int | None) -> dict:
    from scipy.stats import ttest_rel

    from pihr.server.study.simulator.runner import GeneratedScene, RunConfig, run_many
    configs = [RunConfig("pihr", settings=s) for s in CONDITIONS.values()]
    runs = run_many(GeneratedScene("U", 50, Thresholds.preset("T2")), configs, range(seeds), workers=workers,
                    progress=False)
    rates = {name: np.array([r["reset_rate"] for r in runs[i * seeds:(i + 1) * seeds]])
             for i, name in enumerate(CONDITIONS)}
    base = rates[next(iter(CONDITIONS))]
    out = {}
    for name, x in rates.items():
        d = x - base
        row = {"mean": float(x.mean()), "sd": float(x.std(ddof=1)), "diff": float(d.mean()),
               "diff_se": float(d.std(ddof=1) / np.sqrt(seeds))}
        row["p"] = None if not d.any() else float(ttest_rel(x, base).pvalue)
        out[name] = row
    return out


PATHS = {"scorer": (True, True), "scorer, before": (True, False), "plain": (False, False)}
"""How PIHR scores each lattice (``planners.SCORER``, ``planners.FUSED``): with the fused scorer (the
numpy path: per-candidate parts for the whole grid once, PC and PR fused per lattice), with the decision's
scorer as before it (its tables built once, every part per lattice), or by the plain functions on every
lattice (the engine before the scorer). Every condition is timed by each."""


def placements(scene: str, n: int, seed: int = 0) -> dict:
    """Every condition on the same ``n`` placements, interleaved, each by every path (``PATHS``, rows
    ``condition / path``); warm (the first of each dropped). The ratios are to the full 3 cm grid by the
    plain path (the engine before issue 17); ``vs_same_path`` to the full grid by the same path."""
    import pihr.server.engine.planners as planners_mod
    spec = generate("U", seed, 1, Thresholds.preset("T2"), **SCENES[scene])
    planners = {f"{name} / {path}": (make_planner("pihr", spec.thresholds, s), flag)
                for name, s in CONDITIONS.items() for path, flag in PATHS.items()}
    scene_ = spec.engine_scene(BASE.footprint)
    side = float(spec.table.size[0])
    rng = np.random.default_rng(seed)
    times = {name: [] for name in planners}
    scored = {name: [] for name in planners}
    for _ in range(n + 1):
        obj = int(rng.integers(scene_.n_objects))
        prop = int(rng.integers(scene_.n_props))
        target = rng.uniform(0.1, side - 0.1, 2)
        for name, (p, flag) in planners.items():
            planners_mod.SCORER, planners_mod.FUSED = flag
            t0 = time.perf_counter()
            d = p.place(scene_, prop, obj, target, reset_point=np.zeros(2))
            times[name].append((time.perf_counter() - t0) * 1e3)
            scored[name].append(d.extra.get("scored", 0))
    planners_mod.SCORER = planners_mod.FUSED = True
    first = next(iter(CONDITIONS))
    base = f"{first} / plain"
    out = {}
    for name in planners:
        t = np.array(times[name][1:])  # warm: the first placement dropped
        out[name] = {"scored_mean": float(np.mean(scored[name])), "warm_p50_ms": float(np.percentile(t, 50)),
                     "warm_p99_ms": float(np.percentile(t, 99)), "placements": int(t.size)}
    for name, row in out.items():
        row["work_ratio"] = out[base]["scored_mean"] / row["scored_mean"]
        row["p50_ratio"] = out[base]["warm_p50_ms"] / row["warm_p50_ms"]
        row["p99_ratio"] = out[base]["warm_p99_ms"] / row["warm_p99_ms"]
        same = out[f"{first} / {name.rsplit(' / ', 1)[1]}"]
        row["vs_same_path"] = {"p50_ratio": same["warm_p50_ms"] / row["warm_p50_ms"],
                               "p99_ratio": same["warm_p99_ms"] / row["warm_p99_ms"]}
    return out


COLD = """
import time, numpy as np
from pihr.server.engine import Thresholds, make_planner
from pihr.server.scenes.scenario import generate
from pihr.bench.coarse_to_fine import CONDITIONS, SCENES
spec = generate("U", 0, 1, Thresholds.preset("T2"), **SCENES[{scene!r}])
s = CONDITIONS[{name!r}]
p = make_planner("pihr", spec.thresholds, s)
scene = spec.engine_scene(s.footprint)
t0 = time.perf_counter()
p.place(scene, 0, 0, np.asarray(spec.table.size) / 2, reset_point=np.zeros(2))
print((time.perf_counter() - t0) * 1e3)
"""


def cold(scene: str, runs: int) -> dict:
    """The first placement of a fresh process (imports done), ``runs`` processes per condition."""
    out = {}
    for name in CONDITIONS:
        ms = [float(subprocess.run([sys.executable, "-c", COLD.format(scene=scene, name=name)],
                                   capture_output=True, text=True, check=True).stdout.strip()) for _ in range(runs)]
        out[name] = {"cold_ms_median": float(np.median(ms)), "cold_ms": ms}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--placements", type=int, default=200)
    ap.add_argument("--cold-runs", type=int, default=3)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", type=Path, default=Path("runs/bench/coarse_to_fine.json"))
    args = ap.parse_args(argv)
    tune_allocator()
    limit_threads()
    doc = {"command": " ".join(["python", "bench/coarse_to_fine.py"] + list(sys.argv[1:] if argv is None else argv)),
           "baseline": next(iter(CONDITIONS)) + " / plain", "scene_u_t2": {"seeds": args.seeds, "moves": 50,
                                                            "reset_rate": reset_rates(args.seeds, args.workers)},
           "placements": {}}
    for name, row in doc["scene_u_t2"]["reset_rate"].items():
        p = "" if row["p"] is None else f" (p {row['p']:.2f})"
        print(f"U/T2 {name:30s} reset rate {row['mean']:.4f} ± {row['sd']:.3f}  vs full {row['diff']:+.4f} "
              f"± {row['diff_se']:.4f}{p}", flush=True)
    for scene in SCENES:
        warm = placements(scene, args.placements)
        if args.cold_runs:
            for name, row in cold(scene, args.cold_runs).items():
                warm[f"{name} / scorer"].update(row)
        doc["placements"][scene] = warm
        for name, row in warm.items():
            print(f"{scene:28s} {name:39s} scored {row['scored_mean']:6.1f} (÷{row['work_ratio']:.2f})  warm p50 "
                  f"{row['warm_p50_ms']:.3f} ms (÷{row['p50_ratio']:.2f})  p99 {row['warm_p99_ms']:.3f} ms "
                  f"(÷{row['p99_ratio']:.2f})" + (f"  cold {row['cold_ms_median']:.2f} ms" if "cold_ms_median" in row
                                                    else ""), flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
