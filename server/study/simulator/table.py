"""The simulator's table on stdout, in the shape of the paper's Tables 1, 3 and 5.

Per metric and condition: mean ± sd over seeds, the reduction of PIHR against each baseline
((CC − EC) / CC), a paired t-test over seeds (the same scene and script for every condition),
and Cohen's d (pooled sd) with the paper's effect-size labels.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

LABELS = ((2.0, "Huge"), (1.2, "Very Large"), (0.8, "Large"), (0.5, "Medium"), (0.2, "Small"), (0.01, "Very Small"))
TITLES = {"reset_rate": "Reset rate", "hand_distance_per_move_m": "Hand distance per move (m)",
          "hand_distance_per_redirection_m": "Hand distance per redirection (m)",
          "completion_time_s": "Task completion time (s)",
          "post_reset_over_threshold_rate": "Post-reset over-threshold rate (of resets: still over the "
                                            "thresholds from the reset point)",
          "reset_rate_gap": "Reset-rate gap between users (max − min)"}
RATES = {"reset_rate", "post_reset_over_threshold_rate", "reset_rate_gap"}


def _width(conditions) -> int:
    """The condition column's width: 22, or the longest name."""
    return max(22, *(len(c) for c in conditions))


def effect_label(d: float) -> str:
    for bound, name in LABELS:
        if abs(d) > bound:
            return name
    return "Negligible"


def cohens_d(a: np.ndarray, b: np.ndarray) -> float:
    pooled = np.sqrt((a.var(ddof=1) + b.var(ddof=1)) / 2.0) if len(a) > 1 else 0.0
    diff = float(a.mean() - b.mean())
    if pooled == 0:
        return 0.0 if diff == 0 else float("inf") * np.sign(diff)
    return diff / pooled


def _paired(runs: list[dict], method: str, metric: str) -> dict[int, float]:
    return {r["seed"]: r[metric] for r in runs if r["method"] == method}


def comparison_rows(runs: list[dict], metric: str, reference: str) -> list[dict]:
    methods = list(dict.fromkeys(r["method"] for r in runs))
    ref = _paired(runs, reference, metric) if reference in methods else {}
    rows = []
    for m in methods:
        vals = _paired(runs, m, metric)
        arr = np.array(list(vals.values()), dtype=float)
        row = {"condition": m, "mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if len(arr) > 1 else 0.0,
               "n": len(arr)}
        if m != reference and ref:
            seeds = sorted(set(vals) & set(ref))
            a = np.array([vals[s] for s in seeds])
            e = np.array([ref[s] for s in seeds])
            row["reduction"] = float((a.mean() - e.mean()) / a.mean()) if a.mean() != 0 else 0.0
            if len(seeds) > 1 and np.any(a != e):
                row["p"] = float(stats.ttest_rel(a, e).pvalue)
            else:
                row["p"] = 1.0
            d = cohens_d(a, e)
            row["d"] = d
            row["effect"] = effect_label(d)
        rows.append(row)
    return rows


def format_table(runs: list[dict], metrics=("reset_rate", "hand_distance_per_move_m", "completion_time_s",
                                           "post_reset_over_threshold_rate"),
                 reference: str | None = None, title: str = "") -> str:
    """Per metric, mean ± sd per condition and, against ``reference``, the reduction, the paired
    t-test's p, Cohen's d and its label. A metric where nothing is compared (one condition, or
    one seed as in ``pihr demo``) shows mean ± sd only: the other columns would stand empty."""
    methods = list(dict.fromkeys(r["method"] for r in runs))
    reference = reference or next((m for m in methods if m.startswith("pihr")), methods[0])
    w = _width(methods)
    out = []
    if title:
        out.append(title)
    for metric in (m for m in metrics if all(m in r for r in runs)):  # older runs lack newer figures
        digits = 1 if metric == "completion_time_s" else (3 if metric in RATES else 2)
        rows = comparison_rows(runs, metric, reference)
        compared = any("p" in row and row["n"] > 1 for row in rows)
        if compared:
            out.append(f"\n{TITLES.get(metric, metric)}  (reduction = (CC − {reference}) / CC; paired t-test over seeds)")
            header = f"  {'condition':<{w}} {'mean ± sd':>18} {'reduction':>10} {'p':>9} {'Cohen d':>8}  effect"
        else:
            out.append(f"\n{TITLES.get(metric, metric)}")
            header = f"  {'condition':<{w}} {'mean ± sd':>18}"
        out.append(header)
        out.append("  " + "-" * (len(header) - 2))
        for row in rows:
            ms = f"{row['mean']:.{digits}f} ± {row['std']:.{digits}f}"
            if not compared:
                out.append(f"  {row['condition']:<{w}} {ms:>18}")
            elif "p" in row and row["n"] > 1:
                p = "< 0.001" if row["p"] < 0.001 else f"{row['p']:.3f}"
                star = "*" if row["p"] < 0.05 else " "
                out.append(f"  {row['condition']:<{w}} {ms:>18} {row['reduction']*100:>9.1f}% {p:>8}{star} "
                           f"{row['d']:>8.2f}  {row['effect']}")
            else:
                out.append(f"  {row['condition']:<{w}} {ms:>18} {'':>10} {'':>9} {'':>8}")
    if all("decision_ms" in r or "oracle" in r for r in runs):
        out.append("\n" + format_decision_times(runs))
    return "\n".join(out)


