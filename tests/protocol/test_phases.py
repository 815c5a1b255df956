"""The phases on the wire: their strings, the one plan → reset mapping, and ``state``'s typed users
(the same JSON as the untyped dicts sent before)."""

from __future__ import annotations

import json
import typing

import pytest
from pydantic import ValidationError

from pihr.protocol import Phase, PlanMsg, PlanPhase, StateMsg, UserStatus, parse_server

WIRE = ["idle", "reset_pick", "reaching", "holding", "reset_place", "carrying", "returning"]
"""Every phase string a server has ever sent in ``state``."""


def test_the_values_are_the_wire_strings():
    assert [p.value for p in Phase] == WIRE
    assert typing.get_args(PlanPhase) == ("pick", "place")
    assert typing.get_args(PlanMsg.model_fields["phase"].annotation) == ("pick", "place")


@pytest.mark.parametrize("phase", list(Phase))
def test_a_phase_is_its_string_everywhere(phase):
    assert phase == phase.value and str(phase) == phase.value and f"{phase}" == phase.value
    assert json.dumps(phase) == json.dumps(phase.value)
    assert Phase(phase.value) is phase


def test_plan_phases_map_to_their_reset_and_warp_phases():
    assert Phase.reset_for("pick") is Phase.RESET_PICK and Phase.reset_for("place") is Phase.RESET_PLACE
    assert Phase.warp_for("pick") is Phase.REACHING and Phase.warp_for("place") is Phase.CARRYING
    assert {p: p.plan for p in Phase} == {
        Phase.IDLE: None, Phase.RESET_PICK: "pick", Phase.REACHING: "pick", Phase.HOLDING: None,
        Phase.RESET_PLACE: "place", Phase.CARRYING: "place", Phase.RETURNING: None}
    assert {p for p in Phase if p.is_reset} == {Phase.RESET_PICK, Phase.RESET_PLACE}
    for plan in ("pick", "place"):
        assert Phase.reset_for(plan).plan == Phase.warp_for(plan).plan == plan


# As a server sent it before ``users`` was typed (its JSON, key order included).
BEFORE = ('{"type":"state","props":{"R1":[0.5,0.5,0.0]},"objects":{"V1":[0.4,0.5,0.0]},"users":{'
          '"u1":{"phase":"reset_pick","connected":true,"hand_real":[1.0,0.2,0.0],"hand_virtual":[1.1,0.25,0.0],'
          '"moves":0,"resets":1,"redirections":1},'
          '"u2":{"phase":"returning","connected":false,"hand_real":[0.5,0.2,0.0],"hand_virtual":[0.5,0.2,0.0],'
          '"moves":3,"resets":2,"redirections":6}}}')


def test_state_users_are_typed_and_sent_as_before():
    msg = parse_server(BEFORE)
    assert isinstance(msg, StateMsg) and all(isinstance(u, UserStatus) for u in msg.users.values())
    assert msg.users["u1"].phase is Phase.RESET_PICK and msg.users["u1"].phase.is_reset
    assert msg.users["u2"].phase is Phase.RETURNING and msg.users["u2"].connected is False
    # a frame of before ``holding`` parses; sent again, it has the new field, null
    after = BEFORE.replace('"redirections":1}', '"redirections":1,"holding":null}').replace(
        '"redirections":6}}', '"redirections":6,"holding":null}},"game":null')
    assert after != BEFORE and msg.model_dump_json() == after
    built = StateMsg(props={"R1": (0.5, 0.5, 0.0)}, objects={"V1": (0.4, 0.5, 0.0)},
                     users={"u1": UserStatus(phase=Phase.RESET_PICK, connected=True, hand_real=(1.0, 0.2, 0.0),
                                             hand_virtual=(1.1, 0.25, 0.0), moves=0, resets=1, redirections=1),
                            "u2": UserStatus(phase="returning", connected=False, hand_real=(0.5, 0.2, 0.0),
                                             hand_virtual=(0.5, 0.2, 0.0), moves=3, resets=2, redirections=6)})
    assert built.model_dump_json() == after


def test_a_user_status_has_exactly_the_fields_sent():
    assert list(UserStatus.model_fields) == ["phase", "connected", "hand_real", "hand_virtual", "moves", "resets",
                                             "redirections", "holding"]


def test_a_phase_no_server_sends_is_refused():
    with pytest.raises(ValidationError):
        parse_server(BEFORE.replace('"reset_pick"', '"resetting"'))
