"""`pihr export` (a session log as CSV) and `pihr report` (the paper's kind of tables, from logs and
simulator JSON): the figures are checked against independent computations."""

from __future__ import annotations

import csv
import json
import sqlite3

import numpy as np
import pytest
from scipy import stats

from pihr.server.cli import main
from pihr.server.engine import PRESETS
from pihr.server.study.export import EVENT_COLUMNS, INTERACTION_COLUMNS, POSE_COLUMNS, USER_COLUMNS
from pihr.server.study.report import analyse, effect_label, load_runs
from pihr.server.study.simulator.runner import GeneratedScene, RunConfig, run_many


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--speed", "80", "--rate", "30", "--db", str(d / "demo.db"), "--json",
                 str(d / "demo.json")]) == 0
    return d


def _csv(path):
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def test_export_writes_every_record_with_its_documented_columns(demo_log, tmp_path, capsys):
    db = demo_log / "demo.db"
    assert main(["export", str(db), "--out", str(tmp_path)]) == 0
    con = sqlite3.connect(db)
    for name, columns, table in (("events.csv", EVENT_COLUMNS, "events"), ("poses.csv", POSE_COLUMNS, "poses"),
                                 ("interactions.csv", INTERACTION_COLUMNS, "interactions")):
        header, rows = _csv(tmp_path / name)
        assert tuple(header) == columns
        assert len(rows) == con.execute(f"SELECT count(*) FROM {table}").fetchone()[0] > 0
    # the interactions are the live run's decisions, resets included
    live = json.loads((demo_log / "demo.json").read_text())["runs"][0]
    header, rows = _csv(tmp_path / "interactions.csv")
    col = {c: i for i, c in enumerate(header)}
    got = [[r[col["phase"]], r[col["object"]], r[col["prop"]], r[col["needs_reset"]] == "True"] for r in rows]
    assert got == live["decisions"]
    assert all(float(r[col["theta_deg"]]) >= 0 and float(r[col["gain"]]) > 0 for r in rows)
    # a reset redirection says whether it was still over the thresholds from the reset point
    assert all((r[col["over_from_reset"]] in ("True", "False")) == (r[col["needs_reset"]] == "True") for r in rows)
    header, rows = _csv(tmp_path / "users.csv")
    assert tuple(header) == USER_COLUMNS
    assert sum(int(r[3]) for r in rows) == live["resets"] and sum(int(r[2]) for r in rows) == live["redirections"]
    header, rows = _csv(tmp_path / "meta.csv")
    keys = {r[0] for r in rows}
    assert {"scene", "method", "strategy", "mode"} <= keys and not any("token" in k for k in keys)  # never the secrets
    assert not any("token" in v.lower() for r in rows for v in r[1:])
    # a pandas user reads them as they are
    pd = pytest.importorskip("pandas")
    poses = pd.read_csv(tmp_path / "poses.csv")
    assert poses["x"].dtype.kind == "f" and poses["seq"].dtype.kind == "i"
    inter = pd.read_csv(tmp_path / "interactions.csv")
    assert inter["needs_reset"].dtype == bool


def test_export_refuses_what_is_not_a_log(tmp_path, capsys):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not sqlite at all" * 10)
    assert main(["export", str(junk), "--out", str(tmp_path / "o")]) == 2
    assert "not a pihr session log" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "missing.db"), "--out", str(tmp_path / "o")]) == 2
    other = tmp_path / "other.db"
    sqlite3.connect(other).execute("CREATE TABLE x (a)")
    assert main(["export", str(other), "--out", str(tmp_path / "o")]) == 2


