"""The simulator's warm-up and its decision-time figures (issue 17, item 4): one throwaway
decision before the first real one, which changes no decision, and the first decision reported
apart from the warm ones."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pihr.server.engine import EngineSettings
from pihr.server.scenes.scenario import UserSpec, generate
from pihr.server.study.simulator import RunConfig, run_one, runner, summarise
from pihr.server.study.simulator.runner import FixedScene, decision_figures
from pihr.server.study.simulator.table import format_decision_times


def settings():
    """Engine settings whose decisions never depend on the clock (no decision budget, where there is one)."""
    s = EngineSettings()
    return s.with_(decision_budget_ms=math.inf) if hasattr(s, "decision_budget_ms") else s


def untimed(run: dict) -> dict:
    return {k: v for k, v in run.items() if k not in ("decision_ms", "decision_times_ms")}


def two_users():
    base = generate("U", 1, 1)
    users = (UserSpec("u1", (1.95, 0.05), rest_point=(1.5, 0.3)), UserSpec("u2", (0.05, 0.05), rest_point=(0.5, 0.3)))
    objects = tuple(replace(o, owner="u1" if i < 5 else "u2") for i, o in enumerate(base.objects))
    return FixedScene(replace(base, users=users, objects=objects, script=()), 4)(7)


@pytest.mark.parametrize("method,strategy", [("pihr", "equivalent"), ("cc1", "equivalent"), ("cc2", "equivalent"),
                                             ("expected", "equivalent"), ("lookahead2", "equivalent"),
                                             ("pihr", "weighted"), ("lookahead3", "ownership")])
def test_the_warm_up_changes_no_decision(method, strategy):
    spec = two_users() if strategy != "equivalent" else generate("U", 4, 6)
    warm = run_one(spec, RunConfig(method, strategy, settings=settings(), keep_times=True), 4)
    cold = run_one(spec, RunConfig(method, strategy, settings=settings(), keep_times=True, warm_up=False), 4)
    assert untimed(warm) == untimed(cold)
    assert warm["decision_ms"]["warm_up"] >= 0 and cold["decision_ms"]["warm_up"] is None


def test_one_warm_up_before_the_first_decision_with_the_first_task(monkeypatch):
    calls = []
    real = runner.warm_up

    def spy(planner, scene, obj, target, **kw):
        calls.append((planner, scene, obj, np.asarray(target), kw))
        return real(planner, scene, obj, target, **kw)

    monkeypatch.setattr(runner, "warm_up", spy)
    spec = generate("U", 2, 5)
    run_one(spec, RunConfig("lookahead2"), 2)
    assert len(calls) == 1
    planner, scene, obj, target, kw = calls[0]
    first = spec.script[0]
    assert planner.name == "lookahead2" and scene.n_objects == len(spec.objects)
    assert obj == [o.id for o in spec.objects].index(first.object) and np.array_equal(target, first.target)
    assert np.array_equal(kw["hand_real"], spec.users[0].start_hand)
    assert np.array_equal(kw["reset_point"], spec.users[0].reset_point)
    up = kw["upcoming"]
    assert [t.obj for t in up.tasks] == [[o.id for o in spec.objects].index(m.object) for m in spec.script[1:3]]
    assert np.array_equal(up.target, first.target)
    run_one(spec, RunConfig("pihr", warm_up=False), 2)
    run_one(spec, RunConfig("oracle", beam=2), 2)  # a replay of a plan made beforehand: nothing to warm
    assert len(calls) == 1
    run_one(spec, RunConfig("cc1"), 2)
    assert len(calls) == 2 and "upcoming" in calls[1][4] and calls[1][4]["upcoming"] is None


def test_the_first_decision_is_reported_apart_from_the_warm_ones():
    fig = decision_figures([40.0, 1.0, 2.0, 3.0, 4.0], warm_up_ms=7.5)
    assert fig["first"] == 40.0 and fig["warm_up"] == 7.5 and fig["decisions"] == 5
    assert fig["p50"] == pytest.approx(2.5) and fig["max"] == 4.0
    assert fig["p99"] == pytest.approx(np.percentile([1.0, 2.0, 3.0, 4.0], 99)) and fig["p99"] < 4.0
    one = decision_figures([5.0])
    assert one["first"] == one["p50"] == one["p99"] == one["max"] == 5.0 and one["warm_up"] is None
    assert decision_figures([])["decisions"] == 0


def test_a_run_records_its_first_decision_and_its_warm_percentiles():
    run = run_one(generate("U", 3, 6), RunConfig("pihr", keep_times=True), 3)
    times = run["decision_times_ms"]
    fig = run["decision_ms"]
    assert fig["decisions"] == len(times) == 12
    assert fig["first"] == times[0]
    assert fig["p99"] == pytest.approx(np.percentile(times[1:], 99)) and fig["max"] == max(times[1:])


def _run(method: str, seed: int, first: float, p99: float) -> dict:
    return {"method": method, "seed": seed,
            "decision_ms": {"p50": p99 / 2, "p99": p99, "max": p99 + 1, "first": first, "decisions": 10,
                            "warm_up": 3.0}}


def test_the_table_and_the_summary_give_the_first_decision_apart():
    runs = [_run("pihr", 0, 30.0, 4.0), _run("pihr", 1, 50.0, 6.0), _run("pihr", 2, 40.0, 5.0),
            _run("cc1", 0, 9.0, 1.0)]
    text = format_decision_times(runs)
    header, pihr, cc1 = text.splitlines()[1:]
    assert header.split()[1:] == ["warm", "p50", "warm", "p99", "warm", "max", "first", "first", "max"]
    assert pihr.split()[1:] == ["2.50", "5.00", "7.00", "40.00", "50.00"]
    assert cc1.split()[1:] == ["0.50", "1.00", "2.00", "9.00", "9.00"]
    old = [{"method": "pihr", "seed": 0, "decision_ms": {"p50": 1.0, "p99": 2.0, "max": 3.0}}]
    assert format_decision_times(old).splitlines()[2].split()[1:] == ["1.00", "2.00", "3.00"]
    for r in runs:
        r.update({k: 0.0 for k in runner.METRICS}, users={})
    summary = summarise(runs)
    assert summary["pihr"]["decision_ms_first"] == {"mean": 40.0, "std": pytest.approx(10.0), "max": 50.0}
    assert summary["pihr"]["decision_ms_p99"]["mean"] == pytest.approx(5.0)
    assert summary["cc1"]["decision_ms_first"] == {"mean": 9.0, "std": 0.0, "max": 9.0}


def test_the_cli_prints_the_warm_figures_and_the_first(capsys):
    from pihr.server.cli import main

    assert main(["simulate", "--generate", "U", "--seeds", "1", "--moves", "3", "--methods", "pihr",
                 "--workers", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "warm p99" in out and "first max" in out

