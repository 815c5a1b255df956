"""Decision time against the size of the scene, for every method: objects 10–200 (5 props) and
props 2–50 (10 objects), on a 3 m × 3 m table at T2, with the growth exponent of each method
fitted on the warm median and the warm p99 (time ∝ n^k), and the target point: 100 objects and
20 props under one 90 Hz frame.

Each decision is timed alone: a prop selection for a random object from a random hand, then its
placement at a random target (the engine's own ``select`` and ``place``, as the session calls
them; the planners that look ahead are given the next ``horizon`` tasks, as in script mode),
``--decisions`` of each per scene size. Cold and warm are reported apart:

- per scene size, ``first_select_ms`` and ``first_place_ms`` are the first selection and its
  placement on a fresh planner, before any warm-up at that size; then one warm-up
  (``pihr.server.engine.warmup``, its time ``warm_up_ms``), and ``p50_ms`` / ``p99_ms`` / ``max_ms``
  are over the decisions after it (the warm ones);
- ``cold``: at the target size, in a fresh Python process per run (``--cold-runs`` each), the
  first decision after start with no warm-up (the cold start the issue measured), against the
  first after one warm-up, with their ratio in the same run.

    python bench/scaling.py --out runs/bench              # every method; JSON runs/bench/scaling.json
    python bench/scaling.py --quick --json /tmp/s.json     # fewer sizes and decisions (a smoke test)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

from pihr.bench.charts import write_doc
from pihr.server.engine import EngineSettings, Thresholds, make_planner
from pihr.server.engine.ahead import Task, Upcoming
from pihr.server.engine.strategies import object_weights
from pihr.server.engine.warmup import warm_up
from pihr.server.runtime import limit_threads, tune_allocator
from pihr.server.scenes.scenario import generate

FRAME_MS = 1000.0 / 90.0
METHODS = ("pihr", "cc1", "cc2", "expected", "lookahead1", "lookahead2", "lookahead3")
BASELINE = "pihr"
"""Ratios at the target size are against this method, in the same run."""
OBJECTS = (10, 20, 50, 100, 200)
PROPS = (2, 5, 10, 20, 50)
QUICK_OBJECTS = (10, 50, 200)
QUICK_PROPS = (2, 10, 50)
TARGET = (100, 20)
TABLE = (3.0, 3.0)


def _setup(method: str, n_objects: int, n_props: int, seed: int):
    spec = generate("U", seed, 1, Thresholds.preset("T2"), n_objects=n_objects, n_props=n_props, table_size=TABLE)
    planner = make_planner(method, spec.thresholds)
    scene = spec.engine_scene(planner.settings.footprint)
    weights = object_weights("equivalent", [o.owner for o in spec.objects], "u1")
    return planner, scene, weights


def _draw(rng: np.random.Generator, n_objects: int, horizon: int):
    """One move: the object, the hand, the target, and the next ``horizon`` tasks."""
    obj = int(rng.integers(n_objects))
    hand = rng.uniform(0.1, TABLE[0] - 0.1, 2)
    target = rng.uniform(0.1, TABLE[0] - 0.1, 2)
    tasks = tuple(Task(0, int(rng.integers(n_objects)), rng.uniform(0.1, TABLE[0] - 0.1, 2)) for _ in range(horizon))
    return obj, hand, target, tasks


def _pair(planner, scene, weights, obj, hand, target, tasks) -> tuple[float, float]:
    """One selection and its placement, each timed alone (ms)."""
    ahead = {}
    if planner.uses_upcoming:
        up = Upcoming.alone(scene, hand, hand, target=target)
        ahead = {"upcoming": Upcoming(up.user, up.hands_real, up.hands_virtual, up.reset_points, up.rest_points,
                                      up.may_move, up.target, tasks, (0,) * (len(tasks) + 1))}
    t0 = time.perf_counter()
    d = planner.select(scene, obj, hand, hand, weights=weights, reset_point=hand, **ahead)
    t_sel = (time.perf_counter() - t0) * 1e3
    if ahead:
        up = ahead["upcoming"]
        ahead = {"upcoming": Upcoming(up.user, scene.props[d.prop][None].copy(), scene.objects[obj][None].copy(),
                                      up.reset_points, up.rest_points, up.may_move, up.target, up.tasks,
                                      up.next_users)}
    t0 = time.perf_counter()
    planner.place(scene, d.prop, obj, target, origin_real=scene.props[d.prop], origin_virtual=scene.objects[obj],
                  weights=weights, reset_point=hand, **ahead)
    return t_sel, (time.perf_counter() - t0) * 1e3


def time_decisions(method: str, n_objects: int, n_props: int, decisions: int, seed: int) -> dict:
    """One scene size: the first pair on a fresh planner (before any warm-up at this size), one
    warm-up, then ``decisions`` pairs timed warm."""
    planner, scene, weights = _setup(method, n_objects, n_props, seed)
    rng = np.random.default_rng(seed)
    horizon = int(planner.horizon) if planner.uses_upcoming else 0
    first = _pair(planner, scene, weights, *_draw(rng, n_objects, horizon))
    obj, hand, target, _ = _draw(np.random.default_rng([seed, 1]), n_objects, 0)
    t0 = time.perf_counter()
    warm_up(planner, scene, obj, target, hand_real=hand, reset_point=hand, weights=weights)
    warm_ms = (time.perf_counter() - t0) * 1e3
    sel, plc = [], []
    for _ in range(decisions):
        s, p = _pair(planner, scene, weights, *_draw(rng, n_objects, horizon))
        sel.append(s)
        plc.append(p)
    both = np.array(sel + plc)
    return {"method": method, "objects": n_objects, "props": n_props, "decisions": int(both.size),
            "p50_ms": float(np.percentile(both, 50)), "p99_ms": float(np.percentile(both, 99)),
            "max_ms": float(both.max()), "select_p50_ms": float(np.median(sel)), "place_p50_ms": float(np.median(plc)),
            "place_p99_ms": float(np.percentile(plc, 99)), "first_select_ms": first[0], "first_place_ms": first[1],
            "warm_up_ms": warm_ms}


def exponent(ns, ts) -> float:
    """k of t ∝ n^k, least squares in log–log."""
    return float(np.polyfit(np.log(ns), np.log(ts), 1)[0])


def first_after_start(method: str, warm: bool, seed: int) -> dict:
    """In this (fresh) process: the first selection and placement at the target size, with or
    without one warm-up before them."""
    planner, scene, weights = _setup(method, *TARGET, seed)
    horizon = int(planner.horizon) if planner.uses_upcoming else 0
    move = _draw(np.random.default_rng(seed), TARGET[0], horizon)
    warm_ms = None
    if warm:
        obj, hand, target, _ = _draw(np.random.default_rng([seed, 1]), TARGET[0], 0)
        t0 = time.perf_counter()
        warm_up(planner, scene, obj, target, hand_real=hand, reset_point=hand, weights=weights)
        warm_ms = (time.perf_counter() - t0) * 1e3
    s, p = _pair(planner, scene, weights, *move)
    return {"select_ms": s, "place_ms": p, "warm_up_ms": warm_ms}


def cold_starts(methods, runs: int, seed: int) -> dict:
    """Per method, ``runs`` fresh processes without a warm-up and as many with one (interleaved):
    the first decision after start, median and largest over the runs, and the ratio of the
    medians (cold / warmed up) in this run."""
    out = {}
    for m in methods:
        got: dict[str, list] = {"cold": [], "warmed_up": []}
        for i in range(runs):
            for key, flag in (("cold", "0"), ("warmed_up", "1")):
                res = subprocess.run([sys.executable, "-m", "pihr.bench.scaling", "--first-after-start", m, flag,
                                      str(seed + i)], capture_output=True, text=True, check=True)
                got[key].append(json.loads(res.stdout.strip().splitlines()[-1]))
        row = {}
        for key, rs in got.items():
            worst = [max(r["select_ms"], r["place_ms"]) for r in rs]
            row[key] = {"select_ms_median": float(np.median([r["select_ms"] for r in rs])),
                        "place_ms_median": float(np.median([r["place_ms"] for r in rs])),
                        "slower_of_the_two_median": float(np.median(worst)), "slower_of_the_two_max": float(max(worst))}
        row["warm_up_ms_median"] = float(np.median([r["warm_up_ms"] for r in got["warmed_up"]]))
        row["cold_over_warmed_up"] = row["cold"]["slower_of_the_two_median"] / row["warmed_up"]["slower_of_the_two_median"]
        row["runs"] = runs
        out[m] = row
    return out


def run(decisions: int, seed: int, methods=METHODS, quick: bool = False, cold_runs: int = 3) -> dict:
    objects, props = (QUICK_OBJECTS, QUICK_PROPS) if quick else (OBJECTS, PROPS)
    rows = []
    for m in methods:
        for n in objects:
            rows.append({**time_decisions(m, n, 5, decisions, seed), "sweep": "objects"})
        for k in props:
            rows.append({**time_decisions(m, 10, k, decisions, seed), "sweep": "props"})
        rows.append({**time_decisions(m, *TARGET, decisions, seed), "sweep": "target"})
    fits: dict = {}
    for m in methods:
        fits[m] = {}
        for sweep in ("objects", "props"):
            sel = [r for r in rows if r["method"] == m and r["sweep"] == sweep]
            fits[m][sweep] = {"p50": exponent([r[sweep] for r in sel], [r["p50_ms"] for r in sel]),
                              "p99": exponent([r[sweep] for r in sel], [r["p99_ms"] for r in sel])}
    target = {r["method"]: r for r in rows if r["sweep"] == "target"}
    base = target.get(BASELINE)
    doc = {"rows": rows, "exponents": fits, "frame_ms": FRAME_MS, "quick": quick, "decisions_per_size": decisions,
           "baseline": BASELINE, "settings": dataclasses.asdict(EngineSettings()),
           "target": {m: {"objects": TARGET[0], "props": TARGET[1], "p50_ms": t["p50_ms"], "p99_ms": t["p99_ms"],
                          "max_ms": t["max_ms"], "first_select_ms": t["first_select_ms"],
                          "first_place_ms": t["first_place_ms"], "warm_up_ms": t["warm_up_ms"],
                          "under_one_frame": t["p99_ms"] < FRAME_MS,
                          **({f"p50_vs_{BASELINE}": t["p50_ms"] / base["p50_ms"],
                              f"p99_vs_{BASELINE}": t["p99_ms"] / base["p99_ms"]} if base else {})}
                      for m, t in target.items()}}
    if cold_runs > 0:
        doc["cold"] = cold_starts(methods, cold_runs, seed)
    return doc


COLORS = {"pihr": "tab:blue", "cc1": "tab:gray", "cc2": "black", "expected": "tab:green",
          "lookahead1": "tab:orange", "lookahead2": "tab:red", "lookahead3": "tab:purple"}


def chart(doc: dict, path: Path) -> None:
    import matplotlib.ticker

    from pihr.bench.charts import pyplot, save
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), dpi=110)
    for ax, sweep, label in ((axes[0], "objects", "objects (5 props)"), (axes[1], "props", "props (10 objects)")):
        for m, color in COLORS.items():
            sel = [r for r in doc["rows"] if r["method"] == m and r["sweep"] == sweep]
            if not sel:
                continue
            ns = [r[sweep] for r in sel]
            k = doc["exponents"][m][sweep]["p50"]
            ax.plot(ns, [r["p50_ms"] for r in sel], "o-", color=color, label=f"{m} p50 (n^{k:.2f})")
            ax.plot(ns, [r["p99_ms"] for r in sel], "s--", color=color, alpha=0.45)
        ax.axhline(doc["frame_ms"], color="red", lw=1, ls=":", label="one 90 Hz frame")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = sorted({r[sweep] for r in doc["rows"] if r["sweep"] == sweep})
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.set_xlabel(f"number of {label}")
        ax.set_ylabel("warm decision time (ms; solid p50, dashed p99)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    t = doc["target"].get("pihr")
    if t:
        fig.suptitle(f"Decision time against scene size (3 m table, T2, warm); PIHR at 100 objects, 20 props: "
                     f"p50 {t['p50_ms']:.2f} ms, p99 {t['p99_ms']:.2f} ms", fontsize=10)
    save(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--decisions", type=int, default=None,
                   help="selections (and as many placements) per size, after the warm-up (default 60; 8 with --quick)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--methods", default=",".join(METHODS), help="comma list (default: " + ",".join(METHODS) + ")")
    p.add_argument("--quick", action="store_true", help="three sizes per sweep, 8 decisions each, one cold run")
    p.add_argument("--cold-runs", type=int, default=None,
                   help="fresh processes per method for the first decision after start, without and with a warm-up "
                        "(default 3; 1 with --quick; 0: none)")
    p.add_argument("--out", type=Path, default=Path("runs/bench"), help="folder of the JSON and the chart")
    p.add_argument("--json", type=Path, default=None, help="the JSON's path (default: OUT/scaling.json)")
    p.add_argument("--no-chart", action="store_true")
    p.add_argument("--first-after-start", nargs=3, metavar=("METHOD", "WARM", "SEED"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    tune_allocator()
    limit_threads()
    if args.first_after_start:
        m, warm, seed = args.first_after_start
        print(json.dumps(first_after_start(m, warm == "1", int(seed))))
        return 0
    methods = tuple(m for m in args.methods.split(",") if m)
    decisions = args.decisions if args.decisions is not None else (8 if args.quick else 60)
    cold_runs = args.cold_runs if args.cold_runs is not None else (1 if args.quick else 3)
    doc = run(decisions, args.seed, methods, args.quick, cold_runs)
    if args.json is not None:
        path = args.json
        write_doc(doc, path.parent, path.stem, "scaling.py", argv)
    else:
        path = write_doc(doc, args.out, "scaling", "scaling.py", argv)
    if not args.no_chart:
        chart(doc, path.with_suffix(".png"))
    for r in doc["rows"]:
        print(f"{r['method']:<10} {r['sweep']:<8} objects {r['objects']:>4} props {r['props']:>3}: "
              f"warm p50 {r['p50_ms']:8.3f} ms  p99 {r['p99_ms']:8.3f} ms   first select {r['first_select_ms']:7.2f} "
              f"place {r['first_place_ms']:7.2f} ms")
    print("growth exponents (warm p50 / p99):")
    for m, f in doc["exponents"].items():
        print(f"  {m:<10} objects {f['objects']['p50']:5.2f} / {f['objects']['p99']:5.2f}   "
              f"props {f['props']['p50']:5.2f} / {f['props']['p99']:5.2f}")
    print(f"{TARGET[0]} objects, {TARGET[1]} props (warm):")
    for m, t in doc["target"].items():
        ratio = f"  ×{t[f'p99_vs_{BASELINE}']:.2f} {BASELINE}'s p99" if f"p99_vs_{BASELINE}" in t else ""
        print(f"  {m:<10} p50 {t['p50_ms']:7.2f}  p99 {t['p99_ms']:7.2f} ms{ratio}")
    for m, c in doc.get("cold", {}).items():
        print(f"first decision after start, {m:<10}: cold {c['cold']['slower_of_the_two_median']:7.2f} ms, "
              f"after a warm-up {c['warmed_up']['slower_of_the_two_median']:7.2f} ms "
              f"(×{c['cold_over_warmed_up']:.2f}; warm-up {c['warm_up_ms_median']:.1f} ms; {c['runs']} runs)")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
