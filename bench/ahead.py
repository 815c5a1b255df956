"""Beyond the paper: the expected-reset and look-ahead planners against PIHR, CC1 and the oracle bound.

Scenes U and C (50 moves) and the two-user study (25 moves each, turns alternating; PIHR with its
weighted strategy), thresholds T1–T3, the same seeds for every method: the reset rate of CC1,
PIHR, expected, look-ahead k = 1..3 and the oracle bound, beside the p99 of every decision's time
pooled over the seeds (the oracle plans the whole script before the first move: its search time
per run instead). Then the oracle's bound as its beam widens (scene U, T2).

    python bench/ahead.py --seeds 50 --out runs/bench          # the whole study
    python bench/ahead.py --quick                                 # a smoke run
    python bench/ahead.py --seeds 50 --dask tcp://10.0.0.5:8786  # the study's runs on a Dask cluster

With ``--dask`` the study's and the beam sweep's runs go to a Dask cluster's workers, with the same
reset rates; ``--timing`` stays in this process (docs/results.md, "Sweeps on a Dask cluster").

Goals (issue 8): expected below PIHR at every threshold; look-ahead within 10% of the oracle; each
within one 90 Hz frame (11 ms) per decision; look-ahead k = 3 under 0.22 and expected under 0.38
at U T2.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

from pihr.bench.charts import write_doc
from pihr.server.engine import Thresholds
from pihr.server.runtime import limit_threads, tune_allocator
from pihr.server.study.simulator import cluster
from pihr.server.study.simulator.runner import GeneratedScene, RunConfig, run_many

METHODS = ("cc1", "pihr", "expected", "lookahead1", "lookahead2", "lookahead3", "oracle")
SCENES = (("U", 50), ("C", 50), ("TWO-USER", 25))
THRESHOLDS = ("T1", "T2", "T3")
FRAME_MS = 1000.0 / 90.0


def configs(kind: str, beam: int) -> list[RunConfig]:
    two = kind == "TWO-USER"
    return [RunConfig(m, strategy="weighted" if (two and m == "pihr") else "equivalent", keep_times=m != "oracle",
                      beam=beam) for m in METHODS]


def cell(runs: list[dict]) -> dict:
    """One method on one (scene, threshold): reset rate over seeds, pooled decision times."""
    rates = np.array([r["reset_rate"] for r in runs])
    out = {"reset_rate": float(rates.mean()), "reset_rate_sd": float(rates.std(ddof=1)) if len(rates) > 1 else 0.0,
           "resets": [int(r["resets"]) for r in runs]}
    if "oracle" in runs[0]:
        search = np.array([r["oracle"]["search_s"] for r in runs])
        out.update(search_s_median=float(np.median(search)), search_s_max=float(search.max()),
                   beam=runs[0]["oracle"]["beam"])
    else:
        times = np.concatenate([r["decision_times_ms"] for r in runs])
        out.update(decision_ms_p50=float(np.percentile(times, 50)), decision_ms_p99=float(np.percentile(times, 99)),
                   decision_ms_max=float(times.max()), decisions=int(times.size))
    return out


def study(seeds: int, beam: int, workers: int | None, scenes=SCENES, thresholds=THRESHOLDS,
          only: list[tuple[str, str]] | None = None, checkpoint: Path | None = None,
          dask: str | None = None) -> list[dict]:
    """Every (scene, threshold), or those in ``only``, in that order; each row written to
    ``checkpoint`` (JSON) as soon as it is done. ``dask``: the runs on that Dask scheduler's workers."""
    rows = []
    moves_of = dict(scenes)
    cells = only or [(kind, th) for kind, _ in scenes for th in thresholds]
    for kind, th in cells:
        moves = moves_of[kind]
        t0 = time.monotonic()
        cfgs = configs(kind, beam)
        runs = run_many(GeneratedScene(kind, moves, Thresholds.preset(th)), cfgs, range(seeds), workers=workers,
                        progress=False, dask=dask)
        row = {"scene": kind, "threshold": th, "moves": moves, "seeds": seeds, "methods": {}}
        for i, c in enumerate(cfgs):
            row["methods"][c.method] = cell(runs[i * seeds:(i + 1) * seeds])
        row["seconds"] = time.monotonic() - t0
        rows.append(row)
        print(_line(row), flush=True)
        if checkpoint is not None:
            checkpoint.parent.mkdir(parents=True, exist_ok=True)
            checkpoint.write_text(json.dumps({"rows": rows}, indent=1))
    return rows


