"""`pihr report --questionnaire` (issue 18, item 4): the NASA-TLX and usability answers checked
(one line naming file, row and column), complemented as asked, analysed like the run metrics (the
Likert items always non-parametric) and drawn as the paper's Figs. 9–10, PNG and SVG."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from pihr.server.cli import main

pytest.importorskip("pingouin")

TEMPLATE = Path(__file__).resolve().parents[2] / "docs" / "questionnaire-template.csv"
HEADER = ("participant,condition,mental,physical,temporal,performance,effort,frustration,"
          "intuitiveness,efficiency,accuracy,naturalness,satisfaction,easiness")


def answers(rows: list[str], header: str = HEADER) -> str:
    """A questionnaire file: a comment line (row 1), the header (row 2), the answers from row 3."""
    return "\n".join(["# answers of a small study", header, *rows]) + "\n"


GOOD = ["P01,pihr,20,30,25,15,20,10,7,6,6,7,6,7", "P01,cc1,50,55,40,45,50,40,4,5,4,3,4,5",
        "P02,pihr,25,35,20,20,30,15,6,6,7,6,7,6", "P02,cc1,60,50,45,50,55,45,3,4,5,4,3,4"]


def _run(capsys, *argv) -> tuple[int, str]:
    capsys.readouterr()
    rc = main(list(map(str, argv)))
    return rc, capsys.readouterr().err.strip()


def _rows(path: Path) -> list[dict]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("text,expect", [
    (answers(GOOD, HEADER.replace(",effort", "")), "row 2 (header): no column 'effort'"),
    (answers([GOOD[0], GOOD[1].replace(",50,55,", ",120,55,", 1), *GOOD[2:]]),
     "row 4, column mental: 120 is out of range 0–100"),
    (answers([GOOD[0].replace(",20,30,", ",-5,30,", 1), *GOOD[1:]]), "row 3, column mental: -5 is out of range"),
    (answers([*GOOD[:3], GOOD[3][:-1] + "4.5"]), "row 6, column easiness: 4.5 is not an integer 1–7"),
    (answers([*GOOD[:3], GOOD[3][:-1] + "8"]), "row 6, column easiness: 8 is not an integer 1–7"),
    (answers([GOOD[0].replace(",7,6,6,", ",x,6,6,", 1), *GOOD[1:]]), "row 3, column intuitiveness: 'x' is not a number"),
    (answers([GOOD[0].replace(",20,30,", ",,30,", 1), *GOOD[1:]]), "row 3, column mental: empty"),
    (answers(GOOD[:3]), "row 5, column condition: participant 'P02' has no row for 'cc1'"),
    (answers([*GOOD, GOOD[2]]), "row 7, column condition: participant 'P02' has condition 'pihr' already (row 5)"),
    (answers([GOOD[0].rsplit(",", 1)[0], *GOOD[1:]]), "row 3: 13 cells, the header (row 2) has 14"),
    (answers([]), "no rows of answers"),
    (answers([GOOD[0][3:], *GOOD[1:]]), "row 3, column participant: not a name"),
])
def test_a_bad_questionnaire_is_one_line_naming_file_row_and_column(tmp_path, capsys, text, expect):
    path = tmp_path / "q.csv"
    path.write_text(text, encoding="utf-8")
    rc, err = _run(capsys, "report", "--questionnaire", path, "--out", tmp_path / "o")
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"{path}: " in err and expect in err, err
    assert not (tmp_path / "o").exists()  # nothing written from a bad file


def test_the_template_is_analysed_like_the_paper_with_figures_9_and_10(tmp_path, capsys):
    out = tmp_path / "o"
    rc, err = _run(capsys, "report", "--questionnaire", TEMPLATE, "--out", out)
    assert rc == 0, err
    doc = json.loads((out / "report.json").read_text())
    q = doc["questionnaire"]
    assert q["conditions"] == ["pihr", "cc1", "cc2"] and q["participants"] == 4 and q["reference"] == "pihr"
    # the Likert items are ordinal: Wilcoxon and Friedman, whatever Shapiro–Wilk says
    for item in ("intuitiveness", "efficiency", "accuracy", "naturalness", "satisfaction", "easiness"):
        m = q["measures"][item]
        assert {p["test"] for p in m["pairs"]} == {"Wilcoxon signed-rank"} and m["omnibus"]["test"] == "Friedman"
    # the raw TLX is the mean of the six scales of each answer
    with TEMPLATE.open(newline="") as f:
        rows = [r for r in csv.DictReader(line for line in f if not line.startswith("#"))]
    scales = ("mental", "physical", "temporal", "performance", "effort", "frustration")
    raw = np.mean([[float(r[s]) for s in scales] for r in rows if r["condition"] == "cc2"], axis=1)
    summary = {(r["metric"], r["condition"]): r for r in _rows(out / "summary.csv") if r["source"] == "questionnaire"}
    assert float(summary[("tlx_raw", "cc2")]["mean"]) == pytest.approx(raw.mean())
    for stem in ("questionnaire-tlx", "questionnaire-usability"):
        assert (out / f"{stem}.png").read_bytes()[:4] == b"\x89PNG" and (out / f"{stem}.svg").read_text().count("<svg")
    md = (out / "report.md").read_text()
    assert "## Questionnaires" in md and "### Usability: Easiness" in md and "(questionnaire-usability.png)" in md


def test_complemented_columns_are_read_the_other_way_round(tmp_path, capsys):
    path = tmp_path / "q.csv"
    path.write_text(answers(GOOD), encoding="utf-8")
    rc, err = _run(capsys, "report", "--questionnaire", path, "--out", tmp_path / "o", "--complement",
                   "performance,easiness", "--tests", "parametric")
    assert rc == 0, err
    q = json.loads((tmp_path / "o" / "report.json").read_text())["questionnaire"]
    assert q["complemented"] == ["performance", "easiness"]
    perf = {s["condition"]: s["mean"] for s in q["measures"]["performance"]["summary"]}
    assert perf == pytest.approx({"pihr": 100 - (15 + 20) / 2, "cc1": 100 - (45 + 50) / 2})
    easy = {s["condition"]: s["mean"] for s in q["measures"]["easiness"]["summary"]}
    assert easy == pytest.approx({"pihr": 8 - (7 + 6) / 2, "cc1": 8 - (5 + 4) / 2})
    # --tests parametric forces the TLX scales, never the Likert items
    assert q["measures"]["mental"]["pairs"][0]["test"] == "paired t-test"
    assert q["measures"]["easiness"]["pairs"][0]["test"] == "Wilcoxon signed-rank"
    rc, err = _run(capsys, "report", "--questionnaire", path, "--out", tmp_path / "x", "--complement", "fun")
    assert rc == 2 and "--complement 'fun': not a questionnaire scale or item" in err


def test_a_questionnaire_beside_runs_is_its_own_section(tmp_path, capsys):
    sim = tmp_path / "s.json"
    sim.write_text(json.dumps({"runs": [{"method": m, "seed": s, "reset_rate": 0.1 * s + (m == "cc1") * 0.2}
                                        for m in ("pihr", "cc1") for s in range(4)]}))
    q = tmp_path / "q.csv"
    q.write_text(answers(GOOD), encoding="utf-8")
    rc, err = _run(capsys, "report", sim, "--questionnaire", q, "--out", tmp_path / "o", "--against", "cc1")
    assert rc == 0, err
    doc = json.loads((tmp_path / "o" / "report.json").read_text())
    assert [s["source"] for s in doc["sections"]] == ["simulated"] and doc["questionnaire"]["reference"] == "cc1"
    sources = {r["source"] for r in _rows(tmp_path / "o" / "pairs.csv")}
    assert sources == {"simulated", "questionnaire"}
