"""The paper's statistics on one measure of a within-subjects design, through pingouin.

Every subject (a participant, a simulator seed) is measured once under every condition. For one
measure this module gives, as plain data (docs/study.md, "What each table means"):

- the box plot's outliers (1.5 IQR beyond the quartiles: matplotlib's own rule, so the points
  reported are the points the figure draws), dropped only when asked;
- Shapiro–Wilk per condition, which picks the tests: normal in every condition → repeated-measures
  ANOVA (Mauchly's test, Greenhouse–Geisser) and paired t-tests; otherwise Friedman and Wilcoxon
  signed-rank tests (ordinal measures, Likert items, are always tested the second way);
- post-hoc paired tests of each condition against one reference condition, Bonferroni-adjusted
  over those comparisons, with Cohen's d (and the rank-biserial r for Wilcoxon).

Nothing here is a statistic written by hand: pingouin computes them (scipy underneath).
"""

from __future__ import annotations

import math
import warnings

ALPHA = 0.05
"""Shapiro–Wilk's level: a condition with p below it is taken as not normal."""
SHAPIRO_MIN = 4
"""Fewest values ``pingouin.normality`` tests."""
WHIS = 1.5
"""The box plot's whisker reach, in IQRs: beyond it a value is an outlier."""
TESTS = ("auto", "parametric", "nonparametric", "ordinal")
"""How the tests are chosen: by Shapiro–Wilk, always t-test/RM-ANOVA, always Wilcoxon/Friedman,
or always Wilcoxon/Friedman because the measure is ordinal (a Likert item)."""
LABELS = ((2.0, "Huge"), (1.2, "Very Large"), (0.8, "Large"), (0.5, "Medium"), (0.2, "Small"), (0.01, "Very Small"))


def effect_label(d: float) -> str:
    """The paper's labels of |d|: Huge > 2.0, Very Large > 1.2, Large > 0.8, Medium > 0.5,
    Small > 0.2, Very Small > 0.01."""
    if not math.isfinite(d):
        return "Huge" if not math.isnan(d) else "n/a"
    for bound, name in LABELS:
        if abs(d) > bound:
            return name
    return "Negligible"


def _get(row, *names) -> float:
    """A figure of a pingouin result row; its columns were renamed between versions (p-val, p_val)."""
    for n in names:
        if n in row.index and row[n] is not None:
            try:
                return float(row[n])
            except (TypeError, ValueError):
                continue
    return float("nan")


def wide(df, dv: str, conditions: list[str]):
    """Subjects × conditions of ``dv`` from a long frame (columns condition, subject, dv)."""
    w = df.pivot(index="subject", columns="condition", values=dv)
    return w[[c for c in conditions if c in w.columns]]


