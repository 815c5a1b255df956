"""The pihr wire protocol: pydantic models of every message, the protocol version, and their
JSON Schema (``protocol/schema/``, made by ``python -m protocol.schema``). Nothing else."""

from pihr.protocol.messages import (CLIENT_MESSAGES, PROTOCOL_VERSION, SERVER_MESSAGES, Bye, ErrorMsg, GrabbedMsg,
                                    Hello, OffsetMsg, PickMsg, PlacedMsg, PlaceMsg, PlanMsg, PoseMsg, ResetClearMsg,
                                    ResetDoneMsg, ResetPromptMsg, StateMsg, TaskMsg, Thresholds, Welcome, parse_client,
                                    parse_server)

__all__ = ["CLIENT_MESSAGES", "PROTOCOL_VERSION", "SERVER_MESSAGES", "Bye", "ErrorMsg", "GrabbedMsg", "Hello",
           "OffsetMsg", "PickMsg", "PlacedMsg", "PlaceMsg", "PlanMsg", "PoseMsg", "ResetClearMsg", "ResetDoneMsg",
           "ResetPromptMsg", "StateMsg", "TaskMsg", "Thresholds", "Welcome", "parse_client", "parse_server"]
