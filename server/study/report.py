"""``pihr report``: the paper's analysis of a study, from session logs and ``pihr simulate`` JSON.

Every run carries a ``source``: ``live`` (a session log) or ``simulated`` (a JSON file's runs).
The two are never pooled silently: each gets a section of its own, unless ``pool`` says to pool
them (and the report's header says so). In a section runs are grouped by condition and paired by
subject: a live session by its participant (the log's meta ``participant``, ``pihr serve
--participant``; a log without one by its scene's name, with a warning), a simulated run by its
seed. Per metric (reset rate, hand distance per move, completion time, ...) ``analysis.within``
gives the paper's analysis: box-plot outliers, Shapiro–Wilk, RM-ANOVA or Friedman, post-hoc tests
against one reference condition with Bonferroni adjustment, Cohen's d. Multi-user runs add each
user's figures and the fairness gap. ``questionnaire`` analyses the subjective measures. Out: a
Markdown report, CSV tables, box plots as PNG and SVG (docs/study.md, "pihr report").
"""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

from pihr.server.study.analysis import effect_label, fmt_p, p_is, within

__all__ = ["ReportError", "analyse", "effect_label", "load_runs", "report"]

METRICS = {"reset_rate": "Reset rate", "hand_distance_per_move_m": "Hand distance per move (m)",
           "completion_time_s": "Task completion time (s)",
           "post_reset_over_threshold_rate": "Post-reset over-threshold rate (of resets)",
           "reset_rate_gap": "Reset-rate gap between users (max − min)"}
RATES = {"reset_rate", "post_reset_over_threshold_rate", "reset_rate_gap"}
"""Figures shown with three decimals."""
SOURCES = {"live": "Live sessions (session logs)", "simulated": "Simulated runs (JSON of pihr simulate / pihr demo)",
           "pooled": "Live and simulated runs, pooled (--pool)"}
PAIRED_BY = {"participant": "participants", "scene": "scenes (logs without a participant)", "seed": "seeds"}


class ReportError(ValueError):
    pass


MAX_CONDITIONS = 32
"""Most conditions a report takes."""
TEXT_MAX = 256
"""Longest condition, subject, participant or user name (characters) a run may give."""


def _where(p: Path, i: int) -> str:
    return f"{p}: runs[{i}]"


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


USER_FIGURES = ("reset_rate", "hand_distance_m", "hand_distance_per_move_m", "post_reset_over_threshold_rate")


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
    part = r.get("participant")
    if part is not None and (not isinstance(part, str) or not part or len(part) > TEXT_MAX):
        raise ReportError(f"{where}.participant: not a name of 1 to {TEXT_MAX} characters")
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


def log_participant(path: Path) -> str | None:
    """The log's meta ``participant`` (``pihr serve --participant``), or None. Read on a read-only
    connection, after ``log_run`` has checked the file is a pihr log (its schema exactly ours)."""
    try:
        db = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True)
        try:
            db.execute("PRAGMA trusted_schema=OFF")
            row = db.execute("SELECT value FROM meta WHERE key = 'participant'").fetchone()
        finally:
            db.close()
    except sqlite3.DatabaseError as e:
        raise ReportError(f"{path}: meta cannot be read ({e})") from None
    if row is None:
        return None
    if not isinstance(row[0], str) or not row[0] or len(row[0]) > TEXT_MAX:
        raise ReportError(f"{path}: meta participant: not a name of 1 to {TEXT_MAX} characters")
    return row[0]


