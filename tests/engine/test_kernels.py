"""The optional compiled kernels (``server/engine/kernels.py``, the ``fast`` extra; docs/design.md §6):
with the kernels on, PR, PC and PN of random scenes (both translation rules, with and without a rest
point, degenerate moves) are the numpy path's to 1e-12 with the same booleans, the look-ahead's
heuristic is the numpy path's exactly, and PIHR's and the look-ahead's decisions are the same with
the kernels on and off. Only when numba is importable."""

from __future__ import annotations

import sys

import numpy as np
import pytest

pytest.importorskip("numba")

from pihr.server.engine import EngineSettings, Thresholds, kernels, make_planner, search
from pihr.server.engine.gains import TWO_SIDED
from pihr.server.engine.importance import Closeness, Punishment, ResetAvoidance
from pihr.server.scenes.scenario import generate
from tests.engine.test_scorer import _degenerate, _lookahead_cases, _placements, _scene
from tests.support.beams import random_beam_case

RULES = ["one-sided", TWO_SIDED]


@pytest.fixture
def switch(monkeypatch, tmp_path):
    """``switch(True)`` turns the kernels on (whatever the environment says), ``switch(False)`` off.
    The kernels' cache goes to a fresh folder the first time they are built."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))

    def set_(on: bool) -> None:
        if on:
            monkeypatch.delenv("PIHR_NO_NUMBA", raising=False)
            monkeypatch.setattr(kernels, "ENABLED", True)
            assert kernels.get() is not None
        else:
            monkeypatch.setenv("PIHR_NO_NUMBA", "1")
            assert kernels.get() is None

    return set_


def both(switch, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` with the kernels on, then off."""
    switch(True)
    on = fn(*args, **kwargs)
    switch(False)
    return on, fn(*args, **kwargs)


def _pc_pr_pn(pc_s, pr_s, pn_s, c):
    return pc_s(c), pr_s(c), pn_s(c)


def test_the_switches(monkeypatch):
    monkeypatch.setattr(kernels, "ENABLED", False)
    monkeypatch.delenv("PIHR_NUMBA", raising=False)
    monkeypatch.delenv("PIHR_NO_NUMBA", raising=False)
    assert not kernels.wanted() and kernels.get() is None
    monkeypatch.setenv("PIHR_NUMBA", "1")
    assert kernels.wanted()
    monkeypatch.setenv("PIHR_NO_NUMBA", "1")  # the way out wins
    assert not kernels.wanted() and kernels.get() is None
    monkeypatch.setenv("PIHR_NO_NUMBA", "0")
    assert kernels.wanted()


def test_without_numba_the_numpy_path_runs(monkeypatch):
    """numba not importable: ``get()`` is None even when the kernels are asked for."""
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba then raises ImportError
    monkeypatch.setattr(kernels, "_compiled", [])
    monkeypatch.setattr(kernels, "ENABLED", True)
    monkeypatch.delenv("PIHR_NO_NUMBA", raising=False)
    assert kernels.get() is None


def test_the_cache_goes_to_the_users_cache_unless_told(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert kernels.cache_dir() == tmp_path / "pihr" / "numba"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "x"))
    assert kernels.cache_dir() == tmp_path / "x"


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("rest", [False, True])
@pytest.mark.parametrize("degenerate", [False, True])
def test_pr_pc_and_pn_kernels_are_the_numpy_paths(switch, rule, rest, degenerate):
    rng = np.random.default_rng([rule == TWO_SIDED, rest, degenerate, 17])
    seen_good = seen_inf = seen_reset = False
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
        if rng.random() < 0.3 and props.shape[0]:
            w = rng.uniform(0.0, 2.0, (props.shape[0], m))  # per (prop, object)
        r = float(rng.uniform(0.0, 2.0))
        n_props = props.shape[0] + 1
        pc_s = Closeness(objs, w if w.ndim == 1 else np.ones(m), props, d, n_props)
        pr_s = ResetAvoidance(shift, fv, props, objs, w, r, th)
        pn_s = Punishment(real, virt, target, th)
        for c in sets:  # one scorer, several sets, each by both paths
            (pc_on, pr_on, pn_on), (pc_off, pr_off, pn_off) = both(switch, _pc_pr_pn, pc_s, pr_s, pn_s, c)
            for name, a, b in zip(("PN", "theta", "g", "needs"), pn_on, pn_off):
                assert a.dtype == b.dtype and a.shape == b.shape, name
                assert np.array_equal(np.isinf(a), np.isinf(b)), name
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=name)
            seen_inf |= bool(np.isinf(pn_off[2]).any())
            seen_reset |= bool(pn_off[3].any() and not pn_off[3].all())
            assert pr_on.shape == pr_off.shape == (c.shape[0],)
            assert np.array_equal(pr_on > 0, pr_off > 0)
            assert np.array_equal(pr_on == 1.0, np.isclose(pr_off, 1.0, rtol=0, atol=1e-12))
            np.testing.assert_allclose(pr_on, pr_off, rtol=0, atol=1e-12)
            np.testing.assert_allclose(pc_on, pc_off, rtol=0, atol=1e-12)
            seen_good |= bool(np.any((pr_off > 0) & (pr_off < 1)))
    assert seen_good  # the tests did split pairs into good and bad
    assert seen_reset and (seen_inf or not degenerate)


