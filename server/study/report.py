"""``pihr report``: the paper's kind of results from session logs and ``pihr simulate`` JSON.

Runs are grouped by condition and paired by subject (a simulator seed; a session log's scene):
every condition must have run on the same subjects for the paired statistics. Per metric (reset
rate, hand distance per move, completion time):

- mean ± sd per condition;
- for every ordered pair of conditions the relative reduction (B − A) / B of A against B, a
  paired t-test and Cohen's d with the paper's effect-size labels;
- with three or more conditions a repeated-measures ANOVA with Mauchly's sphericity test and the
  Greenhouse–Geisser correction;
- a box plot per metric, like the paper's Fig. 9.

The statistics are pingouin's (``rm_anova``, ``pairwise_tests``), not written here. Out: a
Markdown report, CSV tables, PNG box plots.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

METRICS = {"reset_rate": "Reset rate", "hand_distance_per_move_m": "Hand distance per move (m)",
           "completion_time_s": "Task completion time (s)",
           "post_reset_over_threshold_rate": "Post-reset over-threshold rate (of resets)",
           "reset_rate_gap": "Reset-rate gap between users (max − min)"}
RATES = {"reset_rate", "post_reset_over_threshold_rate", "reset_rate_gap"}
"""Figures shown with three decimals."""
LABELS = ((2.0, "Huge"), (1.2, "Very Large"), (0.8, "Large"), (0.5, "Medium"), (0.2, "Small"), (0.01, "Very Small"))


class ReportError(ValueError):
    pass


def effect_label(d: float) -> str:
    """The paper's labels of |d|: Huge > 2.0, Very Large > 1.2, Large > 0.8, Medium > 0.5,
    Small > 0.2, Very Small > 0.01."""
    if not math.isfinite(d):
        return "Huge" if not math.isnan(d) else "n/a"
    for bound, name in LABELS:
        if abs(d) > bound:
            return name
    return "Negligible"


MAX_CONDITIONS = 32
"""Most conditions a report takes: its tables grow with their square (every ordered pair)."""
TEXT_MAX = 256
"""Longest condition, subject or user name (characters) a run may give."""


def _where(p: Path, i: int) -> str:
    return f"{p}: runs[{i}]"


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_run(r, where: str) -> dict:
    """A run record as the report reads it, or a ``ReportError`` naming ``where`` and the key:
    an object with a ``method`` string, a ``seed`` (integer or string), finite numbers for the
    metrics it has, and ``users`` (if any) an object of objects of finite numbers."""
    if not isinstance(r, dict):
        raise ReportError(f"{where}: a JSON {type(r).__name__}, not an object")
    for key in ("method", "seed"):
        if key not in r:
            raise ReportError(f"{where}: no '{key}'")
    if not isinstance(r["method"], str) or not r["method"] or len(r["method"]) > TEXT_MAX:
        raise ReportError(f"{where}.method: not a name of 1 to {TEXT_MAX} characters")
    seed = r["seed"]
    if isinstance(seed, bool) or not isinstance(seed, (int, str)) or len(str(seed)) > TEXT_MAX:
        raise ReportError(f"{where}.seed: not an integer or a name of at most {TEXT_MAX} characters")
    for m in METRICS:
        if m in r and not _number(r[m]):
            raise ReportError(f"{where}.{m}: {json.dumps(r[m])[:40]} is not a finite number")
    users = r.get("users")
    if users is not None:
        if not isinstance(users, dict):
            raise ReportError(f"{where}.users: not an object")
        for uid, u in users.items():
            if len(uid) > TEXT_MAX or not isinstance(u, dict):
                raise ReportError(f"{where}.users.{uid[:40]}: not an object under a name of at most "
                                  f"{TEXT_MAX} characters")
            for k in USER_FIGURES:
                if k in u and not _number(u[k]):
                    raise ReportError(f"{where}.users.{uid}.{k}: {json.dumps(u[k])[:40]} is not a finite number")
    return r


def load_runs(paths) -> list[dict]:
    """Run records from ``pihr simulate`` / ``pihr demo`` JSON files and session logs (.db), each
    checked (``check_run``): a file is untrusted input, and a bad one is a one-line error."""
    from pihr.server.study.export import log_run
    runs = []
    for p in map(Path, paths):
        if p.suffix == ".db":
            runs.append(check_run(log_run(p), str(p)))
            continue
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as e:
            raise ReportError(f"{p}: not a pihr JSON file ({str(e)[:120]})") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("runs"), list):
            raise ReportError(f"{p}: no 'runs' list (write it with pihr simulate --json)")
        for i, r in enumerate(doc["runs"]):
            runs.append({**check_run(r, _where(p, i)), "source": str(p)})
    if not runs:
        raise ReportError("no runs given")
    conditions = {r["method"] for r in runs}
    if len(conditions) > MAX_CONDITIONS:
        raise ReportError(f"{len(conditions)} conditions: at most {MAX_CONDITIONS} in one report")
    return runs


def left_out(runs: list[dict]) -> list[str]:
    """The metrics some runs have and others lack (an older file beside a newer one): left out of
    the report, and named in it, rather than paired against missing values."""
    return [m for m in METRICS if any(m in r for r in runs) and not all(m in r for r in runs)]


def frame(runs: list[dict]):
    import pandas as pd
    several = any(len(r.get("users") or ()) > 1 for r in runs)  # the gap is a figure of shared sessions only
    metrics = [m for m in METRICS if m not in left_out(runs) and (several or m != "reset_rate_gap")]
    rows = [{"condition": r["method"], "subject": str(r["seed"]), **{m: float(r[m]) for m in metrics if m in r}}
            for r in runs]
    df = pd.DataFrame(rows)
    dup = df.duplicated(["condition", "subject"])
    if dup.any():
        first = df[dup].iloc[0]
        raise ReportError(f"condition {first.condition!r} has subject {first.subject!r} twice")
    return df


def analyse(runs: list[dict], df=None) -> dict:
    """Every figure of the report, as plain data (``df``: ``frame(runs)``, when already made)."""
    import numpy as np
    import pingouin as pg
    df = frame(runs) if df is None else df
    conditions = list(dict.fromkeys(df["condition"]))
    subjects = sorted(set.intersection(*(set(df.loc[df.condition == c, "subject"]) for c in conditions)))
    out = {"conditions": conditions, "subjects": len(subjects), "metrics": {}, "per_user": per_user(runs)}
    if left_out(runs):
        out["left_out"] = left_out(runs)
    paired = df[df.subject.isin(subjects)]
    for metric, title in METRICS.items():
        if metric not in df:
            continue
        m = {"title": title, "summary": [], "pairs": [], "anova": None}
        for c in conditions:
            v = df.loc[df.condition == c, metric].to_numpy()
            m["summary"].append({"condition": c, "n": int(v.size), "mean": float(v.mean()),
                                 "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0})
        means = {c: float(paired.loc[paired.condition == c, metric].mean()) for c in conditions}
        tests = None
        if len(subjects) > 1 and len(conditions) > 1:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tests = pg.pairwise_tests(data=paired, dv=metric, within="condition", subject="subject",
                                          effsize="cohen", return_desc=False)
        for a in conditions:
            for b in conditions:
                if a == b:
                    continue
                row = {"condition": a, "against": b,
                       "reduction": (means[b] - means[a]) / means[b] if means[b] else 0.0}
                if tests is not None:
                    t = tests[((tests.A == a) & (tests.B == b)) | ((tests.A == b) & (tests.B == a))].iloc[0]
                    sign = 1.0 if t.A == a else -1.0  # pingouin's d is A against B
                    if "T" in t and "cohen" in t:
                        d = sign * float(t["cohen"])
                        p = float(t["p_unc"]) if "p_unc" in t else float(t["p-unc"])
                        row.update(t=sign * float(t["T"]), p=p, d=d, effect=effect_label(d))
                    else:  # pingouin leaves the test out when every pair of values is equal
                        row.update(t=0.0, p=float("nan"), d=0.0, effect=effect_label(0.0))
                m["pairs"].append(row)
        if len(conditions) >= 3 and len(subjects) > 1:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    a = pg.rm_anova(data=paired, dv=metric, within="condition", subject="subject",
                                    correction=True, detailed=True)
            except (ArithmeticError, ValueError, np.linalg.LinAlgError):  # too few subjects for Mauchly's test
                out["metrics"][metric] = m
                continue
            r = a.iloc[0]
            col = lambda *names: next((float(r[n]) for n in names if n in r and r[n] is not None), float("nan"))  # noqa: E731
            m["anova"] = {"F": col("F"), "df1": col("DF"), "df2": float(a.iloc[1]["DF"]), "p": col("p_unc", "p-unc"),
                          "p_gg": col("p_GG_corr", "p-GG-corr"), "eps": col("eps"),
                          "sphericity": bool(r["sphericity"]) if "sphericity" in r else None,
                          "W": col("W_spher", "W-spher"), "p_sphericity": col("p_spher", "p-spher"),
                          "ng2": col("ng2")}
        out["metrics"][metric] = m
    return out


USER_FIGURES = ("reset_rate", "hand_distance_per_move_m", "post_reset_over_threshold_rate")


def per_user(runs: list[dict]) -> list[dict]:
    """Each condition's mean figures per user over its runs, for sessions of several users."""
    out = []
    for c in dict.fromkeys(r["method"] for r in runs):
        rs = [r for r in runs if r["method"] == c and len(r.get("users") or ()) > 1]
        for uid in dict.fromkeys(u for r in rs for u in r["users"]):
            vals = [r["users"][uid] for r in rs if uid in r["users"]]
            out.append({"condition": c, "user": uid, "n": len(vals),
                        **{k: sum(v.get(k, 0.0) for v in vals) / len(vals) for k in USER_FIGURES}})
    return out


