"""The offline study simulator: scripted users drive the same session state machine as the server."""

from .runner import RunConfig, run_one, run_many, summarise
from .user_model import UserModel

__all__ = ["RunConfig", "run_one", "run_many", "summarise", "UserModel"]
