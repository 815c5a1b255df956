"""The single-user study tables of docs/simulator.md: scenes U and C at T2, scene U at T1 and T3,
PIHR against CC1 and CC2, 50 seeds of 50 moves each.

    python bench/single_user_study.py [--seeds 50] [--out runs/study] [--markdown docs/single-user-results.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.cli import main as pihr  # noqa: E402

CONDITIONS = (("U", "T2"), ("C", "T2"), ("U", "T1"), ("U", "T3"))
PAPER = {("U", "T2"): "0.29 / 0.39 / 0.98", ("C", "T2"): "0.33 / 0.40 / 0.98"}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--out", type=Path, default=Path("runs/study"))
    ap.add_argument("--markdown", type=Path, default=Path("docs/single-user-results.md"))
    args = ap.parse_args()
    docs = {}
    for scene, t in CONDITIONS:
        path = args.out / f"{scene}-{t}.json"
        pihr(["simulate", "--generate", scene, "--threshold", t, "--methods", "pihr,cc1,cc2",
              "--seeds", str(args.seeds), "--no-progress", "--json", str(path)])
        docs[(scene, t)] = json.loads(path.read_text())
    out = [f"Made by `python bench/single_user_study.py --seeds {args.seeds}` (each condition also by "
           f"`pihr simulate --generate SCENE --threshold T --methods pihr,cc1,cc2 --seeds {args.seeds}`).", "",
           "Reset rate, mean ± sd over seeds (the paper's Table 1 beside it: PIHR / CC1 / CC2):", "",
           "| scene | T | PIHR | CC1 | CC2 | PIHR vs CC1 | paper |", "|---|---|---|---|---|---|---|"]

    def ms(s, m, k, n):
        return f"{s[m][k]['mean']:.{n}f} ± {s[m][k]['std']:.{n}f}"

    for key, d in docs.items():
        s = d["summary"]
        red = (s["cc1"]["reset_rate"]["mean"] - s["pihr"]["reset_rate"]["mean"]) / s["cc1"]["reset_rate"]["mean"]
        out.append(f"| {key[0]} | {key[1]} | {ms(s, 'pihr', 'reset_rate', 3)} | {ms(s, 'cc1', 'reset_rate', 3)} | "
                   f"{ms(s, 'cc2', 'reset_rate', 3)} | {red * 100:+.1f}% | {PAPER.get(key, '')} |")
    out += ["", "Hand distance per move (m) and completion time (s) (paper, scene U at T2: 2.12 / 2.41 / 3.34 m "
            "and 196.3 / 240.4 / 407.4 s):", "",
            "| scene | T | PIHR dist | CC1 dist | CC2 dist | PIHR time | CC1 time | CC2 time |",
            "|---|---|---|---|---|---|---|---|"]
    for key, d in docs.items():
        s = d["summary"]
        out.append(f"| {key[0]} | {key[1]} | " + " | ".join(
            [ms(s, m, "hand_distance_per_move_m", 2) for m in ("pihr", "cc1", "cc2")]
            + [ms(s, m, "completion_time_s", 1) for m in ("pihr", "cc1", "cc2")]) + " |")
    out += ["", "Where the resets fall (fraction of picks / of placements that needed a reset, over all seeds):", "",
            "| scene | T | PIHR pick | PIHR place | CC1 pick | CC1 place | CC2 pick | CC2 place |",
            "|---|---|---|---|---|---|---|---|"]
    for key, d in docs.items():
        cells = []
        for m in ("pihr", "cc1", "cc2"):
            rs = [r for r in d["runs"] if r["method"] == m]
            for phase in ("pick", "place"):
                xs = [x[3] for r in rs for x in r["decisions"] if x[0] == phase]
                cells.append(f"{sum(xs) / len(xs):.2f}")
        out.append(f"| {key[0]} | {key[1]} | " + " | ".join(cells) + " |")
    args.markdown.write_text("\n".join(out) + "\n")
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
