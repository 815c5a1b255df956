"""Random look-ahead beams for the tests of the heuristic's paths (scorer tables, kernels)."""

from __future__ import annotations

import numpy as np

from pihr.server.engine import EngineSettings, Table, search


def random_beam_case(rng: np.random.Generator, th, rest: bool):
    """(problem, beam, target, objects): two users, a beam of a few states with a hand on a prop (no
    real move) and an object on a virtual hand (no virtual move), degenerate moves included."""
    b, k, m = int(rng.integers(1, 6)), int(rng.integers(1, 7)), int(rng.integers(2, 12))
    problem = search.Problem(Table((2.0, 2.0)), np.full(k, 0.1), rng.uniform(0, 2, (2, 2)),
                             rng.uniform(0, 2, (2, 2)) if rest else np.full((2, 2), np.nan),
                             rng.random((2, m)) < 0.7, th, EngineSettings())
    beam = search.Beam(rng.uniform(0, 2, (b, k, 2)), rng.uniform(0, 2, (b, 2, 2)), rng.uniform(0, 2, (b, 2, 2)),
                       np.zeros(b), np.zeros(b))
    beam.real[0, 1] = beam.props[0, 0]  # a hand on a prop: no real move
    target = rng.uniform(0, 2, 2)
    objects = rng.uniform(0, 2, (m, 2))
    objects[0] = beam.virtual[0, 1]  # an object on a virtual hand: no virtual move
    return problem, beam, target, objects