def _line(row: dict) -> str:
    m = row["methods"]
    parts = [f"{row['scene']:>8} {row['threshold']}"]
    for name in METHODS:
        c = m[name]
        t = f"{c['decision_ms_p99']:.1f}ms" if "decision_ms_p99" in c else f"{c['search_s_median']:.1f}s"
        parts.append(f"{name} {c['reset_rate']:.3f} ({t})")
    return "  ".join(parts)


def beam_sweep(seeds: int, beams: list[int], workers: int | None, kind: str = "U", threshold: str = "T2",
               moves: int | None = None, dask: str | None = None) -> list[dict]:
    """The oracle's bound as its beam widens, on the same seeds."""
    moves = moves or dict(SCENES)[kind]
    runs = run_many(GeneratedScene(kind, moves, Thresholds.preset(threshold)), [RunConfig("oracle", beam=b) for b in beams],
                    range(seeds), workers=workers, progress=False, dask=dask)
    out = []
    for i, b in enumerate(beams):
        rs = runs[i * seeds:(i + 1) * seeds]
        rates = np.array([r["reset_rate"] for r in rs])
        out.append({"beam": b, "reset_rate": float(rates.mean()),
                    "reset_rate_sd": float(rates.std(ddof=1)) if len(rates) > 1 else 0.0,
                    "search_s_median": float(np.median([r["oracle"]["search_s"] for r in rs])),
                    "resets": [int(r["resets"]) for r in rs]})
        print(f"oracle beam {b:>5}: {out[-1]['reset_rate']:.3f}  ({out[-1]['search_s_median']:.1f} s per run)", flush=True)
    return out


class _Recorder:
    """Wraps a planner and keeps a copy of every call it answers."""

    def __init__(self, planner, calls: list) -> None:
        self.planner, self.calls = planner, calls
        self.uses_upcoming = planner.uses_upcoming
        self.horizon = planner.horizon
        self.settings, self.name = planner.settings, planner.name

    def select(self, *a, **k):
        self.calls.append(("select", copy.deepcopy(a), copy.deepcopy(k)))
        return self.planner.select(*a, **k)

    def place(self, *a, **k):
        self.calls.append(("place", copy.deepcopy(a), copy.deepcopy(k)))
        return self.planner.place(*a, **k)


def timing(seeds: int, methods=METHODS[:-1], scenes=SCENES, thresholds=THRESHOLDS, repeats: int = 3) -> list[dict]:
    """Decision times measured quietly: the decisions of ``seeds`` runs recorded, then each one
    timed ``repeats`` times in this process alone and its fastest kept (a shared machine's other
    work only ever adds time). p50, p99 and max of those per method and (scene, threshold)."""
    import pihr.server.study.simulator.runner as runner
    from pihr.server.engine import make_planner
    out = []
    real = runner.make_planner
    for kind, moves in scenes:
        for th in thresholds:
            row = {"scene": kind, "threshold": th, "seeds": seeds, "methods": {}}
            for m in methods:
                calls: list = []
                runner.make_planner = lambda *a, **k: _Recorder(real(*a, **k), calls)  # noqa: B023
                try:
                    factory = GeneratedScene(kind, moves, Thresholds.preset(th))
                    for seed in range(seeds):
                        runner.run_one(factory(seed), RunConfig(m, strategy="weighted" if (kind == "TWO-USER" and m == "pihr")
                                                                else "equivalent"), seed)
                finally:
                    runner.make_planner = real
                planner = make_planner(m, Thresholds.preset(th))
                best = []
                for kind_, a, k in calls:
                    t = np.inf
                    for _ in range(repeats):
                        t0 = time.perf_counter()
                        getattr(planner, kind_)(*a, **k)
                        t = min(t, time.perf_counter() - t0)
                    best.append(t * 1e3)
                b = np.array(best)
                row["methods"][m] = {"p50": float(np.percentile(b, 50)), "p99": float(np.percentile(b, 99)),
                                     "max": float(b.max()), "decisions": int(b.size)}
            print(f"timing {kind:>8} {th}: " + "  ".join(f"{m} p99 {c['p99']:.2f} ms" for m, c in row["methods"].items()),
                  flush=True)
            out.append(row)
    return out


