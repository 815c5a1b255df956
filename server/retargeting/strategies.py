"""Object weights for the current user's proxy importance (DESIGN §8).

``equivalent`` weighs every object 1; ``ownership`` the current user's objects (and unowned ones)
1 and the others 0.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

STRATEGIES = ("equivalent", "ownership")


def object_weights(strategy: str, owners: Sequence[str | None], user: str) -> np.ndarray:
    if strategy == "equivalent":
        return np.ones(len(owners))
    if strategy == "ownership":
        return np.array([1.0 if o in (None, user) else 0.0 for o in owners])
    raise ValueError(f"unknown strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
