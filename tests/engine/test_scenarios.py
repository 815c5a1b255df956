"""What a task model knows of the moves (docs/design.md §11): the next moves with their targets in the
look-ahead's heuristic (``NextPick.moves``, the placement judged by ``search.Placing``), and a free-mode
pick judged over the move's target scenarios (``ahead.Scenario``, ``sample_scenarios``)."""

from __future__ import annotations

import numpy as np
import pytest

from pihr.server.engine import EngineSettings, Thresholds, make_planner, search
from pihr.server.engine.ahead import Scenario, Upcoming, sample_scenarios
from pihr.server.engine.gains import passes
from pihr.server.scenes.scenario import generate
from tests.support.beams import random_beam_case

PATHS = {"tables": search._next_pick_free, "plain": search._next_pick_by_children}


def _brute_placing(p, o, t, d, th: Thresholds, rings: int = 40, spokes: int = 180) -> bool:
    """Some point of the disc (t, d), on a fine polar grid, passes the gain test from p for the move o → t."""
    r = np.linspace(0, d, rings)[:, None]
    a = np.linspace(0, 2 * np.pi, spokes, endpoint=False)[None]
    qx, qy = t[0] + r * np.cos(a), t[1] + r * np.sin(a)
    return bool(passes(qx - p[0], qy - p[1], t[0] - o[0], t[1] - o[1], th).any())


@pytest.mark.parametrize("rule", ["one-sided", "two-sided"])
def test_placing_never_refuses_a_placement_the_disc_allows_and_mostly_agrees(rule):
    """The closed form's two tests are necessary (the cone meets the disc; the disc reaches |v| / g): it never
    says no where a point of the disc passes, and on random cases it agrees with the brute force nearly always."""
    th = Thresholds(15.0, 1.2, translation_rule=rule)
    rng = np.random.default_rng(7)
    agree = missed = 0
    n = 600
    for _ in range(n):
        p, o, t = rng.uniform(0, 1.5, (3, 2))
        d = float(rng.uniform(0.03, 0.4))
        got = bool(search.place_possible(p[0], p[1], o[0], o[1], t[0], t[1], d, th))
        want = _brute_placing(p, o, t, d, th)
        missed += want and not got
        agree += got == want
    assert missed == 0
    assert agree >= 0.95 * n


def test_placing_is_the_same_laid_out_any_way():
    th = Thresholds(15.0, 1.2)
    rng = np.random.default_rng(3)
    o, t = rng.uniform(0, 1, (5, 2)), rng.uniform(0, 1, (5, 2))
    p = rng.uniform(0, 1, (7, 2))
    d = 0.2
    table = search.Placing(o[:, 0], o[:, 1], t[:, 0], t[:, 1], th).at(p[:, 0, None], p[:, 1, None], d)  # (7, 5)
    for i in range(7):
        for j in range(5):
            one = search.place_possible(p[i, 0], p[i, 1], o[j, 0], o[j, 1], t[j, 0], t[j, 1], d, th)
            assert bool(one) == bool(table[i, j])


@pytest.mark.parametrize("path", sorted(PATHS))
@pytest.mark.parametrize("rest", [False, True])
def test_moves_placeable_anywhere_are_the_weights_of_their_objects(path, rest):
    """With a D so large that every placement can avoid a reset, a move's term is its object's pick term:
    the moves' heuristic is the weights heuristic with each object weighing its moves' share."""
    heuristic = PATHS[path]
    rng = np.random.default_rng([len(path), rest])
    th = Thresholds(15.0, 1.2)
    for _ in range(8):
        problem, beam, target, objects = random_beam_case(rng, th, rest)
        m, u = objects.shape[0], problem.may_move.shape[0]
        kept = np.ones(m, dtype=bool)
        obj = np.concatenate([np.flatnonzero(problem.may_move[i]) for i in range(u)])
        owner = np.concatenate([np.full(problem.may_move[i].sum(), i) for i in range(u)])
        obj, owner = np.r_[obj, obj], np.r_[owner, owner]  # two moves per object
        targets = rng.uniform(0, 1.5, (obj.size, 2))
        w = np.zeros((u, obj.size))
        w[owner, np.arange(obj.size)] = rng.uniform(0.1, 1.0, obj.size)
        w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
        per_object = np.zeros((u, m))
        np.add.at(per_object, (owner, obj), w[owner, np.arange(obj.size)])
        probs = np.array([0.4, 0.6])
        n = 20
        parent, prop = rng.integers(0, beam.real.shape[0], n), rng.integers(0, beam.props.shape[1], n)
        loc = target + rng.uniform(-0.3, 0.3, (n, 2))
        big = np.full(beam.real.shape[0], 1e6)
        tables = search._NextPickTables(problem, beam, 0, target,
                                        search.NextPick(probs, objects, kept,
                                                        moves=search.NextMoves(obj, targets, w)), big)
        got = heuristic(problem, beam, parent, prop, loc, 0, target,
                        search.NextPick(probs, objects, kept, moves=search.NextMoves(obj, targets, w)), tables)
        want = heuristic(problem, beam, parent, prop, loc, 0, target,
                         search.NextPick(probs, objects, kept, weights=per_object))
        np.testing.assert_allclose(got, want, atol=1e-12)


