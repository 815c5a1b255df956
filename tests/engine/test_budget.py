"""The decision budget (``EngineSettings.decision_budget_ms``), on an injected clock: no test here
reads the real time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pihr.server.cli import parser
from pihr.server.cli.options import settings_from
from pihr.server.engine import PIHR, PRESETS, EngineSettings, Scene, Table, make_planner
from pihr.server.engine.ahead import Task, Upcoming
from pihr.server.engine.settings import Budget

T2 = PRESETS["T2"]
NO_FREE_WORK = EngineSettings(budget_free_work=0.0)


class Clock:
    """A fake clock: 0 s for its first ``n`` readings, then an hour."""

    def __init__(self, n: int) -> None:
        self.n, self.calls = n, 0

    def __call__(self) -> float:
        self.calls += 1
        return 0.0 if self.calls <= self.n else 3600.0


def never() -> float:
    raise AssertionError("the clock was read with no budget")


def scene_u(seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    return Scene(Table((2.0, 2.0)), rng.uniform(0.1, 1.9, (5, 2)), rng.uniform(0.0, 2.0, (10, 2)))


def place(planner, seed: int):
    target = np.random.default_rng(seed + 1000).uniform(0.1, 1.9, 2)
    return planner.place(scene_u(seed), 0, 1, target, reset_point=np.zeros(2))


def test_budget_counts_readings_and_work():
    b = Budget(8.0, Clock(2), free_work=10)
    assert not b.over()  # below the free work: the clock is not read
    b.spend(10)
    assert not b.over()  # the second reading: still 0 s
    assert b.over() and b.cut and b.over()
    assert Budget(math.inf, never).over() is False


@pytest.mark.parametrize("seed", range(5))
def test_a_cut_placement_is_the_best_of_what_was_scored_and_says_so(seed):
    whole = place(PIHR(T2, NO_FREE_WORK, timer=Clock(10**9)), seed)
    cut = place(PIHR(T2, NO_FREE_WORK, timer=Clock(1)), seed)  # runs out after the first lattice
    assert whole.extra["cut"] is False and cut.extra["cut"] is True
    assert cut.extra["scored"] < whole.extra["scored"]
    # what was scored is the first lattice: points the whole search scored too, with the same scores
    index = {tuple(np.round(c, 9)): i for i, c in enumerate(whole.candidates)}
    at = np.array([index[tuple(np.round(c, 9))] for c in cut.candidates])
    assert np.allclose(cut.importance, whole.importance[at], rtol=0, atol=1e-12)
    # and the choice is the best of those
    assert cut.chosen == int(np.argmax(cut.importance))
    assert np.array_equal(cut.location, cut.candidates[cut.chosen])
    assert cut.importance[cut.chosen] <= whole.importance[whole.chosen]


def test_one_more_reading_lets_one_more_lattice_in():
    # grid of 3 cm, coarse step 12 (4 × 3) → 6 → 3 cm: three lattices, two readings between them
    s = NO_FREE_WORK.with_(cell_rule="fixed", coarse_factor=4, coarse_max=40)
    scored = [place(PIHR(T2, s, timer=Clock(n)), 2).extra["scored"] for n in (1, 2, 3)]
    cuts = [place(PIHR(T2, s, timer=Clock(n)), 2).extra["cut"] for n in (1, 2, 3)]
    assert scored[0] < scored[1] < scored[2]
    assert cuts == [True, True, False]


@pytest.mark.parametrize("seed", range(4))
def test_no_budget_reads_no_clock_and_decides_as_a_budget_never_reached(seed):
    unlimited = EngineSettings(decision_budget_ms=math.inf)
    for s in (unlimited, unlimited.full_grid()):
        a = place(PIHR(T2, s, timer=never), seed)
        b = place(PIHR(T2, s.with_(decision_budget_ms=8.0, budget_free_work=0.0), timer=Clock(10**9)), seed)
        assert np.array_equal(a.location, b.location) and np.array_equal(a.importance, b.importance)
        assert a.extra == b.extra and a.extra["cut"] is False


def test_the_default_budget_never_cuts_a_normal_scene():
    """Under the free work the clock may say what it likes: scene-U-sized decisions are never cut,
    so that the simulator's decisions do not depend on the machine's speed."""
    for seed in range(4):
        late = place(PIHR(T2, EngineSettings(), timer=Clock(0)), seed)  # always past the budget
        assert late.extra["cut"] is False
        assert np.array_equal(late.location, place(PIHR(T2, EngineSettings(decision_budget_ms=math.inf)), seed).location)


def upcoming(scene: Scene, k: int) -> Upcoming:
    rng = np.random.default_rng(7)
    hand = np.array([[0.05, 0.05]])
    tasks = tuple(Task(0, int(o), rng.uniform(0.2, 1.8, 2)) for o in rng.choice(scene.n_objects, k, replace=False))
    return Upcoming(0, hand, hand.copy(), hand.copy(), np.full((1, 2), np.nan),
                    np.ones((1, scene.n_objects), dtype=bool), np.array([1.0, 1.0]), tasks, (0,) * (k + 1))


@pytest.mark.parametrize("readings,looked", [(1, 0), (2, 1), (3, 2), (4, 3)])
def test_the_beam_search_returns_its_best_so_far_at_the_budget(readings, looked):
    scene = scene_u(5)
    up = upcoming(scene, 3)
    planner = make_planner("lookahead3", T2, NO_FREE_WORK)
    planner.timer = Clock(readings)
    dec = planner.place(scene, 0, 2, np.array([1.0, 1.0]), upcoming=up)
    assert dec.extra["looked_ahead"] == looked
    assert dec.extra["cut"] is (looked < 3)
    whole = make_planner("lookahead3", T2, EngineSettings(decision_budget_ms=math.inf))
    whole.timer = never
    ref = whole.place(scene, 0, 2, np.array([1.0, 1.0]), upcoming=up)
    if looked == 3:
        assert np.array_equal(dec.location, ref.location) and dec.extra == ref.extra
    assert dec.fallback is None and np.all(np.isfinite(dec.location))


def test_the_beam_search_under_its_free_work_is_never_cut():
    scene = scene_u(5)
    planner = make_planner("lookahead3", T2)
    planner.timer = Clock(0)
    dec = planner.place(scene, 0, 2, np.array([1.0, 1.0]), upcoming=upcoming(scene, 3))
    assert dec.extra["cut"] is False and dec.extra["looked_ahead"] == 3


@pytest.mark.parametrize("command", ["simulate", "serve"])
def test_the_flag_reaches_the_settings(command):
    extra = ["--scene", "chess"] if command == "serve" else []
    args = parser().parse_args([command, *extra, "--decision-budget-ms", "2.5"])
    assert args.decision_budget_ms == 2.5
    if command == "serve":
        assert settings_from(args).decision_budget_ms == 2.5
    assert parser().parse_args([command, *extra]).decision_budget_ms == EngineSettings().decision_budget_ms == 8.0
    assert parser().parse_args([command, *extra, "--decision-budget-ms", "inf"]).decision_budget_ms == math.inf
    with pytest.raises(SystemExit):
        parser().parse_args([command, *extra, "--decision-budget-ms", "0"])


def test_simulate_passes_the_budget_and_the_placement(monkeypatch, capsys):
    import pihr.server.study.simulator as sim

    seen = []
    real = sim.run_many

    def spy(factory, configs, seeds, **kw):
        configs = list(configs)
        seen.extend(configs)
        return real(factory, configs, seeds, **kw)

    monkeypatch.setattr(sim, "run_many", spy)
    from pihr.server.cli import main
    assert main(["simulate", "--methods", "pihr", "--seeds", "1", "--moves", "2", "--workers", "1", "--no-progress",
                 "--decision-budget-ms", "3", "--placement", "full", "--cell-rule", "fixed"]) == 0
    assert seen and all(c.settings.decision_budget_ms == 3.0 and c.settings.placement == "full"
                        and c.settings.cell_rule == "fixed" for c in seen)
