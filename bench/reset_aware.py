"""Reset-aware PIHR against plain PIHR (docs/ahead.md): scenes U, C and two-user at T1–T3, the
same seeds for both, the default (one-sided) translation rule. Two-user runs use the weighted
strategy. Reports the reset rate and the post-reset over-threshold rate with paired p-values.

    python bench/reset_aware.py [--seeds 50] [--out runs/reset-aware] [--markdown docs/results/reset-aware.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.cli import main as pihr  # noqa: E402

SCENES = ("U", "C", "two-user")
THRESHOLDS = ("T1", "T2", "T3")


def _series(doc: dict, method: str, metric: str) -> np.ndarray:
    rs = sorted((r for r in doc["runs"] if r["method"] == method), key=lambda r: r["seed"])
    return np.array([r[metric] for r in rs], dtype=float)


def _p(a: np.ndarray, b: np.ndarray) -> str:
    p = stats.ttest_rel(a, b).pvalue if np.any(a != b) else 1.0
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/reset-aware"))
    ap.add_argument("--markdown", type=Path, default=Path("docs/results/reset-aware.md"))
    args = ap.parse_args(argv)
    rows = []
    for scene in SCENES:
        for t in THRESHOLDS:
            path = args.out / f"{scene}-{t}.json"
            extra = ["--strategies", "weighted"] if scene == "two-user" else []
            pihr(["simulate", "--generate", scene, "--threshold", t, "--methods", "pihr", "--reset-aware", "both",
                  "--seeds", str(args.seeds), "--seed-start", str(args.seed_start), "--no-progress",
                  "--json", str(path), *extra])
            doc = json.loads(path.read_text())
            plain, aware = list(dict.fromkeys(r["method"] for r in doc["runs"]))
            row = {"scene": scene, "threshold": t, "plain": plain, "aware": aware}
            for metric in ("reset_rate", "post_reset_over_threshold_rate"):
                a, b = _series(doc, plain, metric), _series(doc, aware, metric)
                row[metric] = {"plain": float(a.mean()), "aware": float(b.mean()), "p": _p(a, b)}
            rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(rows, indent=1))
    lines = [f"Made by `python bench/reset_aware.py --seeds {args.seeds} --seed-start {args.seed_start}` "
             "(each row also by `pihr simulate --generate SCENE --threshold T --methods pihr --reset-aware both "
             f"--seeds {args.seeds}`; two-user with `--strategies weighted`). Means over seeds; p of the paired "
             "t-test over seeds.", "",
             "| scene | T | reset rate: PIHR | reset-aware | p | post-reset over-threshold: PIHR | reset-aware | p |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        rr, po = r["reset_rate"], r["post_reset_over_threshold_rate"]
        lines.append(f"| {r['scene']} | {r['threshold']} | {rr['plain']:.3f} | {rr['aware']:.3f} | {rr['p']} | "
                     f"{po['plain']:.3f} | {po['aware']:.3f} | {po['p']} |")
    args.markdown.parent.mkdir(parents=True, exist_ok=True)
    args.markdown.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