def verdicts(rows: list[dict], quiet: list[dict] | None = None) -> dict:
    """The issue's goals, checked on the figures."""
    if not rows:
        return {}
    out = {"expected_below_pihr": [], "lookahead_within_10pct_of_oracle": [], "within_frame": {}}
    for row in rows:
        m, where = row["methods"], f"{row['scene']} {row['threshold']}"
        out["expected_below_pihr"].append([where, m["expected"]["reset_rate"] < m["pihr"]["reset_rate"]])
        bound = m["oracle"]["reset_rate"]
        out["lookahead_within_10pct_of_oracle"].append(
            [where, {k: m[k]["reset_rate"] <= 1.1 * bound for k in ("lookahead1", "lookahead2", "lookahead3")}])
    for name in METHODS[:-1]:
        worst = max(row["methods"][name]["decision_ms_p99"] for row in rows)
        out["within_frame"][name] = {"worst_p99_ms": worst, "ok": worst <= FRAME_MS}
        if quiet:
            q = max(row["methods"][name]["p99"] for row in quiet if name in row["methods"])
            out["within_frame"][name].update(quiet_worst_p99_ms=q, quiet_ok=q <= FRAME_MS)
    u2 = next((r for r in rows if r["scene"] == "U" and r["threshold"] == "T2"), None)
    if u2:
        out["bar_lookahead3_under_0.22"] = u2["methods"]["lookahead3"]["reset_rate"] < 0.22
        out["bar_expected_under_0.38"] = u2["methods"]["expected"]["reset_rate"] < 0.38
    return out


