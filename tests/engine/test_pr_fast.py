"""PR by exact pruning (``server/engine/reset_avoidance.py``) against the dense form it replaced (the
reference copy in ``bench/reference_pr.py``, which ``bench/pr.py`` times too): the same values (exactly the same (count > 0) pattern, values to
1e-9) on random scenes of several sizes, both translation rules, with and without a rest point,
with degenerate moves and on lattices where pairs fall exactly on the region's edge; and PIHR's
placements the same with either."""

from __future__ import annotations

import numpy as np
import pytest

import pihr.server.engine.reset_avoidance as fast
from pihr.server.engine import PRESETS, EngineSettings, Thresholds, make_planner, planners
from pihr.server.engine.gains import EPS, TWO_SIDED
from pihr.bench.reference_pr import reset_avoidance_dense as _reference
from pihr.server.engine.importance import reset_avoidance
from pihr.server.scenes.scenario import generate


def _counts(args, path):
    """(count, good) of the engine on ``args`` by ``path``: ``dense`` or ``tiles``."""
    cand, shift, fv, props, objs, w, r, th = args
    f = fast._Factors(np.asarray(cand, float).reshape(-1, 2), shift, fv, props, objs, w, r, th, EPS)
    return f.dense() if path == "dense" else f.pruned()


@pytest.fixture(params=["auto", "dense", "tiles", "small-tiles"])
def path(request, monkeypatch):
    """Run every comparison by the size rule, and by each path alone (tiles of the default size, and
    of 3 candidates, which leaves far fewer pairs in doubt)."""
    if request.param == "dense":
        monkeypatch.setattr(fast, "DENSE_MAX", 1 << 62)
    elif request.param in ("tiles", "small-tiles"):
        monkeypatch.setattr(fast, "DENSE_MAX", -1)
        if request.param == "small-tiles":
            monkeypatch.setattr(fast, "TILE_CANDIDATES", 3)
    return request.param


def _grid(centre, radius, cell):
    steps = np.arange(-int(np.ceil(radius / cell)), int(np.ceil(radius / cell)) + 1) * cell
    xx, yy = np.meshgrid(steps, steps)
    keep = xx ** 2 + yy ** 2 <= radius * radius
    return np.stack([centre[0] + xx[keep], centre[1] + yy[keep]], axis=1)


def _random_case(rng, k, m, table, rest, rule, degenerate):
    th = Thresholds(float(rng.choice([5.0, 15.0, 30.0, 60.0, 120.0, 180.0])), float(rng.choice([1.1, 1.2, 1.5])),
                    translation_rule=rule)
    props = rng.uniform(0.0, table, (k, 2))
    objs = rng.uniform(0.0, table, (m, 2))
    target = rng.uniform(0.0, table, 2)
    d = float(rng.uniform(0.05, 0.5)) * table / 3.0
    if rng.random() < 0.7:
        cand = _grid(target, d, float(rng.choice([0.02, 0.03, 0.05])) * table / 3.0)
    else:
        cand = target + rng.uniform(-d, d, (int(rng.integers(1, 400)), 2))
    fv = rng.uniform(0.0, table, 2) if rest else target.copy()
    shift = fv - target if rest else np.zeros(2)
    if degenerate:
        j = rng.integers(cand.shape[0], size=2)
        props[0] = cand[j[0]] + shift  # a prop exactly on a start
        if k > 1:
            props[1] = cand[j[1]] + shift + rng.uniform(-4e-4, 4e-4, 2)  # one within ε of another
        objs[0] = fv  # an object at from_virtual
        if m > 1:
            objs[1] = fv + rng.uniform(-4e-4, 4e-4, 2)
    r = float(rng.uniform(0.0, 1.5)) * table
    kind = rng.integers(4)
    if kind == 0:
        w = np.ones(m)
    elif kind == 1:
        w = rng.uniform(0.0, 2.0, m)
    elif kind == 2:
        w = rng.choice([0.0, 0.2, 0.3, 1.0], m)
    else:
        w = rng.uniform(0.0, 1.0, (k, m))
    if rng.random() < 0.5:  # in the target's frame, as the planner calls it
        props, objs, cand, fv = props - target, objs - target, cand - target, fv - target
    return cand, shift, fv, props, objs, w, r, th


