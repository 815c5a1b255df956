"""The pure session state machine (the paper's SyncManager without I/O): events in, messages out.

The simulator drives it with scripted users; the server wraps it with sockets and a log. Both
make the same decisions because both call the same :class:`Session`.
"""

from pihr.server.engine.strategies import STRATEGIES, object_weights
from pihr.server.session.events import (Error, Grabbed, MoveDone, Offset, Pick, Place, Placed, Plan, Planning, Pose,
                                        ResetClear, ResetDone, ResetPrompt, SessionDone, StateChanged, Task)
from pihr.server.session.game import ChessGame
from pihr.server.session.machine import DecisionJob, Session, SessionConfig

__all__ = ["Error", "Grabbed", "Offset", "Pick", "Place", "Placed", "Plan", "Planning", "Pose", "ResetClear",
           "ResetDone", "ResetPrompt", "SessionDone", "StateChanged", "Task", "MoveDone", "Session",
           "SessionConfig", "DecisionJob", "STRATEGIES", "object_weights", "ChessGame"]
