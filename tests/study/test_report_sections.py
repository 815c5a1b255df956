"""`pihr report`'s sections (issue 18, item 4): live sessions and simulated runs apart unless
--pool, live runs paired by participant, comparisons against one reference, per-user figures and
the fairness gap, the one-session and one-condition sentences, figures as PNG and SVG. The logs
are small synthetic ones written by the server's own EventLog: no server runs."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from pihr.server.cli import main
from pihr.server.store.eventlog import EventLog

pytest.importorskip("pingouin")


def user_stats(redirections: int, resets: int, hand: float, moves: int = 4, t0: float = 0.0, t1: float = 60.0) -> dict:
    """A user's counters as the session keeps them (server/session/figures.py new_stats)."""
    return {"moves": moves, "redirections": redirections, "resets": resets, "post_reset_over": 0,
            "hand_distance": hand, "first_t": t0, "last_t": t1}


def live_log(path: Path, method: str, participant: str | None, users: dict[str, dict], scene: str = "lab") -> Path:
    """A finished session log: the meta ``pihr serve`` writes (with ``participant`` when given) and
    a last session state holding each user's counters."""
    log = EventLog(path)
    meta = {"scene": scene, "method": method, "strategy": "equivalent", "mode": "script"}
    if participant is not None:
        meta["participant"] = participant
    log.set_meta(meta)
    uid = next(iter(users))
    log.commit(1.0, [(uid, "join", {"user": uid})], state={"users": {u: {"stats": s} for u, s in users.items()}})
    log.close()
    return path


def sim_json(path: Path, runs: list[dict]) -> Path:
    path.write_text(json.dumps({"runs": runs}))
    return path


def sim_run(method: str, seed: int, reset_rate: float, hand: float = 2.0, time: float = 100.0, **extra) -> dict:
    return {"method": method, "seed": seed, "reset_rate": reset_rate, "hand_distance_per_move_m": hand,
            "completion_time_s": time, **extra}


def rows(path: Path) -> list[dict]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# two conditions × three participants live; the same two conditions × four seeds simulated, far apart
LIVE_RATES = {("pihr", "P01"): 0.25, ("pihr", "P02"): 0.5, ("pihr", "P03"): 0.375,
              ("cc1", "P01"): 0.5, ("cc1", "P02"): 0.75, ("cc1", "P03"): 0.625}


@pytest.fixture()
def mixed(tmp_path):
    logs = [live_log(tmp_path / f"{p}-{m}.db", m, p, {"u1": user_stats(8, int(rate * 8), 10.0 + i)})
            for i, ((m, p), rate) in enumerate(LIVE_RATES.items())]
    sim = sim_json(tmp_path / "sim.json", [sim_run(m, s, 0.1 * s + (0.3 if m == "cc1" else 0.0) + 0.01 * s * s)
                                           for m in ("pihr", "cc1") for s in range(4)])
    return logs, sim


def test_live_and_simulated_runs_get_a_section_each_and_are_never_pooled_silently(mixed, tmp_path, capsys):
    logs, sim = mixed
    out = tmp_path / "apart"
    assert main(["report", *map(str, logs), str(sim), "--out", str(out)]) == 0
    doc = json.loads((out / "report.json").read_text())
    assert [s["source"] for s in doc["sections"]] == ["live", "simulated"]
    live, simulated = doc["sections"]
    assert (live["runs"], live["subjects"], simulated["runs"], simulated["subjects"]) == (6, 3, 8, 4)
    md = (out / "report.md").read_text()
    assert "## Live sessions (session logs)" in md and "## Simulated runs" in md and "pooled" not in md.lower()
    # the live means are the logs' reset rates alone
    summary = [r for r in rows(out / "summary.csv") if r["metric"] == "reset_rate"]
    assert {r["source"] for r in summary} == {"live", "simulated"}
    live_pihr = next(r for r in summary if r["source"] == "live" and r["condition"] == "pihr")
    assert float(live_pihr["mean"]) == pytest.approx((0.25 + 0.5 + 0.375) / 3) and live_pihr["n"] == "3"
    assert {f.name for f in out.glob("boxplots-*")} == {"boxplots-live.png", "boxplots-live.svg",
                                                         "boxplots-simulated.png", "boxplots-simulated.svg"}
    # pooled on purpose: one section, said in the header, live and simulated subjects kept distinct
    out = tmp_path / "pooled"
    assert main(["report", *map(str, logs), str(sim), "--out", str(out), "--pool"]) == 0
    doc = json.loads((out / "report.json").read_text())
    assert [s["source"] for s in doc["sections"]] == ["pooled"] and doc["pooled"] is True
    assert doc["sections"][0]["subjects"] == 3 + 4
    md = (out / "report.md").read_text()
    assert "Pooled on purpose (--pool)" in md.split("\n## ")[0]  # in the header, before any section
    summary = [r for r in rows(out / "summary.csv") if r["metric"] == "reset_rate"]
    assert {r["source"] for r in summary} == {"pooled"} and {r["n"] for r in summary} == {"7"}