def _md(v) -> str:
    """A name as a Markdown table cell: no ``|`` or line break to end the cell or the row."""
    return str(v).replace("\\", "\\\\").replace("|", "\\|").replace("\r", " ").replace("\n", " ")


def _fmt_p(p: float) -> str:
    return "n/a" if p is None or math.isnan(p) else ("< 0.001" if p < 0.001 else f"{p:.3f}")


def markdown(result: dict, title: str = "Study report") -> str:
    lines = [f"# {title}", "", f"Conditions: {', '.join(map(_md, result['conditions']))}; {result['subjects']} paired "
             "subjects (seeds or sessions). Paired t-tests over subjects; Cohen's d with the paper's labels "
             "(Huge > 2.0, Very Large > 1.2, Large > 0.8, Medium > 0.5, Small > 0.2, Very Small > 0.01); "
             "reduction of A against B = (B − A) / B. Statistics: pingouin.", ""]
    if result.get("left_out"):
        lines += [f"Left out, as not every run has them: {', '.join(result['left_out'])}.", ""]
    for metric, m in result["metrics"].items():
        digits = 3 if metric in RATES else (1 if metric == "completion_time_s" else 2)
        lines += [f"## {m['title']}", "", "| condition | n | mean ± sd |", "|---|---:|---:|"]
        for s in m["summary"]:
            lines.append(f"| {_md(s['condition'])} | {s['n']} | {s['mean']:.{digits}f} ± {s['sd']:.{digits}f} |")
        lines += ["", "| A | against B | reduction | t | p | Cohen's d | effect |", "|---|---|---:|---:|---:|---:|---|"]
        for p in m["pairs"]:
            if "p" in p:
                lines.append(f"| {_md(p['condition'])} | {_md(p['against'])} | {p['reduction'] * 100:.1f}% | {p['t']:.2f} | "
                             f"{_fmt_p(p['p'])} | {p['d']:.2f} | {p['effect']} |")
            else:
                lines.append(f"| {_md(p['condition'])} | {_md(p['against'])} | {p['reduction'] * 100:.1f}% | | | | |")
        a = m["anova"]
        if a:
            sph = "holds" if a["sphericity"] else "violated"
            lines += ["", f"Repeated-measures ANOVA: F({a['df1']:.0f}, {a['df2']:.0f}) = {a['F']:.2f}, "
                      f"p {_fmt_p(a['p'])}; Mauchly's W = {a['W']:.3f}, p {_fmt_p(a['p_sphericity'])} "
                      f"(sphericity {sph}); Greenhouse–Geisser ε = {a['eps']:.3f}, corrected p {_fmt_p(a['p_gg'])}; "
                      f"generalised η² = {a['ng2']:.3f}."]
        lines.append("")
    if result.get("per_user"):
        lines += ["## Per user", "", "| condition | user | n | reset rate | hand distance per move (m) | "
                  "post-reset over-threshold rate |", "|---|---|---:|---:|---:|---:|"]
        for u in result["per_user"]:
            lines.append(f"| {_md(u['condition'])} | {_md(u['user'])} | {u['n']} | {u['reset_rate']:.3f} | "
                         f"{u['hand_distance_per_move_m']:.2f} | {u['post_reset_over_threshold_rate']:.3f} |")
        lines.append("")
    return "\n".join(lines)


