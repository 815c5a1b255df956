"""Object weights for the current user's proxy importance when users share the props (docs/design.md §8,
the paper's §3.4).

- ``equivalent``: every object 1 (no ownership: e.g. two users building one house).
- ``ownership``: the current user's objects (and unowned ones) 1, every other object 0.
- ``weighted``: own 1; another user's object within R of the midpoint of that user's virtual and
  real hands ``w1``, that user's other objects ``w2``; then, for balance, the objects of the user
  with the lowest proxy closeness are multiplied by ``w3`` and those of the highest by ``1/w3``.

A user's proxy closeness is the sum over that user's objects of the PC terms −d·√rank of the
props within D of the object; an object that no prop covers counts −D·√|props|, the lowest a
term can be (the same rule as docs/design.md §6 for PC, so that a user with uncovered objects is not
taken for the best-served one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

STRATEGIES = ("equivalent", "ownership", "weighted")
CLOSENESS_TIE = 1e-9
"""Relative difference under which two users' proxy closeness counts as equal."""


@dataclass(frozen=True)
class WeightedParams:
    """Defaults from the sweep on the two-user study (``bench/sweep_weights.py``,
    ``docs/weights-sweep.md``); the design's starting values were w1 = 0.5, w2 = 0.2, w3 = 1.5,
    which the sweep cannot tell apart from these (within one standard error)."""

    w1: float = 0.3
    """Weight of another user's object within R of that user's hands (0 < w2 < w1 < 1)."""
    w2: float = 0.2
    """Weight of another user's other objects."""
    w3: float = 1.25
    """Balance factor (> 1) for the users with the lowest and highest proxy closeness."""
    near: str = "R"
    """What "near another user" means: within ``R`` of that user's hands (the paper's reading),
    or within ``D`` (a variant: R ≈ 3.4–3.8·D covers most of the table, so w2 hardly applies)."""
    balance: str = "step"
    """``step``: the lowest-closeness user's objects ×w3, the highest's ÷w3 (the paper's);
    ``continuous`` (a variant): every user's objects × w3^s, s = (mean − own closeness) / spread
    clipped to [−1, 1], with spread = D·√|props| per object, so that a small imbalance moves the
    weights a little and a large one fully; ``resets`` (a variant): the step, but on the users'
    reset rates so far instead of their proximity (the user with the most resets ×w3, the fewest
    ÷w3), aiming at the fairness figure itself."""

    def __post_init__(self) -> None:
        if self.near not in ("R", "D") or self.balance not in ("step", "continuous", "resets"):
            raise ValueError(f"weighted strategy: near is R or D, balance step, continuous or resets, got {self}")
        # The paper's strategy has 0 < w2 < w1 < 1 < w3; the closed bounds are allowed for
        # experiments (w3 = 1 turns the balance off, w2 = w1 the near/far distinction).
        if not (0.0 <= self.w2 <= self.w1 <= 1.0 and self.w3 >= 1.0):
            raise ValueError(f"weighted strategy needs 0 ≤ w2 ≤ w1 ≤ 1 and w3 ≥ 1, got {self}")


def user_closeness(props: np.ndarray, objects: np.ndarray, owners: Sequence[str | None], users: Sequence[str],
                   d_valid: float, active: np.ndarray | None = None) -> dict[str, float]:
    """Each user's proxy closeness (see the module's docstring); vectorised over prop × object."""
    diff = props[:, None, :] - objects[None, :, :]
    d = np.sqrt((diff ** 2).sum(axis=2))  # (K, M)
    rank = 1.0 + (d[None, :, :] < d[:, None, :]).sum(axis=1)  # rank of prop k for object m
    covered = d < d_valid
    terms = np.where(covered, -d * np.sqrt(rank), 0.0).sum(axis=0)  # (M,)
    terms = np.where(covered.any(axis=0), terms, -d_valid * np.sqrt(props.shape[0]))
    if active is not None:
        terms = np.where(active, terms, 0.0)
    own = np.array([o for o in owners], dtype=object)
    return {u: float(terms[own == u].sum()) for u in users}


def object_weights(strategy: str, owners: Sequence[str | None], user: str, *,
                   hands: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
                   props: np.ndarray | None = None, objects: np.ndarray | None = None,
                   d_valid: float | None = None, r_region: float | None = None,
                   params: WeightedParams = WeightedParams(), active: np.ndarray | None = None,
                   reset_rates: Mapping[str, float] | None = None) -> np.ndarray:
    """Weights (M,) of the objects for ``user``'s decision. ``weighted`` needs the users' hands
    (real, virtual) by user, the layout and the scene parameters D and R."""
    own = np.array([o in (None, user) for o in owners])
    if strategy == "equivalent":
        w = np.ones(len(owners))
    elif strategy == "ownership":
        w = own.astype(float)
    elif strategy == "weighted":
        if hands is None or props is None or objects is None or d_valid is None or r_region is None:
            raise ValueError("the weighted strategy needs hands, props, objects, D and R")
        w = np.where(own, 1.0, params.w2)
        for other, (real, virtual) in hands.items():
            if other == user:
                continue
            mid = (np.asarray(real, dtype=float) + np.asarray(virtual, dtype=float)) / 2.0
            near = np.linalg.norm(objects - mid, axis=1) <= (r_region if params.near == "R" else d_valid)
            theirs = np.array([o == other for o in owners])
            w = np.where(theirs & near, params.w1, w)
        users = list(dict.fromkeys([u for u in owners if u is not None] + [user]))
        if params.balance == "resets":  # the most resets so far is the worst served: the lowest "closeness"
            closeness = {u: -float((reset_rates or {}).get(u, 0.0)) for u in users}
        else:
            closeness = user_closeness(props, objects, owners, users, d_valid, active)
        if len(users) > 1 and params.balance == "continuous":
            owner_arr = np.array(owners, dtype=object)
            counts = {u: max(int(np.count_nonzero(owner_arr == u)), 1) for u in users}
            per_object = {u: c / counts[u] for u, c in closeness.items()}
            mean = sum(per_object.values()) / len(per_object)
            spread = max(float(d_valid) * np.sqrt(props.shape[0]), 1e-12)
            for u, c in per_object.items():
                w = np.where(owner_arr == u, w * params.w3 ** float(np.clip((mean - c) / spread, -1.0, 1.0)), w)
        elif len(users) > 1:
            lo = min(closeness.values())
            hi = max(closeness.values())
            # Closeness values equal but for rounding (mirror-image layouts) are ties: no balance.
            tol = CLOSENESS_TIE * max(1.0, abs(lo), abs(hi))
            if hi - lo > tol:
                owner_arr = np.array(owners, dtype=object)
                for u, c in closeness.items():
                    if c - lo <= tol:
                        w = np.where(owner_arr == u, w * params.w3, w)
                    elif hi - c <= tol:
                        w = np.where(owner_arr == u, w / params.w3, w)
    else:
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
    if active is not None:
        w = np.where(active, w, 0.0)
    return w
