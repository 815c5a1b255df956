"""The wire protocol: schema drift, round trips, and refusal of bad client frames."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from pihr.protocol import (CLIENT_MESSAGES, PROTOCOL_VERSION, SERVER_MESSAGES, ErrorMsg, Hello, OffsetMsg, PlanMsg,
                           PoseMsg, parse_client, parse_server)
from pihr.protocol.schema import SCHEMA_DIR, render, schemas


def test_committed_schema_matches_the_models():
    wanted = schemas()
    on_disk = {p.name for p in SCHEMA_DIR.glob("*.json")}
    assert on_disk == set(wanted), "run `python -m pihr.protocol.schema` and commit protocol/schema/"
    for name, schema in wanted.items():
        assert (SCHEMA_DIR / name).read_text(encoding="utf-8") == render(schema), \
            f"protocol/schema/{name} drifted from the models: run `python -m pihr.protocol.schema`"


def test_every_message_has_a_schema_with_its_type_and_the_version():
    index = json.loads((SCHEMA_DIR / "index.json").read_text())
    assert index["protocol"] == PROTOCOL_VERSION
    kinds = [m.model_fields["type"].default for m in CLIENT_MESSAGES + SERVER_MESSAGES]
    assert len(set(kinds)) == len(kinds)
    assert set(index["client_to_server"]) == {"hello", "pose", "pick", "place", "grabbed", "placed", "reset_done", "bye"}
    assert set(index["server_to_client"]) >= {"welcome", "task", "plan", "offset", "reset_prompt", "reset_clear",
                                              "state", "error"}
    plan = json.loads((SCHEMA_DIR / "plan.json").read_text())
    for field in ("phase", "object", "prop", "physical_target", "virtual_target", "origin_real", "origin_virtual",
                  "reset", "reset_point"):
        assert field in plan["properties"] and field in plan["required"]


def test_protocol_imports_neither_server_nor_clients():
    code = "import sys, pihr.protocol, pihr.protocol.schema; " \
           "bad = [m for m in sys.modules if m.startswith(('pihr.server', 'pihr.clients'))]; " \
           "print(bad); sys.exit(1 if bad else 0)"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert run.returncode == 0, run.stdout + run.stderr


GOOD = [
    {"type": "hello", "protocol": "1.0", "user": "u1", "token": "secret-token"},
    {"type": "hello", "protocol": "1.0", "session": "s1", "user": "u1", "token": "t"},
    {"type": "pose", "seq": 7, "t": 1.25, "hand": [0.5, 0.4, 0.1]},
    {"type": "pose", "seq": 8, "t": 1.26, "hand": [0.5, 0.4, 0.1], "props": {"R1": [1.0, 1.0, 0.0]}},
    {"type": "pick", "object": "V1"},
    {"type": "place", "target": [1.2, 0.8, 0.0]},
    {"type": "grabbed"}, {"type": "placed"}, {"type": "placed", "position": [1.0, 1.0, 0.0]},
    {"type": "reset_done"}, {"type": "bye"},
]


@pytest.mark.parametrize("frame", GOOD, ids=lambda f: f["type"])
def test_good_client_frames_parse_and_round_trip(frame):
    msg = parse_client(json.dumps(frame))
    assert msg.type == frame["type"]
    again = parse_client(msg.model_dump_json(exclude_none=True))
    assert again == msg


BAD = {
    "not json": "{type: pose",
    "not an object": "[1, 2, 3]",
    "unknown type": json.dumps({"type": "teleport"}),
    "no type": json.dumps({"seq": 1}),
    "missing field": json.dumps({"type": "pose", "seq": 1, "hand": [0, 0, 0]}),
    "wrong type": json.dumps({"type": "pose", "seq": "one", "t": 0, "hand": [0, 0, 0]}),
    "2-D position": json.dumps({"type": "place", "target": [1.0, 1.0]}),
    "string coordinate": json.dumps({"type": "place", "target": ["1", 1.0, 0.0]}),
    "absurd number": json.dumps({"type": "pose", "seq": 1, "t": 0, "hand": [1e9, 0, 0]}),
    "overflowing number": '{"type": "pose", "seq": 1, "t": 0, "hand": [1e400, 0, 0]}',
    "NaN": '{"type": "pose", "seq": 1, "t": 0, "hand": [NaN, 0, 0]}',
    "negative seq": json.dumps({"type": "pose", "seq": -1, "t": 0, "hand": [0, 0, 0]}),
    "extra field": json.dumps({"type": "pick", "object": "V1", "objct": "V2"}),
    "bad id": json.dumps({"type": "pick", "object": "V1; drop table"}),
    "long token": json.dumps({"type": "hello", "protocol": "1.0", "user": "u1", "token": "x" * 1000}),
    "too many props": json.dumps({"type": "pose", "seq": 1, "t": 0, "hand": [0, 0, 0],
                                  "props": {f"R{i}": [0, 0, 0] for i in range(300)}}),
}


@pytest.mark.parametrize("name", BAD)
def test_bad_client_frames_are_refused(name):
    with pytest.raises(ValidationError):
        parse_client(BAD[name])


def test_server_frames_ignore_fields_a_client_does_not_know():
    frame = {"type": "offset", "seq": 3, "offset": [0.1, 0, 0], "virtual_hand": [1.1, 1, 0], "added_later": 1}
    msg = parse_server(json.dumps(frame))
    assert isinstance(msg, OffsetMsg) and msg.seq == 3 and not hasattr(msg, "added_later")
    err = parse_server(json.dumps({"type": "error", "code": "bad_message", "message": "…"}))
    assert isinstance(err, ErrorMsg)


def test_plan_carries_everything_a_local_warp_needs():
    plan = PlanMsg(phase="pick", object="V1", prop="R2", physical_target=(1, 1, 0), virtual_target=(1.2, 1, 0),
                   origin_real=(1.9, 0.1, 0), origin_virtual=(1.9, 0.1, 0), reset=False,
                   reset_point=(1.95, 0.05, 0))
    back = parse_server(plan.model_dump_json())
    assert back == plan and back.phase == "pick"


finite = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)


@settings(max_examples=200, deadline=None)
@given(seq=st.integers(0, 2**53), t=st.floats(0, 1e6, allow_nan=False), hand=vec3,
       props=st.none() | st.dictionaries(st.from_regex(r"^[A-Za-z0-9_]{1,8}$", fullmatch=True), vec3, max_size=5))
def test_any_valid_pose_round_trips_exactly(seq, t, hand, props):
    msg = PoseMsg(seq=seq, t=t, hand=hand, props=props)
    back = parse_client(msg.model_dump_json())
    assert back == msg and back.seq == seq and all(math.isfinite(c) for c in back.hand)


def test_hello_needs_user_and_token():
    with pytest.raises(ValidationError):
        Hello(protocol="1.0", user="u1", token="")
    assert Hello(protocol=PROTOCOL_VERSION, user="u1", token="t").session is None
