"""Reset rate against the decision budget (issue 17, item 2): scene U at T2, one curve per method,
the same seeds for every (method, budget), and the decisions' times.

The budget is the wall clock's, so this benchmark depends on the machine: it measures what an
anytime decision gives up when the budget binds. To let it bind on a scene of normal size, the
free work (``EngineSettings.budget_free_work``, under which no decision is ever cut) is 0 here;
the commands keep it, and never cut on such scenes. ``inf`` is no budget (the reference). Runs go
one at a time (``--workers 1``) so that two runs do not share a core's time.

    python bench/budget.py --seeds 20 --json runs/bench/budget.json --png docs/results/budget.png
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from pihr.server.engine import EngineSettings, Thresholds
from pihr.server.runtime import limit_threads, tune_allocator

METHODS = ("pihr", "expected", "lookahead1", "lookahead2", "lookahead3")
BUDGETS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, math.inf)


def settings(method: str, budget: float) -> EngineSettings:
    return EngineSettings(reset_aware=method == "pihr", decision_budget_ms=budget, budget_free_work=0.0)


def study(seeds: int, workers: int | None, methods=METHODS, budgets=BUDGETS) -> list[dict]:
    from pihr.server.study.simulator.runner import GeneratedScene, RunConfig, run_many
    factory = GeneratedScene("U", 50, Thresholds.preset("T2"))
    rows = []
    for m in methods:
        for b in budgets:
            t0 = time.monotonic()
            runs = run_many(factory, [RunConfig(m, settings=settings(m, b), keep_times=True)], range(seeds),
                            workers=workers, progress=False)
            rates = np.array([r["reset_rate"] for r in runs])
            times = np.concatenate([r["decision_times_ms"] for r in runs])
            rows.append({"method": m, "budget_ms": None if math.isinf(b) else b, "reset_rate": float(rates.mean()),
                         "reset_rate_sd": float(rates.std(ddof=1)) if seeds > 1 else 0.0,
                         "rates": rates.tolist(), "decision_ms_p50": float(np.percentile(times, 50)),
                         "decision_ms_p99": float(np.percentile(times, 99)), "seconds": time.monotonic() - t0})
            r = rows[-1]
            print(f"{m:11s} budget {b:>5} ms: reset rate {r['reset_rate']:.4f} ± {r['reset_rate_sd']:.3f}  "
                  f"decision p50 {r['decision_ms_p50']:.2f} p99 {r['decision_ms_p99']:.2f} ms", flush=True)
    # against no budget, per method, paired by seed
    ref = {r["method"]: np.array(r["rates"]) for r in rows if r["budget_ms"] is None}
    for r in rows:
        d = np.array(r["rates"]) - ref[r["method"]]
        r["diff_vs_none"] = float(d.mean())
        r["diff_vs_none_se"] = float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else 0.0
    return rows


def chart(rows: list[dict], path: Path, seeds: int) -> None:
    from pihr.bench.charts import budget_chart
    budget_chart(rows, path, title=f"Reset rate against the decision budget (scene U, T2, {seeds} seeds, "
                                   "free work 0)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--json", type=Path, default=Path("runs/bench/budget.json"))
    ap.add_argument("--png", type=Path, default=Path("runs/bench/budget.png"))
    args = ap.parse_args(argv)
    tune_allocator()
    limit_threads()
    rows = study(args.seeds, args.workers, tuple(m for m in args.methods.split(",") if m))
    doc = {"command": " ".join(["python", "bench/budget.py"] + list(sys.argv[1:] if argv is None else argv)),
           "scene": "U", "threshold": "T2", "moves": 50, "seeds": args.seeds, "budget_free_work": 0.0, "rows": rows}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=1))
    chart(rows, args.png, args.seeds)
    print(f"wrote {args.json} and {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
