"""The offline study simulator: scripted users drive the same session state machine as the server."""

from pihr.server.study.simulator.runner import RunConfig, run_many, run_one, summarise
from pihr.server.study.simulator.user_model import UserModel

__all__ = ["RunConfig", "run_one", "run_many", "summarise", "UserModel"]