def chart(doc: dict, path: Path) -> None:
    from pihr.bench.charts import pyplot, save
    plt = pyplot()
    rows = doc["rows"]
    colors = {"cc1": "tab:gray", "pihr": "tab:blue", "expected": "tab:orange", "lookahead1": "#9ad09a",
              "lookahead2": "#4fae4f", "lookahead3": "#1b7a1b", "oracle": "black"}
    fig, axes = plt.subplots(1, len(SCENES) + 1, figsize=(17, 4.4), dpi=110)
    for ax, (kind, _) in zip(axes, SCENES):
        sel = [r for r in rows if r["scene"] == kind]
        x = np.arange(len(sel))
        w = 0.8 / len(METHODS)
        for j, name in enumerate(METHODS):
            ys = [r["methods"][name]["reset_rate"] for r in sel]
            es = [r["methods"][name]["reset_rate_sd"] for r in sel]
            ax.bar(x + (j - len(METHODS) / 2 + 0.5) * w, ys, w, yerr=es, color=colors[name], label=name,
                   error_kw={"lw": 0.6})
        ax.set_xticks(x, [r["threshold"] for r in sel])
        ax.set_title(f"{kind}, {sel[0]['seeds'] if sel else 0} seeds")
        ax.set_ylabel("reset rate")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    ax = axes[-1]
    quiet = {(t["scene"], t["threshold"]): t for t in (doc.get("timing") or [])}
    for name in METHODS[:-1]:
        xs = [quiet[(r["scene"], r["threshold"])]["methods"][name]["p99"] if quiet else r["methods"][name]["decision_ms_p99"]
              for r in rows]
        ys = [r["methods"][name]["reset_rate"] for r in rows]
        ax.scatter(xs, ys, color=colors[name], s=18, label=name)
    ax.axvline(FRAME_MS, color="red", lw=0.8, ls="--", label="one 90 Hz frame")
    ax.set_xscale("log")
    ax.set_xlabel("p99 decision time (ms, log)" + (", measured quietly" if quiet else ""))
    ax.set_ylabel("reset rate")
    ax.set_title("speed against accuracy (each scene × threshold)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    save(fig, path)
    if doc.get("beam_sweep"):
        fig, ax = plt.subplots(figsize=(5, 3.6), dpi=110)
        sweep = doc["beam_sweep"]
        ax.errorbar([s["beam"] for s in sweep], [s["reset_rate"] for s in sweep],
                    yerr=[s["reset_rate_sd"] / np.sqrt(len(s["resets"])) for s in sweep], marker="o", color="black")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("oracle beam width")
        ax.set_ylabel("reset rate (± s.e.)")
        ax.set_title(f"Oracle bound vs beam (U, T2, {len(sweep[0]['resets'])} seeds)")
        ax.grid(alpha=0.3, which="both")
        save(fig, path.with_name(path.stem + "-beam.png"))


def markdown(doc: dict) -> str:
    """The study's tables, as docs/ahead.md shows them."""
    names = {"cc1": "CC1", "pihr": "PIHR", "expected": "expected", "lookahead1": "look-ahead 1",
             "lookahead2": "look-ahead 2", "lookahead3": "look-ahead 3", "oracle": "oracle"}
    lines = ["| scene | T | " + " | ".join(names[m] for m in METHODS) + " |",
             "|---|---|" + "---:|" * len(METHODS)]
    for r in doc["rows"]:
        best_live = min(r["methods"][m]["reset_rate"] for m in METHODS[:-1])
        cells = []
        for m in METHODS:
            c = r["methods"][m]
            txt = f"{c['reset_rate']:.3f} ± {c['reset_rate_sd']:.3f}"
            cells.append(f"**{txt}**" if m != "oracle" and c["reset_rate"] == best_live else txt)
        lines.append(f"| {r['scene']} | {r['threshold']} | " + " | ".join(cells) + " |")
    lines += ["", "p99 decision time (ms) in those runs, every decision of the 50 seeds pooled (two studies "
              "ran at once on the 2 cores); the oracle: its search per run (s):", "",
              "| scene | T | " + " | ".join(names[m] for m in METHODS) + " |", "|---|---|" + "---:|" * len(METHODS)]
    for r in doc["rows"]:
        cells = [f"{r['methods'][m]['decision_ms_p99']:.2f}" for m in METHODS[:-1]]
        cells.append(f"{r['methods']['oracle']['search_s_median']:.1f} s")
        lines.append(f"| {r['scene']} | {r['threshold']} | " + " | ".join(cells) + " |")
    if doc.get("timing"):
        lines += ["", "p99 / max decision time (ms) measured quietly (`--timing`: each recorded decision re-run 3 "
                  "times alone, its fastest kept):", "",
                  "| scene | T | " + " | ".join(names[m] for m in METHODS[:-1]) + " |",
                  "|---|---|" + "---:|" * (len(METHODS) - 1)]
        for r in doc["timing"]:
            cells = [f"{r['methods'][m]['p99']:.2f} / {r['methods'][m]['max']:.2f}" for m in METHODS[:-1]]
            lines.append(f"| {r['scene']} | {r['threshold']} | " + " | ".join(cells) + " |")
    if doc.get("beam_sweep"):
        lines += ["", "| oracle beam | " + " | ".join(str(s["beam"]) for s in doc["beam_sweep"]) + " |",
                  "|---|" + "---:|" * len(doc["beam_sweep"]),
                  "| reset rate | " + " | ".join(f"{s['reset_rate']:.3f}" for s in doc["beam_sweep"]) + " |",
                  "| search per run (s) | " + " | ".join(f"{s['search_s_median']:.1f}" for s in doc["beam_sweep"]) + " |"]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=50)
    p.add_argument("--beam", type=int, default=64, help="oracle beam width of the study")
    p.add_argument("--sweep-seeds", type=int, default=10)
    p.add_argument("--sweep", default="1,4,16,64,256", help="oracle beam widths of the sweep")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs/bench"))
    p.add_argument("--name", default="ahead", help="file name of the JSON and PNG (default ahead)")
    p.add_argument("--quick", action="store_true", help="2 seeds, 6 moves, T2 only, small beams")
    p.add_argument("--rows", default=None, help="only these cells, in this order: e.g. U:T1,TWO-USER:T3 "
                                                "(with --no-sweep, to run parts of the study in parallel)")
    p.add_argument("--no-sweep", action="store_true", help="skip the oracle's beam sweep")
    p.add_argument("--timing", type=int, default=0, metavar="SEEDS",
                   help="also time the decisions of this many seeds per cell quietly (fastest of 3 each)")
    p.add_argument("--merge", nargs="+", type=Path, default=None,
                   help="combine the rows (and sweep) of these ahead JSON files instead of running")
    cluster.add_argument(p)
    args = p.parse_args(argv)
    cluster.check_workers(p, args)
    tune_allocator()
    limit_threads()
    try:
        return _main(args, argv)
    except cluster.ClusterError as e:
        raise SystemExit(f"ahead.py: {e}") from None