def write_csv(result: dict, out: Path) -> None:
    """The tables as CSV; condition names are escaped as the export's cells are (``cell``)."""
    import csv

    from pihr.server.study.export import cell
    with (out / "summary.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric", "condition", "n", "mean", "sd"])
        for metric, m in result["metrics"].items():
            for s in m["summary"]:
                w.writerow([metric, cell(s["condition"]), s["n"], s["mean"], s["sd"]])
    with (out / "pairs.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric", "condition", "against", "reduction", "t", "p", "cohen_d", "effect"])
        for metric, m in result["metrics"].items():
            for p in m["pairs"]:
                w.writerow([metric, cell(p["condition"]), cell(p["against"]), p["reduction"], p.get("t", ""), p.get("p", ""),
                            p.get("d", ""), p.get("effect", "")])
    with (out / "anova.csv").open("w", newline="") as f:
        w = csv.writer(f)
        keys = ["F", "df1", "df2", "p", "W", "p_sphericity", "sphericity", "eps", "p_gg", "ng2"]
        w.writerow(["metric", *keys])
        for metric, m in result["metrics"].items():
            if m["anova"]:
                w.writerow([metric, *[m["anova"][k] for k in keys]])


def box_plots(df, result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    metrics = list(result["metrics"])
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.8), dpi=110, squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        data = [df.loc[df.condition == c, metric].to_numpy() for c in result["conditions"]]
        ax.boxplot(data, tick_labels=result["conditions"], showmeans=True)
        ax.set_title(result["metrics"][metric]["title"])
        ax.grid(axis="y", alpha=0.3)
        ax.tick_params(axis="x", labelrotation=20, labelsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _finite(x):
    """JSON has no NaN: undefined figures (a test on equal values) become null."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def report(paths, out: str | Path, title: str = "Study report") -> dict:
    runs = load_runs(paths)
    df = frame(runs)
    result = analyse(runs, df)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.md").write_text(markdown(result, title) + "\n![box plots](boxplots.png)\n")
    write_csv(result, out)
    box_plots(df, result, out / "boxplots.png")
    (out / "report.json").write_text(json.dumps(_finite(result), indent=1))
    return result
