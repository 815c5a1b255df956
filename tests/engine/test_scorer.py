"""The decision's scorers (docs/design.md §6, how scoring is organised): PC, PR, PN and the
readiness built once per layout (``Closeness``, ``ResetAvoidance``, ``Punishment``,
``planners._Readiness``) and called on several candidate sets give the plain functions' values on
each (to 1e-12, the same booleans), on random scenes with both translation rules, with and without a
rest point, and in degenerate cases; and PIHR's and the look-ahead's decisions are the same with the
scorer path and without it."""

from __future__ import annotations

import numpy as np
import pytest

import pihr.server.engine.reset_avoidance as ra
from pihr.bench.reference_pr import reset_avoidance_dense
from pihr.server.engine import PRESETS, EngineSettings, Scene, Table, Thresholds, make_planner, planners, search
from pihr.server.engine.ahead import Task, Upcoming
from pihr.server.engine.gains import TWO_SIDED, gains, needs_reset, normalised_gain, passes
from pihr.server.engine.importance import (
    Closeness,
    Punishment,
    ResetAvoidance,
    proxy_closeness,
    punishment,
    reset_avoidance,
)
from pihr.server.scenes.scenario import generate
from tests.support.beams import random_beam_case

RULES = ["one-sided", TWO_SIDED]


def _pc_reference(candidates, objects, weights, others, d_valid, n_props):
    """PC as the engine computed it before the scorer (one pass, every table rebuilt)."""
    cand = np.asarray(candidates, dtype=float).reshape(-1, 2)
    d = np.linalg.norm(objects[:, None, :] - cand[None, :, :], axis=2)  # (M, N)
    d_others = np.linalg.norm(np.asarray(others, float).reshape(-1, 2)[:, None, :] - objects[None], axis=2)
    rank = 1.0 + (d[None] > d_others[:, :, None]).sum(axis=0)
    w = np.where(d < d_valid, np.asarray(weights, float)[:, None], 0.0)
    vnum = w.sum(axis=0)
    pc_sum = -(w * d * np.sqrt(rank)).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(vnum > 0, pc_sum / np.where(vnum > 0, vnum, 1.0) ** 1.5, -d_valid * np.sqrt(n_props))


def _scene(rng, rule, degenerate):
    th = Thresholds(float(rng.choice([5.0, 15.0, 30.0, 90.0, 180.0])), float(rng.choice([1.1, 1.2, 1.5])),
                    translation_rule=rule)
    k, m = int(rng.integers(0, 9)), int(rng.integers(0, 25))
    props, objs = rng.uniform(-1, 1, (k, 2)), rng.uniform(-1, 1, (m, 2))
    d = float(rng.uniform(0.05, 0.6))
    sets = [rng.uniform(-d, d, (int(rng.integers(3, 60)), 2)) for _ in range(3)]
    sets.append(rng.uniform(-d, d, (1, 2)))
    sets.append(np.zeros((0, 2)))
    return th, props, objs, d, sets


