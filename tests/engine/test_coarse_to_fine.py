"""PIHR's coarse-to-fine placement and its grid cell that follows the scene (docs/design.md §6,
placement candidates): what it scores, what it chooses, and that the work stays bounded."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pihr.server.engine import PIHR, PRESETS, EngineSettings, Scene, Table
from pihr.server.engine.geometry import grid_candidates, grid_lattice, near_any, on_lattice

T2 = PRESETS["T2"]
FULL = EngineSettings().full_grid()


def scene_u(seed: int, n_props: int = 5, n_objects: int = 10, side: float = 2.0) -> Scene:
    rng = np.random.default_rng(seed)
    return Scene(Table((side, side)), rng.uniform(0.1, side - 0.1, (n_props, 2)), rng.uniform(0.0, side, (n_objects, 2)))


def place(settings: EngineSettings, scene: Scene, seed: int, **kw):
    rng = np.random.default_rng(seed + 1000)
    side = float(scene.table.size[0])
    target = rng.uniform(0.1, side - 0.1, 2)
    return PIHR(T2, settings).place(scene, 0, 1, target, reset_point=np.zeros(2), **kw)


def test_grid_lattice_is_grid_candidates_with_its_indices():
    table = Table((2.0, 2.0))
    others = np.array([[1.0, 1.1], [0.4, 0.5]])
    pts, ij = grid_lattice(np.array([1.0, 0.9]), 0.4, 0.03, 0.1, table, others, np.array([0.1, 0.1]))
    assert np.array_equal(pts, grid_candidates(np.array([1.0, 0.9]), 0.4, 0.03, 0.1, table, others,
                                               np.array([0.1, 0.1])))
    assert np.allclose(pts, np.array([1.0, 0.9]) + ij * 0.03, atol=1e-12)
    assert on_lattice(np.array([[3, -6], [3, 1], [0, 0]]), 3).tolist() == [True, False, True]
    assert near_any(np.array([[0, 0], [2, 1], [5, 5]]), np.array([[1, 1]]), 1).tolist() == [True, True, False]


@pytest.mark.parametrize("seed", range(6))
def test_full_grid_scores_every_point_of_the_fixed_grid(seed):
    scene = scene_u(seed)
    dec = place(FULL, scene, seed)
    assert dec.extra["scored"] == dec.extra["grid"] == len(dec.candidates)
    assert dec.extra["cell"] == FULL.cell and dec.extra["cut"] is False
    assert dec.chosen == int(np.argmax(dec.importance))


@pytest.mark.parametrize("seed", range(8))
def test_coarse_to_fine_scores_a_third_or_less_of_the_grid_with_the_same_scores(seed):
    fixed = EngineSettings(cell_rule="fixed")
    scene = scene_u(seed)
    full, fine = place(FULL, scene, seed), place(fixed, scene, seed)
    assert fine.extra["grid"] == full.extra["grid"] > fixed.coarse_max  # candidate-rich: the coarse path runs
    # a subset of the same grid, in the grid's order, with the same scores (PR to rounding)
    index = {tuple(np.round(c, 9)): i for i, c in enumerate(full.candidates)}
    at = np.array([index[tuple(np.round(c, 9))] for c in fine.candidates])
    assert np.all(np.diff(at) > 0)
    for name in ("pc", "pr", "pn", "importance"):
        assert np.allclose(getattr(fine, name), getattr(full, name)[at], rtol=0, atol=1e-9), name
    # the work falls at least 3×
    assert 3 * fine.extra["scored"] <= full.extra["scored"]
    # the choice is the best scored; the last lattice (the grid's own) was scored around the best points
    # of the coarser ones, so some of the points scored lie off every coarser lattice
    assert fine.chosen == int(np.argmax(fine.importance))
    ij = np.round((fine.candidates - fine.virtual_target) / fixed.cell).astype(int)
    off_coarse = ~np.all(ij % fixed.coarse_factor == 0, axis=1)
    assert off_coarse.any()  # the grid's own cell was reached
    assert fine.importance[fine.chosen] <= full.importance.max() + 1e-9
    assert fine.extra["cut"] is False


def test_coarse_to_fine_is_deterministic():
    scene = scene_u(3)
    a, b = place(EngineSettings(), scene, 3), place(EngineSettings(), scene, 3)
    assert np.array_equal(a.location, b.location) and np.array_equal(a.candidates, b.candidates)
    assert np.array_equal(a.importance, b.importance)


def test_a_small_grid_is_scored_whole():
    scene = scene_u(1, n_props=5, n_objects=10, side=2.0)
    s = EngineSettings(cell_rule="fixed", cell=0.12)  # a coarse cell: few points
    dec = place(s, scene, 1)
    assert dec.extra["grid"] <= s.coarse_max
    assert dec.extra["scored"] == dec.extra["grid"]
    full = place(s.with_(placement="full"), scene, 1)
    assert np.array_equal(dec.location, full.location)


def test_a_crowded_table_still_places_on_the_grid():
    """Props everywhere but in a narrow strip: the coarse lattice may miss it; the step halves."""
    xs = np.arange(0.05, 2.0, 0.1)
    props = np.array([[x, y] for x in xs for y in (0.05, 0.15, 0.25, 0.35, 0.65, 0.75, 0.85, 0.95)])
    objects = np.random.default_rng(0).uniform(0.0, 1.0, (12, 2)) * [2.0, 1.0]
    scene = Scene(Table((2.0, 1.0)), props, objects)
    s = EngineSettings(cell_rule="fixed", coarse_max=4)
    dec = PIHR(T2, s).place(scene, 0, 0, np.array([1.0, 0.5]))
    full = PIHR(T2, FULL).place(scene, 0, 0, np.array([1.0, 0.5]))
    assert dec.fallback is None and full.fallback is None
    assert abs(dec.location[1] - 0.5) < 0.1  # in the strip
    assert dec.importance[dec.chosen] <= full.importance[full.chosen] + 1e-9


@pytest.mark.parametrize("d,cell", [(0.05, 0.02), (0.2, 0.02), (0.3, 0.03), (0.45, 0.045), (0.6, 0.06), (3.0, 0.06)])
def test_the_cell_follows_d_within_its_bounds(d, cell):
    assert EngineSettings().placement_cell(d) == pytest.approx(cell)
    assert EngineSettings(cell_rule="fixed").placement_cell(d) == 0.03


@pytest.mark.parametrize("side,n_props", [(0.8, 5), (2.0, 5), (3.0, 3), (3.0, 20), (6.0, 2)])
def test_the_candidates_stay_bounded_at_any_scene_size(side, n_props):
    """The cell grows with D (π·10² ≈ 314 grid points in the disc while within 2–6 cm), and the coarse
    lattice holds at most coarse_max of them, so what is scored stays bounded."""
    s = EngineSettings()
    for seed in range(3):
        scene = scene_u(seed, n_props=n_props, n_objects=10, side=side)
        dec = place(s, scene, seed)
        if dec.candidates is None:
            continue
        d, cell = dec.d_valid, dec.extra["cell"]
        assert cell == pytest.approx(min(max(d / s.cells_per_d, s.cell_min), s.cell_max))
        if d / s.cells_per_d <= s.cell_max:
            assert dec.extra["grid"] <= math.pi * (s.cells_per_d + 1.5) ** 2
        levels = math.ceil(math.log2(2 * d / cell + 1)) + 1  # halvings from the coarsest step possible
        assert dec.extra["scored"] <= s.coarse_max + levels * 8 * s.refine_keep