def test_live_runs_pair_by_participant_and_one_scene_serves_everyone(mixed, tmp_path):
    from pihr.server.study.report import analyse, load_runs
    logs, _ = mixed
    runs = load_runs(logs)
    assert {r["subject"] for r in runs} == {"P01", "P02", "P03"} and {r["source"] for r in runs} == {"live"}
    s = analyse(runs)
    assert s["subjects"] == 3 and s["paired_by"] == ["participants"] and not s["warnings"]
    pair = s["metrics"]["reset_rate"]["pairs"][0]
    # the paired difference is per participant: cc1 − pihr is 0.25 for each
    assert pair["condition"] == "cc1" and pair["difference"] == pytest.approx(0.25)


def test_a_log_without_participant_pairs_by_scene_with_one_warning_line(tmp_path):
    logs = [live_log(tmp_path / f"{s}-{m}.db", m, None, {"u1": user_stats(8, r, 10.0)}, scene=s)
            for m, rates in (("pihr", (2, 3, 1)), ("cc1", (4, 5, 4))) for s, r in zip(("s1", "s2", "s3"), rates)]
    out = tmp_path / "o"
    assert main(["report", *map(str, logs), "--out", str(out)]) == 0
    doc = json.loads((out / "report.json").read_text())
    assert doc["sections"][0]["subjects"] == 3
    md = (out / "report.md").read_text()
    warnings = [line for line in md.splitlines() if line.startswith("Warning:")]
    assert len(warnings) == 1 and "6 session logs have no participant" in warnings[0]
    assert "paired by the scene's name" in warnings[0]