@pytest.fixture(scope="module")
def sim_json(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    runs = run_many(GeneratedScene("U", 8, PRESETS["T2"]), [RunConfig("pihr"), RunConfig("cc1"), RunConfig("cc2")],
                    range(6), workers=1, progress=False)
    path = d / "sim.json"
    path.write_text(json.dumps({"runs": runs}))
    return path, runs


def test_report_figures_match_independent_computations(sim_json):
    path, runs = sim_json
    result = analyse(load_runs([path]))
    assert result["conditions"] == ["pihr", "cc1", "cc2"] and result["subjects"] == 6
    assert result["source"] == "simulated" and result["reference"] == "pihr"
    by = {m: np.array([r["reset_rate"] for r in sorted((r for r in runs if r["method"] == m), key=lambda r: r["seed"])])
          for m in ("pihr", "cc1", "cc2")}
    m = result["metrics"]["reset_rate"]
    for s in m["summary"]:
        assert s["mean"] == pytest.approx(by[s["condition"]].mean())
        assert s["sd"] == pytest.approx(by[s["condition"]].std(ddof=1))
    # only the comparisons with the reference (the first condition), by the test Shapiro–Wilk chose
    pairs = {(p["condition"], p["against"]): p for p in m["pairs"]}
    assert set(pairs) == {("cc1", "pihr"), ("cc2", "pihr")}
    test = stats.ttest_rel if m["parametric"] else stats.wilcoxon
    for (a, b), p in pairs.items():
        assert p["reduction"] == pytest.approx((by[b].mean() - by[a].mean()) / by[b].mean())
        assert p["p"] == pytest.approx(test(by[a], by[b]).pvalue) and p["p_bonf"] == pytest.approx(min(1, 2 * p["p"]))
    # forced parametric: the paired t-tests and the ANOVA, checked by hand
    m = analyse(load_runs([path]), tests="parametric")["metrics"]["reset_rate"]
    for p in m["pairs"]:
        a, b = p["condition"], p["against"]
        t = stats.ttest_rel(by[a], by[b])
        assert p["statistic"] == pytest.approx(t.statistic) and p["p"] == pytest.approx(t.pvalue)
        d_avg = (by[a].mean() - by[b].mean()) / np.sqrt((by[a].var(ddof=1) + by[b].var(ddof=1)) / 2)
        assert p["d"] == pytest.approx(d_avg) and p["effect"] == effect_label(p["d"])
    # the ANOVA's F from the sums of squares of a one-way repeated-measures design
    y = np.stack([by[c] for c in ("pihr", "cc1", "cc2")], axis=1)  # subjects × conditions
    n, k = y.shape
    grand = y.mean()
    ss_cond = n * ((y.mean(axis=0) - grand) ** 2).sum()
    ss_subj = k * ((y.mean(axis=1) - grand) ** 2).sum()
    ss_err = ((y - grand) ** 2).sum() - ss_cond - ss_subj
    f = (ss_cond / (k - 1)) / (ss_err / ((k - 1) * (n - 1)))
    a = m["omnibus"]
    assert a["test"] == "RM-ANOVA"
    assert a["F"] == pytest.approx(f) and (a["df1"], a["df2"]) == (k - 1, (k - 1) * (n - 1))
    assert 1 / (k - 1) - 1e-9 <= a["eps"] <= 1 + 1e-9 and 0 <= a["p_gg"] <= 1
    assert a["p_gg"] >= a["p"] - 1e-12  # the correction can only make p larger
    assert isinstance(a["sphericity"], bool) and 0 < a["W"] <= 1


@pytest.mark.parametrize("d,label", [(2.01, "Huge"), (2.0, "Very Large"), (1.21, "Very Large"), (0.81, "Large"),
                                     (0.51, "Medium"), (-0.3, "Small"), (0.05, "Very Small"), (0.005, "Negligible")])
def test_effect_labels_are_the_paper_s(d, label):
    assert effect_label(d) == label


def test_report_writes_markdown_csv_and_box_plots(sim_json, demo_log, tmp_path, capsys):
    path, _ = sim_json
    assert main(["report", str(path), "--out", str(tmp_path), "--title", "U at T2", "--tests", "parametric"]) == 0
    md = (tmp_path / "report.md").read_text()
    assert md.startswith("# U at T2") and "Repeated-measures ANOVA" in md and "Greenhouse" in md
    for title in ("Reset rate", "Hand distance per move (m)", "Task completion time (s)"):
        assert f"### {title}" in md
    header, rows = _csv(tmp_path / "pairs.csv")
    # reset rate, distance, time and the post-reset rate, each against the reference; no gap for single-user runs
    assert header[:4] == ["source", "metric", "condition", "against"] and len(rows) == 4 * 2
    assert "reset_rate_gap" not in {r[1] for r in rows} and {r[3] for r in rows} == {"pihr"}
    header, rows = _csv(tmp_path / "omnibus.csv")
    assert len(rows) == 4 and "eps" in header and {r[2] for r in rows} == {"RM-ANOVA"}
    assert (tmp_path / "boxplots-simulated.png").stat().st_size > 10_000
    # a session log is a run too: the demo's log, one session
    out2 = tmp_path / "logs"
    assert main(["report", str(demo_log / "demo.db"), "--out", str(out2)]) == 0
    md2 = (out2 / "report.md").read_text()
    assert "pihr/weighted" in md2 and "ANOVA" not in md2 and "one session: no statistics" in md2


def test_report_refuses_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["report", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "no 'runs' list" in capsys.readouterr().err
    dup = tmp_path / "dup.json"
    r = {"method": "pihr", "seed": 1, "reset_rate": 0.4, "hand_distance_per_move_m": 2.0, "completion_time_s": 100.0}
    dup.write_text(json.dumps({"runs": [r, r]}))
    assert main(["report", str(dup), "--out", str(tmp_path / "o")]) == 2
    assert "twice" in capsys.readouterr().err


def test_equal_conditions_give_no_test_and_valid_json(tmp_path):
    runs = [{"method": m, "seed": s, "reset_rate": 0.0, "hand_distance_per_move_m": 2.0 + s,
             "completion_time_s": 100.0 + s} for m in ("a", "b", "c") for s in range(4)]
    path = tmp_path / "eq.json"
    path.write_text(json.dumps({"runs": runs}))
    assert main(["report", str(path), "--out", str(tmp_path / "o")]) == 0
    doc = json.loads((tmp_path / "o" / "report.json").read_text())  # strict JSON: no NaN
    pair = doc["sections"][0]["metrics"]["reset_rate"]["pairs"][0]
    assert pair["p"] is None and pair["d"] == 0.0 and pair["effect"] == "Negligible"
    assert "n/a" in (tmp_path / "o" / "report.md").read_text()


def test_export_takes_any_file_name(demo_log, tmp_path):
    import shutil
    odd = tmp_path / "run #1 ?x%.db"
    shutil.copy(demo_log / "demo.db", odd)
    counts = __import__("pihr.server.study.export", fromlist=["export"]).export(odd, tmp_path / "out")
    assert counts["interactions.csv"] > 0
    # nothing written beside the log but its own WAL files (the '#' and '?' were once a URI's)
    assert {p.name for p in tmp_path.iterdir()} - {"out"} <= {odd.name, odd.name + "-wal", odd.name + "-shm"}