def _check(args, path):
    want = _reference(*args)
    got = reset_avoidance(*args)
    assert got.shape == want.shape
    assert np.array_equal(got > 0, want > 0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    if path.endswith("tiles"):  # the sums themselves: the same booleans, summed in another order
        for a, b in zip(_counts(args, "tiles"), _counts(args, "dense")):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("size", [(1, 1), (3, 8), (4, 31), (5, 60), (12, 40), (19, 99)])
@pytest.mark.parametrize("rule", ["one-sided", TWO_SIDED])
@pytest.mark.parametrize("rest", [False, True])
def test_random_scenes_match_the_dense_form(size, rule, rest, path):
    k, m = size
    rng = np.random.default_rng([k, m, rule == TWO_SIDED, rest])
    for case in range(6):
        table = float(rng.choice([1.0, 2.0, 3.0, 6.0]))
        _check(_random_case(rng, k, m, table, rest, rule, degenerate=case % 2 == 1), path)


def test_degenerate_moves_count_as_the_gains_rule_says(path):
    """A prop on the start with an object at from_virtual is a good pair; either alone is not."""
    th = PRESETS["T2"]
    cand = _grid((0.0, 0.0), 0.3, 0.03)
    props = np.array([[0.0, 0.0], [0.6, 0.0], [0.03, 0.03]])
    objs = np.array([[0.0, 0.0], [0.6, 0.01], [1e-4, 0.0]])
    args = (cand, np.zeros(2), np.zeros(2), props, objs, np.ones(3), 2.0, th)
    _check(args, path)
    pr = reset_avoidance(*args)
    at_origin = int(np.flatnonzero((cand == 0).all(axis=1))[0])
    # from (0, 0): prop 0 is on the start, objects 0 and 2 are at from_virtual: 2 good of 9
    # (plus prop 1 → object 1, a small turn)
    assert pr[at_origin] == pytest.approx(3 / 9)


def test_lattice_ties_on_the_region_edge(path):
    """Binary-exact coordinates put many pairs exactly at distance R from a start pair's midpoint:
    the region test is inclusive there, as in the dense form."""
    rng = np.random.default_rng(7)
    th = PRESETS["T2"]
    for r in (0.25, 0.5, 0.625, 1.0):
        props = rng.integers(-8, 9, (6, 2)) * 0.125
        objs = rng.integers(-8, 9, (40, 2)) * 0.125
        cand = _grid((0.0, 0.0), 0.5, 0.0625)
        for shift, fv in ((np.zeros(2), np.zeros(2)), (np.array([0.25, -0.5]), np.array([0.25, -0.5]))):
            args = (cand, shift, fv, props, objs, np.ones(40), r, th)
            mid = (cand + shift + fv) / 2
            pm = ((props[:, None] + objs[None]) / 2).reshape(-1, 2)
            on_edge = np.isclose(((pm[:, None] - mid[None]) ** 2).sum(-1), r * r, rtol=0, atol=1e-15)
            assert on_edge.any()
            _check(args, path)


def test_extreme_thresholds(path):
    """θ_T near 0 or 180° (the angle is then tested per candidate) and a tiny region."""
    rng = np.random.default_rng(3)
    for angle in (1e-3, 0.05, 179.99, 180.0):
        for rule in ("one-sided", TWO_SIDED):
            args = list(_random_case(rng, 8, 50, 3.0, True, rule, degenerate=True))
            args[-1] = Thresholds(angle, 1.05, translation_rule=rule)
            _check(tuple(args), path)
    args = list(_random_case(rng, 8, 50, 3.0, False, "one-sided", degenerate=False))
    args[-2] = 0.0
    _check(tuple(args), path)


def test_empty_inputs():
    th = PRESETS["T2"]
    assert reset_avoidance(np.zeros((0, 2)), np.zeros(2), np.zeros(2), np.ones((2, 2)), np.ones((3, 2)),
                           np.ones(3), 1.0, th).shape == (0,)
    assert reset_avoidance(np.zeros((4, 2)), np.zeros(2), np.zeros(2), np.zeros((0, 2)), np.ones((3, 2)),
                           np.ones(3), 1.0, th).tolist() == [0.0] * 4


def test_the_big_scene_takes_the_tiles(monkeypatch):
    """On the issue's scene (100 objects, 20 props, 3 m) a full-grid placement's PR is past the
    dense size, so it goes by tiles."""
    spec = generate("U", 1, 1, PRESETS["T2"], n_objects=100, n_props=20, table_size=(3.0, 3.0))
    planner = make_planner("pihr", spec.thresholds, EngineSettings().full_grid())
    scene = spec.engine_scene(planner.settings.footprint)
    seen = []
    real = fast._Factors.pruned

    def spy(self):
        seen.append(self.n * self.k * self.m)
        return real(self)

    monkeypatch.setattr(fast._Factors, "pruned", spy)
    planner.place(scene, 0, 0, (1.5, 1.5), origin_real=scene.props[0], origin_virtual=scene.objects[0])
    assert len(seen) == 1 and seen[0] > fast.DENSE_MAX


@pytest.mark.parametrize("grid", ["coarse-to-fine", "full"])
@pytest.mark.parametrize("rule", ["one-sided", TWO_SIDED])
@pytest.mark.parametrize("n_objects,n_props,table", [(10, 5, 2.0), (40, 10, 3.0), (100, 20, 3.0)])
def test_pihr_places_the_same(monkeypatch, grid, rule, n_objects, n_props, table):
    """PIHR's placements (argmax of I) with the engine's PR and with the dense reference, from random
    hands to random targets, with and without a rest point, on the default grid and the full one."""
    spec = generate("U", n_objects, 1, Thresholds.preset("T2", rule), n_objects=n_objects, n_props=n_props,
                    table_size=(table, table))
    settings = EngineSettings().full_grid() if grid == "full" else EngineSettings()
    planner = make_planner("pihr", spec.thresholds, settings)
    scene = spec.engine_scene(planner.settings.footprint)
    rng = np.random.default_rng([n_objects, n_props, rule == TWO_SIDED])
    for i in range(8):
        obj = int(rng.integers(n_objects))
        prop = int(rng.integers(n_props))
        target = rng.uniform(0.1, table - 0.1, 2)
        rest = rng.uniform(0.1, table - 0.1, 2) if i % 2 else None
        kw = {"origin_real": scene.props[prop], "origin_virtual": scene.objects[obj], "next_from_virtual": rest}
        new = planner.place(scene, prop, obj, target, **kw)
        with monkeypatch.context() as mp:
            mp.setattr(planners, "reset_avoidance", _reference)
            old = planner.place(scene, prop, obj, target, **kw)
        assert new.chosen == old.chosen
        assert np.array_equal(new.location, old.location)
        np.testing.assert_allclose(new.pr, old.pr, rtol=0, atol=1e-9)
        assert np.array_equal(new.pr > 0, old.pr > 0)