def load_runs(paths) -> list[dict]:
    """Run records from ``pihr simulate`` / ``pihr demo`` JSON files (``source`` simulated, subject
    the seed) and session logs (.db; ``source`` live, subject the participant, else the scene),
    each checked (``check_run``): a file is untrusted input, and a bad one is a one-line error."""
    from pihr.server.study.export import log_run
    runs = []
    for p in map(Path, paths):
        if p.suffix == ".db":
            r = check_run(log_run(p), str(p))
            participant = r.get("participant") or log_participant(p)
            runs.append({**r, "source": "live", "file": str(p), "participant": participant,
                         "subject": participant or str(r["seed"]), "paired_by": "participant" if participant else "scene"})
            continue
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as e:
            raise ReportError(f"{p}: not a pihr JSON file ({str(e)[:120]})") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("runs"), list):
            raise ReportError(f"{p}: no 'runs' list (write it with pihr simulate --json)")
        for i, r in enumerate(doc["runs"]):
            runs.append({**check_run(r, _where(p, i)), "source": "simulated", "file": str(p),
                         "subject": str(r["seed"]), "paired_by": "seed"})
    if not runs:
        raise ReportError("no runs given")
    conditions = {r["method"] for r in runs}
    if len(conditions) > MAX_CONDITIONS:
        raise ReportError(f"{len(conditions)} conditions: at most {MAX_CONDITIONS} in one report")
    return runs


def sections(runs: list[dict], pool: bool = False) -> list[tuple[str, list[dict]]]:
    """The runs per source (live first), or all in one ``pooled`` section; pooled, a subject is
    named with its source (participant P1 and seed 1 are not one subject)."""
    present = list(dict.fromkeys(r["source"] for r in sorted(runs, key=lambda r: r["source"] != "live")))
    if pool and len(present) > 1:
        return [("pooled", [{**r, "subject": f"{r['source']}:{r['subject']}"} for r in runs])]
    return [(s, [r for r in runs if r["source"] == s]) for s in present]


def _subject(r: dict) -> str:
    return str(r.get("subject", r["seed"]))


def left_out(runs: list[dict]) -> list[str]:
    """The metrics some runs have and others lack (an older file beside a newer one): left out of
    the report, and named in it, rather than paired against missing values."""
    return [m for m in METRICS if any(m in r for r in runs) and not all(m in r for r in runs)]


def frame(runs: list[dict]):
    import pandas as pd
    several = any(len(r.get("users") or ()) > 1 for r in runs)  # the gap is a figure of shared sessions only
    metrics = [m for m in METRICS if m not in left_out(runs) and (several or m != "reset_rate_gap")]
    rows = [{"condition": r["method"], "subject": _subject(r), "file": r.get("file", ""),
             **{m: float(r[m]) for m in metrics if m in r}} for r in runs]
    df = pd.DataFrame(rows)
    dup = df.duplicated(["condition", "subject"], keep=False)
    if dup.any():
        first = df[dup].iloc[0]
        files = sorted({f for f in df[dup & (df.condition == first.condition) & (df.subject == first.subject)].file if f})
        where = f" ({', '.join(files)})" if len(files) > 1 else ""
        raise ReportError(f"condition {first.condition!r} has subject {first.subject!r} twice{where}")
    return df.drop(columns="file")


def _no_participant_warning(runs: list[dict]) -> str | None:
    files = [r["file"] for r in runs if r.get("paired_by") == "scene"]
    if not files:
        return None
    shown = ", ".join(files[:3]) + (f" and {len(files) - 3} more" if len(files) > 3 else "")
    return (f"Warning: {len(files)} session log{'s have' if len(files) > 1 else ' has'} no participant in "
            f"the meta ({shown}): paired by the scene's name instead (start pihr serve with --participant).")


