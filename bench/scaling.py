"""Decision time against the size of the scene: objects 10–200 (5 props) and props 2–50 (10
objects), on a 3 m × 3 m table at T2, for PIHR, CC1 and CC2, with the growth exponent fitted on
the median (time ∝ n^k), and the target point: 100 objects and 20 props under one 90 Hz frame.

Each decision is timed alone: a prop selection for a random object from a random hand, then its
placement at a random target (the engine's own ``select`` and ``place``, as the session calls
them), ``--decisions`` of each per scene size.

    python bench/scaling.py --out runs/bench
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

from pihr.bench.charts import write_doc
from pihr.server.engine import Thresholds, make_planner
from pihr.server.engine.strategies import object_weights
from pihr.server.runtime import limit_threads, tune_allocator
from pihr.server.scenes.scenario import generate

FRAME_MS = 1000.0 / 90.0
OBJECTS = (10, 20, 50, 100, 200)
PROPS = (2, 5, 10, 20, 50)
TABLE = (3.0, 3.0)


def time_decisions(method: str, n_objects: int, n_props: int, decisions: int, seed: int) -> dict:
    spec = generate("U", seed, 1, Thresholds.preset("T2"), n_objects=n_objects, n_props=n_props, table_size=TABLE)
    planner = make_planner(method, spec.thresholds)
    scene = spec.engine_scene(planner.settings.footprint)
    weights = object_weights("equivalent", [o.owner for o in spec.objects], "u1")
    rng = np.random.default_rng(seed)
    sel, plc = [], []
    for _ in range(decisions):
        obj = int(rng.integers(n_objects))
        hand = rng.uniform(0.1, TABLE[0] - 0.1, 2)
        t0 = time.perf_counter()
        d = planner.select(scene, obj, hand, hand, weights=weights)
        sel.append((time.perf_counter() - t0) * 1e3)
        target = rng.uniform(0.1, TABLE[0] - 0.1, 2)
        t0 = time.perf_counter()
        planner.place(scene, d.prop, obj, target, origin_real=scene.props[d.prop], origin_virtual=scene.objects[obj],
                      weights=weights)
        plc.append((time.perf_counter() - t0) * 1e3)
    both = np.array(sel + plc)
    return {"method": method, "objects": n_objects, "props": n_props, "decisions": int(both.size),
            "p50_ms": float(np.percentile(both, 50)), "p99_ms": float(np.percentile(both, 99)),
            "max_ms": float(both.max()), "select_p50_ms": float(np.median(sel)), "place_p50_ms": float(np.median(plc))}


def exponent(ns, ts) -> float:
    """k of t ∝ n^k, least squares in log–log."""
    return float(np.polyfit(np.log(ns), np.log(ts), 1)[0])


def run(decisions: int, seed: int, methods=("pihr", "cc1", "cc2")) -> dict:
    rows = []
    for m in methods:
        for n in OBJECTS:
            rows.append({**time_decisions(m, n, 5, decisions, seed), "sweep": "objects"})
        for k in PROPS:
            rows.append({**time_decisions(m, 10, k, decisions, seed), "sweep": "props"})
        rows.append({**time_decisions(m, 100, 20, decisions, seed), "sweep": "target"})
    fits = {}
    for m in methods:
        for sweep, key in (("objects", "objects"), ("props", "props")):
            sel = [r for r in rows if r["method"] == m and r["sweep"] == sweep]
            fits[f"{m}/{sweep}"] = exponent([r[key] for r in sel], [r["p50_ms"] for r in sel])
    target = {r["method"]: r for r in rows if r["sweep"] == "target"}
    return {"rows": rows, "exponents": fits, "frame_ms": FRAME_MS,
            "target": {m: {"p50_ms": t["p50_ms"], "p99_ms": t["p99_ms"], "under_one_frame": t["p99_ms"] < FRAME_MS}
                       for m, t in target.items()}}


def chart(doc: dict, path: Path) -> None:
    import matplotlib.ticker

    from pihr.bench.charts import pyplot, save
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    colors = {"pihr": "tab:blue", "cc1": "tab:gray", "cc2": "black"}
    for ax, sweep, key, label in ((axes[0], "objects", "objects", "objects (5 props)"),
                                  (axes[1], "props", "props", "props (10 objects)")):
        for m, color in colors.items():
            sel = [r for r in doc["rows"] if r["method"] == m and r["sweep"] == sweep]
            if not sel:
                continue
            ns = [r[key] for r in sel]
            k = doc["exponents"][f"{m}/{sweep}"]
            ax.plot(ns, [r["p50_ms"] for r in sel], "o-", color=color, label=f"{m.upper()} p50 (n^{k:.2f})")
            ax.plot(ns, [r["p99_ms"] for r in sel], "s--", color=color, alpha=0.5, label=f"{m.upper()} p99")
        ax.axhline(doc["frame_ms"], color="red", lw=1, ls=":", label="one 90 Hz frame")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = sorted({r[key] for r in doc["rows"] if r["sweep"] == sweep})
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.set_xlabel(f"number of {label}")
        ax.set_ylabel("decision time (ms)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    t = doc["target"].get("pihr")
    if t:
        fig.suptitle(f"Decision time against scene size (3 m table, T2); PIHR at 100 objects, 20 props: "
                     f"p50 {t['p50_ms']:.2f} ms, p99 {t['p99_ms']:.2f} ms", fontsize=10)
    save(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--decisions", type=int, default=60, help="selections (and as many placements) per size")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/bench"))
    args = p.parse_args(argv)
    tune_allocator()
    limit_threads()
    doc = run(args.decisions, args.seed)
    write_doc(doc, args.out, "scaling", "scaling.py", argv)
    chart(doc, args.out / "scaling.png")
    for r in doc["rows"]:
        print(f"{r['method']:<5} {r['sweep']:<8} objects {r['objects']:>4} props {r['props']:>3}: "
              f"p50 {r['p50_ms']:8.3f} ms  p99 {r['p99_ms']:8.3f} ms")
    print("growth exponents (median):", {k: round(v, 2) for k, v in doc["exponents"].items()})
    print("100 objects, 20 props:", doc["target"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
