"""The pure session state machine (the paper's SyncManager without I/O): events in, messages out.

The simulator drives it with scripted users; the server wraps it with sockets and a log. Both
make the same decisions because both call the same :class:`Session`.
"""

from .events import (Error, Grabbed, Offset, Pick, Place, Placed, Plan, Pose, ResetClear, ResetDone,
                     ResetPrompt, SessionDone, StateChanged, Task, MoveDone)
from .machine import Session, SessionConfig
from ..retargeting.strategies import STRATEGIES, object_weights

__all__ = ["Error", "Grabbed", "Offset", "Pick", "Place", "Placed", "Plan", "Pose", "ResetClear",
           "ResetDone", "ResetPrompt", "SessionDone", "StateChanged", "Task", "MoveDone", "Session",
           "SessionConfig", "STRATEGIES", "object_weights"]