def _degenerate(rng, props, objs, sets, shift, fv, real, virt):
    """Candidates on the hand's origin and on props' starts, objects at from_virtual, the virtual
    target on the virtual origin (no virtual move)."""
    c = sets[0]
    c[0] = real  # no real move for PN
    c[1] = real + rng.uniform(-4e-4, 4e-4, 2)  # within ε
    if props.shape[0]:
        props[0] = c[2] + shift  # a prop on a start: no real move for PR
    if objs.shape[0]:
        objs[0] = fv  # an object at from_virtual: no virtual move
    return np.zeros(2) if rng.random() < 0.5 else virt


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("rest", [False, True])
@pytest.mark.parametrize("degenerate", [False, True])
def test_scorers_give_the_plain_functions_values_on_every_set(rule, rest, degenerate):
    rng = np.random.default_rng([rule == TWO_SIDED, rest, degenerate])
    for _ in range(25):
        th, props, objs, d, sets = _scene(rng, rule, degenerate)
        fv = rng.uniform(-1, 1, 2) if rest else np.zeros(2)
        shift = fv if rest else np.zeros(2)
        real, virt = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        target = np.zeros(2)
        if degenerate:
            virt = _degenerate(rng, props, objs, sets, shift, fv, real, virt)
            target = virt.copy() if rng.random() < 0.5 else target
        m = objs.shape[0]
        w = rng.choice([0.0, 0.5, 1.0, 2.0], m) if rng.random() < 0.5 else np.ones(m)
        r = float(rng.uniform(0.0, 2.0))
        n_props = props.shape[0] + 1
        pc_s = Closeness(objs, w, props, d, n_props)
        pr_s = ResetAvoidance(shift, fv, props, objs, w, r, th)
        pn_s = Punishment(real, virt, target, th)
        for c in sets:  # one scorer, several candidate sets: nothing of a set stays behind
            np.testing.assert_allclose(pc_s(c), _pc_reference(c, objs, w, props, d, n_props), rtol=0, atol=1e-12)
            np.testing.assert_array_equal(pc_s(c), proxy_closeness(c, objs, w, props, d, n_props))
            want = reset_avoidance_dense(c, shift, fv, props, objs, w, r, th)
            got = pr_s(c)
            assert np.array_equal(got > 0, want > 0)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(got, reset_avoidance(c, shift, fv, props, objs, w, r, th))
            # PN against gains(): an independent implementation
            theta, g = gains(real, virt, c, target, rule)
            needs = needs_reset(theta, g, th)
            pn, theta_s, g_s, needs_s = pn_s(c)
            np.testing.assert_array_equal(needs_s, needs)
            np.testing.assert_allclose(theta_s, theta, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(g_s, g)  # inf where the plain function has inf
            np.testing.assert_allclose(pn, normalised_gain(theta, g, th) + needs, rtol=0, atol=1e-12)
            for a, b in zip(pn_s(c), punishment(real, virt, c, target, th)):
                np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("path", ["dense", "tiles"])
def test_one_pr_layout_on_many_sets_by_either_path(monkeypatch, path):
    """The layout's tables serve the tiles too (their precomputed extremes and angles)."""
    monkeypatch.setattr(ra, "DENSE_MAX", 1 << 62 if path == "dense" else -1)
    rng = np.random.default_rng(7)
    for rule in RULES:
        th = Thresholds(15.0, 1.2, translation_rule=rule)
        props, objs = rng.uniform(-1.5, 1.5, (12, 2)), rng.uniform(-1.5, 1.5, (40, 2))
        w = rng.uniform(0, 1, (12, 40))
        layout = ResetAvoidance(np.zeros(2), np.zeros(2), props, objs, w, 1.2, th)
        for n in (1, 7, 150, 400):
            c = rng.uniform(-0.5, 0.5, (n, 2))
            want = reset_avoidance_dense(c, np.zeros(2), np.zeros(2), props, objs, w, 1.2, th)
            np.testing.assert_allclose(layout(c), want, rtol=0, atol=1e-12)


def test_readiness_scorer_is_the_planners_readiness():
    rng = np.random.default_rng(3)
    for rule in RULES:
        th = Thresholds(float(rng.choice([15.0, 30.0])), 1.2, translation_rule=rule)
        planner = planners.PIHR(th)
        for _ in range(20):
            others, objs = rng.uniform(-1, 1, (int(rng.integers(0, 6)), 2)), rng.uniform(-1, 1, (9, 2))
            home = rng.uniform(-1, 1, 2)
            objs[0] = home  # an object on the reset point
            w = rng.choice([0.0, 1.0, 2.0], 9)
            ready = planners._Readiness(others, objs, w, home, th)
            for n in (1, 5, 40):
                c = rng.uniform(-1, 1, (n, 2))
                c[0] = home  # a candidate on it
                np.testing.assert_array_equal(ready.of_xy(*np.ascontiguousarray(c.T)),
                                              planner._readiness(c, others, objs, w, home))


def _placements(planner, scene, rng, n, table):
    out = []
    for i in range(n):
        obj, prop = int(rng.integers(scene.n_objects)), int(rng.integers(scene.n_props))
        target = rng.uniform(0.1, table - 0.1, 2)
        kw = {"reset_point": np.zeros(2) if i % 3 else None,
              "next_from_virtual": rng.uniform(0.1, table - 0.1, 2) if i % 2 else None,
              "origin_real": scene.props[prop] + rng.uniform(-0.05, 0.05, 2), "origin_virtual": scene.objects[obj]}
        if i % 4 == 1:
            kw["weights"] = rng.uniform(0.0, 2.0, scene.n_objects)
        out.append((prop, obj, target, kw))
    return out


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("settings", [EngineSettings(reset_aware=True), EngineSettings(),
                                      EngineSettings(reset_aware=True).full_grid()], ids=["c2f-aware", "c2f", "full"])
@pytest.mark.parametrize("size", [(10, 5, 2.0), (40, 10, 3.0)])
def test_pihr_places_the_same_with_and_without_the_scorer(monkeypatch, rule, settings, size):
    n_objects, n_props, table = size
    spec = generate("U", n_objects + n_props, 1, Thresholds.preset("T2", rule), n_objects=n_objects,
                    n_props=n_props, table_size=(table, table))
    planner = make_planner("pihr", spec.thresholds, settings)
    scene = spec.engine_scene(settings.footprint)
    calls = []
    real_call = planners._Fused.lattice  # the scorer path on numpy (docs/design.md §6): the fused scorer
    monkeypatch.setattr(planners._Fused, "lattice", lambda self, *a: calls.append(1) or real_call(self, *a))
    for prop, obj, target, kw in _placements(planner, scene, np.random.default_rng(n_objects), 10, table):
        assert planners._scorer_path()
        new = planner.place(scene, prop, obj, target, **kw)
        with monkeypatch.context() as mp:
            mp.setattr(planners, "SCORER", False)
            assert not planners._scorer_path()
            old = planner.place(scene, prop, obj, target, **kw)
        assert new.chosen == old.chosen and np.array_equal(new.location, old.location)
        assert np.array_equal(new.candidates, old.candidates)
        assert (new.theta, new.gain, new.needs_reset) == (old.theta, old.gain, old.needs_reset)
        for name in ("pc", "pr", "pn", "importance"):
            np.testing.assert_allclose(getattr(new, name), getattr(old, name), rtol=0, atol=1e-12, err_msg=name)
    assert calls  # the scorer path ran


def test_a_replaced_plain_function_takes_the_plain_path(monkeypatch):
    """A test's reference put in place of a plain function is what the planner calls."""
    spec = generate("U", 2, 1, PRESETS["T2"])
    planner = make_planner("pihr", spec.thresholds, EngineSettings())
    scene = spec.engine_scene(planner.settings.footprint)
    seen = []
    monkeypatch.setattr(planners, "reset_avoidance", lambda *a, **k: seen.append(1) or reset_avoidance_dense(*a, **k))
    assert not planners._scorer_path()
    planner.place(scene, 0, 1, (1.0, 1.0))
    assert seen


def test_pihr_select_still_scores_by_the_plain_functions():
    """Selection scores one candidate set: its PC is the plain function's."""
    spec = generate("U", 4, 1, PRESETS["T2"])
    planner = make_planner("pihr", spec.thresholds, EngineSettings(reset_aware=True))
    scene = spec.engine_scene(planner.settings.footprint)
    dec = planner.select(scene, 2, scene.props[0], scene.objects[0], reset_point=np.zeros(2))
    rest = np.arange(scene.n_objects) != 2
    ref = scene.objects[2]
    want = _pc_reference(dec.candidates - ref, scene.objects[rest] - ref, np.ones(rest.sum()), scene.props - ref,
                         dec.d_valid, scene.n_props)
    np.testing.assert_allclose(dec.pc, want, rtol=0, atol=1e-12)


def test_scorer_on_a_scene_with_one_prop_and_one_object():
    """Nothing to compete with, no other object: PC is the lowest value, PR 0."""
    scene = Scene(Table((1.0, 1.0)), np.array([[0.5, 0.5]]), np.array([[0.4, 0.4]]))
    dec = make_planner("pihr", PRESETS["T2"], EngineSettings()).place(scene, 0, 0, (0.5, 0.6))
    assert np.all(dec.pr == 0.0)
    assert np.allclose(dec.pc, -dec.d_valid * np.sqrt(1))


@pytest.mark.parametrize("rule", RULES)
def test_moves_table_is_gains_passes(rule):
    rng = np.random.default_rng(11)
    th = Thresholds(15.0, 1.2, translation_rule=rule)
    v = rng.uniform(-1, 1, (30, 2))
    v[0] = 0.0  # no virtual move
    v[1] = 4e-4
    p = rng.uniform(-1, 1, (7, 5, 2))
    p[0, 0] = 0.0
    p[1, 1] = v[2] * 1.2  # on the gain's bound
    moves = search._Moves(v[:, 0], v[:, 1], th)
    np.testing.assert_array_equal(moves.passes(p[..., 0, None], p[..., 1, None]),
                                  passes(p[..., 0, None], p[..., 1, None], v[:, 0], v[:, 1], th))


def _lookahead_cases(planner, scene, rng, n: int = 6):
    """``n`` decisions to make, each a function giving (selection, placement): one user alone, or
    two with known next tasks, with and without rest points."""
    for i in range(n):
        up = _two_users(rng, scene, rest=i % 2 == 1) if i % 3 else None
        obj, prop = int(rng.integers(scene.n_objects // 2, scene.n_objects)), int(rng.integers(scene.n_props))
        target = rng.uniform(0.2, 1.8, 2)
        hand = scene.props[prop] + rng.uniform(-0.1, 0.1, 2)

        def decide(up=up, obj=obj, prop=prop, hand=hand, target=target):
            kw = {} if up is None else {"upcoming": up}
            sel = planner.select(scene, obj, hand, scene.objects[obj], **kw)
            pl = planner.place(scene, prop, obj, target, origin_real=scene.props[prop],
                               origin_virtual=scene.objects[obj], **kw)
            return sel, pl

        yield decide


def _two_users(rng, scene, rest):
    """An Upcoming for two users with known next tasks (script mode)."""
    m = scene.n_objects
    hands = rng.uniform(0.2, 1.8, (2, 2))
    rests = rng.uniform(0.2, 1.8, (2, 2)) if rest else np.full((2, 2), np.nan)
    may = np.ones((2, m), dtype=bool)
    may[1, : m // 2] = False
    tasks = tuple(Task(int(i % 2), int(rng.integers(m // 2, m)), rng.uniform(0.2, 1.8, 2)) for i in range(1, 4))
    return Upcoming(0, hands, hands + rng.uniform(-0.05, 0.05, (2, 2)), rng.uniform(0.2, 1.8, (2, 2)), rests, may,
                    target=rng.uniform(0.2, 1.8, 2), tasks=tasks, next_users=(1, 0, 1, 0))


@pytest.mark.parametrize("method", ["expected", "lookahead1", "lookahead3"])
@pytest.mark.parametrize("rule", RULES)
def test_lookahead_decides_the_same_with_and_without_the_tables(monkeypatch, method, rule):
    """Picks and placements of the look-ahead planners, one user and two (the other user's table is
    per state), with and without rest points: the same choices and the same expected resets by the
    search's fast path (its tables laid out by objects) and its plain one (``search.SCORER`` False)."""
    spec = generate("U", 5, 1, Thresholds.preset("T2", rule))
    planner = make_planner(method, spec.thresholds, EngineSettings())
    scene = spec.engine_scene(planner.settings.footprint)
    rng = np.random.default_rng([len(method), rule == TWO_SIDED])
    built = []
    real_init = search._NextPickTables.__init__
    monkeypatch.setattr(search._NextPickTables, "__init__",
                        lambda self, *a: built.append(1) or real_init(self, *a))
    for decide in _lookahead_cases(planner, scene, rng):

        new = decide()
        with monkeypatch.context() as mp:
            mp.setattr(search, "SCORER", False)
            old = decide()
        for a, b in zip(new, old):
            assert a.prop == b.prop and np.array_equal(a.location, b.location)
            assert a.extra == b.extra
    assert built  # the tables were used


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("rest", [False, True])
def test_heuristic_with_the_tables_is_the_heuristic_without(rule, rest):
    """``_next_pick_free`` from one expansion's tables, on batches of children of a beam of several
    states and two users (the mover and the other), is its value built afresh for each batch."""
    rng = np.random.default_rng([rule == TWO_SIDED, rest])
    th = Thresholds(15.0, 1.2, translation_rule=rule)
    for _ in range(10):
        problem, beam, target, objects = random_beam_case(rng, th, rest)
        b, k, m = beam.real.shape[0], beam.props.shape[1], objects.shape[0]
        for obj in (None, int(rng.integers(m))):
            nxt = search.NextPick(np.array([0.4, 0.6]), objects, np.ones(m, dtype=bool), obj)
            tables = search._NextPickTables(problem, beam, 0, target, nxt)
            for n in (1, 9, 40):
                parent, prop = rng.integers(0, b, n), rng.integers(0, k, n)
                loc = target + rng.uniform(-0.3, 0.3, (n, 2))
                got = search._next_pick_free(problem, beam, parent, prop, loc, 0, target, nxt, tables)
                want = search._next_pick_free(problem, beam, parent, prop, loc, 0, target, nxt)
                np.testing.assert_array_equal(got, want)
                # and against a reference that tests every child by gains.passes directly
                ref = np.zeros(n)
                for u2, pu in enumerate(nxt.user_probs):
                    idx = [obj] if obj is not None else np.flatnonzero(problem.may_move[u2])
                    if len(idx) == 0:
                        continue
                    for c in range(n):
                        q = beam.props[parent[c]].copy()
                        q[prop[c]] = loc[c]
                        if u2 == 0:
                            r0, v0 = ((problem.rest_points[0] - (target - loc[c]), problem.rest_points[0]) if rest
                                      else (loc[c], target))
                        else:
                            r0, v0 = beam.real[parent[c], 1], beam.virtual[parent[c], 1]
                        p, v = q - r0, objects[idx] - v0
                        ok = passes(p[:, 0, None], p[:, 1, None], v[None, :, 0], v[None, :, 1], th)
                        ref[c] += pu * (1.0 - ok.any(axis=0).mean())
                np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
