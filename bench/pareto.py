"""Decision latency against reset rate: one point per method and setting, the Pareto front marked.

Scene U at T2, the same seeds for every point (each run rebuilds its scene and script from the
seed). x is the p99 of every decision's time pooled over the seeds, y the mean reset rate. The
settings varied, one at a time around the design's defaults: PIHR's placement cell (1, 2, 3, 5, 10
cm), RATIO_D (0.5–1.0), RATIO_R (0.3–0.8) and K (8–64); CC1 and CC2 as they are; the
expected-reset planner, the look-ahead k = 1..3, and the look-ahead k = 3 with beams 2, 4, 10.

    python bench/pareto.py --seeds 30 --out runs/bench

With ``--dask ADDRESS`` the runs go to a Dask cluster's workers: the reset rates are the local
pool's, the decision times the workers' machines' (docs/results.md, "Sweeps on a Dask cluster").
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

from pihr.bench.charts import write_doc
from pihr.server.engine import EngineSettings, Thresholds
from pihr.server.runtime import limit_threads, tune_allocator
from pihr.server.study.simulator import cluster
from pihr.server.study.simulator.runner import GeneratedScene, RunConfig, run_many

DEFAULTS = EngineSettings()


def settings_grid() -> list[tuple[str, str, RunConfig]]:
    """(label, family, config) for every point."""
    points = [("CC1", "CC1", RunConfig("cc1", keep_times=True)), ("CC2", "CC2", RunConfig("cc2", keep_times=True))]

    def pihr(label, family, **changes):
        points.append((label, family, RunConfig("pihr", settings=DEFAULTS.with_(**changes), keep_times=True)))

    for cell in (0.01, 0.02, 0.03, 0.05, 0.10):
        pihr(f"PIHR cell {cell * 100:g} cm", "cell", cell=cell, cell_rule="fixed")  # the cell as given, not from D
    for d in (0.5, 0.6, 0.7, 0.8, 0.9, 1.0):
        pihr(f"PIHR RATIO_D {d:g}", "RATIO_D", ratio_d=d)
    for r in (0.3, 0.4, 0.5, 0.6, 0.7, 0.8):
        pihr(f"PIHR RATIO_R {r:g}", "RATIO_R", ratio_r=r)
    for k in (8, 16, 28, 48, 64):
        pihr(f"PIHR K {k}", "K", k_samples=k)
    # beyond the paper (docs/ahead.md): the expected-reset planner, the look-ahead by horizon, and
    # the look-ahead k = 3 by beam width (the default 6 is the k = 3 point)
    points.append(("Expected", "expected", RunConfig("expected", keep_times=True)))
    for k in (1, 2, 3):
        points.append((f"Look-ahead k={k}", "look-ahead", RunConfig(f"lookahead{k}", keep_times=True)))
    for w in (2, 4, 10):
        points.append((f"Look-ahead k=3 beam {w}", "look-ahead beam",
                       RunConfig("lookahead3", settings=DEFAULTS.with_(beam_width=w), keep_times=True)))
    return points


def pareto_front(xs, ys) -> list[int]:
    """Indices of the points no other point beats on both (lower is better on both)."""
    idx = []
    for i, (x, y) in enumerate(zip(xs, ys)):
        if not any((x2 <= x and y2 <= y) and (x2 < x or y2 < y) for j, (x2, y2) in enumerate(zip(xs, ys)) if j != i):
            idx.append(i)
    return sorted(idx, key=lambda i: xs[i])


def run(seeds: int, moves: int, workers: int | None, scene: str = "U", threshold: str = "T2",
        dask: str | None = None) -> dict:
    grid = settings_grid()
    factory = GeneratedScene(scene, moves, Thresholds.preset(threshold))
    seed_list = list(range(seeds))
    t0 = time.monotonic()
    runs = run_many(factory, [c for _, _, c in grid], seed_list, workers=workers, progress=False, dask=dask)
    points = []
    for k, (label, family, config) in enumerate(grid):
        rs = runs[k * seeds:(k + 1) * seeds]
        times = np.concatenate([r["decision_times_ms"] for r in rs])
        rates = np.array([r["reset_rate"] for r in rs])
        points.append({"label": label, "family": family, "method": config.method,
                       "settings": {k2: getattr(config.settings, k2) for k2 in ("cell", "ratio_d", "ratio_r", "k_samples")},
                       "reset_rate": float(rates.mean()), "reset_rate_sd": float(rates.std(ddof=1)),
                       "decision_ms_p50": float(np.percentile(times, 50)),
                       "decision_ms_p99": float(np.percentile(times, 99)), "decision_ms_max": float(times.max()),
                       "decisions": int(times.size)})
    front = pareto_front([p["decision_ms_p99"] for p in points], [p["reset_rate"] for p in points])
    for i, p in enumerate(points):
        p["on_front"] = i in front
    return {"scene": scene, "threshold": threshold, "seeds": seeds, "moves": moves, "points": points,
            "front": [points[i]["label"] for i in front], "seconds": time.monotonic() - t0}


def chart(doc: dict, path: Path) -> None:
    import matplotlib.ticker

    from pihr.bench.charts import pyplot, save
    plt = pyplot()

    colors = {"CC1": "tab:gray", "CC2": "black", "cell": "tab:blue", "RATIO_D": "tab:orange",
              "RATIO_R": "tab:green", "K": "tab:purple", "expected": "tab:red", "look-ahead": "tab:olive",
              "look-ahead beam": "tab:cyan"}
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(12, 4.8), dpi=110, gridspec_kw={"width_ratios": [1, 1.4]})
    pts = doc["points"]
    for a in (ax, zoom):
        for fam, color in colors.items():
            sel = [p for p in pts if p["family"] == fam]
            a.scatter([p["decision_ms_p99"] for p in sel], [p["reset_rate"] for p in sel], color=color, label=fam,
                      s=28, zorder=3)
        front = [p for p in pts if p["on_front"]]
        a.plot([p["decision_ms_p99"] for p in front], [p["reset_rate"] for p in front], "r-", lw=1, zorder=2,
               label="Pareto front")
        a.set_xscale("log")
        a.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        a.xaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        a.tick_params(axis="x", which="minor", labelsize=7)
        a.set_xlabel("p99 decision time (ms, log)")
        a.set_ylabel("reset rate")
        a.grid(alpha=0.3, which="both")
    pihr = [p for p in pts if p["method"] == "pihr"]
    ys = [p["reset_rate"] for p in pihr]
    zoom.set_ylim(min(ys) - 0.01, max(ys) + 0.01)
    zoom.set_xlim(min(p["decision_ms_p99"] for p in pihr) * 0.8, max(p["decision_ms_p99"] for p in pihr) * 1.25)
    for p in pihr:
        zoom.annotate(p["label"].replace("PIHR ", ""), (p["decision_ms_p99"], p["reset_rate"]), fontsize=7,
                      xytext=(3, 3), textcoords="offset points")
    ax.set_title(f"Scene {doc['scene']}, {doc['threshold']}, {doc['seeds']} seeds")
    zoom.set_title("PIHR settings (zoom)")
    ax.legend(fontsize=8)
    save(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=30)
    p.add_argument("--moves", type=int, default=50)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs/bench"))
    cluster.add_argument(p)
    args = p.parse_args(argv)
    cluster.check_workers(p, args)
    tune_allocator()
    limit_threads()
    try:
        doc = run(args.seeds, args.moves, args.workers, dask=args.dask)
    except cluster.ClusterError as e:
        raise SystemExit(f"pareto.py: {e}") from None
    write_doc(doc, args.out, "pareto", "pareto.py", argv)
    chart(doc, args.out / "pareto.png")
    for q in doc["points"]:
        print(f"{q['label']:<22} reset {q['reset_rate']:.3f} ± {q['reset_rate_sd']:.3f}   p50 {q['decision_ms_p50']:7.3f} ms"
              f"   p99 {q['decision_ms_p99']:7.3f} ms{'   front' if q['on_front'] else ''}")
    print(f"wrote {args.out / 'pareto.json'} and {args.out / 'pareto.png'} ({doc['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
