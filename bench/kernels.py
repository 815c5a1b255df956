"""The engine's optional compiled kernels (``server/engine/kernels.py``, numba) against its numpy path,
end to end (issue 17, item 3): every figure of both paths measured in the same run.

- Warm: the same decisions by every path in one process, interleaved (kernels on, off, the numpy path as
  before issue 17's fixed-cost work (``PATHS``), on, …; the first of each dropped), p50 / p99 (ms), the
  ratio numpy / numba and the ratio before / numpy:
  PIHR placements (reset-aware, coarse-to-fine, the default) on scene U at T2 and on the
  100-object / 20-prop / 3 m scene (and there on the full 3 cm grid too); the paper scene's placement
  (``bench/decisions.py``'s scene and target, the default coarse-to-fine grid); lookahead3's
  decisions over ``--seeds`` simulated runs of U at T2 (every decision of each run, the runs' reset
  counts checked equal).
- Cold, each in a fresh process (``--cold-repeats`` times, medians): the start-up (importing the
  engine, the session and the simulator), then the first decision of a run with no warm-up, and the
  process's wall time; by numpy (``PIHR_NO_NUMBA=1``), by numba with an empty on-disk cache
  (compilation included) and with the cache that run left (a warm cache). numba's own import is in
  the first decision (the kernels load at their first use); it is also timed alone. And how many warm
  decisions repay the time a fresh process spends loading the kernels (``break_even_decisions``).

    python bench/kernels.py --json runs/bench/kernels.json [--seeds 10] [--placements 300]

Without numba installed it says so and exits 2.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pihr.server.engine import EngineSettings, Thresholds, kernels, make_planner, planners, search
from pihr.server.scenes.scenario import generate

REPO = Path(__file__).resolve().parent.parent
SETTINGS = EngineSettings(reset_aware=True)
SCENES = {"U": {}, "100 objects, 20 props, 3 m": {"n_objects": 100, "n_props": 20, "table_size": (3.0, 3.0)}}


PATHS = ("numba", "numpy", "numpy, before")
"""The paths timed: the kernels; the numpy path; and the numpy path as before issue 17's fixed-cost work
(``planners.FUSED`` and ``search.SCORER`` False: PIHR's decision scorer and ``_coarse_to_fine``, the
look-ahead's plain pieces), the baseline of the fixed-cost figures, in the same run."""


def _switch(path: str | bool) -> None:
    on = path is True or path == "numba"
    kernels.ENABLED = on
    if on:
        os.environ.pop("PIHR_NO_NUMBA", None)
    else:
        os.environ["PIHR_NO_NUMBA"] = "1"
    planners.FUSED = search.SCORER = path != "numpy, before"


def _figures(times: dict[str, list[float]]) -> dict:
    out = {}
    for path, t in times.items():
        a = np.asarray(t[1:], dtype=float)  # warm: the first dropped
        out[path] = {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
                     "mean_ms": float(a.mean()), "n": int(a.size)}
    for q in ("p50", "p99", "mean"):
        out[f"{q}_ratio_numpy_over_numba"] = out["numpy"][f"{q}_ms"] / out["numba"][f"{q}_ms"]
        out[f"{q}_ratio_before_over_numpy"] = out["numpy, before"][f"{q}_ms"] / out["numpy"][f"{q}_ms"]
    return out


def _interleaved(calls) -> tuple[dict, bool]:
    """Each call by every path (the order rotating), its time; whether all chose the same."""
    times = {p: [] for p in PATHS}
    same = True
    for i, fn in enumerate(calls):
        got = {}
        for j in range(len(PATHS)):
            path = PATHS[(i + j) % len(PATHS)]
            _switch(path)
            t0 = time.perf_counter()
            d = fn()
            times[path].append((time.perf_counter() - t0) * 1e3)
            got[path] = d
        a = got["numpy"]
        same &= all(b.prop == a.prop and np.array_equal(b.location, a.location) and b.needs_reset == a.needs_reset
                    for b in got.values())
    _switch("numpy")
    return times, bool(same)


def warm_placements(scene: str, n: int, seed: int = 0, settings: EngineSettings = SETTINGS) -> dict:
    spec = generate("U", seed, 1, Thresholds.preset("T2"), **SCENES[scene])
    planner = make_planner("pihr", spec.thresholds, settings)
    sc = spec.engine_scene(SETTINGS.footprint)
    side = float(spec.table.size[0])
    rng = np.random.default_rng(seed)
    calls = []
    for _ in range(n + 1):
        obj, prop = int(rng.integers(sc.n_objects)), int(rng.integers(sc.n_props))
        target = rng.uniform(0.1, side - 0.1, 2)
        calls.append(lambda obj=obj, prop=prop, target=target: planner.place(sc, prop, obj, target,
                                                                            reset_point=np.zeros(2)))
    times, same = _interleaved(calls)
    return {**_figures(times), "same_choices": same}


def warm_paper(repeats: int) -> dict:
    from pihr.bench.decisions import RESET_POINT, build_scene, choose_target
    from pihr.server.engine import PIHR
    th = Thresholds.preset("T2")
    full = PIHR(th, EngineSettings().full_grid())
    scene, rng = build_scene()
    hand = np.array(RESET_POINT)
    d_valid, _ = full.scene_parameters(scene.props, scene.objects)
    obj = int(np.argmax((np.linalg.norm(scene.props[:, None] - scene.objects[None], axis=2) < d_valid).sum(axis=0)))
    prop = full.select(scene, obj, hand, hand).prop
    _switch("numpy")
    target, _ = choose_target(full, scene, prop, obj, rng)
    planner = PIHR(th, EngineSettings())
    times, same = _interleaved([lambda: planner.place(scene, prop, obj, target)] * (repeats + 1))
    return {**_figures(times), "same_choices": same}


def warm_lookahead(seeds: int) -> dict:
    from pihr.server.study.simulator.runner import RunConfig, run_one
    config = RunConfig("lookahead3", keep_times=True)
    times = {p: [] for p in PATHS}
    same = True
    for seed in range(seeds):
        spec = generate("U", seed, 50, Thresholds.preset("T2"))
        rec = {}
        for j in range(len(PATHS)):
            path = PATHS[(seed + j) % len(PATHS)]
            _switch(path)
            rec[path] = run_one(spec, config, seed)
            times[path] += rec[path]["decision_times_ms"][1:]  # each run's first dropped (after its warm-up)
        same &= all(r["resets"] == rec["numpy"]["resets"] and r["decisions"] == rec["numpy"]["decisions"]
                    for r in rec.values())
    _switch("numpy")
    times = {p: [0.0] + t for p, t in times.items()}  # _figures drops the first
    return {**_figures(times), "same_resets": bool(same), "runs": seeds}


COLD = """
import time
t0 = time.perf_counter()
from pihr.server.engine import Thresholds
from pihr.server.scenes.scenario import generate
from pihr.server.study.simulator.runner import RunConfig, run_one
from pihr.server.engine import EngineSettings
t1 = time.perf_counter()
spec = generate("U", 0, 50, Thresholds.preset("T2"))
rec = run_one(spec, RunConfig({method!r}, settings=EngineSettings(reset_aware=True), keep_times=True,
                              warm_up=False), 0)
ms = rec["decision_times_ms"]
print((t1 - t0) * 1e3, ms[0], sorted(ms[1:])[len(ms[1:]) // 2], sum(ms), len(ms))
"""


def cold(method: str, repeats: int) -> dict:
    """Start-up, first decision and process wall time (ms), medians over ``repeats`` fresh processes."""
    rows = {"numpy": [], "numba, empty cache": [], "numba, warm cache": []}
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as cache:
            for path, row in rows.items():
                env = {**os.environ, "NUMBA_CACHE_DIR": cache}
                env.pop("PIHR_NO_NUMBA", None)
                env["PIHR_NO_NUMBA" if path == "numpy" else "PIHR_NUMBA"] = "1"
                t0 = time.perf_counter()
                out = subprocess.run([sys.executable, "-c", COLD.format(method=method)], env=env, check=True,
                                     capture_output=True, text=True, cwd=REPO).stdout.split()
                wall = (time.perf_counter() - t0) * 1e3
                row.append([float(x) for x in out] + [wall])
    out = {}
    for path, r in rows.items():
        a = np.median(np.asarray(r), axis=0)
        out[path] = {"startup_import_ms": float(a[0]), "first_decision_ms": float(a[1]),
                     "warm_p50_in_run_ms": float(a[2]), "all_decisions_ms": float(a[3]), "decisions": int(a[4]),
                     "process_wall_ms": float(a[5])}
    base = out["numpy"]
    for path, row in out.items():
        row["all_decisions_extra_over_numpy_ms"] = row["all_decisions_ms"] - base["all_decisions_ms"]
        row["first_decision_ratio_numpy_over_this"] = base["first_decision_ms"] / row["first_decision_ms"]
        row["process_wall_ratio_numpy_over_this"] = base["process_wall_ms"] / row["process_wall_ms"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", default="runs/bench/kernels.json")
    ap.add_argument("--placements", type=int, default=300, help="warm PIHR placements per scene")
    ap.add_argument("--paper-repeats", type=int, default=2000)
    ap.add_argument("--seeds", type=int, default=10, help="lookahead3 runs of U at T2")
    ap.add_argument("--cold-repeats", type=int, default=3, help="0: no cold figures")
    args = ap.parse_args(argv)
    try:
        import numba
    except ImportError:
        print("bench/kernels.py: numba is not installed (pip install 'pihr[fast]')", file=sys.stderr)
        return 2
    from pihr.server.runtime import limit_threads, tune_allocator
    limit_threads()
    tune_allocator()
    _switch(True)
    kernels.get()  # compiled (or loaded) before any warm figure
    result = {"benchmark": "bench/kernels.py",
              "environment": {"python": platform.python_version(), "numpy": np.__version__,
                              "numba": numba.__version__, "cpu_count": os.cpu_count()},
              "warm": {}, "cold": {}}
    for scene in SCENES:
        result["warm"][f"pihr placement, {scene}, T2"] = warm_placements(scene, args.placements)
        print(scene, "done", file=sys.stderr)
    # the full 3 cm grid, where the numpy path prunes PR by tiles and the kernel tests every triple
    result["warm"]["pihr placement, full 3 cm grid, 100 objects, 20 props, 3 m, T2"] = warm_placements(
        "100 objects, 20 props, 3 m", max(20, args.placements // 6), settings=SETTINGS.full_grid())
    result["warm"]["pihr placement, paper scene"] = warm_paper(args.paper_repeats)
    result["warm"]["lookahead3 decisions, U, T2"] = warm_lookahead(args.seeds)
    if args.cold_repeats:
        _cold_figures(result, args.cold_repeats)
    _switch(kernels.ENABLED)
    text = json.dumps(result, indent=2)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")
    print(text)
    return 0


def _cold_figures(result: dict, repeats: int) -> None:
    """The cold figures, and the decisions that repay loading the kernels, into ``result``."""
    for method in ("pihr", "lookahead3"):
        result["cold"][f"{method}, U, T2"] = cold(method, repeats)
    alone = "import time; t = time.perf_counter(); import numba; print((time.perf_counter() - t) * 1e3)"
    result["cold"]["import numba alone, ms"] = float(np.median([float(subprocess.run(
        [sys.executable, "-c", alone], check=True, capture_output=True, text=True).stdout)
        for _ in range(repeats)]))
    # How many warm decisions repay what a fresh process spends loading the kernels (warm on-disk cache):
    # the run's decisions' extra time over numpy's, the warm savings of those added back.
    result["break_even_decisions"] = {}
    for method, warm in (("pihr", "pihr placement, U, T2"), ("lookahead3", "lookahead3 decisions, U, T2")):
        c, w = result["cold"][f"{method}, U, T2"], result["warm"][warm]
        # the run's extra time, its warm decisions' savings added back (the kernels' loading is not all
        # in the first decision: a pick loads PC's and PN's, the first placement PR's)
        run = c["numba, warm cache"]
        saved = w["numpy"]["p50_ms"] - w["numba"]["p50_ms"]
        extra = run["all_decisions_extra_over_numpy_ms"] + saved * run["decisions"]
        result["break_even_decisions"][method] = extra / saved if saved > 0 else None


if __name__ == "__main__":
    sys.exit(main())