def analyse(runs: list[dict], df=None, *, reference: str | None = None, drop_outliers: bool = False,
            tests: str = "auto", source: str | None = None) -> dict:
    """One section's figures, as plain data (``df``: ``frame(runs)``, when already made):
    ``reference`` is the condition every other is compared with (default the first)."""
    df = frame(runs) if df is None else df
    conditions = list(dict.fromkeys(df["condition"]))
    source = source or (runs[0].get("source", "simulated") if len({r.get("source") for r in runs}) == 1 else "pooled")
    if reference is None:
        reference = conditions[0]
    elif reference not in conditions:
        raise ReportError(f"--against {reference!r}: no such condition in the {source} runs "
                          f"(conditions: {', '.join(conditions)})")
    per_subject = df.groupby("subject")["condition"].nunique()
    out = {"source": source, "title": SOURCES.get(source, source), "runs": len(runs), "conditions": conditions,
           "reference": reference, "subjects": int((per_subject == len(conditions)).sum()),
           "paired_by": sorted({PAIRED_BY[r.get("paired_by", "seed")] for r in runs}), "warnings": [],
           "note": None, "metrics": {}, "per_user": per_user(runs), "fairness": fairness(runs)}
    warning = _no_participant_warning(runs)
    if warning:
        out["warnings"].append(warning)
    if left_out(runs):
        out["left_out"] = left_out(runs)
    metrics = [m for m in METRICS if m in df]
    if len(runs) == 1:
        out["note"] = "one session: no statistics"
        out["single"] = {m: float(df[m].iloc[0]) for m in metrics}
        return out
    if len(conditions) == 1:
        out["note"] = "one condition: no comparison"
    for metric in metrics:
        out["metrics"][metric] = {"title": METRICS[metric], **within(
            df, metric, conditions, reference, tests=tests, drop_outliers=drop_outliers, ratio=True)}
    return out


def _mean_sd(vals: list[float]) -> tuple[float, float]:
    import numpy as np
    v = np.asarray(vals, dtype=float)
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def per_user(runs: list[dict]) -> list[dict]:
    """Each condition's figures per user (mean and sd over its runs), for sessions of several users."""
    out = []
    for c in dict.fromkeys(r["method"] for r in runs):
        rs = [r for r in runs if r["method"] == c and len(r.get("users") or ()) > 1]
        for uid in dict.fromkeys(u for r in rs for u in r["users"]):
            vals = [r["users"][uid] for r in rs if uid in r["users"]]
            row = {"condition": c, "user": uid, "n": len(vals)}
            for k in USER_FIGURES:
                row[k], row[k + "_sd"] = _mean_sd([v.get(k, 0.0) for v in vals])
            out.append(row)
    return out


def fairness(runs: list[dict]) -> list[dict]:
    """Per condition, the fairness gap of its multi-user runs: in each run the largest user's
    reset rate minus the smallest (from the users' own figures); mean, sd and the largest."""
    out = []
    for c in dict.fromkeys(r["method"] for r in runs):
        gaps = [max(u.get("reset_rate", 0.0) for u in r["users"].values())
                - min(u.get("reset_rate", 0.0) for u in r["users"].values())
                for r in runs if r["method"] == c and len(r.get("users") or ()) > 1]
        if gaps:
            mean, sd = _mean_sd(gaps)
            out.append({"condition": c, "n": len(gaps), "gap": mean, "gap_sd": sd, "gap_max": max(gaps)})
    return out


# --- Markdown ----------------------------------------------------------------------------------

def _md(v) -> str:
    """A name as a Markdown table cell: no ``|`` or line break to end the cell or the row."""
    return str(v).replace("\\", "\\\\").replace("|", "\\|").replace("\r", " ").replace("\n", " ")


def _f(x: float | None, digits: int) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _statistic(p: dict) -> str:
    if not math.isfinite(p["statistic"]):
        return "n/a"
    if p["test"] == "paired t-test":
        return f"t({p['dof']:.0f}) = {p['statistic']:.2f}"
    return f"W = {p['statistic']:.1f}, r = {_f(p['rbc'], 2)}"


def _omnibus_line(o: dict | None, note: str | None) -> list[str]:
    if o is None:
        return [f"Test over every condition: {note}.", ""] if note else []
    if o["test"] == "RM-ANOVA":
        sph = {True: "holds", False: "violated", None: "not tested"}[o["sphericity"]]
        return [(f"Repeated-measures ANOVA: F({o['df1']:.0f}, {o['df2']:.0f}) = {_f(o['F'], 2)}, {p_is(o['p'])}; "
                f"Mauchly's W = {_f(o['W'], 3)}, {p_is(o['p_sphericity'])} (sphericity {sph}); "
                f"Greenhouse–Geisser ε = {_f(o['eps'], 3)}, corrected {p_is(o['p_gg'])}; "
                f"generalised η² = {_f(o['ng2'], 3)}."), ""]
    return [(f"Friedman test: χ²({o['df1']:.0f}) = {_f(o['Q'], 2)}, {p_is(o['p'])}; Kendall's W = "
            f"{_f(o['kendall_w'], 3)}."), ""]


