"""PR (reset avoidance) by exact pruning against the dense form it replaced (``bench/reference_pr.py``),
on the same inputs in the same run: the 100-object / 20-prop scene on a 3 m table (scene U, T2),
the paper's scene (``paper-u-seed0``) and chess; each with PIHR's default placement search
(``coarse-to-fine``: a few PR calls of at most ~128 candidates) and with the full 3 cm grid (one PR
call of every grid point, the 341-candidate kind of placement issue 17 profiled).

The inputs are those of real placements: PIHR's ``place`` of a random object's selected prop from a
random hand to a random target, ``--placements`` of them per scene and grid (with the user's rest
point where the scene has one, as the session passes it), each call to ``reset_avoidance`` recorded.
Then:

- **warm**: every recorded call timed alone with ``time.perf_counter``, the two implementations
  interleaved, ``--repeats`` passes after a warm-up pass; p50 / p99 over all those samples, and the
  ratio (reference / new) of each;
- **first call**: in ``--cold-runs`` fresh processes per implementation, scene and grid, the first
  PR call after start (imports done, the scene built, one placement run with PR stubbed out to get
  its inputs, so that neither implementation has run), median and largest, and the ratio;
- **placement**: the whole ``place`` with either PR (warm p50 / p99);
- **agreement**: the largest |new − reference| over every call, whether PR > 0 at the same
  candidates, and whether every placement chooses the same candidate (exit status 1 if not).

    python -m pihr.bench.pr [--json PATH] [--placements N] [--repeats N] [--cold-runs N]

Writes JSON (default runs/bench/pr.json) and prints a summary. The machine's load average is
recorded with the figures: only the ratios of one run compare.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from pihr.server import runtime  # before numpy allocates anything large

SCENES = ("large", "paper", "chess")
GRIDS = ("coarse-to-fine", "full")
LARGE = {"objects": 100, "props": 20, "table_m": 3.0, "kind": "U", "thresholds": "T2", "seed": 1}


def build(name: str, grid: str = "coarse-to-fine"):
    """(spec, planner, engine scene) of a named scene; PIHR with its default placement search
    (``coarse-to-fine``) or every point of the fixed 3 cm grid (``full``, as before issue 17)."""
    from pihr.server.engine import EngineSettings, Thresholds, make_planner
    from pihr.server.scenes.scenario import generate
    from pihr.server.scenes.scene_file import load_scene
    from pihr.server.scenes.shipped import shipped_scenes

    if name == "large":
        spec = generate(LARGE["kind"], LARGE["seed"], 1, Thresholds.preset(LARGE["thresholds"]),
                        n_objects=LARGE["objects"], n_props=LARGE["props"],
                        table_size=(LARGE["table_m"], LARGE["table_m"]))
    else:
        spec = load_scene(shipped_scenes()["paper-u-seed0" if name == "paper" else "chess"])
    settings = EngineSettings().full_grid() if grid == "full" else EngineSettings()
    planner = make_planner("pihr", spec.thresholds, settings)
    return spec, planner, spec.engine_scene(planner.settings.footprint)


def placements(spec, planner, scene, count: int, seed: int) -> list[dict]:
    """``count`` placements of a random object's selected prop from a random hand to a random target."""
    import numpy as np

    rng = np.random.default_rng(seed)
    lo = np.asarray(spec.table.origin, dtype=float) + 0.1
    hi = lo + np.asarray(spec.table.size, dtype=float) - 0.2
    rest = spec.users[0].rest_point
    out = []
    for _ in range(count):
        obj = int(rng.integers(scene.n_objects))
        hand = rng.uniform(lo, hi)
        prop = planner.select(scene, obj, hand, hand).prop
        out.append({"prop": prop, "obj": obj, "target": rng.uniform(lo, hi),
                    "kw": {"origin_real": scene.props[prop], "origin_virtual": scene.objects[obj],
                           "next_from_virtual": None if rest is None else np.asarray(rest, dtype=float)}})
    return out