def test_pr_kernel_on_a_large_layout(switch):
    """Past the dense form's size the numpy path prunes by tiles; the kernel tests every triple."""
    rng = np.random.default_rng(3)
    for rule in RULES:
        th = Thresholds(15.0, 1.2, translation_rule=rule)
        props, objs = rng.uniform(-1.5, 1.5, (19, 2)), rng.uniform(-1.5, 1.5, (99, 2))
        layout = ResetAvoidance(np.zeros(2), np.zeros(2), props, objs, rng.uniform(0, 1, 99), 1.2, th)
        c = rng.uniform(-0.5, 0.5, (400, 2))
        on, off = both(switch, layout, c)
        np.testing.assert_allclose(on, off, rtol=0, atol=1e-12)


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("settings", [EngineSettings(reset_aware=True), EngineSettings(),
                                      EngineSettings(reset_aware=True).full_grid()], ids=["c2f-aware", "c2f", "full"])
@pytest.mark.parametrize("size", [(10, 5, 2.0), (40, 10, 3.0)])
def test_pihr_places_the_same_with_the_kernels_on_and_off(switch, rule, settings, size):
    n_objects, n_props, table = size
    spec = generate("U", n_objects + n_props + 3, 1, Thresholds.preset("T2", rule), n_objects=n_objects,
                    n_props=n_props, table_size=(table, table))
    planner = make_planner("pihr", spec.thresholds, settings)
    scene = spec.engine_scene(settings.footprint)
    for prop, obj, target, kw in _placements(planner, scene, np.random.default_rng(n_objects + 1), 10, table):
        new, old = both(switch, planner.place, scene, prop, obj, target, **kw)
        assert new.chosen == old.chosen and np.array_equal(new.location, old.location)
        assert np.array_equal(new.candidates, old.candidates)
        assert (new.theta, new.gain, new.needs_reset) == (old.theta, old.gain, old.needs_reset)
        for name in ("pc", "pr", "pn", "importance"):
            np.testing.assert_allclose(getattr(new, name), getattr(old, name), rtol=0, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("rest", [False, True])
def test_heuristic_kernel_is_the_numpy_heuristic(switch, rule, rest):
    """``_next_pick_free`` on batches of children of a beam of several states, two users (the mover
    and the other), degenerate moves included: exactly the numpy path's values."""
    rng = np.random.default_rng([rule == TWO_SIDED, rest, 5])
    th = Thresholds(15.0, 1.2, translation_rule=rule)
    nonzero = False
    for _ in range(10):
        problem, beam, target, objects = random_beam_case(rng, th, rest)
        b, k, m = beam.real.shape[0], beam.props.shape[1], objects.shape[0]
        for obj in (None, int(rng.integers(m))):
            nxt = search.NextPick(np.array([0.4, 0.6]), objects, np.ones(m, dtype=bool), obj)
            tables = search._NextPickTables(problem, beam, 0, target, nxt)
            for n in (1, 9, 40):
                parent, prop = rng.integers(0, b, n), rng.integers(0, k, n)
                loc = target + rng.uniform(-0.3, 0.3, (n, 2))
                loc[0] = beam.real[parent[0], 1]  # the other user's hand on the placed prop
                on, off = both(switch, search._next_pick_free, problem, beam, parent, prop, loc, 0, target, nxt,
                               tables)
                np.testing.assert_array_equal(on, off)
                nonzero |= bool(np.any((off > 0) & (off < 1)))
    assert nonzero


@pytest.mark.parametrize("method", ["expected", "lookahead1", "lookahead3"])
@pytest.mark.parametrize("rule", RULES)
def test_lookahead_decides_the_same_with_the_kernels_on_and_off(switch, method, rule):
    spec = generate("U", 9, 1, Thresholds.preset("T2", rule))
    planner = make_planner(method, spec.thresholds, EngineSettings())
    scene = spec.engine_scene(planner.settings.footprint)
    rng = np.random.default_rng([len(method), rule == TWO_SIDED, 1])
    for decide in _lookahead_cases(planner, scene, rng):

        new, old = both(switch, decide)
        for a, b in zip(new, old):
            assert a.prop == b.prop and np.array_equal(a.location, b.location)
            assert a.extra == b.extra