def measure_md(m: dict, digits: int, level: str = "###", drop_outliers: bool = False,
               quiet: str | None = None) -> list[str]:
    """One measure's tables: summary (with Shapiro–Wilk), outliers, the test over every condition,
    the comparisons against the reference (which test, and why). ``quiet``: a note already said
    above (the section's "one condition: no comparison"), not said again."""
    lines = [f"{level} {m['title']}", ""]
    norm = {r["condition"]: r for r in m.get("normality", [])}
    lines += ["| condition | n | mean ± sd | median [Q1, Q3] | Shapiro–Wilk W (p) |", "|---|---:|---:|---:|---:|"]
    for s in m["summary"]:
        r = norm.get(s["condition"])
        sw = f"{_f(r['W'], 3)} ({fmt_p(r['p'])})" if r and math.isfinite(r["W"]) else ""
        lines.append(f"| {_md(s['condition'])} | {s['n']} | {s['mean']:.{digits}f} ± {s['sd']:.{digits}f} | "
                     f"{s['median']:.{digits}f} [{s['q1']:.{digits}f}, {s['q3']:.{digits}f}] | {sw} |")
    lines.append("")
    if m["outliers"]:
        shown = "; ".join(f"{_md(o['condition'])}, subject {_md(o['subject'])}: {o['value']:.{digits}f}"
                          for o in m["outliers"][:12])
        more = f"; and {len(m['outliers']) - 12} more (outliers.csv)" if len(m["outliers"]) > 12 else ""
        fate = ("removed: each such subject leaves this measure" if drop_outliers
                else "kept (--drop-outliers removes them)")
        lines += [f"Outliers (box plot, beyond 1.5 IQR): {shown}{more} — {fate}.", ""]
    else:
        lines += ["Outliers (box plot, beyond 1.5 IQR): none.", ""]
    if m.get("incomplete"):
        lines += [f"Left out of the tests, as they lack a condition: subjects {', '.join(map(_md, m['incomplete']))}.",
                  ""]
    if m["note"]:
        if m["note"] != quiet:
            lines += [f"{m['note']}.", ""]
        return lines
    lines += [f"Tests: {'parametric' if m['parametric'] else 'non-parametric'} — {m['why']}.", ""]
    lines += _omnibus_line(m["omnibus"], m.get("omnibus_note"))
    ratio = any("reduction" in p for p in m["pairs"])
    mm = m["pairs"][0]["m"] if m["pairs"] else 0
    lines += [(f"| condition | against | {'reduction' if ratio else 'difference'} | test | why | statistic | p | "
              f"p Bonferroni (m = {mm}) | Cohen's d | effect |"), "|---|---|---:|---|---|---:|---:|---:|---:|---|"]
    for p in m["pairs"]:
        change = f"{p['reduction'] * 100:.1f}%" if ratio else f"{p['difference']:+.{digits}f}"
        why = p.get("note") or m["why_short"]
        lines.append(f"| {_md(p['condition'])} | {_md(p['against'])} | {change} | {p['test']} | {why} | "
                     f"{_statistic(p)} | {fmt_p(p['p'])} | {fmt_p(p['p_bonf'])} | {_f(p['d'], 2)} | {p['effect']} |")
    lines.append("")
    return lines


def _digits(metric: str) -> int:
    return 3 if metric in RATES else (1 if metric == "completion_time_s" else 2)