def format_decision_times(runs: list[dict]) -> str:
    """Per condition: the warm decision time (every decision but the run's first: the median over
    runs of each run's p50 and p99, and the largest of all), and the first decision apart (the
    median over runs, and the largest); the oracle, which plans the whole script before the first
    move, its search time. Runs recorded before the first decision was kept apart have no first."""
    methods = list(dict.fromkeys(r["method"] for r in runs))
    w = _width(methods)
    out = [("Decision time (ms; warm: every decision but the run's first, median over runs of each run's p50 and "
            "p99, largest of all; first: the run's first decision, median over runs and largest)"),
           f"  {'condition':<{w}} {'warm p50':>9} {'warm p99':>9} {'warm max':>9} {'first':>8} {'first max':>9}"]
    for m in methods:
        rs = [r for r in runs if r["method"] == m]
        if "oracle" in rs[0]:
            search = np.array([r["oracle"]["search_s"] for r in rs])
            out.append(f"  {m:<{w}} {'':>9} {'':>9} {'':>9} {'':>8} {'':>9}  (plans the whole script: "
                       f"{np.median(search):.1f} s per run, beam {rs[0]['oracle']['beam']})")
            continue
        p50 = np.median([r["decision_ms"]["p50"] for r in rs])
        p99 = np.median([r["decision_ms"]["p99"] for r in rs])
        mx = max(r["decision_ms"]["max"] for r in rs)
        firsts = [r["decision_ms"]["first"] for r in rs if "first" in r["decision_ms"]]
        first = f"{np.median(firsts):>8.2f} {max(firsts):>9.2f}" if len(firsts) == len(rs) else f"{'':>8} {'':>9}"
        out.append(f"  {m:<{w}} {p50:>9.2f} {p99:>9.2f} {mx:>9.2f} {first}")
    return "\n".join(out)


def format_per_user(runs: list[dict]) -> str:
    """Per condition and user: reset rate and hand distance per move, mean ± sd over seeds; and
    the fairness figure, the gap between the users' reset rates (max − min), mean ± sd."""
    methods = list(dict.fromkeys(r["method"] for r in runs))
    w = _width(methods)
    users = list(runs[0]["users"])
    out = ["Per user  (reset rate; hand distance per move, m; reset-rate gap between users)",
           f"  {'condition':<{w}} " + " ".join(f"{u + ' reset':>16} {u + ' dist':>13}" for u in users)
           + f" {'gap':>16}"]
    for m in methods:
        rs = [r for r in runs if r["method"] == m]
        cells = []
        for u in users:
            rr = np.array([r["users"][u]["reset_rate"] for r in rs])
            hd = np.array([r["users"][u]["hand_distance_per_move_m"] for r in rs])
            sd = (lambda a: a.std(ddof=1) if len(a) > 1 else 0.0)
            cells.append(f"{rr.mean():>8.3f} ± {sd(rr):.3f} {hd.mean():>6.2f} ± {sd(hd):.2f}")
        gap = np.array([r["reset_rate_gap"] for r in rs])
        cells.append(f"{gap.mean():>8.3f} ± {sd(gap):.3f}")
        out.append(f"  {m:<{w}} " + " ".join(cells))
    return "\n".join(out)
