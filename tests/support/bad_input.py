"""The bad frames a client can send, each with the error code it must get: run sans-I/O on the
SyncManager (tests/sync/test_bad_input.py) and over real sockets (tests/net/test_wire_bad_input.py).

Every case is for the scene ``generate("two-user", 3, 3)`` with the tokens ``token-<user>``: u1
owns V1…V5, u2 V6…, as the cases assume."""

from __future__ import annotations

import json


def pose(**over):
    return json.dumps({"type": "pose", "seq": 7, "t": 0.5, "hand": [1.0, 1.0, 0.0], **over})


def hello(**over):
    return json.dumps({"type": "hello", "protocol": "1.0", "user": "u1", "token": "token-u1", **over})


JOINED = [  # sent after a successful hello: (id, frame, error code)
    ("not-json", "hello there", "bad_message"),
    ("empty-text", "", "bad_message"),
    ("truncated-json", '{"type": "pose", "seq": 1', "bad_message"),
    ("trailing-garbage", pose() + " x", "bad_message"),
    ("json-array", "[1, 2, 3]", "bad_message"),
    ("json-number", "42", "bad_message"),
    ("json-string", '"pose"', "bad_message"),
    ("json-null", "null", "bad_message"),
    ("no-type", json.dumps({"seq": 1, "t": 0.0, "hand": [1.0, 1.0, 0.0]}), "bad_message"),
    ("unknown-type", json.dumps({"type": "teleport", "to": [0, 0, 0]}), "bad_message"),
    ("server-type-from-client", json.dumps({"type": "offset", "seq": 1, "offset": [0, 0, 0],
                                            "virtual_hand": [0, 0, 0]}), "bad_message"),
    ("type-not-a-string", json.dumps({"type": 3}), "bad_message"),
    ("missing-hand", json.dumps({"type": "pose", "seq": 1, "t": 0.0}), "bad_message"),
    ("missing-seq", json.dumps({"type": "pose", "t": 0.0, "hand": [1.0, 1.0, 0.0]}), "bad_message"),
    ("missing-pick-object", json.dumps({"type": "pick"}), "bad_message"),
    ("seq-string", pose(seq="1"), "bad_message"),
    ("seq-float", pose(seq=1.5), "bad_message"),
    ("seq-negative", pose(seq=-1), "bad_message"),
    ("seq-too-big", pose(seq=2**53 + 1), "bad_message"),
    ("t-string", pose(t="now"), "bad_message"),
    ("t-negative", pose(t=-1.0), "bad_message"),
    ("hand-bool", pose(hand=[True, 0.0, 0.0]), "bad_message"),
    ("hand-string", pose(hand=["1.0", 0.0, 0.0]), "bad_message"),
    ("hand-null", pose(hand=[None, 0.0, 0.0]), "bad_message"),
    ("hand-two-numbers", pose(hand=[1.0, 1.0]), "bad_message"),
    ("hand-four-numbers", pose(hand=[1.0, 1.0, 0.0, 0.0]), "bad_message"),
    ("hand-object", pose(hand={"x": 1.0, "y": 1.0, "z": 0.0}), "bad_message"),
    ("hand-nan", '{"type":"pose","seq":1,"t":0,"hand":[NaN,0,0]}', "bad_message"),
    ("hand-infinity", '{"type":"pose","seq":1,"t":0,"hand":[0,Infinity,0]}', "bad_message"),
    ("hand-minus-infinity", '{"type":"pose","seq":1,"t":0,"hand":[0,0,-Infinity]}', "bad_message"),
    ("hand-overflow", '{"type":"pose","seq":1,"t":0,"hand":[1e400,0,0]}', "bad_message"),
    ("hand-huge-int", '{"type":"pose","seq":1,"t":0,"hand":[1' + "0" * 400 + ',0,0]}', "bad_message"),
    ("t-nan", '{"type":"pose","seq":1,"t":NaN,"hand":[0,0,0]}', "bad_message"),
    ("hand-1e9-metres", pose(hand=[1e9, 0.0, 0.0]), "bad_message"),
    ("hand-just-over-10-km", pose(hand=[1.0, -10000.5, 0.0]), "bad_message"),
    ("props-nan", '{"type":"pose","seq":1,"t":0,"hand":[0,0,0],"props":{"R1":[NaN,0,0]}}', "bad_message"),
    ("props-bad-id", pose(props={"R 1": [0.5, 0.5, 0.0]}), "bad_message"),
    ("props-not-a-dict", pose(props=[[0.5, 0.5, 0.0]]), "bad_message"),
    ("extra-field-pose", pose(confidence=0.9), "bad_message"),
    ("extra-field-misspelt", json.dumps({"type": "pose", "seq": 1, "t": 0.0, "hnad": [1.0, 1.0, 0.0]}),
     "bad_message"),
    ("extra-field-bye", json.dumps({"type": "bye", "reason": "done"}), "bad_message"),
    ("extra-field-grabbed", json.dumps({"type": "grabbed", "prop": "R1"}), "bad_message"),
    ("place-1e9-metres", json.dumps({"type": "place", "target": [1e9, 1.0, 0.0]}), "bad_message"),
    ("placed-nan", '{"type":"placed","position":[NaN,0,0]}', "bad_message"),
    ("pick-bad-id", json.dumps({"type": "pick", "object": "V1; DROP TABLE events"}), "bad_message"),
    ("pick-id-too-long", json.dumps({"type": "pick", "object": "V" * 65}), "bad_message"),
    ("pick-non-ascii-id", json.dumps({"type": "pick", "object": "V\u00fc1"}), "bad_message"),
    ("replayed-hello", hello(), "already_joined"),
    ("hello-as-the-other-user", hello(user="u2", token="token-u2"), "already_joined"),
    ("pick-another-users-object", json.dumps({"type": "pick", "object": "V6"}), "not_owner"),
    ("pick-unknown-object", json.dumps({"type": "pick", "object": "V99"}), "unknown_object"),
    ("place-while-idle", json.dumps({"type": "place", "target": [1.0, 1.0, 0.0]}), "not_holding"),
    ("grabbed-while-idle", json.dumps({"type": "grabbed"}), "not_reaching"),
]