def record_calls(planner, scene, moves) -> list[tuple]:
    """The arguments of every ``reset_avoidance`` call the placements make."""
    from pihr.server.engine import planners

    calls = []
    real = planners.reset_avoidance

    def spy(*args):
        calls.append(args)
        return real(*args)

    planners.reset_avoidance = spy
    try:
        for mv in moves:
            planner.place(scene, mv["prop"], mv["obj"], mv["target"], **mv["kw"])
    finally:
        planners.reset_avoidance = real
    return calls


def _stats(samples) -> dict:
    import numpy as np

    a = np.asarray(samples) * 1e3
    return {"samples": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max())}


def warm(fns: dict, inputs: list[tuple], repeats: int) -> dict:
    """Each input timed alone ``repeats`` times per implementation, interleaved, after one warm-up pass."""
    for args in inputs:
        for fn in fns.values():
            fn(*args)
    samples = {k: [] for k in fns}
    for _ in range(repeats):
        for args in inputs:
            for k, fn in fns.items():
                t0 = time.perf_counter()
                fn(*args)
                samples[k].append(time.perf_counter() - t0)
    return {k: _stats(v) for k, v in samples.items()}


def first_call(impl: str, scene_name: str, grid: str, seed: int) -> dict:
    """In this (fresh) process: the first PR call of ``impl`` on the scene's first placement (its
    inputs recorded from that placement run with PR stubbed out, so that neither implementation has
    run before it is timed)."""
    import numpy as np

    from pihr.bench.reference_pr import reset_avoidance_dense
    from pihr.server.engine import planners
    from pihr.server.engine.importance import reset_avoidance

    spec, planner, scene = build(scene_name, grid)
    moves = placements(spec, planner, scene, 1, seed)
    calls = []
    real = planners.reset_avoidance
    planners.reset_avoidance = lambda *a: calls.append(a) or np.zeros(len(a[0]))
    try:
        mv = moves[0]
        planner.place(scene, mv["prop"], mv["obj"], mv["target"], **mv["kw"])
    finally:
        planners.reset_avoidance = real
    fn = reset_avoidance if impl == "new" else reset_avoidance_dense
    t0 = time.perf_counter()
    fn(*calls[0])
    return {"first_ms": (time.perf_counter() - t0) * 1e3, "candidates": len(calls[0][0])}


def cold(scene_name: str, grid: str, runs: int, seed: int) -> dict:
    import numpy as np

    got: dict[str, list] = {"new": [], "reference": []}
    for i in range(runs):
        for impl, times in got.items():  # interleaved
            res = subprocess.run([sys.executable, "-m", "pihr.bench.pr", "--first-call", impl, scene_name, grid,
                                  str(seed + i)], capture_output=True, text=True, check=True)
            times.append(json.loads(res.stdout.strip().splitlines()[-1])["first_ms"])
    out = {k: {"median_ms": float(np.median(v)), "max_ms": float(max(v)), "runs": runs} for k, v in got.items()}
    out["ratio_median"] = out["reference"]["median_ms"] / out["new"]["median_ms"]
    return out


