"""The multi-user strategies side by side (docs/multi-user.md): Equivalent, Ownership, Weighted
and variants of Weighted, on the two-user study (the same seeds for all) and the chess scene,
with per-user reset rates and the fairness figure ``reset_rate_gap``.

Variants of Weighted (``WeightedParams``): "near another user" within D instead of R, a
continuous balance term instead of the ×w3/÷w3 step, both together, and the step on the users'
reset rates so far instead of their proxy closeness.

    python bench/strategies.py [--seeds 100] [--seed-start 0] [--out runs/strategies] [--markdown docs/results/strategies.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pihr.bench.tables import publish
from pihr.server.engine import Thresholds
from pihr.server.engine.strategies import WeightedParams
from pihr.server.scenes.scene_file import load_scene
from pihr.server.study.simulator import RunConfig, run_many
from pihr.server.study.simulator.runner import FixedScene, GeneratedScene
from pihr.server.study.simulator.table import comparison_rows

ROOT = Path(__file__).resolve().parents[1]
CONDITIONS = {
    "equivalent": RunConfig("pihr", "equivalent", named_strategy=True),
    "ownership": RunConfig("pihr", "ownership", named_strategy=True),
    "weighted": RunConfig("pihr", "weighted", named_strategy=True),
    "weighted near=D": RunConfig("pihr", "weighted", named_strategy=True, weighted=WeightedParams(near="D")),
    "weighted continuous": RunConfig("pihr", "weighted", named_strategy=True,
                                     weighted=WeightedParams(balance="continuous")),
    "weighted near=D continuous": RunConfig("pihr", "weighted", named_strategy=True,
                                            weighted=WeightedParams(near="D", balance="continuous")),
    "weighted resets": RunConfig("pihr", "weighted", named_strategy=True, weighted=WeightedParams(balance="resets")),
    "cc1": RunConfig("cc1"),
}
METRICS = ("reset_rate", "hand_distance_per_move_m", "completion_time_s", "reset_rate_gap")


def study(factory, seeds) -> list[dict]:
    names = list(CONDITIONS)
    runs = run_many(factory, CONDITIONS.values(), seeds, progress=False)
    per = len(seeds)
    for i, r in enumerate(runs):  # ordered by (config, seed)
        r["method"] = names[i // per]
    return runs


def table(runs: list[dict], reference: str) -> tuple[list[str], dict]:
    lines = ["| condition | " + " | ".join(f"{m} (p vs {reference})" for m in METRICS) + " | u1 reset | u2 reset |",
             "|---|" + "---:|" * (len(METRICS) + 2)]
    data: dict = {}
    rows = {m: {r["condition"]: r for r in comparison_rows(runs, m, reference)} for m in METRICS}
    for c in dict.fromkeys(r["method"] for r in runs):
        cells = []
        for m in METRICS:
            row = rows[m][c]
            digits = 1 if m == "completion_time_s" else (2 if m == "hand_distance_per_move_m" else 3)
            p = row.get("p")
            ptxt = "" if p is None or row["n"] < 2 else (" (< 0.001)" if p < 0.001 else f" ({p:.3f})")
            cells.append(f"{row['mean']:.{digits}f} ± {row['std']:.{digits}f}{ptxt}")
            data.setdefault(c, {})[m] = {"mean": row["mean"], "std": row["std"], "p": p}
        rs = [r for r in runs if r["method"] == c]
        users = list(rs[0]["users"])
        per_user = [sum(r["users"][u]["reset_rate"] for r in rs) / len(rs) for u in users]
        data[c]["users"] = dict(zip(users, per_user))
        lines.append(f"| {c} | " + " | ".join(cells) + " | " + " | ".join(f"{x:.3f}" for x in per_user) + " |")
    return lines, data


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/strategies"))
    ap.add_argument("--markdown", type=Path, default=Path("docs/results/strategies.md"))
    args = ap.parse_args(argv)
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    two = study(GeneratedScene("TWO-USER", 25, Thresholds.preset("T2")), seeds)
    chess = study(FixedScene(load_scene(ROOT / "config" / "scenes" / "chess.toml"), 0), [0])
    lines = [f"Made by `python bench/strategies.py --seeds {args.seeds} --seed-start {args.seed_start}` "
             "(one-sided rule, T2). Means ± sd over seeds; p: paired t-test over seeds against Weighted "
             "(two-user). The chess scene is one fixed game: one run per condition, no test.", "",
             f"## Two-user study (seeds {seeds[0]}–{seeds[-1]}, 25 moves each)", ""]
    t, two_data = table(two, "weighted")
    lines += t + ["", "## Chess scene (one game)", ""]
    t, chess_data = table(chess, "weighted")
    lines += t
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"strategies-{args.seed_start}.json").write_text(json.dumps(
        {"seeds": seeds, "two_user": two_data, "chess": chess_data}, indent=1))
    return publish(lines, args.markdown)


if __name__ == "__main__":
    sys.exit(main())
