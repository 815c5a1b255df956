"""A task model's weights in the look-ahead's heuristic (``NextPick.weights``, docs/design.md §11):
equal weights are today's plain mean to the bit, a one-hot weight is the known next object, and any weights give
the weighted mean of the per-object terms, by every path (tables, plain, compiled kernels when built)."""

from __future__ import annotations

import numpy as np
import pytest

from pihr.server.engine import Thresholds, kernels, search
from tests.support.beams import random_beam_case

PATHS = {"tables": search._next_pick_free, "plain": search._next_pick_by_children, "kernels": search._next_pick_free}


def _children(rng, beam, target, n=25):
    b, k = beam.real.shape[0], beam.props.shape[1]
    return rng.integers(0, b, n), rng.integers(0, k, n), target + rng.uniform(-0.3, 0.3, (n, 2))


@pytest.mark.parametrize("path", sorted(PATHS))
@pytest.mark.parametrize("rest", [False, True])
def test_weights_are_the_weighted_mean_of_the_known_objects(monkeypatch, path, rest):
    heuristic = PATHS[path]
    if path == "kernels":  # the kernels' Python source, uncompiled: the same loops numba would build
        monkeypatch.setattr(kernels, "get", lambda: kernels._Kernels(lambda f: f))
    rng = np.random.default_rng([len(path), rest])
    th = Thresholds(15.0, 1.2)
    checked = 0
    for _ in range(12):
        problem, beam, target, objects = random_beam_case(rng, th, rest)
        m = objects.shape[0]
        kept = np.ones(m, dtype=bool)
        probs = np.array([0.4, 0.6])
        parent, prop, loc = _children(rng, beam, target)
        plain = heuristic(problem, beam, parent, prop, loc, 0, target, search.NextPick(probs, objects, kept))
        equal = problem.may_move / np.maximum(problem.may_move.sum(axis=1, keepdims=True), 1)
        same = heuristic(problem, beam, parent, prop, loc, 0, target,
                         search.NextPick(probs, objects, kept, weights=equal))
        np.testing.assert_array_equal(same, plain)  # bit for bit: today's floats
        # per user, one-hot on an object: the heuristic of that object known
        for u in (0, 1):
            mine = np.flatnonzero(problem.may_move[u])
            if mine.size < 2:
                continue
            only = np.zeros(2)
            only[u] = 1.0
            terms = []
            for j in mine:
                w = np.zeros((2, m))
                w[u, j] = 1.0
                got = heuristic(problem, beam, parent, prop, loc, 0, target,
                                search.NextPick(only, objects, kept, weights=w))
                known = heuristic(problem, beam, parent, prop, loc, 0, target,
                                  search.NextPick(only, objects, kept, obj=int(j)))
                np.testing.assert_array_equal(got, known)
                terms.append(got)
            w = np.zeros((2, m))
            w[u, mine] = rng.choice([1.0, 2.0, 5.0], mine.size)
            got = heuristic(problem, beam, parent, prop, loc, 0, target, search.NextPick(only, objects, kept, weights=w))
            want = (w[u, mine] / w[u, mine].sum()) @ np.array(terms)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
            checked += 1
    assert checked >= 6


def test_weights_reach_the_search_and_its_expected_cost():
    """Through ``search`` (a live placement): all the tail's weight on one object changes the expected cost on some
    scene (found by a seeded search here), and never below the best of the one-hot costs when the mean is taken."""
    th = Thresholds(15.0, 1.2)
    differed = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        problem, beam, target, objects = random_beam_case(rng, th, False)
        m, k = objects.shape[0], beam.props.shape[1]
        start = search.Beam.start(beam.props[0], beam.real[0], beam.virtual[0])
        step = search.Step(0, 0, target, objects, np.ones(m, dtype=bool), prop=int(rng.integers(k)))
        tail = np.array([1.0, 0.0])
        mine = np.flatnonzero(problem.may_move[0])
        if mine.size < 2:
            continue

        def cost(weights, problem=problem, start=start, step=step, tail=tail):
            return search.search(problem, start, [step], tail, 4, 4, tail_weights=weights).key

        plain = cost(None)
        one_hot = []
        for j in mine:
            w = np.zeros((2, m))
            w[0, j] = 1.0
            one_hot.append(cost(w))
        assert plain >= min(one_hot) - 1e-12
        if max(one_hot) - min(one_hot) > 0.5:
            differed += 1
            assert max(one_hot) != plain != min(one_hot)
    assert differed >= 1
