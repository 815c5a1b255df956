"""The single-user study of docs/single-user-results.md, beside the paper's Tables 1–6: scenes U
and C at T2, scene U at T1–T3; PIHR against CC1 and CC2; 50 seeds of 50 moves each; under both
readings of the translation gain (docs/design.md §2), the default one-sided first.

    python bench/single_user_study.py [--seeds 50] [--out runs/study] [--markdown docs/single-user-results.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from pihr.bench.tables import paired_p, publish
from pihr.server.cli import main as pihr

CONDITIONS = (("U", "T2"), ("C", "T2"), ("U", "T1"), ("U", "T3"))
RULES = ("one-sided", "two-sided")
METHODS = ("pihr", "cc1", "cc2")
AWARE = "pihr+reset-aware"
"""The commands' default PIHR (beyond the paper; docs/ahead.md), run beside the paper's."""
# The paper's figures (PIHR / CC1 / CC2): Table 1 (reset rate, T2), Tables 3–4 (hand distance),
# Tables 5–6 (completion time). Its Table 2 (reset rate at T1 and T3) gives no numbers in the text,
# only that PIHR is significantly better at every threshold; Table 6 has no T3 row.
PAPER = {
    "reset_rate": {("U", "T2"): "0.29 / 0.39 / 0.98", ("C", "T2"): "0.33 / 0.40 / 0.98",
                   ("U", "T1"): "EC better", ("U", "T3"): "EC better"},
    "hand_distance_per_move_m": {("U", "T2"): "2.12 / 2.41 / 3.34", ("C", "T2"): "2.22 / 2.49 / 3.47",
                                 ("U", "T1"): "2.28 / 2.36 / 3.71", ("U", "T3"): "1.92 / 2.02 / 3.68"},
    "completion_time_s": {("U", "T2"): "196.3 / 240.4 / 407.4", ("C", "T2"): "197.0 / 228.0 / 408.3",
                          ("U", "T1"): "188.7 / 198.2 / 382.6"},
}
TITLES = {"reset_rate": ("Reset rate (Tables 1 and 2)", 3),
          "hand_distance_per_move_m": ("Hand distance per move, m (Tables 3 and 4)", 2),
          "completion_time_s": ("Task completion time, s (Tables 5 and 6)", 1),
          "post_reset_over_threshold_rate": ("Post-reset over-threshold rate (of resets; not in the paper)", 3)}


def by_seed(doc: dict, method: str, metric: str) -> np.ndarray:
    rs = sorted((r for r in doc["runs"] if r["method"] == method), key=lambda r: r["seed"])
    return np.array([r[metric] for r in rs], dtype=float)


def against_cc1(vals: dict, method: str) -> str:
    """``method``'s reduction against CC1 ((CC1 − it) / CC1) and the paired t-test's p."""
    cc1, ec = vals["cc1"].mean(), vals[method].mean()
    red = (cc1 - ec) / cc1 if cc1 else 0.0
    return f"{red * 100:+.1f}% ({paired_p(vals[method], vals['cc1'])})"


def cell(doc: dict, metric: str, digits: int) -> str:
    """PIHR / CC1 / CC2 means and PIHR's reduction against CC1; the reset-aware PIHR's mean and
    its reduction against CC1."""
    vals = {m: by_seed(doc, m, metric) for m in (*METHODS, AWARE)}
    means = " / ".join(f"{vals[m].mean():.{digits}f}" for m in METHODS)
    return (f"{means} | {against_cc1(vals, 'pihr')} | {vals[AWARE].mean():.{digits}f} | "
            f"{against_cc1(vals, AWARE)}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--out", type=Path, default=Path("runs/study"))
    ap.add_argument("--markdown", type=Path, default=Path("docs/single-user-results.md"))
    args = ap.parse_args()
    docs = {}
    for scene, t in CONDITIONS:
        for rule in RULES:
            path = args.out / f"{scene}-{t}-{rule}.json"
            pihr(["simulate", "--generate", scene, "--threshold", t, "--methods", ",".join(METHODS),
                  "--translation-rule", rule, "--reset-aware", "both", "--seeds", str(args.seeds), "--no-progress", "--json", str(path)])
            docs[(scene, t, rule)] = json.loads(path.read_text())
    out = [f"Made by `python bench/single_user_study.py --seeds {args.seeds}`; each row also by "
           f"`pihr simulate --generate SCENE --threshold T --methods pihr,cc1,cc2 --translation-rule RULE "
           f"--reset-aware both --seeds {args.seeds}`. Means over seeds of the paper's PIHR / CC1 / CC2, "
           "PIHR's reduction against CC1 ((CC1 − PIHR) / CC1) with the paired t-test's p over seeds in "
           "brackets; then the same for reset-aware PIHR (RA, the commands' default, beyond the paper).", ""]
    for metric, (title, digits) in TITLES.items():
        out += [f"## {title}", "",
                "| scene | T | rule | PIHR / CC1 / CC2 | PIHR vs CC1 (p) | RA | RA vs CC1 (p) | paper PIHR / CC1 / CC2 |",
                "|---|---|---|---|---:|---:|---:|---|"]
        for scene, t in CONDITIONS:
            for rule in RULES:
                paper = PAPER.get(metric, {}).get((scene, t), "") if rule == "one-sided" else ""
                out.append(f"| {scene} | {t} | {rule} | {cell(docs[(scene, t, rule)], metric, digits)} | {paper} |")
        out.append("")
    out += ["## Where the resets fall (one-sided; fraction of picks / of placements that needed a reset)", "",
            "| scene | T | PIHR pick | PIHR place | CC1 pick | CC1 place | CC2 pick | CC2 place |",
            "|---|---|---:|---:|---:|---:|---:|---:|"]
    for scene, t in CONDITIONS:
        cells = []
        for m in METHODS:
            rs = [r for r in docs[(scene, t, "one-sided")]["runs"] if r["method"] == m]
            for phase in ("pick", "place"):
                xs = [x[3] for r in rs for x in r["decisions"] if x[0] == phase]
                cells.append(f"{sum(xs) / len(xs):.2f}")
        out.append(f"| {scene} | {t} | " + " | ".join(cells) + " |")
    return publish(out, args.markdown)


if __name__ == "__main__":
    sys.exit(main())
