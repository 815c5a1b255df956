"""The speed-against-accuracy benchmarks, run small: they finish, their figures are well formed,
and their own logic (the front, the fitted exponent, the failure rule) is right."""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest

from tests.support.stockfish import needs_stockfish


def _bench(name: str):
    return importlib.import_module(f"pihr.bench.{name}")


def test_the_pareto_front_is_the_set_no_point_beats_on_both():
    pareto = _bench("pareto")
    xs = [1.0, 2.0, 3.0, 1.5, 2.5, 0.5, 3.0]
    ys = [0.5, 0.4, 0.3, 0.6, 0.45, 0.9, 0.3]
    front = pareto.pareto_front(xs, ys)
    assert front == [5, 0, 1, 2, 6] or front == [5, 0, 1, 6, 2]  # by x; (3.0, 0.3) twice: neither beats the other
    assert set(pareto.pareto_front([3.0, 3.0], [0.3, 0.3])) == {0, 1}
    rng = np.random.default_rng(0)
    xs, ys = rng.uniform(size=40), rng.uniform(size=40)
    front = set(pareto.pareto_front(list(xs), list(ys)))
    for i in range(40):
        dominated = any(xs[j] <= xs[i] and ys[j] <= ys[i] and (xs[j] < xs[i] or ys[j] < ys[i]) for j in range(40))
        assert (i in front) == (not dominated)


