"""The engine's per-decision fixed cost cut (issue 17) changes no decision: every fast path against the
plain one it replaces, bit for bit, on many random scenes.

- PIHR's placement by its fused scorer (``planners._Fused``, the lattices on the grid's mask) against the
  plain functions (``planners.SCORER`` False: ``proxy_closeness``, ``reset_avoidance``, ``punishment`` on
  each lattice, ``_coarse_to_fine``): the same choice, candidates, PC, PR, PN, I, θ, g (their bytes).
- The look-ahead's search by its fast path against its plain one (``search.SCORER`` False: the cone in its
  box, ``gains_of_moves`` and ``needs_reset``, the heuristic laid out (children, props, objects) with its
  tables built per batch, the children scored in doubling chunks, the next beam chosen among all): the
  same picks, placements and planned resets, and a whole simulated run; and the pieces alone.
- The pieces alone: the grid mask against ``disc_grid`` and ``footprint_fits``, D against its binary
  search by counting, the lattices of ``_lattices`` against ``_coarse_to_fine``'s.

The references are computed here, in the same run, by the plain code; nothing is hard-coded."""

from __future__ import annotations

import numpy as np
import pytest

from pihr.server.engine import EngineSettings, Table, Thresholds, make_planner, planners, search
from pihr.server.engine.gains import (
    TWO_SIDED,
    gains_of_moves,
    needs_reset,
    needs_reset_of_moves,
    reset_and_length,
    reset_and_length_of,
)
from pihr.server.engine.geometry import disc_grid, footprint_fits, grid_lattice, grid_mask
from pihr.server.engine.scene_parameters import coverage, pair_distances, valid_proxy_distance
from pihr.server.engine.settings import Budget
from pihr.server.scenes.scenario import generate
from tests.engine.test_scorer import _lookahead_cases

RULES = ["one-sided", TWO_SIDED]
SETTINGS = [EngineSettings(reset_aware=True), EngineSettings(), EngineSettings(reset_aware=True).full_grid(),
            EngineSettings(cell_rule="fixed"), EngineSettings(reset_aware=True, coarse_factor=5, coarse_max=20)]