def summary(w) -> list[dict]:
    out = []
    for c in w.columns:
        v = w[c].dropna().to_numpy(dtype=float)
        if v.size == 0:
            continue
        q1, med, q3 = (float(x) for x in _quartiles(v))
        out.append({"condition": c, "n": int(v.size), "mean": float(v.mean()),
                    "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0, "median": med, "q1": q1, "q3": q3})
    return out


def _quartiles(v):
    from matplotlib.cbook import boxplot_stats
    s = boxplot_stats(v, whis=WHIS)[0]
    return s["q1"], s["med"], s["q3"]


def outliers(w) -> list[dict]:
    """Each value the box plot draws as a flier: below the lowest or above the highest value within
    ``WHIS`` IQRs of the quartiles (``matplotlib.cbook.boxplot_stats``, the rule ``boxplot`` uses)."""
    from matplotlib.cbook import boxplot_stats
    out = []
    for c in w.columns:
        v = w[c].dropna()
        if v.size < 2:
            continue
        s = boxplot_stats(v.to_numpy(dtype=float), whis=WHIS)[0]
        for subject, x in v.items():
            if x < s["whislo"] or x > s["whishi"]:
                out.append({"condition": c, "subject": str(subject), "value": float(x),
                            "low": float(s["q1"] - WHIS * s["iqr"]), "high": float(s["q3"] + WHIS * s["iqr"])})
    return out


def normality(w) -> list[dict]:
    """Shapiro–Wilk per condition (``pingouin.normality``); it takes ``SHAPIRO_MIN`` values at least."""
    import pingouin as pg
    out = []
    for c in w.columns:
        v = w[c].dropna().to_numpy(dtype=float)
        if v.size < SHAPIRO_MIN:
            out.append({"condition": c, "n": int(v.size), "W": float("nan"), "p": float("nan"), "normal": None})
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # scipy warns on a zero range (W = 1, p = 1)
            r = pg.normality(v, method="shapiro", alpha=ALPHA).iloc[0]
        p = _get(r, "pval", "p_val", "p-val")
        out.append({"condition": c, "n": int(v.size), "W": _get(r, "W"), "p": p,
                    "normal": bool(p >= ALPHA) if math.isfinite(p) else True})
    return out


def choose(norm: list[dict], tests: str = "auto") -> tuple[bool, str, str]:
    """(parametric, why, why in a few words): the tests' family for this measure and the reason."""
    if tests == "parametric":
        return True, "parametric by --tests parametric", "--tests parametric"
    if tests == "nonparametric":
        return False, "non-parametric by --tests nonparametric", "--tests nonparametric"
    if tests == "ordinal":
        return False, "an ordinal measure (Likert item): non-parametric", "ordinal (Likert)"
    if tests != "auto":
        raise ValueError(f"tests: {tests!r} is not one of {', '.join(TESTS)}")
    if any(r["normal"] is None for r in norm):
        return (True, f"fewer than {SHAPIRO_MIN} subjects, Shapiro–Wilk not possible: normality assumed",
                f"n < {SHAPIRO_MIN}: normal assumed")
    bad = [r for r in norm if not r["normal"]]
    if bad:
        worst = min(bad, key=lambda r: r["p"])
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        return (False, f"not normal: Shapiro–Wilk {p_is(worst['p'])} in {worst['condition']}{more}",
                f"not normal ({', '.join(r['condition'] for r in bad)})")
    return True, f"normal: Shapiro–Wilk p ≥ {ALPHA} in every condition", "normal"


def fmt_p(p: float | None) -> str:
    """A p-value as a table cell: three decimals, or "< 0.001"."""
    return "n/a" if p is None or math.isnan(p) else ("< 0.001" if p < 0.001 else f"{p:.3f}")


def p_is(p: float | None) -> str:
    """A p-value in a sentence: "p = 0.042", "p < 0.001"."""
    s = fmt_p(p)
    return f"p {s}" if s.startswith("<") else f"p = {s}"


def omnibus(w, parametric: bool) -> tuple[dict | None, str | None]:
    """RM-ANOVA (Mauchly, Greenhouse–Geisser, generalised η²) or Friedman (Kendall's W) over three
    or more conditions; (None, why) when it cannot be computed."""
    import numpy as np
    import pingouin as pg
    if w.shape[1] < 3:
        return None, None
    if w.shape[0] < 2:
        return None, "fewer than two subjects"
    long = w.reset_index().melt(id_vars="subject", var_name="condition", value_name="v")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            if parametric:
                a = pg.rm_anova(data=long, dv="v", within="condition", subject="subject", correction=True,
                                detailed=True)
            else:
                a = pg.friedman(data=long, dv="v", within="condition", subject="subject")
        except (ArithmeticError, ValueError, np.linalg.LinAlgError) as e:  # too few subjects for Mauchly's test
            return None, f"not computed with {w.shape[0]} subjects of {w.shape[1]} conditions ({str(e)[:80]})"
    r = a.iloc[0]
    if parametric:
        sph = r["sphericity"] if "sphericity" in r.index else None
        out = {"test": "RM-ANOVA", "F": _get(r, "F"), "df1": _get(r, "DF"), "df2": _get(a.iloc[1], "DF"),
               "p": _get(r, "p_unc", "p-unc"), "p_gg": _get(r, "p_GG_corr", "p-GG-corr"), "eps": _get(r, "eps"),
               "sphericity": bool(sph) if sph is not None and not (isinstance(sph, float) and math.isnan(sph)) else None,
               "W": _get(r, "W_spher", "W-spher"), "p_sphericity": _get(r, "p_spher", "p-spher"),
               "ng2": _get(r, "ng2")}
        # with sphericity violated the Greenhouse–Geisser p is the one to read
        out["p_report"] = out["p_gg"] if out["sphericity"] is False and math.isfinite(out["p_gg"]) else out["p"]
    else:
        out = {"test": "Friedman", "Q": _get(r, "Q"), "df1": _get(r, "ddof1"), "p": _get(r, "p_unc", "p-unc"),
               "kendall_w": _get(r, "W")}
        out["p_report"] = out["p"]
    if not math.isfinite(out["p"]):
        return None, "undefined (the values do not vary)"
    return out, None


def against(w, reference: str, parametric: bool, ratio: bool = True) -> list[dict]:
    """Each other condition against ``reference``, paired over the subjects: a paired t-test
    (``pingouin.ttest``) or a Wilcoxon signed-rank test (``pingouin.wilcoxon``), Cohen's d
    (``compute_effsize``, paired: the difference of the means over the root of the mean of the
    two variances, as the paper's table reads), and the p-values Bonferroni-adjusted over these
    comparisons (``pingouin.multicomp``; an undefined p is not counted in m). ``reduction`` is
    (reference − condition) / reference, for ratio-scale measures only (``ratio``)."""
    import numpy as np
    import pingouin as pg
    y = w[reference].to_numpy(dtype=float)
    rows = []
    for c in w.columns:
        if c == reference:
            continue
        x = w[c].to_numpy(dtype=float)
        ref_mean = float(y.mean())
        row = {"condition": c, "against": reference, "n": int(x.size), "difference": float(x.mean() - ref_mean),
               "test": "paired t-test" if parametric else "Wilcoxon signed-rank", "statistic": float("nan"),
               "dof": float("nan"), "p": float("nan"), "d": float("nan"), "rbc": float("nan")}
        if ratio:
            row["reduction"] = (ref_mean - float(x.mean())) / ref_mean if ref_mean else 0.0
        if x.size < 2:
            row["note"] = "fewer than two subjects"
        elif np.array_equal(x, y):
            row.update(d=0.0, note="every pair of values equal")
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                if parametric:
                    r = pg.ttest(x, y, paired=True).iloc[0]
                    row.update(statistic=_get(r, "T"), dof=_get(r, "dof"), p=_get(r, "p_val", "p-val"))
                    if math.isinf(row["statistic"]):
                        row["note"] = "every difference the same: t infinite"
                else:
                    r = pg.wilcoxon(x, y).iloc[0]
                    row.update(statistic=_get(r, "W_val", "W-val"), p=_get(r, "p_val", "p-val"), rbc=_get(r, "RBC"))
                row["d"] = float(pg.compute_effsize(x, y, paired=True, eftype="cohen"))
        row["effect"] = effect_label(row["d"])
        rows.append(row)
    ps = [r["p"] for r in rows]
    m = sum(math.isfinite(p) for p in ps)
    if m:
        _, adj = pg.multicomp(ps, method="bonf")
        for r, p in zip(rows, adj):
            r["p_bonf"] = float(p)
    for r in rows:
        r.setdefault("p_bonf", float("nan"))
        r["m"] = m
    return rows


def within(df, dv: str, conditions: list[str], reference: str, *, tests: str = "auto", drop_outliers: bool = False,
           ratio: bool = True) -> dict:
    """The whole analysis of ``dv``: over the subjects that have every condition; with
    ``drop_outliers`` a subject with an outlier in any condition leaves this measure (a paired
    design has no use for the rest of its values). With one condition, or fewer than two complete
    subjects, the summary of every value and the reason there is no test (``note``)."""
    w_all = wide(df, dv, conditions)
    out: dict = {"summary": [], "outliers": [], "normality": [], "omnibus": None, "pairs": [], "note": None}
    if w_all.shape[1] < 2:
        out["summary"] = summary(w_all)
        out["outliers"] = [{**o, "dropped": False} for o in outliers(w_all)]
        out["note"] = "one condition: no comparison"
        return out
    w = w_all.dropna()
    out["incomplete"] = sorted(map(str, set(w_all.index) - set(w.index)))
    found = outliers(w)
    drop = {o["subject"] for o in found} if drop_outliers else set()
    out["outliers"] = [{**o, "dropped": o["subject"] in drop} for o in found]
    w = w[~w.index.astype(str).isin(drop)]
    out["subjects"] = int(w.shape[0])
    if w.shape[0] < 2:
        out["summary"] = summary(w_all)
        out["note"] = (f"{w.shape[0]} subject{'s' if w.shape[0] != 1 else ''} with every condition"
                       f"{' (after dropping outliers)' if drop else ''}: no paired statistics")
        return out
    out["summary"] = summary(w)
    out["normality"] = normality(w)
    parametric, why, short = choose(out["normality"], tests)
    out.update(parametric=parametric, why=why, why_short=short)
    out["omnibus"], out["omnibus_note"] = omnibus(w, parametric)
    out["pairs"] = against(w, reference, parametric, ratio)
    return out