def test_a_small_pareto_run_has_every_setting_and_a_chart(tmp_path):
    pareto = _bench("pareto")
    doc = pareto.run(seeds=2, moves=4, workers=1)
    labels = [p["label"] for p in doc["points"]]
    assert labels[:2] == ["CC1", "CC2"] and len(labels) == len(set(labels)) == 2 + 5 + 6 + 6 + 5 + 1 + 3 + 3
    assert {"Expected", "Look-ahead k=1", "Look-ahead k=3", "Look-ahead k=3 beam 2"} <= set(labels)
    for p in doc["points"]:
        assert 0.0 <= p["reset_rate"] <= 1.0 and 0 < p["decision_ms_p50"] <= p["decision_ms_p99"]
        assert p["decisions"] == 2 * 2 * 4
    assert doc["front"] and all(p["on_front"] == (p["label"] in doc["front"]) for p in doc["points"])
    pareto.chart(doc, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_scaling_fits_the_growth_exponent_and_times_every_size(tmp_path):
    scaling = _bench("scaling")
    ns = np.array([10, 20, 50, 100, 200])
    assert scaling.exponent(ns, 0.01 * ns ** 1.5) == pytest.approx(1.5)
    assert scaling.exponent(ns, np.full(5, 3.0)) == pytest.approx(0.0, abs=1e-12)
    row = scaling.time_decisions("pihr", 20, 4, decisions=3, seed=1)
    assert row["objects"] == 20 and row["props"] == 4 and row["decisions"] == 6 and row["p50_ms"] > 0
    for method in ("expected", "lookahead2"):
        row = scaling.time_decisions(method, 12, 3, decisions=1, seed=2)
        assert row["decisions"] == 2 and row["first_select_ms"] > 0 and row["first_place_ms"] > 0
        assert row["warm_up_ms"] > 0 and 0 < row["p50_ms"] <= row["p99_ms"] <= row["max_ms"]


def test_scaling_covers_every_method_with_exponents_cold_apart_and_a_json(tmp_path, monkeypatch):
    scaling = _bench("scaling")
    assert set(scaling.METHODS) == {"pihr", "cc1", "cc2", "expected", "lookahead1", "lookahead2", "lookahead3"}
    assert max(scaling.OBJECTS) == max(scaling.QUICK_OBJECTS) == 200
    monkeypatch.setattr(scaling, "TARGET", (20, 4))  # a small "target" keeps the test short
    path = tmp_path / "s" / "scaling.json"
    assert scaling.main(["--quick", "--decisions", "1", "--methods", "pihr,cc1,lookahead1", "--cold-runs", "0",
                         "--json", str(path), "--no-chart"]) == 0
    doc = json.loads(path.read_text())
    assert doc["quick"] and doc["baseline"] == "pihr" and "cold" not in doc
    assert set(doc["exponents"]) == {"pihr", "cc1", "lookahead1"}
    for fits in doc["exponents"].values():
        assert set(fits) == {"objects", "props"} and all(set(f) == {"p50", "p99"} for f in fits.values())
    sweeps = {(r["method"], r["sweep"]) for r in doc["rows"]}
    assert len(doc["rows"]) == 3 * (len(scaling.QUICK_OBJECTS) + len(scaling.QUICK_PROPS) + 1) and len(sweeps) == 9
    assert doc["target"]["pihr"]["p99_vs_pihr"] == 1.0
    assert doc["target"]["cc1"]["p50_vs_pihr"] == doc["target"]["cc1"]["p50_ms"] / doc["target"]["pihr"]["p50_ms"]
    assert all("first_place_ms" in t and "warm_up_ms" in t for t in doc["target"].values())
    assert doc["command"].startswith("python bench/scaling.py --quick")
    cold, warmed = scaling.first_after_start("cc2", False, 0), scaling.first_after_start("cc2", True, 0)
    assert cold["warm_up_ms"] is None and warmed["warm_up_ms"] > 0
    assert cold["select_ms"] > 0 and cold["place_ms"] > 0 and warmed["place_ms"] > 0


def test_a_slice_of_the_stability_sweep_finishes_legal_and_finite(tmp_path):
    stability = _bench("stability")
    doc = stability.run(seeds=1, moves=4, workers=1, job_timeout=60, decision_bound=1000)
    assert doc["problems"] == []  # no exception, no NaN, no hang, no illegal or over-long decision
    assert len(doc["cells"]) == len(stability.cells())
    for row in doc["cells"]:
        cc1 = row["cc1"]["mean"]
        for m in stability.METHODS:
            r = row[m]
            assert r["runs"] + r["infeasible"] == 1
            if r["mean"] is not None:
                assert 0.0 <= r["mean"] <= 1.0
                assert r["fails"] == (r["mean"] >= 0.9 or (m != "cc1" and r["mean"] > cc1 + 1e-12))
    stability.chart(doc, tmp_path / "s.png")
    assert (tmp_path / "s.png").exists() and (tmp_path / "s-sweeps.png").exists()


def test_an_illegal_decision_is_caught_by_the_checks():
    from pihr.server.scenes.scenario import generate
    from pihr.server.study.simulator.runner import IllegalDecision, RunConfig, run_one

    spec = generate("U", 0, 3)

    class Off:  # a planner that puts the prop off the table
        def __init__(self, inner):
            self.inner, self.name, self.settings = inner, inner.name, inner.settings
            self.uses_upcoming, self.horizon = inner.uses_upcoming, inner.horizon

        def select(self, *a, **k):
            return self.inner.select(*a, **k)

        def place(self, *a, **k):
            d = self.inner.place(*a, **k)
            d.location = d.location + 5.0
            return d

    import pihr.server.study.simulator.runner as runner
    real = runner.make_planner
    runner.make_planner = lambda *a, **k: Off(real(*a, **k))
    try:
        with pytest.raises(IllegalDecision, match="off the table"):
            run_one(spec, RunConfig("cc1", check_legal=True), 0)
        run_one(spec, RunConfig("cc1", check_legal=False), 0)  # unchecked, it goes through
    finally:
        runner.make_planner = real


def test_pihr_bench_runs_the_benchmarks_and_writes_json_and_charts(tmp_path):
    from pihr.server.cli import main

    assert main(["bench", "--quick", "--only", "pareto,reference", "--out", str(tmp_path)]) == 0
    assert {p.name for p in tmp_path.iterdir()} == {"pareto.json", "pareto.png", "decisions.json"}
    with pytest.raises(SystemExit, match="unknown benchmark nope"):
        main(["bench", "--only", "nope", "--out", str(tmp_path)])


def test_the_ahead_study_runs_small_and_its_verdicts_follow_its_figures(tmp_path):
    ahead = _bench("ahead")
    assert ahead.main(["--quick", "--workers", "1", "--out", str(tmp_path)]) == 0
    quiet = ahead.timing(1, methods=("pihr", "lookahead1"), scenes=(("U", 3),), thresholds=("T2",), repeats=2)
    assert quiet[0]["methods"]["lookahead1"]["decisions"] == 6 and 0 < quiet[0]["methods"]["pihr"]["p50"] <= quiet[0]["methods"]["pihr"]["p99"]
    import json
    doc = json.loads((tmp_path / "ahead.json").read_text())
    assert [(r["scene"], r["threshold"]) for r in doc["rows"]] == [("U", "T2"), ("C", "T2"), ("TWO-USER", "T2")]
    for row in doc["rows"]:
        assert set(row["methods"]) == set(ahead.METHODS)
        for name, cell in row["methods"].items():
            assert 0.0 <= cell["reset_rate"] <= 1.0 and len(cell["resets"]) == 2
            assert ("search_s_median" in cell) == (name == "oracle")
    assert [s["beam"] for s in doc["beam_sweep"]] == [1, 4]
    assert (tmp_path / "ahead.png").stat().st_size > 10_000 and (tmp_path / "ahead-beam.png").exists()
    md = (tmp_path / "ahead.md").read_text()
    assert md.count("| U | T2 |") == 2 and "oracle beam" in md
    # the verdicts are the comparisons of the figures
    row = {"scene": "U", "threshold": "T2", "methods": {m: {"reset_rate": r, "decision_ms_p99": t} for m, r, t in (
        ("cc1", 0.46, 1), ("pihr", 0.43, 2), ("expected", 0.35, 3), ("lookahead1", 0.30, 5), ("lookahead2", 0.25, 9),
        ("lookahead3", 0.21, 12), ("oracle", 0.20, 0))}}
    row["methods"]["oracle"] = {"reset_rate": 0.20}
    v = ahead.verdicts([row])
    assert v["expected_below_pihr"] == [["U T2", True]]
    assert v["lookahead_within_10pct_of_oracle"] == [["U T2", {"lookahead1": False, "lookahead2": False,
                                                                "lookahead3": True}]]
    assert v["within_frame"]["lookahead2"]["ok"] and not v["within_frame"]["lookahead3"]["ok"]
    assert v["bar_lookahead3_under_0.22"] and v["bar_expected_under_0.38"]


@needs_stockfish  # its conditions include chess-engine
def test_the_chess_study_runs_small_per_kind_with_its_charts_and_verdicts(tmp_path, capsys):
    chess_study = _bench("chess_study")
    kinds = ["replay", "random"]  # engine games are the same to the study, but slower (tests/study/test_chess_run.py)
    out, charts = tmp_path / "chess.json", tmp_path / "charts"
    assert chess_study.main(["--games", "4", "--kinds", ",".join(kinds), "--max-plies", "4", "--workers", "1",
                             "--json", str(out), "--charts", str(charts)]) == 0
    doc = json.loads(out.read_text())
    assert list(doc["kinds"]) == kinds
    from pihr.server.study.simulator.chess_movers import pgn_games
    shipped = len(pgn_games())
    assert doc["kinds"]["replay"]["games"] == min(4, shipped) and doc["kinds"][kinds[1]]["games"] == 4
    for kind, k in doc["kinds"].items():
        conditions = k["summary"]["conditions"]
        assert list(conditions) == list(chess_study.CONDITIONS)
        assert all(c["games"] == k["games"] and c["plies_mean"] == 4 for c in conditions.values())
        assert "vs_pihr" not in conditions[chess_study.REFERENCE]["reset_rate"]
        assert {n for n, c in conditions.items() if "vs_uniform" in c["reset_rate"]} == set(chess_study.CHESS)
        for name, rs in k["runs"].items():  # the same games in every condition of a kind
            assert [r["game"] for r in rs] == [r["game"] for r in k["runs"][chess_study.REFERENCE]], name
            assert all(r["players"] == kind and r["method"] == name for r in rs)
        rates = [r["reset_rate"] for r in k["runs"]["expected/chess"]]
        uniform = [r["reset_rate"] for r in k["runs"]["expected/uniform"]]
        vs = conditions["expected/chess"]["reset_rate"]["vs_uniform"]
        assert vs["mean_diff"] == pytest.approx(np.mean(np.subtract(rates, uniform)))
        for name, goal in k["summary"]["goal"].items():
            met = (goal["fewer_resets_than_pihr"] or 0) >= 0.2 and \
                (goal["fewer_resets_than_expected_uniform"] or 0) >= 0.1 and \
                goal["pooled_warm_p99_ms"] <= chess_study.P99_GOAL_MS
            assert goal["met"] == met, (kind, name)
    text = capsys.readouterr().out
    replay = next(ln for ln in text.splitlines() if ln.startswith("replay: "))
    assert replay.startswith("replay: replays of config/games/*.pgn, 4 games,") and "capped" not in replay  # 4 < 21
    for kind, k in doc["kinds"].items():
        block = text.split(f"\n{kind}: ", 1)[1]
        for name, goal in k["summary"]["goal"].items():
            line = next(ln for ln in block.splitlines() if ln.startswith(f"goal, {name}:"))
            assert line.endswith("MET" if goal["met"] else "NOT met")
    for stem in chess_study.CHARTS:
        assert (charts / f"{stem}.png").stat().st_size > 10_000
        assert (charts / f"{stem}.svg").read_text().lstrip().startswith("<?xml")
    with pytest.raises(SystemExit, match="--kinds: people: choose from random, engine, replay"):
        chess_study.main(["--kinds", "random,people"])


def test_the_chess_temperature_is_the_likeliest_and_each_fold_is_fitted_on_the_others():
    temperature = _bench("chess_temperature")
    rng = np.random.default_rng(5)
    # moves drawn from softmax(scores / 70): the likeliest grid temperature is 70, fold by fold too
    games = []
    for _ in range(6):
        rows = []
        for _ in range(300):
            x = rng.normal(0, 150, 20)
            p = np.exp((x - x.max()) / 70.0)
            rows.append((x, int(rng.choice(20, p=p / p.sum()))))
        games.append(rows)
    rows = [r for g in games for r in g]
    assert temperature.best(rows) == 70.0
    assert temperature.folds(games, 3) == [70.0, 70.0, 70.0]
    assert temperature.log_likelihood(rows, 70.0) > temperature.log_likelihood(rows, 300.0)
    one = [(np.array([0.0, 100.0]), 1)]  # the better move made: a colder model is the likelier
    assert temperature.log_likelihood(one, 25.0) > temperature.log_likelihood(one, 300.0)
    assert temperature.log_likelihood(one, 1e9) == pytest.approx(np.log(0.5))