def _case(rng: np.random.Generator, i: int):
    """A random placement: scene size, rule and thresholds, settings, weights (none, exact, any), rest
    point, reset point, hand off the prop, and now and then a prop on the target or an object on it."""
    n_objects, n_props, side = [(10, 5, 2.0), (40, 10, 3.0), (6, 2, 1.0), (100, 20, 3.0)][i % 4 if i % 9 else 3]
    th = Thresholds.preset(["T1", "T2", "T3"][i % 3], RULES[(i // 3) % 2])
    spec = generate("U", 1000 + i, 1, th, n_objects=n_objects, n_props=n_props, table_size=(side, side))
    scene = spec.engine_scene(0.1)
    obj, prop = int(rng.integers(scene.n_objects)), int(rng.integers(scene.n_props))
    target = rng.uniform(0.1, side - 0.1, 2)
    if i % 11 == 5:
        target = scene.objects[(obj + 1) % scene.n_objects].copy()  # an object on the target
    kw = {"reset_point": rng.uniform(0, side, 2) if i % 3 else None,
          "next_from_virtual": rng.uniform(0.1, side - 0.1, 2) if i % 5 == 1 else None,
          "origin_real": scene.props[prop] + rng.uniform(-0.05, 0.05, 2) if i % 2 else None,
          "origin_virtual": scene.objects[obj] if i % 7 else target.copy()}
    if i % 4 == 1:
        kw["weights"] = rng.uniform(0.0, 2.0, scene.n_objects)  # sums not exact: the readiness per lattice
    elif i % 4 == 3:
        kw["weights"] = rng.choice([0.0, 0.5, 1.0, 1.5], scene.n_objects)
    return th, SETTINGS[i % len(SETTINGS)], scene, prop, obj, target, kw


FIELDS = ("candidates", "pc", "pr", "pn", "importance", "location", "virtual_target", "origin_real", "origin_virtual")


@pytest.mark.parametrize("part", range(4))
def test_fused_placements_are_the_plain_functions_bit_for_bit(monkeypatch, part):
    """200 random placements (50 per part), the plain path's decision computed first, in the same run."""
    rng = np.random.default_rng(part)
    fused_lattices = []
    real = planners._Fused.lattice
    monkeypatch.setattr(planners._Fused, "lattice", lambda self, idx: fused_lattices.append(1) or real(self, idx))
    for i in range(part * 50, part * 50 + 50):
        th, s, scene, prop, obj, target, kw = _case(rng, i)
        planner = make_planner("pihr", th, s)
        with monkeypatch.context() as mp:
            mp.setattr(planners, "SCORER", False)
            want = planner.place(scene, prop, obj, target, **kw)
        got = planner.place(scene, prop, obj, target, **kw)
        assert (got.prop, got.obj, got.chosen, got.needs_reset, got.fallback) == \
               (want.prop, want.obj, want.chosen, want.needs_reset, want.fallback), i
        assert (got.theta, got.gain, got.d_valid, got.r_region, got.extra) == \
               (want.theta, want.gain, want.d_valid, want.r_region, want.extra), i
        for name in FIELDS:
            a, b = getattr(got, name), getattr(want, name)
            assert (a is None) == (b is None) and (a is None or (a.shape == b.shape and a.tobytes() == b.tobytes())), \
                (i, name)
    assert fused_lattices  # the fused path ran


def test_a_cut_placement_is_cut_the_same(monkeypatch):
    """The budget read between the same lattices: a clock that runs out after n readings cuts both paths
    after the same lattice."""
    rng = np.random.default_rng(9)
    for i in range(12):
        th, s, scene, prop, obj, target, kw = _case(rng, 4 * i)
        s = s.with_(budget_free_work=0.0, cell_rule="fixed", coarse_factor=4, coarse_max=40)
        for readings in (1, 2, 3):
            results = []
            for scorer in (False, True):
                planner = planners.PIHR(th, s, timer=_clock(readings))
                with monkeypatch.context() as mp:
                    mp.setattr(planners, "SCORER", scorer)
                    results.append(planner.place(scene, prop, obj, target, **kw))
            want, got = results
            assert got.extra == want.extra and np.array_equal(got.location, want.location)
            assert got.importance.tobytes() == want.importance.tobytes()


def test_lattices_are_coarse_to_fines(monkeypatch):
    """``_lattices`` on a grid's mask scores the lattices ``_coarse_to_fine`` scores, point for point, in
    order, with the same budget readings, whatever the scores (ties included)."""
    rng = np.random.default_rng(4)
    for t in range(300):
        side = float(rng.uniform(0.3, 2.0))
        others = rng.uniform(-side, side, (int(rng.integers(0, 6)), 2))
        keep, _, half = grid_mask(np.zeros(2), float(rng.uniform(0.05, 0.6)), float(rng.choice([0.02, 0.03, 0.05])),
                                  0.1, Table((2 * side, 2 * side), (-side, -side)), others, np.full(len(others), 0.1))
        jj, ii = np.nonzero(keep)
        if ii.size == 0:
            continue
        s = EngineSettings(coarse_factor=int(rng.choice([2, 3, 5])), coarse_max=int(rng.choice([4, 20, 128])),
                           refine_keep=int(rng.choice([1, 4])), placement=["coarse-to-fine", "full"][t % 7 == 0],
                           budget_free_work=0.0)
        values = rng.choice([0.0, 1.0, 2.0], ii.size) if t % 2 else rng.normal(size=ii.size)  # ties or none
        for readings in (1, 2, 100):
            a = _run_lattices(True, keep, ii, jj, half, values, s, readings)
            b = _run_lattices(False, keep, ii, jj, half, values, s, readings)
            assert len(a[0]) == len(b[0]) and all(np.array_equal(x, y) for x, y in zip(a[0], b[0]))
            for x, y in zip(a[1:5], b[1:5]):
                assert np.array_equal(x, y)
            assert a[5] == b[5]


def _clock(readings: int):
    """A clock at 0 s for its first ``readings`` readings, then an hour on."""
    times = iter([0.0] * readings + [3600.0] * 1000)
    return lambda: next(times)


def _run_lattices(fast: bool, keep, ii, jj, half, values, s, readings):
    """The lattices scored (each lattice's points), and what comes back, by ``_lattices`` or by
    ``_coarse_to_fine``, for scores ``values`` of the grid points."""
    seen = []
    budget = Budget(8.0, _clock(readings), 0.0)

    def score(idx):
        seen.append(idx.copy())
        return values[idx] * 2, values[idx] * 3, values[idx]

    if fast:
        sel, pc, pr, imp, cut = planners._lattices(keep, ii, jj, half, score, s, budget, 1.0)
    else:
        done, (pc, pr, imp), cut = planners._coarse_to_fine(np.stack([ii - half, jj - half], axis=1), score, s,
                                                           budget, 1.0)
        sel = np.flatnonzero(done)
        pc, pr, imp = pc[sel], pr[sel], imp[sel]
    return seen, sel, pc, pr, imp, cut


def test_grid_mask_is_disc_grid_where_the_prop_fits():
    rng = np.random.default_rng(2)
    for _ in range(300):
        side = float(rng.uniform(0.3, 3.0))
        table = Table((side, float(rng.uniform(0.3, 3.0))), tuple(rng.uniform(-1, 1, 2)))
        centre = rng.uniform(-1, 2, 2)
        if rng.random() < 0.3:
            centre = np.round(centre, 2)
        radius, cell, size = float(rng.uniform(0, 0.8)), float(rng.choice([0.02, 0.03, 0.045, 0.06])), float(rng.uniform(0, 0.3))
        others = rng.uniform(-1, 2, (int(rng.integers(0, 8)), 2))
        other_sizes = rng.uniform(0, 0.3, len(others))
        want = disc_grid(centre, radius, cell)
        want = want[footprint_fits(want, size, table, others, other_sizes)]
        pts, ij = grid_lattice(centre, radius, cell, size, table, others, other_sizes)
        np.testing.assert_allclose(pts, want, rtol=0, atol=1e-12)
        assert np.allclose(pts, centre + ij * cell, rtol=0, atol=1e-12)
        keep, axes, _ = grid_mask(centre, radius, cell, size, table, others, other_sizes)
        jj, ii = np.nonzero(keep)
        assert np.array_equal(np.stack([axes[0][ii], axes[1][jj]], axis=1), pts)


def test_valid_proxy_distance_is_its_binary_search_by_counting():
    """Algorithm 1 as written: probe the midpoint, count the pairs below it, halve the interval."""
    rng = np.random.default_rng(6)
    for _ in range(300):
        props, objects = rng.uniform(-1, 1, (int(rng.integers(1, 8)), 2)), rng.uniform(-1, 1, (int(rng.integers(1, 15)), 2))
        ratio, tol = float(rng.choice([0.3, 0.8, 1.0, 3.0, 100.0])), float(rng.choice([1e-3, 1e-2]))
        d = pair_distances(props, objects)
        lo, hi = float(d.min()), float(d.max())
        found, mid = False, (lo + hi) / 2.0
        while hi - lo >= tol:
            mid = (lo + hi) / 2.0
            if coverage(d, objects.shape[0], mid) >= ratio:
                hi, found = mid, True
            else:
                lo = mid
        assert valid_proxy_distance(props, objects, ratio, tol) == (hi if found else 2.0 * mid)


@pytest.mark.parametrize("rule", RULES)
def test_reset_of_moves_is_needs_reset_of_gains(rule):
    """Near θ_T and g_T (and at 0° and 180°), the moves within ε, no virtual move."""
    rng = np.random.default_rng(rule == TWO_SIDED)
    for t in range(400):
        th = Thresholds(float(rng.choice([1e-6, 5.0, 15.0, 30.0, 90.0, 179.99999, 180.0])),
                        float(rng.choice([1.0001, 1.2, 3.0])), translation_rule=rule)
        v = rng.uniform(-1, 1, 2) * (1e-4 if t % 19 == 0 else 1.0)
        n = 300
        phi = np.arctan2(v[1], v[0]) + rng.choice([-1, 1], n) * (np.radians(th.angular_deg) + rng.normal(0, 1e-8, n))
        r = np.linalg.norm(v) / th.translation * (1 + rng.normal(0, 1e-12, n)) if t % 2 else rng.uniform(0, 2, n)
        p = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
        p[:20] = rng.uniform(-5e-4, 5e-4, (20, 2))
        p[20] = 0.0
        np.testing.assert_array_equal(needs_reset_of_moves(p, v, th), needs_reset(*gains_of_moves(p, v, rule), th))
        assert reset_and_length(p, v, th)[1].tobytes() == np.hypot(p[:, 0], p[:, 1]).tobytes()


@pytest.mark.parametrize("rule", RULES)
def test_reset_of_moves_per_state_is_needs_reset_of_gains(rule):
    """The pick's test: a virtual move per row (state), the real moves per (state, prop)."""
    rng = np.random.default_rng([rule == TWO_SIDED, 1])
    for t in range(300):
        th = Thresholds(float(rng.choice([5.0, 15.0, 30.0, 180.0])), float(rng.choice([1.1, 1.2])), translation_rule=rule)
        b, k = int(rng.integers(1, 7)), int(rng.integers(1, 7))
        v = rng.uniform(-1, 1, (b, 1, 2))
        v[0] = 0.0 if t % 3 == 0 else v[0]  # no virtual move
        ang = np.arctan2(v[..., 1], v[..., 0]) + rng.choice([-1, 1], (b, k)) * (np.radians(th.angular_deg)
                                                                                + rng.normal(0, 1e-8, (b, k)))
        p = rng.uniform(0, 1.5, (b, k, 1)) * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        p[0, 0] = 0.0  # no real move
        over, length = reset_and_length_of(p[..., 0], p[..., 1], v[..., 0], v[..., 1], th)
        np.testing.assert_array_equal(over, needs_reset(*gains_of_moves(p, v, rule), th))
        assert length.tobytes() == np.hypot(p[..., 0], p[..., 1]).tobytes()


def _box_cone(monkeypatch):
    monkeypatch.setattr(search, "CONE_ROWS_MIN_BOX", 1 << 62)


@pytest.mark.parametrize("rule", RULES)
def test_the_cone_row_by_row_is_the_cone_in_its_box(monkeypatch, rule):
    rng = np.random.default_rng([rule == TWO_SIDED, 5])
    for t in range(300):
        th = Thresholds(float(rng.choice([2.0, 5.0, 15.0, 30.0, 60.0, 79.0])), float(rng.choice([1.05, 1.2, 2.0])),
                        translation_rule=rule)
        side = float(rng.uniform(0.5, 4.0))
        b, k = int(rng.integers(1, 7)), int(rng.integers(1, 8))
        props, target = rng.uniform(0, side, (b, k, 2)), rng.uniform(0, side, 2)
        props[:, 0] = target + rng.uniform(-0.05, 0.05, 2)
        problem = search.Problem(Table((side, side)), rng.uniform(0.0, 0.2, k), np.zeros((1, 2)), np.full((1, 2), np.nan),
                                 np.ones((1, 3), dtype=bool), th, EngineSettings())
        allowed = rng.random((b, k)) > 0.2
        move = [rng.uniform(-1, 1, 2), np.array([0.3, 0.0]), np.array([0.0, -0.4])][t % 3]
        d, cell = rng.uniform(0.05, 1.2, b), float(rng.choice([0.02, 0.03, 0.06]))
        with monkeypatch.context() as mp:
            mp.setattr(search, "CONE_ROWS_MIN_BOX", -1)
            rows = search._cone_cells(problem, props, allowed, target, move, d, cell)
        with monkeypatch.context() as mp:
            _box_cone(mp)
            box = search._cone_cells(problem, props, allowed, target, move, d, cell)
        for a, c in zip(rows, box):
            assert a.dtype == c.dtype and a.shape == c.shape and np.array_equal(a, c)


def _plain_search(mp):
    """The look-ahead's plain path (``search.SCORER`` False: every piece as it was)."""
    mp.setattr(search, "SCORER", False)


def test_the_heuristic_laid_out_by_objects_is_the_heuristic_by_children():
    from tests.support.beams import random_beam_case
    for rule in RULES:
        for rest in (False, True):
            rng = np.random.default_rng([rule == TWO_SIDED, rest, 3])
            th = Thresholds(15.0, 1.2, translation_rule=rule)
            for _ in range(15):
                problem, beam, target, objects = random_beam_case(rng, th, rest)
                b, k, m = beam.real.shape[0], beam.props.shape[1], objects.shape[0]
                for obj in (None, int(rng.integers(m))):
                    nxt = search.NextPick(np.array([0.4, 0.6]), objects, np.ones(m, dtype=bool), obj)
                    for n in (1, 9, 300):
                        parent, prop = rng.integers(0, b, n), rng.integers(0, k, n)
                        loc = target + rng.uniform(-0.3, 0.3, (n, 2))
                        loc[0] = beam.props[parent[0], (prop[0] + 1) % k]  # on another prop: no real move
                        got = search._next_pick_free(problem, beam, parent, prop, loc, 0, target, nxt)
                        want = search._next_pick_by_children(problem, beam, parent, prop, loc, 0, target, nxt)
                        assert got.tobytes() == want.tobytes()


@pytest.mark.parametrize("method", ["expected", "lookahead1", "lookahead3"])
@pytest.mark.parametrize("rule", RULES)
def test_lookahead_decides_as_with_its_plain_pieces(monkeypatch, method, rule):
    """Picks and placements, one user and two, with and without rest points, on two scenes."""
    for seed in (5, 6):
        spec = generate("U", seed, 1, Thresholds.preset("T2", rule))
        planner = make_planner(method, spec.thresholds, EngineSettings())
        scene = spec.engine_scene(planner.settings.footprint)
        rng = np.random.default_rng([len(method), rule == TWO_SIDED, seed])
        for decide in _lookahead_cases(planner, scene, rng, 5):
            with monkeypatch.context() as mp:
                _plain_search(mp)
                want = decide()
            got = decide()
            for a, b in zip(got, want):
                assert a.prop == b.prop and a.location.tobytes() == b.location.tobytes()
                assert a.needs_reset == b.needs_reset and a.extra == b.extra


def test_a_simulated_lookahead_run_is_its_plain_pieces_run(monkeypatch):
    """A whole run of lookahead3 on scene U at T2 (the session, the simulated users): the same resets,
    move by move."""
    from pihr.server.study.simulator.runner import RunConfig, run_one
    spec = generate("U", 3, 12, Thresholds.preset("T2"))
    got = run_one(spec, RunConfig("lookahead3", check_legal=True), 3)
    with monkeypatch.context() as mp:
        _plain_search(mp)
        want = run_one(spec, RunConfig("lookahead3", check_legal=True), 3)
    assert got["decisions"] == want["decisions"] and got["resets"] == want["resets"]
    assert got["hand_distance_per_move_m"] == want["hand_distance_per_move_m"]
