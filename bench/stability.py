"""Where each method fails: a sweep of the conditions around the paper's scene U at T2.

A grid of gain thresholds (2°/1.05 … 40°/1.5) × number of props (1–10), then one factor at a
time: number of objects (2–40), table size (0.5–3 m), clustered props (scene C), the simulated
user's placement noise (σ 0–5 cm), and tracker dropouts (the pose at a goal lost). For every cell
each method (PIHR, CC1, CC2) runs ``--seeds`` seeds; a cell *fails* for a method when its mean
reset rate is ≥ 0.9, or (PIHR, CC2) above CC1's in that cell.

Every run must finish: runs go to worker processes with a time bound each (a hang is reported,
never waited on), every decision is checked legal (``RunConfig.check_legal``: an available
prop, a placement on the table clear of the other props), every figure must be finite, and the
slowest decision is kept against ``--decision-bound``. Whatever breaks one of these is listed
under ``problems`` in the JSON, and the script exits 1.

    python bench/stability.py --seeds 20 --out runs/bench
    python bench/stability.py --seeds 20 --out runs/bench --dask tcp://10.0.0.5:8786   # on a Dask cluster

On a cluster (``--dask``) the runs go to its workers with the same time bound each, and the figures
are the local pool's (docs/results.md, "Sweeps on a Dask cluster").
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

from pihr.bench.charts import write_doc
from pihr.server.engine import Thresholds
from pihr.server.scenes.scenario import generate
from pihr.server.study.simulator import cluster
from pihr.server.study.simulator.runner import RunConfig, _worker_setup, run_one
from pihr.server.study.simulator.user_model import UserModel

METHODS = ("pihr", "cc1", "cc2")
THRESHOLDS = ((2, 1.05), (5, 1.1), (10, 1.15), (15, 1.2), (20, 1.3), (30, 1.4), (40, 1.5))
PROPS = (1, 2, 3, 5, 7, 10)
SWEEPS = {
    "objects": (2, 5, 10, 20, 40),
    "table_m": (0.5, 1.0, 2.0, 3.0),
    "clustered": (False, True),
    "placement_noise_m": (0.0, 0.01, 0.02, 0.05),
    "pose_dropout": (0.0, 0.05, 0.1, 0.2),
}
BASE = {"angular": 15, "translation": 1.2, "props": 5, "objects": 10, "table_m": 2.0, "clustered": False,
        "placement_noise_m": 0.0, "pose_dropout": 0.0}
"""Scene U at T2 (15°, 1.2), the paper's study."""


@dataclass(frozen=True)
class Cell:
    sweep: str
    values: dict = field(default_factory=dict)

    def conditions(self) -> dict:
        return {**BASE, **self.values}


def _job(args) -> dict:
    """One method, cell and seed; any exception comes back as data, never raised."""
    cell_conditions, method, seed, moves = args
    c = cell_conditions
    th = Thresholds(float(c["angular"]), float(c["translation"]), f"{c['angular']:g}°/{c['translation']:g}")
    try:
        spec = generate("C" if c["clustered"] else "U", seed, moves, th, n_objects=c["objects"], n_props=c["props"],
                        table_size=(c["table_m"], c["table_m"]))
    except ValueError as e:
        return {"infeasible": str(e)}
    config = RunConfig(method, check_legal=True, keep_times=True,
                       user_model=UserModel(placement_noise=c["placement_noise_m"], pose_dropout=c["pose_dropout"]))
    try:
        r = run_one(spec, config, seed)
    except Exception as e:  # noqa: BLE001 - every failure is a finding
        return {"error": f"{type(e).__name__}: {e}"}
    return {"reset_rate": r["reset_rate"], "max_decision_ms": max(r["decision_times_ms"] or [0.0]),
            "finite": all(math.isfinite(r[k]) for k in ("reset_rate", "hand_distance_per_move_m",
                                                        "completion_time_s"))}


def cells() -> list[Cell]:
    out = [Cell("grid", {"angular": a, "translation": t, "props": p}) for a, t in THRESHOLDS for p in PROPS]
    for name, levels in SWEEPS.items():
        out += [Cell(name, {name: v}) for v in levels]
    return out


def _pool(workers: int | None, dask: str | None):
    """The local process pool, or the executor of the Dask cluster at ``dask`` (the same futures)."""
    if dask:
        return cluster.executor(dask, setup=_worker_setup)
    return ProcessPoolExecutor(max_workers=workers or os.cpu_count(), initializer=_worker_setup)