FRESH = [  # sent on a new connection, before any hello: (id, frame, error code)
    ("pose-before-hello", pose(), "hello_first"),
    ("pick-before-hello", json.dumps({"type": "pick", "object": "V1"}), "hello_first"),
    ("bye-before-hello", json.dumps({"type": "bye"}), "hello_first"),
    ("garbage-before-hello", "{", "bad_message"),
    ("wrong-token", hello(token="token-wrong"), "auth"),
    ("another-users-token", hello(token="token-u2"), "auth"),
    ("unknown-user", hello(user="u3", token="token-u3"), "auth"),
    ("user-case", hello(user="U1"), "auth"),
    ("other-protocol", hello(protocol="2.0"), "protocol"),
    ("unknown-session", hello(session="elsewhere"), "unknown_session"),
    ("hello-without-token", json.dumps({"type": "hello", "protocol": "1.0", "user": "u1"}), "bad_message"),
    ("hello-empty-token", hello(token=""), "bad_message"),
    ("hello-bad-user-id", hello(user="u1/../u2"), "bad_message"),
    ("hello-extra-field", hello(admin=True), "bad_message"),
]



def is_hello(frame: str) -> bool:
    """A FRESH case that is a hello: it fails, so its connection is closed (4401) after the error."""
    return '"type": "hello"' in frame


SCRIPT = [  # script mode, after hello
    ("pick-in-script-mode", json.dumps({"type": "pick", "object": "V1"}), "script_mode"),
    ("place-in-script-mode", json.dumps({"type": "place", "target": [1.0, 1.0, 0.0]}), "script_mode"),
]
