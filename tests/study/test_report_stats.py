"""The report's statistics (server/study/analysis.py) against independent computations with scipy
and numpy on small known datasets: Bonferroni over the comparisons with the reference, Shapiro–Wilk
choosing between the t-test and Wilcoxon (RM-ANOVA and Friedman), box-plot outliers reported and
dropped only when asked."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

pd = pytest.importorskip("pandas")
pytest.importorskip("pingouin")

from pihr.server.study.analysis import within

CONDITIONS = ["ref", "b", "c"]


def long(values: dict[str, list[float]]):
    """condition → one value per subject (subject i is the i-th value of every condition)."""
    return pd.DataFrame([{"condition": c, "subject": f"s{i}", "v": float(x)}
                         for c, vs in values.items() for i, x in enumerate(vs)])


NORMAL = stats.norm.ppf((np.arange(10) + 0.5) / 10)  # a textbook-normal sample, deterministic
SHIFT = np.array([0.3, -0.2, 0.1, 0.4, -0.1, 0.2, 0.0, 0.5, -0.3, 0.1])


def _d_avg(x, y):
    return (x.mean() - y.mean()) / np.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2)


def test_bonferroni_multiplies_each_p_by_the_number_of_comparisons_capped_at_one():
    ref = 10 + NORMAL
    values = {"ref": ref, "b": ref + 0.8 + SHIFT, "c": ref + 0.01 * (SHIFT[::-1] - SHIFT.mean()) + 0.0003}
    out = within(long(values), "v", CONDITIONS, "ref", tests="parametric")
    pairs = {p["condition"]: p for p in out["pairs"]}
    assert set(pairs) == {"b", "c"} and {p["against"] for p in pairs.values()} == {"ref"}
    for c, p in pairs.items():
        t = stats.ttest_rel(values[c], ref)
        assert p["test"] == "paired t-test" and p["statistic"] == pytest.approx(t.statistic)
        assert p["p"] == pytest.approx(t.pvalue) and p["m"] == 2
        assert p["p_bonf"] == pytest.approx(min(1.0, 2 * t.pvalue))
        assert p["d"] == pytest.approx(_d_avg(np.asarray(values[c]), ref))
    assert pairs["b"]["p_bonf"] < 0.05 and pairs["c"]["p"] > 0.5 and pairs["c"]["p_bonf"] == 1.0  # the cap
    # the same rule for the non-parametric family
    out = within(long(values), "v", CONDITIONS, "ref", tests="nonparametric")
    for p in out["pairs"]:
        w = stats.wilcoxon(values[p["condition"]], ref)
        assert p["test"] == "Wilcoxon signed-rank" and p["p"] == pytest.approx(w.pvalue)
        assert p["p_bonf"] == pytest.approx(min(1.0, 2 * w.pvalue))


def test_shapiro_wilk_chooses_t_tests_and_rm_anova_for_normal_data():
    values = {"ref": 10 + NORMAL, "b": 10.5 + NORMAL + SHIFT, "c": 11 + NORMAL - SHIFT}
    out = within(long(values), "v", CONDITIONS, "ref")
    for r in out["normality"]:
        sw = stats.shapiro(values[r["condition"]])
        assert r["W"] == pytest.approx(sw.statistic) and r["p"] == pytest.approx(sw.pvalue) and r["normal"]
    assert out["parametric"] and out["why"].startswith("normal")
    assert out["omnibus"]["test"] == "RM-ANOVA" and {p["test"] for p in out["pairs"]} == {"paired t-test"}


def test_shapiro_wilk_chooses_wilcoxon_and_friedman_for_clearly_non_normal_data():
    skewed = np.array([0.0, 0.0, 0.1, 0.0, 0.1, 0.0, 0.0, 0.1, 0.0, 9.0])  # all but one near zero
    values = {"ref": 1 + NORMAL, "b": 2 + NORMAL + SHIFT, "c": skewed + np.arange(10) * 0.01}
    out = within(long(values), "v", CONDITIONS, "ref")
    norm = {r["condition"]: r for r in out["normality"]}
    assert stats.shapiro(values["c"]).pvalue < 0.001 and not norm["c"]["normal"] and norm["ref"]["normal"]
    assert not out["parametric"] and "not normal" in out["why"] and "in c" in out["why"]
    assert {p["test"] for p in out["pairs"]} == {"Wilcoxon signed-rank"}
    for p in out["pairs"]:
        assert p["p"] == pytest.approx(stats.wilcoxon(values[p["condition"]], values["ref"]).pvalue)
    assert out["omnibus"]["test"] == "Friedman"
    assert out["omnibus"]["p"] == pytest.approx(stats.friedmanchisquare(*values.values()).pvalue)


def test_outliers_are_reported_by_the_box_plot_rule_and_dropped_only_when_asked():
    a = 5 + NORMAL
    a[3] = 30.0  # far above the rest
    values = {"ref": a, "b": 6 + NORMAL + SHIFT}
    kept = within(long(values), "v", ["ref", "b"], "ref")
    q1, q3 = np.percentile(a, [25, 75])
    fence = (q1 - 1.5 * (q3 - q1), q3 + 1.5 * (q3 - q1))
    expect = {f"s{i}" for i, x in enumerate(a) if not fence[0] <= x <= fence[1]}
    assert {o["subject"] for o in kept["outliers"] if o["condition"] == "ref"} == expect == {"s3"}
    o = next(o for o in kept["outliers"] if o["subject"] == "s3")
    assert o["value"] == 30.0 and (o["low"], o["high"]) == pytest.approx(fence) and not o["dropped"]
    assert kept["subjects"] == 10 and kept["pairs"][0]["n"] == 10
    dropped = within(long(values), "v", ["ref", "b"], "ref", drop_outliers=True)
    assert all(o["dropped"] for o in dropped["outliers"]) and dropped["subjects"] == 9
    assert {s["n"] for s in dropped["summary"]} == {9}
    x, y = np.delete(values["b"], 3), np.delete(a, 3)
    assert dropped["pairs"][0]["p"] == pytest.approx(stats.ttest_rel(x, y).pvalue)


def test_too_few_subjects_or_equal_values_give_no_test_but_say_why():
    few = within(long({"ref": [1.0], "b": [2.0]}), "v", ["ref", "b"], "ref")
    assert few["pairs"] == [] and "no paired statistics" in few["note"]
    equal = within(long({"ref": [1.0, 2.0, 3.0, 4.0], "b": [1.0, 2.0, 3.0, 4.0]}), "v", ["ref", "b"], "ref")
    p = equal["pairs"][0]
    assert np.isnan(p["p"]) and p["note"] == "every pair of values equal" and p["d"] == 0.0 and p["m"] == 0
