"""The engine's methods by name: the paper's PIHR and baselines, and the planners that look ahead."""

from __future__ import annotations

from functools import partial
from typing import Callable

from pihr.server.engine.ahead import Expected, Lookahead
from pihr.server.engine.gains import Thresholds
from pihr.server.engine.planners import CC1, CC2, PIHR, Planner
from pihr.server.engine.settings import EngineSettings

METHODS: dict[str, Callable[..., Planner]] = {
    "pihr": PIHR, "cc1": CC1, "cc2": CC2, "expected": Expected,
    "lookahead": Lookahead,
    **{f"lookahead{k}": partial(Lookahead, horizon=k) for k in (1, 2, 3)},
}
"""``lookahead`` looks ``EngineSettings.horizon`` tasks ahead; ``lookahead1``–``lookahead3`` fix k.
The simulator also knows ``oracle`` (``pihr.server.study.simulator.oracle``), which users never run live."""


def make_planner(method: str, thresholds: Thresholds, settings: EngineSettings | None = None) -> Planner:
    try:
        factory = METHODS[method.lower()]
    except KeyError:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}") from None
    return factory(thresholds, settings)