def _main(args: argparse.Namespace, argv) -> int:
    t0 = time.monotonic()
    if args.merge:
        parts = [json.loads(p.read_text()) for p in args.merge]
        order = {(k, t): i for i, (k, t) in enumerate((k, t) for k, _ in SCENES for t in THRESHOLDS)}
        rows = sorted((r for d in parts for r in d["rows"]), key=lambda r: order[(r["scene"], r["threshold"])])
        sweep = next((d["beam_sweep"] for d in parts if d.get("beam_sweep")), [])
    elif args.quick:
        small = (("U", 6), ("C", 6), ("TWO-USER", 3))
        rows = study(2, 4, args.workers, small, ("T2",), dask=args.dask)
        sweep = beam_sweep(2, [1, 4], args.workers, moves=6, dask=args.dask)
    else:
        only = [tuple(c.split(":")) for c in args.rows.split(",")] if args.rows else None
        rows = study(args.seeds, args.beam, args.workers, only=only,
                     checkpoint=args.out / f"{args.name}.partial.json", dask=args.dask)
        sweep = [] if args.no_sweep else beam_sweep(args.sweep_seeds, [int(b) for b in args.sweep.split(",")],
                                                    args.workers, dask=args.dask)
    if args.timing:
        quiet = timing(args.timing)
    elif args.merge:
        quiet = next((d["timing"] for d in parts if d.get("timing")), None)
    else:
        quiet = None
    doc = {"rows": rows, "beam_sweep": sweep, "timing": quiet, "verdicts": verdicts(rows, quiet),
           "seconds": time.monotonic() - t0, "frame_ms": FRAME_MS}
    path = write_doc(doc, args.out, args.name, "ahead.py", argv)
    if rows:
        (args.out / f"{args.name}.md").write_text(markdown(doc) + "\n")
    if rows:
        chart(doc, args.out / f"{args.name}.png")
    print(f"verdicts: {doc['verdicts']}")
    print(f"wrote {path} and {args.out / (args.name + '.png')} ({doc['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