def run(seeds: int, moves: int, workers: int | None, job_timeout: float, decision_bound: float,
        dask: str | None = None) -> dict:
    todo = [(cell, m, s) for cell in cells() for m in METHODS for s in range(seeds)]
    results: dict[tuple, list] = {}
    problems: list[dict] = []
    t0 = time.monotonic()
    with _pool(workers, dask) as pool:
        futures = [(cell, m, s, pool.submit(_job, (cell.conditions(), m, s, moves))) for cell, m, s in todo]
        for cell, m, s, fut in futures:
            key = (cell.sweep, json.dumps(cell.values, sort_keys=True), m)
            try:
                out = fut.result(timeout=job_timeout)
            except FutureTimeout:
                problems.append({"cell": cell.conditions(), "method": m, "seed": s, "problem": "hang",
                                 "detail": f"no result within {job_timeout:g} s"})
                continue
            if "infeasible" in out:
                results.setdefault(key, []).append(None)
                continue
            if "error" in out:
                problems.append({"cell": cell.conditions(), "method": m, "seed": s, "problem": "error",
                                 "detail": out["error"]})
                continue
            if not out["finite"]:
                problems.append({"cell": cell.conditions(), "method": m, "seed": s, "problem": "nan"})
            if out["max_decision_ms"] > decision_bound:
                problems.append({"cell": cell.conditions(), "method": m, "seed": s, "problem": "slow",
                                 "detail": f"a decision took {out['max_decision_ms']:.1f} ms"})
            results.setdefault(key, []).append(out)
    table = []
    for cell in cells():
        row = {"sweep": cell.sweep, "values": cell.values, "conditions": cell.conditions()}
        for m in METHODS:
            outs = results.get((cell.sweep, json.dumps(cell.values, sort_keys=True), m), [])
            rates = np.array([o["reset_rate"] for o in outs if o is not None])
            row[m] = {"runs": int(rates.size), "infeasible": sum(o is None for o in outs),
                      "mean": float(rates.mean()) if rates.size else None,
                      "sd": float(rates.std(ddof=1)) if rates.size > 1 else None,
                      "max_decision_ms": max((o["max_decision_ms"] for o in outs if o is not None), default=None)}
        cc1 = row["cc1"]["mean"]
        for m in METHODS:
            mean = row[m]["mean"]
            row[m]["fails"] = None if mean is None else bool(mean >= 0.9 or (m != "cc1" and cc1 is not None
                                                                              and mean > cc1 + 1e-12))
        table.append(row)
    return {"seeds": seeds, "moves": moves, "cells": table, "problems": problems, "runs": len(todo),
            "seconds": time.monotonic() - t0}


def chart(doc: dict, path: Path) -> None:
    from pihr.bench.charts import pyplot, save
    plt = pyplot()

    grid = [r for r in doc["cells"] if r["sweep"] == "grid"]
    labels = [f"{a}°/{t}" for a, t in THRESHOLDS]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), dpi=110, sharey=True)
    for n, (ax, m) in enumerate(zip(axes, METHODS)):
        z = np.full((len(THRESHOLDS), len(PROPS)), np.nan)
        fails = np.zeros_like(z, dtype=bool)
        for r in grid:
            i = THRESHOLDS.index((r["values"]["angular"], r["values"]["translation"]))
            j = PROPS.index(r["values"]["props"])
            if r[m]["mean"] is not None:
                z[i, j] = r[m]["mean"]
                fails[i, j] = r[m]["fails"]
        im = ax.imshow(z, vmin=0, vmax=1, cmap="viridis_r", origin="lower", aspect="auto")
        for i in range(z.shape[0]):
            for j in range(z.shape[1]):
                if np.isfinite(z[i, j]):
                    ax.text(j, i, f"{z[i, j]:.2f}" + ("\n✗" if fails[i, j] else ""), ha="center", va="center",
                            fontsize=7, color="white" if z[i, j] > 0.5 else "black")
        ax.set_xticks(range(len(PROPS)), [str(p) for p in PROPS])
        ax.set_yticks(range(len(THRESHOLDS)), labels)
        ax.set_xlabel("props")
        if n == 0:
            ax.set_ylabel("thresholds (angular / translation gain)")
        ax.set_title(f"{m.upper()}: reset rate\n(✗ fails: ≥ 0.9" + (", or above CC1)" if m != "cc1" else ")"),
                     fontsize=10)
    fig.colorbar(im, ax=axes, shrink=0.8, label="reset rate")
    save(fig, path, tight=False, bbox_inches="tight")  # the shared colour bar does not go with tight_layout

    sweeps = list(SWEEPS)
    fig, axes = plt.subplots(1, len(sweeps), figsize=(3.2 * len(sweeps), 3.4), dpi=110)
    colors = {"pihr": "tab:blue", "cc1": "tab:gray", "cc2": "black"}
    for ax, name in zip(axes, sweeps):
        rows = [r for r in doc["cells"] if r["sweep"] == name]
        xs = [str(r["values"][name]) for r in rows]
        for m in METHODS:
            mean = [r[m]["mean"] if r[m]["mean"] is not None else np.nan for r in rows]
            sd = [r[m]["sd"] or 0.0 for r in rows]
            ax.errorbar(range(len(xs)), mean, yerr=sd, marker="o", capsize=3, color=colors[m], label=m.upper())
        ax.set_xticks(range(len(xs)), xs)
        ax.set_title(name.replace("_", " "), fontsize=9)
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("reset rate (mean ± sd)")
    axes[0].legend(fontsize=7)
    save(fig, path.with_name(path.stem + "-sweeps.png"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--moves", type=int, default=30)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--job-timeout", type=float, default=120.0, help="seconds one run may take before it is a hang")
    p.add_argument("--decision-bound", type=float, default=250.0, help="ms a decision may take")
    p.add_argument("--out", type=Path, default=Path("runs/bench"))
    cluster.add_argument(p)
    args = p.parse_args(argv)
    cluster.check_workers(p, args)
    _worker_setup()
    try:
        doc = run(args.seeds, args.moves, args.workers, args.job_timeout, args.decision_bound, dask=args.dask)
    except cluster.ClusterError as e:
        raise SystemExit(f"stability.py: {e}") from None
    write_doc(doc, args.out, "stability", "stability.py", argv)
    chart(doc, args.out / "stability.png")
    for r in doc["cells"]:
        cells_txt = "  ".join(f"{m} {r[m]['mean']:.3f}±{(r[m]['sd'] or 0):.3f}{'✗' if r[m]['fails'] else ' '}"
                              if r[m]["mean"] is not None else f"{m} infeasible" for m in METHODS)
        print(f"{r['sweep']:<18} {json.dumps(r['values']):<48} {cells_txt}")
    print(f"{doc['runs']} runs in {doc['seconds']:.0f} s; problems: {len(doc['problems'])}")
    for prob in doc["problems"][:20]:
        print("  ", prob)
    return 1 if doc["problems"] else 0


if __name__ == "__main__":
    sys.exit(main())