def section_md(s: dict, drop_outliers: bool = False) -> list[str]:
    lines = [f"## {s['title']}", ""]
    subjects = " and ".join(s["paired_by"])
    lines += [(f"{s['runs']} run{'s' if s['runs'] != 1 else ''}; conditions: {', '.join(map(_md, s['conditions']))}; "
              f"reference: {_md(s['reference'])}; {s['subjects']} subject{'s' if s['subjects'] != 1 else ''} "
              f"({subjects}) ran every condition."), ""]
    for w in s["warnings"]:
        lines += [w, ""]
    if s.get("left_out"):
        lines += [f"Left out, as not every run has them: {', '.join(s['left_out'])}.", ""]
    if s["note"] == "one session: no statistics":
        figures = "; ".join(f"{METRICS[k].lower()} {v:.{_digits(k)}f}" for k, v in s["single"].items())
        lines += [f"{_md(s['conditions'][0])}, one session: no statistics. Its figures: {figures}.", ""]
    else:
        if s["note"]:
            lines += [f"{s['note']}.", ""]
        for metric, m in s["metrics"].items():
            lines += measure_md(m, _digits(metric), drop_outliers=drop_outliers, quiet=s["note"])
    if s["per_user"]:
        lines += ["### Per user", "", ("| condition | user | n | reset rate | hand distance (m) | hand distance per move (m) | "
                  "post-reset over-threshold rate |"), "|---|---|---:|---:|---:|---:|---:|"]
        for u in s["per_user"]:
            lines.append(f"| {_md(u['condition'])} | {_md(u['user'])} | {u['n']} | {u['reset_rate']:.3f} ± "
                         f"{u['reset_rate_sd']:.3f} | {u['hand_distance_m']:.2f} ± {u['hand_distance_m_sd']:.2f} | "
                         f"{u['hand_distance_per_move_m']:.2f} | {u['post_reset_over_threshold_rate']:.3f} |")
        lines += ["", "### Fairness gap", "", "The largest user's reset rate minus the smallest, in each multi-user run.",
                  "", "| condition | runs | gap (mean ± sd) | largest gap |", "|---|---:|---:|---:|"]
        for g in s["fairness"]:
            lines.append(f"| {_md(g['condition'])} | {g['n']} | {g['gap']:.3f} ± {g['gap_sd']:.3f} | {g['gap_max']:.3f} |")
        lines.append("")
    for stem in s.get("figures", []):
        lines += [f"![box plots]({stem}.png)", ""]
    return lines


def _header(result: dict) -> list[str]:
    import pingouin as pg
    srcs = result["inputs"]
    said = ", ".join(f"{n} {k} run{'s' if n != 1 else ''}" for k, n in srcs.items() if n)
    q = result.get("questionnaire")
    if q:
        said = ", ".join(filter(None, [said, f"questionnaire {_md(q['file'])} ({q['participants']} participants)"]))
    if result["pooled"]:
        pooling = ("Pooled on purpose (--pool): live sessions and simulated runs are analysed as one sample, each "
                   "subject named with its source.")
    elif len([n for n in srcs.values() if n]) > 1:
        pooling = "Live sessions and simulated runs are reported apart, one section each (--pool pools them)."
    else:
        pooling = ""
    return [f"Inputs: {said or 'none'}. {pooling}".rstrip(), "",
            "Per measure: outliers by the box-plot rule (beyond 1.5 IQR), "
            + ("removed (--drop-outliers)" if result["drop_outliers"] else "reported, not removed")
            + f"; Shapiro–Wilk per condition (α = 0.05) chooses parametric or non-parametric tests, named in "
            "each table; every condition compared with the reference by a paired test, the p-values "
            "Bonferroni-adjusted over those m comparisons; Cohen's d with the paper's labels (Huge > 2.0, Very "
            "Large > 1.2, Large > 0.8, Medium > 0.5, Small > 0.2, Very Small > 0.01); reduction = (reference − "
            f"condition) / reference. Statistics: pingouin {pg.__version__}.", ""]


