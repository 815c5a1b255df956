"""The planners that look ahead (expected, lookahead k) and the oracle bound (issue 8).

The search is checked against a brute force on a script small enough to enumerate, the expected
planner against an independent count of its objective, the oracle's plan against the session's
own count, and the session against what it must tell the planners (the next tasks, the turn).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pihr.server.cli import main
from pihr.server.engine import PRESETS, EngineSettings, Scene, Table, make_planner
from pihr.server.engine.ahead import Expected, Upcoming
from pihr.server.engine.gains import gains, needs_reset
from pihr.server.engine.geometry import footprint_fits, grid_candidates
from pihr.server.engine.scene_parameters import valid_proxy_distance
from pihr.server.engine.search import Beam, Problem, Step, search
from pihr.server.scenes.scenario import generate
from pihr.server.scenes.scene_file import load_scene
from pihr.server.scenes.shipped import shipped_scenes
from pihr.server.session import Grabbed, Pose, ResetDone, Session, SessionConfig
from pihr.server.study.simulator import RunConfig, run_one
from pihr.server.study.simulator.oracle import oracle_plan, script_steps

T2 = PRESETS["T2"]


# ---- the search against a brute force ------------------------------------------------------------
def _candidates(table, props, objects, prop, target, settings):
    """The engine's placement grid for ``prop`` (docs/design.md §6), with the state's own D."""
    d = valid_proxy_distance(props, objects, settings.ratio_d, settings.search_tol)
    keep = np.arange(len(props)) != prop
    return grid_candidates(target, d, settings.cell, settings.footprint, table, props[keep],
                           np.full(keep.sum(), settings.footprint))


def _brute_force(table, props, objects, starts, script, settings, thresholds):
    """Fewest resets over every prop and every grid placement of every move (one user, no rest)."""
    best = np.inf
    def go(i, props, objects, real, virt, resets):
        nonlocal best
        if resets >= best:
            return
        if i == len(script):
            best = resets
            return
        obj, target = script[i]
        for k in range(len(props)):
            th, g = gains(real, virt, props[k], objects[obj])
            pick = int(needs_reset(th, g, thresholds))
            cands = _candidates(table, props, objects, k, target, settings)
            assert cands.shape[0] > 0
            th, g = gains(props[k], objects[obj], cands, target)
            place = needs_reset(th, g, thresholds).astype(int)
            for c, loc in enumerate(cands):
                p2, o2 = props.copy(), objects.copy()
                p2[k], o2[obj] = loc, target
                go(i + 1, p2, o2, loc, target, resets + pick + place[c])
    go(0, props, objects, starts, starts, 0)
    return best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_wide_beam_finds_the_fewest_resets_of_a_small_script(seed):
    rng = np.random.default_rng(seed)
    settings = EngineSettings(cell=0.12, future_cell=0.12)  # a coarse grid: the brute force stays small
    table = Table()
    props = rng.uniform(0.2, 1.8, (2, 2))
    objects = rng.uniform(0.2, 1.8, (3, 2))
    start = np.array([1.9, 0.1])
    script = [(int(rng.integers(3)), rng.uniform(0.2, 1.8, 2)) for _ in range(2)]
    want = _brute_force(table, props, objects, start, script, settings, T2)
    problem = Problem(table, np.full(2, settings.footprint), start[None], np.full((1, 2), np.nan),
                      np.ones((1, 3), dtype=bool), T2, settings)
    steps, objs = [], objects.copy()
    for obj, target in script:
        steps.append(Step(0, obj, target, objs.copy(), np.ones(3, dtype=bool)))
        objs[obj] = target
    path = search(problem, Beam.start(props, start[None], start[None]), steps, None, width=100_000,
                  per_prop=100_000)
    assert path.resets == want
    # and the path's own resets are what the gains say of its moves
    real, virt, p, o, count = start, start, props.copy(), objects.copy(), 0
    for (obj, target), choice in zip(script, path.choices):
        th, g = gains(real, virt, p[choice.prop], o[obj])
        count += int(needs_reset(th, g, T2)) + int(needs_reset(*gains(p[choice.prop], o[obj], choice.location,
                                                                        target), T2))
        p[choice.prop], o[obj], real, virt = choice.location, target, choice.location, target
    assert count == path.resets


# ---- the expected planner's objective, counted independently --------------------------------------
def _expected_cost(scene, prop, obj, target, loc):
    """Resets of the placement + the chance that the next pick (uniform object) needs one with
    every prop then standing, the hand starting from (loc, target)."""
    th, g = gains(scene.props[prop], scene.objects[obj], loc, target)
    now = int(needs_reset(th, g, T2))
    props = scene.props.copy()
    props[prop] = loc
    objects = scene.objects.copy()
    objects[obj] = target
    misses = 0
    for o in objects:
        th, g = gains(loc, target, props, o)
        misses += int(needs_reset(th, g, T2).all())
    return now + misses / len(objects)


@pytest.mark.parametrize("seed", range(6))
def test_the_expected_planner_places_where_resets_now_and_next_are_fewest(seed):
    spec = generate("U", seed, 4, T2)
    scene = spec.engine_scene(0.10)
    rng = np.random.default_rng(seed)
    obj, prop = int(rng.integers(scene.n_objects)), int(rng.integers(scene.n_props))
    target = np.asarray(spec.script[0].target)
    dec = Expected(T2).place(scene, prop, obj, target)
    assert fits_on_table(scene, prop, dec.location)
    chosen = _expected_cost(scene, prop, obj, target, dec.location)
    d = valid_proxy_distance(scene.props, scene.objects)
    keep = np.arange(scene.n_props) != prop
    grid = grid_candidates(target, d, 0.03, 0.10, scene.table, scene.props[keep], np.full(keep.sum(), 0.10))
    costs = np.array([_expected_cost(scene, prop, obj, target, c) for c in grid])
    th, g = gains(scene.props[prop], scene.objects[obj], grid, target)
    free = ~needs_reset(th, g, T2)
    # no reset-free grid point is better; a placement that needs a reset may sit on the planner's
    # coarser grid of those (6 cm, a subset), so it is at most as good as the best of that grid
    assert chosen <= costs[free].min(initial=np.inf) + 1e-9
    coarse = np.all(np.isclose(np.round((grid - target) / 0.06) * 0.06, grid - target, atol=1e-9), axis=1)
    assert chosen <= costs[coarse].min(initial=np.inf) + 1e-9
    assert chosen >= costs.min() - 1e-9
    assert dec.extra["expected_resets"] == pytest.approx(chosen, abs=0.01)  # the tie-break adds < 0.01


def fits_on_table(scene, prop, loc):
    keep = np.arange(scene.n_props) != prop
    return bool(footprint_fits(np.asarray(loc)[None], 0.10, scene.table, scene.props[keep],
                               np.full(keep.sum(), 0.10))[0])


def test_without_a_target_the_pick_is_the_nearest_reset_free_prop():
    """Free mode: the pick's own reset first, then the real hand's travel (the tie-break)."""
    rng = np.random.default_rng(5)
    both = 0
    for _ in range(60):
        scene = Scene(Table(), rng.uniform(0.1, 1.9, (5, 2)), rng.uniform(0.1, 1.9, (4, 2)))
        hand = rng.uniform(0.1, 1.9, 2)
        free = rng.random(5) < 0.8
        free[rng.integers(5)] = True
        th, g = gains(hand, hand, scene.props, scene.objects[1])
        ok = ~needs_reset(th, g, T2) & free
        travel = np.where(free, np.hypot(*(scene.props - hand).T), np.inf)
        want = int(np.argmin(np.where(ok, travel, np.inf))) if ok.any() else int(np.argmin(travel))
        both += bool(ok.any() and (~ok & free).any())
        for method in ("expected", "lookahead1"):
            dec = make_planner(method, T2).select(scene, 1, hand, hand, available=free)
            assert dec.prop == want and dec.needs_reset == (not ok.any())
    assert both > 5  # scenes where the nearest free prop and the reset-free one differ in kind


# ---- the oracle -----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind,seed", [("U", 0), ("C", 1), ("TWO-USER", 2)])
def test_the_oracle_plan_is_legal_and_the_session_counts_its_resets(kind, seed):
    spec = generate(kind, seed, 10, T2)
    rec = run_one(spec, RunConfig("oracle", beam=8, check_legal=True), seed)  # raises on a miscount
    assert rec["oracle"]["planned_resets"] == rec["resets"]
    assert rec["oracle"]["beam"] == 8 and rec["redirections"] == 2 * len(spec.script)


def test_the_oracle_handles_captures():
    spec = load_scene(shipped_scenes()["chess"])  # the chess game: pieces leave the board
    assert spec.captures
    steps = script_steps(spec)
    index = {o.id: i for i, o in enumerate(spec.objects)}
    for m, oid in spec.captures:  # off the board after its capture, on it before
        assert steps[m].kept[index[oid]] and all(not s.kept[index[oid]] for s in steps[m + 1:])
    rec = run_one(spec, RunConfig("oracle", beam=4, check_legal=True), 0)
    assert rec["oracle"]["planned_resets"] == rec["resets"]


def test_the_oracle_is_deterministic():
    spec = generate("U", 3, 8, T2)
    a, _ = oracle_plan(spec, beam=4)
    b, _ = oracle_plan(spec, beam=4)
    assert a.resets == b.resets and all(x.prop == y.prop and np.array_equal(x.location, y.location)
                                        for x, y in zip(a.choices, b.choices))


# ---- what the session tells the planners ----------------------------------------------------------
class Spy:
    """A look-ahead planner that keeps every Upcoming it is given."""

    def __init__(self, planner):
        self.planner = planner
        self.uses_upcoming = True
        self.horizon = planner.horizon
        self.settings = planner.settings
        self.seen = []

    def select(self, *a, upcoming=None, **k):
        self.seen.append(("select", upcoming))
        return self.planner.select(*a, upcoming=upcoming, **k)

    def place(self, *a, upcoming=None, **k):
        self.seen.append(("place", upcoming))
        return self.planner.place(*a, upcoming=upcoming, **k)


@pytest.mark.parametrize("method,k", [("lookahead2", 2), ("expected", 0)])
def test_the_session_gives_the_next_tasks_and_the_turn_order(method, k):
    spec = generate("TWO-USER", 4, 3, T2)
    spy = Spy(make_planner(method, T2))
    rec = run_one(spec, RunConfig(method), 4)
    import pihr.server.study.simulator.runner as runner
    real = runner.make_planner
    runner.make_planner = lambda *a, **kw: spy
    try:
        again = run_one(spec, RunConfig(method), 4)
    finally:
        runner.make_planner = real
    assert again["decisions"] == rec["decisions"]  # the spy changes nothing
    order = [u.id for u in spec.users]
    index = {o.id: i for i, o in enumerate(spec.objects)}
    assert len(spy.seen) == 2 * len(spec.script)
    for i, (kind, up) in enumerate(spy.seen):
        move = i // 2
        assert up.user == order.index(spec.script[move].user)
        assert np.array_equal(up.target, spec.script[move].target)
        future = spec.script[move + 1:move + 1 + k]
        assert [(t.user, t.obj, tuple(t.target)) for t in up.tasks] == \
            [(order.index(m.user), index[m.object], tuple(m.target)) for m in future]
        assert list(up.next_users) == [order.index(m.user) for m in spec.script[move + 1:move + 2 + k]]
        owners = [o.owner for o in spec.objects]
        assert up.may_move.tolist() == [[o is None or o == u for o in owners] for u in order]
        assert np.array_equal(up.rest_points, np.array([u.rest_point for u in spec.users], dtype=float))


def test_other_planners_are_given_no_future():
    spec = generate("U", 0, 2, T2)
    seen = []

    class Plain:
        def __init__(self):
            self.p = make_planner("pihr", T2)
            self.settings = self.p.settings
            self.uses_upcoming, self.horizon = self.p.uses_upcoming, self.p.horizon

        def select(self, *a, **k):
            seen.append(k)
            return self.p.select(*a, **k)

        def place(self, *a, **k):
            seen.append(k)
            return self.p.place(*a, **k)

    session = Session(spec, Plain(), SessionConfig(detect_from_pose=False))
    session.start()
    assert seen and all("upcoming" not in k for k in seen)


# ---- better than the paper, where it counts ---------------------------------------------------------
def test_knowing_more_gives_fewer_resets_on_fixed_seeds():
    """On these seeds (scene U, T2, 30 moves): PIHR > expected > look-ahead k=1 ≥ k=3 in total resets."""
    f = lambda s: generate("U", s, 30, T2)  # noqa: E731
    total = {m: sum(run_one(f(s), RunConfig(m), s)["resets"] for s in (10, 11, 12))
             for m in ("pihr", "expected", "lookahead1", "lookahead3")}
    assert total["pihr"] > total["expected"] > total["lookahead1"] >= total["lookahead3"], total


def test_the_look_ahead_is_deterministic():
    spec = generate("C", 5, 12, T2)
    a, b = run_one(spec, RunConfig("lookahead3"), 5), run_one(spec, RunConfig("lookahead3"), 5)
    assert a["decisions"] == b["decisions"] and a["resets"] == b["resets"]


def test_upcoming_alone_is_one_user_who_may_move_everything():
    scene = generate("U", 0, 1, T2).engine_scene(0.1)
    up = Upcoming.alone(scene, [1.0, 0.0], [1.0, 0.1], rest_point=None, target=[1.0, 1.0])
    assert up.may_move.shape == (1, scene.n_objects) and up.may_move.all()
    assert np.isnan(up.rest_points).all() and up.tasks == ()


# ---- over the wire -------------------------------------------------------------------------------------
def test_the_look_ahead_over_the_wire_makes_the_simulator_s_decisions(tmp_path, capsys):
    code = main(["demo", "--method", "lookahead2", "--speed", "80", "--rate", "30", "--db", str(tmp_path / "d.db"),
                 "--json", str(tmp_path / "d.json")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "same decisions as `pihr simulate` on this scene, method and seed: yes" in out
    direct = run_one(load_scene(shipped_scenes()["chess"]), RunConfig("lookahead2"), 0)
    import json
    wire = json.loads((tmp_path / "d.json").read_text())["runs"][0]
    assert wire["decisions"] == direct["decisions"]


def test_search_candidates_are_legal_everywhere():
    """Every decision of the new planners is legal (check_legal) on every kind of scene."""
    for kind, method in itertools.product(("U", "C", "TWO-USER"), ("expected", "lookahead2")):
        spec = generate(kind, 7, 8, T2)
        run_one(spec, RunConfig(method, check_legal=True), 7)


# ---- edge cases found in review ---------------------------------------------------------------------
@pytest.mark.parametrize("method", ["expected", "lookahead1"])
def test_putting_an_object_back_keeps_the_prop_where_it_is_without_a_reset(method):
    props = np.array([[1.0, 1.0], [0.3, 0.3], [1.7, 0.3]])
    objects = np.array([[1.0, 1.0], [0.5, 1.6], [1.5, 1.6]])
    dec = make_planner(method, T2).place(Scene(Table(), props, objects), 0, 0, objects[0].copy())
    assert not dec.needs_reset and np.array_equal(dec.location, props[0])
    off = np.array([[1.013, 0.987], [0.3, 0.3]])  # the prop off the grid laid on the target
    dec = make_planner(method, T2).place(Scene(Table(), off, objects[:2]), 0, 0, objects[0].copy())
    assert not dec.needs_reset and np.array_equal(dec.location, off[0])


def test_a_put_back_in_free_mode_does_not_stop_the_session():
    spec = generate("U", 0, 1, T2)
    import dataclasses

    from pihr.server.scenes.scenario import ObjectSpec, PropSpec
    spec = dataclasses.replace(spec, props=(PropSpec("R1", (1.0, 1.0)), PropSpec("R2", (0.3, 0.3))),
                               objects=(ObjectSpec("V1", (1.0, 1.0)), ObjectSpec("V2", (1.6, 1.6))), script=())
    from pihr.server.session import Pick, Place
    s = Session(spec, make_planner("expected", T2), SessionConfig(mode="free", detect_from_pose=False))
    s.start()
    u = spec.users[0].id
    s.handle(Pick(u, 0.0, "V1"))
    s.handle(Pose(u, 1.0, tuple(s.users[u].plan.location)))
    for ev in ([] if not s.users[u].phase.startswith("reset") else [ResetDone(u, 1.0)]):
        s.handle(ev)
    s.handle(Grabbed(u, 2.0))
    out = s.handle(Place(u, 3.0, (1.0, 1.0)))
    plan = next(o for o in out if type(o).__name__ == "Plan")
    assert not plan.reset and tuple(plan.physical_target) == (1.0, 1.0)


def test_where_the_coarse_grid_has_no_room_the_engine_grid_is_used_before_the_last_resort():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(400):  # small tables: the 6 cm grid within D is often empty where the 3 cm one is not
        props = rng.uniform(0.05, 0.35, (3, 2))
        objects = rng.uniform(0.05, 0.35, (2, 2))
        scene = Scene(Table(size=(0.4, 0.4)), props, objects)
        target = rng.uniform(0.05, 0.35, 2)
        d = valid_proxy_distance(props, objects)
        grid = grid_candidates(target, d, 0.03, 0.1, scene.table, props[1:], np.full(2, 0.1))
        dec = make_planner("expected", T2).place(scene, 0, 0, target)
        if len(grid):
            checked += 1
            assert dec.fallback is None and fits_on_table(scene, 0, dec.location)
    assert checked > 50


def test_the_oracle_refuses_placement_noise():
    from pihr.server.study.simulator import UserModel
    from pihr.server.study.simulator.runner import SimulationError
    with pytest.raises(SimulationError, match="exact placements"):
        run_one(generate("U", 0, 4, T2), RunConfig("oracle", beam=2, user_model=UserModel(placement_noise=0.01)), 0)