def test_a_participant_twice_in_one_condition_is_an_error_naming_both_logs(tmp_path, capsys):
    a = live_log(tmp_path / "a.db", "pihr", "P01", {"u1": user_stats(8, 2, 10.0)})
    b = live_log(tmp_path / "b.db", "pihr", "P01", {"u1": user_stats(8, 3, 10.0)})
    assert main(["report", str(a), str(b), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'P01' twice" in err and str(a) in err and str(b) in err


def test_against_gives_only_the_comparisons_with_the_reference(tmp_path, capsys):
    sim = sim_json(tmp_path / "s.json", [sim_run(m, s, 0.1 * s + 0.2 * i + 0.02 * s * s * i, hand=2.0 + s + 0.3 * i * s,
                                                 time=100.0 + 3 * s + i * (s % 2))
                                         for i, m in enumerate(("a", "b", "c")) for s in range(5)])
    assert main(["report", str(sim), "--out", str(tmp_path / "o"), "--against", "b"]) == 0
    pairs = [r for r in rows(tmp_path / "o" / "pairs.csv")]
    assert pairs and {r["against"] for r in pairs} == {"b"} and {r["condition"] for r in pairs} == {"a", "c"}
    assert {r["m"] for r in pairs} == {"2"} and len(pairs) == 2 * 3  # three metrics, two comparisons each
    # the default reference is the first condition given
    assert main(["report", str(sim), "--out", str(tmp_path / "d")]) == 0
    assert {r["against"] for r in rows(tmp_path / "d" / "pairs.csv")} == {"a"}
    capsys.readouterr()
    assert main(["report", str(sim), "--out", str(tmp_path / "x"), "--against", "zz"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--against 'zz': no such condition" in err and "a, b, c" in err


def test_two_user_runs_have_a_per_user_table_with_the_fairness_gap(tmp_path):
    # u1 and u2 reset rates per (condition, seed); the gap is max − min in each run
    rates = {("pihr", 0): (0.2, 0.3), ("pihr", 1): (0.4, 0.1), ("pihr", 2): (0.25, 0.25),
             ("cc1", 0): (0.5, 0.2), ("cc1", 1): (0.6, 0.5), ("cc1", 2): (0.3, 0.6)}
    runs = [sim_run(m, s, sum(r) / 2, reset_rate_gap=abs(r[0] - r[1]),
                    users={"u1": {"reset_rate": r[0], "hand_distance_m": 10.0 + s, "hand_distance_per_move_m": 2.5},
                           "u2": {"reset_rate": r[1], "hand_distance_m": 20.0 + s, "hand_distance_per_move_m": 5.0}})
            for (m, s), r in rates.items()]
    out = tmp_path / "o"
    assert main(["report", str(sim_json(tmp_path / "two.json", runs)), "--out", str(out)]) == 0
    fair = {r["condition"]: r for r in rows(out / "fairness.csv")}
    assert float(fair["pihr"]["gap_mean"]) == pytest.approx((0.1 + 0.3 + 0.0) / 3)
    assert float(fair["cc1"]["gap_mean"]) == pytest.approx((0.3 + 0.1 + 0.3) / 3)
    assert float(fair["cc1"]["gap_max"]) == pytest.approx(0.3) and fair["pihr"]["runs"] == "3"
    per = {(r["condition"], r["user"]): r for r in rows(out / "per_user.csv")}
    assert float(per[("cc1", "u1")]["reset_rate"]) == pytest.approx((0.5 + 0.6 + 0.3) / 3)
    assert float(per[("pihr", "u2")]["hand_distance_m"]) == pytest.approx(21.0)
    md = (out / "report.md").read_text()
    assert "### Per user" in md and "### Fairness gap" in md
    # single-user runs have neither
    single = [sim_run(m, s, 0.1 * s + (m == "b")) for m in "ab" for s in range(3)]
    assert main(["report", str(sim_json(tmp_path / "one.json", single)), "--out", str(tmp_path / "p")]) == 0
    assert "Fairness gap" not in (tmp_path / "p" / "report.md").read_text()
    assert not (tmp_path / "p" / "fairness.csv").exists()


def test_one_session_and_one_condition_get_a_sentence_not_empty_tables(tmp_path):
    log = live_log(tmp_path / "one.db", "pihr", "P01", {"u1": user_stats(8, 2, 10.0)})
    assert main(["report", str(log), "--out", str(tmp_path / "a")]) == 0
    md = (tmp_path / "a" / "report.md").read_text()
    assert "one session: no statistics" in md and "| condition |" not in md
    assert "reset rate 0.250" in md  # its own figures, said in the sentence
    one = sim_json(tmp_path / "c.json", [sim_run("pihr", s, 0.1 * s) for s in range(4)])
    assert main(["report", str(one), "--out", str(tmp_path / "b")]) == 0
    md = (tmp_path / "b" / "report.md").read_text()
    assert "one condition: no comparison" in md and "| against |" not in md and "| condition | against |" not in md
    assert md.count("one condition: no comparison") == 1
    assert rows(tmp_path / "b" / "pairs.csv") == [] and len(rows(tmp_path / "b" / "summary.csv")) == 3


def test_figures_are_written_as_png_and_svg(tmp_path):
    sim = sim_json(tmp_path / "s.json", [sim_run(m, s, 0.1 * s + (m == "b") * 0.2) for m in "ab" for s in range(4)])
    assert main(["report", str(sim), "--out", str(tmp_path / "o")]) == 0
    png, svg = tmp_path / "o" / "boxplots-simulated.png", tmp_path / "o" / "boxplots-simulated.svg"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    root = ET.parse(svg).getroot()
    assert root.tag.endswith("svg") and len(list(root.iter())) > 100
    md = (tmp_path / "o" / "report.md").read_text()
    assert "(boxplots-simulated.png)" in md