def markdown(result: dict, title: str = "Study report") -> str:
    from pihr.server.study import questionnaire
    lines = [f"# {title}", "", *_header(result)]
    for s in result["sections"]:
        lines += section_md(s, result["drop_outliers"])
    if result.get("questionnaire"):
        lines += questionnaire.markdown(result["questionnaire"], result["drop_outliers"])
    return "\n".join(lines)


# --- CSV ---------------------------------------------------------------------------------------

SUMMARY_COLUMNS = ("source", "metric", "condition", "n", "mean", "sd", "median", "q1", "q3")
PAIR_COLUMNS = ("source", "metric", "condition", "against", "n", "reduction", "difference", "test", "why",
                "statistic", "dof", "p", "p_bonferroni", "m", "cohen_d", "effect", "rank_biserial")
OMNIBUS_COLUMNS = ("source", "metric", "test", "why", "statistic", "df1", "df2", "p", "mauchly_w", "p_sphericity",
                   "sphericity", "eps", "p_gg", "effect_size", "effect_size_name")


def _measures(result: dict):
    """(source, measure name, its analysis) over the sections and the questionnaire."""
    for s in result["sections"]:
        for metric, m in s["metrics"].items():
            yield s["source"], metric, m
    q = result.get("questionnaire")
    if q:
        for name, m in q["measures"].items():
            yield "questionnaire", name, m


def _blank(v):
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def write_csv(result: dict, out: Path) -> list[str]:
    """The tables as CSV, one row per figure, with the source (live, simulated, pooled,
    questionnaire) first; names are escaped as the export's cells are (``cell``). Returns the names."""
    import csv

    from pihr.server.study.export import cell

    def table(name: str, header, rows) -> None:
        with (out / name).open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(header)
            for row in rows:
                w.writerow([cell(_blank(v)) for v in row])

    ms = list(_measures(result))
    table("summary.csv", SUMMARY_COLUMNS, ([src, k, *(s[c] for c in SUMMARY_COLUMNS[2:])]
                                          for src, k, m in ms for s in m["summary"]))
    table("pairs.csv", PAIR_COLUMNS, ([src, k, p["condition"], p["against"], p["n"], p.get("reduction"), p["difference"],
                                       p["test"], p.get("note") or m["why"], p["statistic"], p["dof"], p["p"],
                                       p["p_bonf"], p["m"], p["d"], p["effect"], p["rbc"]]
                                      for src, k, m in ms for p in m["pairs"]))

    def omni(src, k, m):
        o = m["omnibus"]
        if o["test"] == "RM-ANOVA":
            return [src, k, o["test"], m["why"], o["F"], o["df1"], o["df2"], o["p"], o["W"], o["p_sphericity"],
                    o["sphericity"], o["eps"], o["p_gg"], o["ng2"], "generalised eta squared"]
        return [src, k, o["test"], m["why"], o["Q"], o["df1"], None, o["p"], None, None, None, None, None,
                o["kendall_w"], "Kendall's W"]

    table("omnibus.csv", OMNIBUS_COLUMNS, (omni(src, k, m) for src, k, m in ms if m.get("omnibus")))
    table("normality.csv", ("source", "metric", "condition", "n", "shapiro_w", "p", "normal"),
          ([src, k, r["condition"], r["n"], r["W"], r["p"], r["normal"]] for src, k, m in ms for r in m["normality"]))
    table("outliers.csv", ("source", "metric", "condition", "subject", "value", "low_fence", "high_fence", "dropped"),
          ([src, k, o["condition"], o["subject"], o["value"], o["low"], o["high"], o["dropped"]]
           for src, k, m in ms for o in m["outliers"]))
    names = ["summary.csv", "pairs.csv", "omnibus.csv", "normality.csv", "outliers.csv"]
    if any(s["per_user"] for s in result["sections"]):
        table("per_user.csv", ("source", "condition", "user", "n", *(x for k in USER_FIGURES for x in (k, k + "_sd"))),
              ([s["source"], u["condition"], u["user"], u["n"], *(u[x] for k in USER_FIGURES for x in (k, k + "_sd"))]
               for s in result["sections"] for u in s["per_user"]))
        table("fairness.csv", ("source", "condition", "runs", "gap_mean", "gap_sd", "gap_max"),
              ([s["source"], g["condition"], g["n"], g["gap"], g["gap_sd"], g["gap_max"]]
               for s in result["sections"] for g in s["fairness"]))
        names += ["per_user.csv", "fairness.csv"]
    return names


