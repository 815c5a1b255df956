"""The pure retargeting engine: scene state in, decision out.

numpy/scipy only. Nothing here knows about sockets, asyncio, files or pydantic, so that the
simulator, the server and the benchmarks all make the same decisions with the same code.
"""

from pihr.server.engine.ahead import Expected, Lookahead, Upcoming
from pihr.server.engine.gains import (EPS, ONE_SIDED, PRESETS, TRANSLATION_RULES, TWO_SIDED, Thresholds, gains,
                                      needs_reset, normalised_gain)
from pihr.server.engine.methods import METHODS, make_planner
from pihr.server.engine.planners import CC1, CC2, PIHR, Decision, Planner
from pihr.server.engine.scene import Scene, Table
from pihr.server.engine.scene_parameters import reset_region_radius, valid_proxy_distance
from pihr.server.engine.settings import EngineSettings
from pihr.server.engine.warp import Redirection, warp_offset

__all__ = [
    "EPS", "ONE_SIDED", "TWO_SIDED", "TRANSLATION_RULES", "PRESETS", "Thresholds", "gains", "needs_reset", "normalised_gain",
    "CC1", "CC2", "PIHR", "Decision", "Planner", "make_planner", "METHODS",
    "Expected", "Lookahead", "Upcoming",
    "Scene", "Table", "reset_region_radius", "valid_proxy_distance",
    "EngineSettings", "Redirection", "warp_offset",
]

from pihr.server.engine.strategies import STRATEGIES, object_weights  # noqa: E402

__all__ += ["STRATEGIES", "object_weights"]