def run_scene(name: str, grid: str, n_placements: int, repeats: int, cold_runs: int, seed: int) -> dict:
    import numpy as np

    from pihr.bench.reference_pr import reset_avoidance_dense
    from pihr.server.engine import planners
    from pihr.server.engine.importance import reset_avoidance

    spec, planner, scene = build(name, grid)
    moves = placements(spec, planner, scene, n_placements, seed)
    inputs = record_calls(planner, scene, moves)
    # agreement, call by call and placement by placement
    diff = max(float(np.max(np.abs(reset_avoidance(*a) - reset_avoidance_dense(*a)), initial=0.0)) for a in inputs)
    same_sign = all(np.array_equal(reset_avoidance(*a) > 0, reset_avoidance_dense(*a) > 0) for a in inputs)
    real = planners.reset_avoidance
    same_choice = 0
    for mv in moves:
        new = planner.place(scene, mv["prop"], mv["obj"], mv["target"], **mv["kw"])
        planners.reset_avoidance = reset_avoidance_dense
        try:
            old = planner.place(scene, mv["prop"], mv["obj"], mv["target"], **mv["kw"])
        finally:
            planners.reset_avoidance = real
        same_choice += int(new.chosen == old.chosen and np.array_equal(new.location, old.location))
    pr = warm({"new": reset_avoidance, "reference": reset_avoidance_dense}, inputs, repeats)

    def place_with(fn):
        def go(mv):
            planners.reset_avoidance = fn
            try:
                planner.place(scene, mv["prop"], mv["obj"], mv["target"], **mv["kw"])
            finally:
                planners.reset_avoidance = real
        return go

    place = warm({"new": place_with(reset_avoidance), "reference": place_with(reset_avoidance_dense)},
                 [(mv,) for mv in moves], repeats)
    sizes = [(len(a[0]), a[3].shape[0], a[4].shape[0]) for a in inputs]
    row = {
        "scene": name, "grid": grid, "placements": len(moves), "pr_calls": len(inputs),
        "candidates_median": float(np.median([s[0] for s in sizes])), "props_others": sizes[0][1],
        "objects_others": sizes[0][2], "rest_point": spec.users[0].rest_point is not None,
        "pr_warm": pr, "pr_ratio_p50": pr["reference"]["p50_ms"] / pr["new"]["p50_ms"],
        "pr_ratio_p99": pr["reference"]["p99_ms"] / pr["new"]["p99_ms"],
        "placement_warm": place, "placement_ratio_p50": place["reference"]["p50_ms"] / place["new"]["p50_ms"],
        "max_abs_diff": diff, "same_positive_pattern": bool(same_sign),
        "same_choice": f"{same_choice}/{len(moves)}", "all_same_choice": same_choice == len(moves),
    }
    if cold_runs:
        row["pr_first_call"] = cold(name, grid, cold_runs, seed)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", default="runs/bench/pr.json", help="output file")
    ap.add_argument("--placements", type=int, default=20, help="placements per scene")
    ap.add_argument("--repeats", type=int, default=20, help="timed passes over the recorded calls")
    ap.add_argument("--cold-runs", type=int, default=3, help="fresh processes per implementation, scene and grid")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", nargs="+", choices=SCENES, default=list(SCENES))
    ap.add_argument("--grids", nargs="+", choices=GRIDS, default=list(GRIDS))
    ap.add_argument("--first-call", nargs=4, metavar=("IMPL", "SCENE", "GRID", "SEED"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    runtime.tune_allocator()
    runtime.limit_threads()
    if args.first_call:
        impl, scene_name, grid, seed = args.first_call
        print(json.dumps(first_call(impl, scene_name, grid, int(seed))))
        return 0

    import numpy as np

    rows = [run_scene(s, g, args.placements, args.repeats, args.cold_runs, args.seed)
            for g in args.grids for s in args.scenes]
    doc = {"benchmark": "bench/pr.py", "large_scene": LARGE, "rows": rows,
           "environment": {"python": platform.python_version(), "numpy": np.__version__,
                           "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg())},
           "args": vars(args)}
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    for r in rows:
        n, ref = r["pr_warm"]["new"], r["pr_warm"]["reference"]
        line = (f"{r['scene']:6s} {r['grid']:14s} N~{r['candidates_median']:.0f} PR warm p50/p99 new {n['p50_ms']:.3f}/{n['p99_ms']:.3f} ms, reference "
                f"{ref['p50_ms']:.3f}/{ref['p99_ms']:.3f} ms (×{r['pr_ratio_p50']:.1f} / ×{r['pr_ratio_p99']:.1f})")
        if "pr_first_call" in r:
            c = r["pr_first_call"]
            line += (f"; first call new {c['new']['median_ms']:.2f} ms, reference {c['reference']['median_ms']:.2f} ms"
                     f" (×{c['ratio_median']:.1f})")
        p = r["placement_warm"]
        line += (f"; placement p50 {p['new']['p50_ms']:.2f} vs {p['reference']['p50_ms']:.2f} ms; "
                 f"max |Δ| {r['max_abs_diff']:.1e}; same choice {r['same_choice']}")
        print(line, file=sys.stderr)
    print(f"wrote {out}", file=sys.stderr)
    return 0 if all(r["all_same_choice"] and r["same_positive_pattern"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
