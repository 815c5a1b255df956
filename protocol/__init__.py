"""The pihr wire protocol: pydantic models of every message, the protocol version, and their
JSON Schema (``protocol/schema/``, made by ``python -m pihr.protocol.schema``), and the phases
they name (``Phase``, ``PlanPhase``). Nothing else."""

from pihr.protocol.messages import (CLIENT_MESSAGES, PROTOCOL_VERSION, SERVER_MESSAGES, Bye, ErrorMsg, GameStatus,
                                    GrabbedMsg,
                                    Hello, OffsetMsg, PickMsg, PlacedMsg, PlaceMsg, PlanMsg, PoseMsg, ResetClearMsg,
                                    ResetDoneMsg, ResetPromptMsg, SessionDoneMsg, StateMsg, TaskMsg, Thresholds, UserFigures,
                                    UserStatus, Welcome,
                                    parse_client, parse_server)
from pihr.protocol.phases import Phase, PlanPhase

__all__ = ["CLIENT_MESSAGES", "PROTOCOL_VERSION", "SERVER_MESSAGES", "Bye", "ErrorMsg", "GameStatus", "GrabbedMsg", "Hello",
           "OffsetMsg", "Phase", "PickMsg", "PlacedMsg", "PlaceMsg", "PlanMsg", "PlanPhase", "PoseMsg",
           "ResetClearMsg", "ResetDoneMsg", "ResetPromptMsg", "SessionDoneMsg", "StateMsg", "TaskMsg", "Thresholds", "UserFigures", "UserStatus",
           "Welcome", "parse_client", "parse_server"]