def _all(value: bool):
    """A stand-in for ``Placing.at`` that answers ``value`` for every (prop, move)."""
    return lambda self, px, py, d: np.full(np.broadcast_shapes(np.shape(px), np.shape(self.tx)), value)


@pytest.mark.parametrize("path", sorted(PATHS))
def test_a_move_whose_placement_cannot_avoid_a_reset_counts_as_a_reset(monkeypatch, path):
    """The heuristic asks the placement too: where ``Placing`` says no prop can place a move, the move counts
    whole, whatever its pick; where it says every prop can, the moves are their objects' pick terms."""
    th = Thresholds(15.0, 1.2)
    heuristic = PATHS[path]
    checked = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        problem, beam, target, objects = random_beam_case(rng, th, False)
        m = objects.shape[0]
        kept = np.ones(m, dtype=bool)
        obj = np.flatnonzero(problem.may_move[1])
        w = np.zeros((2, obj.size))
        w[1] = 1.0 / obj.size
        nxt = search.NextPick(np.array([0.0, 1.0]), objects, kept, moves=search.NextMoves(obj, objects[obj] + 0.25, w))
        parent, prop = np.zeros(5, dtype=np.intp), np.arange(5) % beam.props.shape[1]
        loc = target + rng.uniform(-0.2, 0.2, (5, 2))
        per_object = np.vstack([np.zeros(m), np.bincount(obj, minlength=m) / obj.size])
        picks = heuristic(problem, beam, parent, prop, loc, 0, target,
                          search.NextPick(np.array([0.0, 1.0]), objects, kept, weights=per_object))
        if np.allclose(picks, 1.0):
            continue  # every pick needs a reset here: the placement's answer cannot show
        with monkeypatch.context() as mp:
            mp.setattr(search.Placing, "at", _all(False))
            np.testing.assert_allclose(heuristic(problem, beam, parent, prop, loc, 0, target, nxt), 1.0)
            mp.setattr(search.Placing, "at", _all(True))
            np.testing.assert_allclose(heuristic(problem, beam, parent, prop, loc, 0, target, nxt), picks, atol=1e-12)
        checked += 1
    assert checked >= 10


def test_sample_scenarios_keeps_few_and_samples_many_by_weight():
    few = tuple(Scenario(np.array([i, 0.0]), w) for i, w in enumerate([1.0, 3.0]))
    assert [(float(sc.target[0]), share) for sc, share in sample_scenarios(few, 4)] == [(0.0, 0.25), (1.0, 0.75)]
    many = tuple(Scenario(np.array([i, 0.0]), w) for i, w in enumerate([1.0, 0.0, 6.0, 1.0, 0.0, 2.0]))
    got = sample_scenarios(many, 3)
    assert sum(share for _, share in got) == pytest.approx(1.0) and len(got) <= 3
    chosen = {int(sc.target[0]): share for sc, share in got}
    assert 1 not in chosen and 4 not in chosen  # weight 0: never drawn
    assert chosen[2] == max(chosen.values())  # the heaviest takes the most
    # the midpoints 1/6, 1/2, 5/6 of the cumulative weight (0.1, 0.7, 0.8, 1.0): items 2, 2 and 5
    assert [(int(sc.target[0]), share) for sc, share in got] == [(2, pytest.approx(2 / 3)), (5, pytest.approx(1 / 3))]
    with pytest.raises(ValueError, match="not all 0"):
        sample_scenarios((Scenario(np.zeros(2), 0.0),), 2)


def test_a_pick_with_one_sure_scenario_decides_as_the_pick_with_its_target_known():
    """One scenario of weight 1, judged on the engine's own grid, is the script-mode pick: the same search's
    first level (every prop's best placement)."""
    settings = EngineSettings(scenario_cell=0.03, future_cell=0.03, cell=0.03)
    checked = 0
    for seed in range(6):
        spec = generate("U", seed)
        planner = make_planner("expected", spec.thresholds, settings)
        scene = spec.engine_scene()
        rng = np.random.default_rng(seed)
        obj = int(rng.integers(scene.n_objects))
        target = np.asarray(scene.table.lo) + rng.uniform(0.2, 0.8, 2) * (np.asarray(scene.table.hi)
                                                                          - np.asarray(scene.table.lo))
        hand = np.asarray(scene.objects[obj]) + np.array([0.0, -0.4])
        known = Upcoming.alone(scene, hand, hand, target=target)
        sure = Upcoming.alone(scene, hand, hand)
        sure = Upcoming(sure.user, sure.hands_real, sure.hands_virtual, sure.reset_points, sure.rest_points,
                        sure.may_move, scenarios=(Scenario(target, 1.0),))
        a = planner.select(scene, obj, hand, hand, upcoming=known)
        b = planner.select(scene, obj, hand, hand, upcoming=sure)
        assert a.prop == b.prop
        assert b.extra["scenarios"] == 1
        checked += 1
    assert checked == 6