# --- figures -----------------------------------------------------------------------------------

FIGURE_FORMATS = ("png", "svg")


def save(fig, stem: Path) -> list[str]:
    """The figure as PNG (for slides) and SVG (vector, for the paper); the SVG carries no date,
    so a figure made twice is the same file."""
    names = []
    for ext in FIGURE_FORMATS:
        fig.savefig(stem.with_suffix(f".{ext}"), metadata={"Date": None} if ext == "svg" else None)
        names.append(stem.with_suffix(f".{ext}").name)
    return names


def box_plots(df, section: dict, stem: Path) -> list[str]:
    """A box plot per metric, like the paper's Fig. 9: its fliers are the outliers the tables name."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    metrics = list(section["metrics"])
    if not metrics:
        return []
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.8), dpi=110, squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        data = [df.loc[df.condition == c, metric].to_numpy() for c in section["conditions"]]
        ax.boxplot(data, tick_labels=section["conditions"], showmeans=True, whis=1.5)
        ax.set_title(section["metrics"][metric]["title"], fontsize=10)
        ax.grid(axis="y", alpha=0.3)
        ax.tick_params(axis="x", labelrotation=20, labelsize=8)
    fig.suptitle(section["title"], fontsize=10)
    fig.tight_layout()
    names = save(fig, stem)
    plt.close(fig)
    return names


def _finite(x):
    """JSON has no NaN: undefined figures (a test on equal values) become null."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def report(paths, out: str | Path, title: str = "Study report", *, against: str | None = None, pool: bool = False,
           drop_outliers: bool = False, tests: str = "auto", questionnaire: str | Path | None = None,
           complement=()) -> dict:
    """Read, analyse and write everything; returns the result (with one section, that section's
    keys are also at its top level). Every input is read and checked before anything is written."""
    from pihr.server.study import questionnaire as qn
    runs = load_runs(paths) if paths else []
    q = qn.read(questionnaire, complement) if questionnaire is not None else None
    if not runs and q is None:
        raise ReportError("no runs given (session logs, simulate JSON) and no --questionnaire")
    result: dict = {"title": title, "pooled": bool(pool and len({r["source"] for r in runs}) > 1),
                    "drop_outliers": drop_outliers, "tests": tests,
                    "inputs": {"live": sum(r["source"] == "live" for r in runs),
                               "simulated": sum(r["source"] == "simulated" for r in runs)},
                    "sections": [], "questionnaire": None}
    frames = []
    for source, rs in sections(runs, pool):
        df = frame(rs)
        result["sections"].append(analyse(rs, df, reference=against, drop_outliers=drop_outliers, tests=tests,
                                          source=source))
        frames.append(df)
    if q is not None:
        result["questionnaire"] = qn.analyse(q, reference=against, drop_outliers=drop_outliers, tests=tests)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = write_csv(result, out)
    for s, df in zip(result["sections"], frames):
        names = box_plots(df, s, out / f"boxplots-{s['source']}")
        s["figures"] = [Path(n).stem for n in names if n.endswith(".png")]
        written += names
    if q is not None:
        written += qn.figures(q, result["questionnaire"], out)
    (out / "report.md").write_text(markdown(result, title) + "\n", encoding="utf-8")
    (out / "report.json").write_text(json.dumps(_finite(result), indent=1), encoding="utf-8")
    result["written"] = ["report.md", "report.json", *written]
    if len(result["sections"]) == 1:
        result.update({k: v for k, v in result["sections"][0].items() if k not in result})
    return result
