"""Fuzzing the wire protocol against a live server (uvicorn on loopback, websockets clients).

Frames are drawn by hypothesis (derandomized: the same frames on every run) from strategies built
from the protocol's own JSON Schema (``protocol/schema/*.json``): valid messages of every client
type, then mutations of them (a field dropped, a field of the wrong JSON type, extra fields,
numbers at and over the bounds, NaN/Infinity literals, deep nesting, very long strings, unicode,
duplicate keys, truncated JSON, ...), raw text of random unicode and binary frames of random
bytes. They go in bursts over a handful of connections to a free-mode and a script-mode server:
per server two connections that said ``hello`` (users u1 and u2) and two that never do.

What each frame must get back is worked out on the client side with the protocol's own parser
(``pihr.protocol.parse_client``) and the documented rules, and checked exactly:

- an invalid frame (or a binary one): one ``error {bad_message}``, in order;
- a valid frame before ``hello``: ``hello_first``; a ``hello``: ``protocol``,
  ``unknown_session``, ``already_joined``, ``auth`` or a ``welcome``;
- a ``pose`` on a joined connection: its ``offset`` (same ``seq``), in order;
- ``pick``/``place``/``grabbed``/``placed``/``reset_done``: whatever the session says, but any
  error carries a documented session code; ``plan``/``task``/``state``/... may come any time.

After every burst a valid pose on each connection is answered (its ``offset``, or
``hello_first`` before ``hello``) and a marker frame (a ``hello`` of a protocol nobody speaks,
whose ``protocol`` error names it) closes the burst: nothing may hang. Every frame the server
sends must parse with ``pihr.protocol.parse_server``. No connection may close except a frame over
64 KiB (1009) or a text frame that is not UTF-8 (1007, RFC 6455 §8.1); the server's ``/health``
stays ``ok`` and its thread alive. Every error frame is logged as one ``error`` event.

The fuzz runs with generous flood limits (the default limiter drops frames, which would blur the
one-error-per-bad-frame property) and no hello timeout (see ``GENEROUS``);
``test_the_default_limiter_under_fuzz`` checks the default limiter lightly on its own, on a clock
the test holds.

Four bugs this fuzzer found are fixed; the regression tests at the end replay their exact
inputs. The fuzz itself still keeps valid coordinates on joined connections within ``ENVELOPE``
and skips closing while a free-mode user holds a prop (the skips are counted), as when it found
them.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import re
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import websockets
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from pihr import protocol
from pihr.protocol import PROTOCOL_VERSION, Bye, Hello, PlacedMsg, PoseMsg, StateMsg, parse_client, parse_server
from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.store.eventlog import EventLog
from pihr.server.sync.manager import MAX_FRAME_BYTES, Limits, SyncManager
from tests.support.clock import HeldClock, until
from tests.support.servers import api, connected, serve_in_thread

TIMEOUT = 10.0
"""Seconds a burst's answers (or a close) may take: nothing may hang."""
SESSION_ID = "default"
BOUND = 1e4
"""The protocol's coordinate bound (``Finite``: within 10 km of the table's origin)."""
ENVELOPE = 4000.0
"""Valid poses/placements on joined connections keep |x|, |y| within this (see the module doc)."""
ROUNDS = {"free": 110, "script": 72}
"""Rounds of fuzzing per mode; a round is one burst on every connection (10..30 frames each)."""
MIN_MESSAGES = 10_000

SCENE = generate("two-user", 3, 3)
USERS = [u.id for u in SCENE.users]
TOKENS = {u: f"token-{u}" for u in USERS}
OBJECT_IDS = [o.id for o in SCENE.objects]
PROP_IDS = [p.id for p in SCENE.props]

FAILED_HELLO = "a failed hello on a connection not joined (it closes: tests/security/test_admission.py)"
DETERMINISTIC_CODES = {"bad_message", "hello_first", "auth", "protocol", "unknown_session", "already_joined"}
"""Errors a frame gets from the protocol edge, predictable from the frame and the connection."""
SESSION_CODES = {"busy", "not_owner", "unknown_object", "removed", "object_busy", "no_free_prop", "script_mode",
                 "not_holding", "off_table", "not_reaching", "not_carrying", "bad_pose", "bad_position", "planning"}
"""Errors from the session (docs/protocol.md), for pick/place/grabbed/placed/reset_done."""
SIDE_FRAMES = {"state", "plan", "task", "reset_prompt", "reset_clear"}
"""Frames that may come at any time (others' joins and moves, a script's next task...)."""
CLOSE_OVERSIZE, CLOSE_BAD_UTF8 = 1009, 1007


# --- strategies from the protocol's JSON Schema -----------------------------------------------

SCHEMA_DIR = Path(protocol.__file__).resolve().parent / "schema"
INDEX = json.loads((SCHEMA_DIR / "index.json").read_text())
SCHEMAS = {kind: json.loads((SCHEMA_DIR / f"{kind}.json").read_text()) for kind in INDEX["client_to_server"]}

TEXT = st.characters(exclude_categories=("Cs",))
"""Any unicode but lone surrogates (which a text frame cannot carry; as JSON escapes they can)."""


@st.composite
def weighted(draw, *choices: tuple[int, st.SearchStrategy]):
    """One of the strategies, with these weights (``st.one_of`` flattens nested one_ofs and
    mapped ones into their branches, which skews the mix)."""
    k = draw(st.integers(0, sum(w for w, _ in choices) - 1))
    for w, strategy in choices:
        if k < w:
            return draw(strategy)
        k -= w
    raise AssertionError("unreachable")


HINTS = {  # values of the scene and of the protocol mixed in, so that valid frames do something
    "object": st.sampled_from(OBJECT_IDS + ["V99"]),
    "user": st.sampled_from(USERS + ["U1", "u3"]),
    "token": st.sampled_from(list(TOKENS.values()) + ["token-wrong", "token-u1 ", "TOKEN-U2"]),
    "protocol": st.sampled_from([PROTOCOL_VERSION, "1", "1.7", "1.0.0", "2.0", "0.9", "", "1.0-rc1", " 1.0"]),
    "session": st.sampled_from([None, SESSION_ID, "elsewhere"]),
    "props.key": st.sampled_from(PROP_IDS + ["R99"]),
}


def coordinate() -> st.SearchStrategy:
    """A number of a ``Finite`` field: mostly on or near the table, else within ``ENVELOPE``;
    integers too (a JSON integer is a number). The bounds themselves come from the mutations."""
    return st.one_of(st.floats(-0.2, 2.2), st.floats(-0.2, 2.2), st.floats(-ENVELOPE, ENVELOPE),
                     st.integers(-int(ENVELOPE), int(ENVELOPE)), st.sampled_from([0.0, -0.0, 5e-324, 1.0]))


def from_schema(schema: dict, name: str | None = None) -> st.SearchStrategy:
    """Values valid under ``schema`` (the subset of JSON Schema that pydantic writes here)."""
    base = _from_schema(schema, name)
    hint = HINTS.get(name) if name is not None else None
    return st.one_of(hint, base) if hint is not None else base


def _string(schema: dict) -> st.SearchStrategy:
    lo, hi = schema.get("minLength", 0), schema.get("maxLength", 64)
    pattern = schema.get("pattern")
    if pattern is None:
        return st.text(TEXT, min_size=lo, max_size=min(hi, 80))
    m = re.fullmatch(r"\^(\[[^\]]+\])\+\$", pattern)
    assert m, f"a pattern this builder does not know: {pattern}"
    return st.from_regex(f"{m.group(1)}{{{max(lo, 1)},{hi}}}", fullmatch=True)


def _from_schema(s: dict, name: str | None) -> st.SearchStrategy:
    if "const" in s:
        return st.just(s["const"])
    if "enum" in s:
        return st.sampled_from(s["enum"])
    if "anyOf" in s:
        return st.one_of([from_schema(x, name) for x in s["anyOf"]])
    kind = s.get("type")
    if kind == "null":
        return st.none()
    if kind == "boolean":
        return st.booleans()
    if kind == "integer":
        return st.integers(s.get("minimum"), s.get("maximum"))
    if kind == "number":
        if (s.get("minimum"), s.get("maximum")) == (-BOUND, BOUND):
            return coordinate()
        lo = s.get("minimum")
        return st.one_of(st.floats(lo, s.get("maximum"), allow_nan=False, allow_infinity=False),
                         st.integers(None if lo is None else math.ceil(lo), s.get("maximum")))
    if kind == "string":
        return _string(s)
    if kind == "array":
        if "prefixItems" in s:
            assert s["minItems"] == s["maxItems"] == len(s["prefixItems"]), s
            return st.tuples(*[from_schema(x) for x in s["prefixItems"]]).map(list)
        return st.lists(from_schema(s["items"]), min_size=s.get("minItems", 0), max_size=min(s.get("maxItems", 4), 4))
    if kind == "object":
        if "patternProperties" in s:
            ((pattern, value),) = s["patternProperties"].items()
            keys = st.one_of(HINTS[f"{name}.key"], _string({**s.get("propertyNames", {}), "pattern": pattern}))
            return st.dictionaries(keys, from_schema(value), max_size=min(s.get("maxProperties", 6), 6))
        props = s.get("properties", {})
        required = set(s.get("required", ()))
        return st.fixed_dictionaries({k: from_schema(v, k) for k, v in props.items() if k in required},
                                     optional={k: from_schema(v, k) for k, v in props.items() if k not in required})
    raise AssertionError(f"a schema this builder does not know: {s}")


def message_strategy(kind: str) -> st.SearchStrategy:
    """A valid ``kind`` message as a dict. ``type`` is always there: the schema gives it a default
    (so does not require it), but the server needs it to tell the messages apart."""
    s = SCHEMAS[kind]
    body = {**s, "properties": {k: v for k, v in s["properties"].items() if k != "type"}}
    return _from_schema(body, None).map(lambda fields: {"type": kind, **fields})


MESSAGES = {kind: message_strategy(kind) for kind in SCHEMAS}
VALID = weighted((3, MESSAGES["pose"]), *((1, m) for m in MESSAGES.values()))
"""A valid client message of any type (poses 4 times as often as each other type: they are most
of the traffic)."""


# --- serialising, with what json.dumps will not write -----------------------------------------

@dataclass(frozen=True)
class Raw:
    """Literal JSON-ish text put where a value goes (NaN, 1e400, unbalanced brackets...)."""
    text: str


@dataclass(frozen=True)
class Pairs:
    """An object with its members as a list: keys may repeat."""
    items: tuple


def dump(v, ascii_only: bool = False, seps: tuple[str, str] = (",", ":")) -> str:
    item, key = seps
    if isinstance(v, Raw):
        return v.text
    if isinstance(v, (dict, Pairs)):
        items = v.items() if isinstance(v, dict) else v.items
        return "{" + item.join(json.dumps(k, ensure_ascii=ascii_only) + key + dump(x, ascii_only, seps)
                               for k, x in items) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + item.join(dump(x, ascii_only, seps) for x in v) + "]"
    return json.dumps(v, ensure_ascii=ascii_only)


def paths(v, at: tuple = ()) -> list[tuple]:
    """Every place in a message (not the root), deepest last."""
    out = []
    children = v.items() if isinstance(v, dict) else enumerate(v) if isinstance(v, list) else ()
    for k, x in children:
        out.append(at + (k,))
        out += paths(x, at + (k,))
    return out


def replace(v, path: tuple, new):
    if not path:
        return new
    if isinstance(v, dict):
        return {**v, path[0]: new if len(path) == 1 else replace(v[path[0]], path[1:], new)}
    out = list(v)
    out[path[0]] = replace(out[path[0]], path[1:], new)
    return out


def get(v, path: tuple):
    for k in path:
        v = v[k]
    return v


# --- mutations --------------------------------------------------------------------------------

JSON_LEAF = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70),
                      st.floats(allow_nan=False, allow_infinity=False), st.text(TEXT, max_size=12))
ANY_JSON = st.recursive(JSON_LEAF, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                           st.dictionaries(st.text(TEXT, max_size=6), inner,
                                                                           max_size=3)), max_leaves=6)
NEXT_UP, NEXT_DOWN = math.nextafter(BOUND, math.inf), math.nextafter(-BOUND, -math.inf)
BOUNDS = [BOUND, -BOUND, int(BOUND), -int(BOUND), NEXT_UP, NEXT_DOWN, BOUND + 0.5, -BOUND - 1, 1e5, -1e9, 0, -0.0,
          -1, -1e-300, 5e-324, 2**53, 2**53 + 1, 2**63, 2**64, 10**30, 1.7976931348623157e308,
          -1.7976931348623157e308, 0.5]
NON_FINITE = ["NaN", "Infinity", "-Infinity", "nan", "inf", "-inf", "NAN", "1e400", "-1e400", "1" + "0" * 400,
              "0x10", "+1", ".5", "1.", "01", "-", "1e", "1_000", "Infinity1"]
TRICKY = ["V1\u0000", "V\u0301", "V1\n", "\U0001d54d1", "\uff36\uff11", "V1\u200f", "\ufeffV1", "u1\u202e", "\u21641",
          "V\u0661", "\\", '"', "</script>", "' OR 1=1 --", "${jndi:ldap://x}", "%s%n", "\x7f", "\ud7ff", "\U0010ffff",
          "token-u1\u0000", "u1 ", "\u0130", "\u212a", "null"]
TYPES = ["Pose", "pose ", "POSE", "offset", "welcome", "error", "state", "plan", "teleport", "", "hello\u0000",
         "b\u0443e", None, 1, True, [], {}]


def _json_type(x) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "boolean"
    if isinstance(x, (int, float)):
        return "number"
    return type(x).__name__


def _leaf_paths(msg, kinds) -> list[tuple]:
    return [p for p in paths(msg) if isinstance(get(msg, p), kinds) and not isinstance(get(msg, p), bool)]


@st.composite
def _at(draw, msg, candidates=None):
    """A place in ``msg`` to change: one of ``candidates`` (else any), or a new top-level key."""
    candidates = paths(msg) if candidates is None else candidates
    if candidates and draw(st.integers(0, 4)):
        return draw(st.sampled_from(candidates))
    return (draw(st.text(TEXT, max_size=8)),)


def m_drop(draw, msg):
    if not msg:
        return msg
    key = draw(st.sampled_from(sorted(msg)))
    return {k: v for k, v in msg.items() if k != key}


def m_wrong_type(draw, msg):
    path = draw(_at(msg))
    old = _json_type(get(msg, path)) if path[0] in msg else None
    return replace(msg, path, draw(ANY_JSON.filter(lambda x: _json_type(x) != old)))


def m_extra(draw, msg):
    key = draw(st.one_of(st.sampled_from(["confidence", "hnad", "Type", "seq ", "__proto__", "constructor", "type\u0000",
                                          "admin", "props"]), st.text(TEXT, max_size=12)).filter(lambda k: k not in msg))
    return {**msg, key: draw(ANY_JSON)}


def m_bound(draw, msg):
    return replace(msg, draw(_at(msg, _leaf_paths(msg, (int, float)))), draw(st.sampled_from(BOUNDS)))


def m_non_finite(draw, msg):
    return replace(msg, draw(_at(msg, _leaf_paths(msg, (int, float)))), Raw(draw(st.sampled_from(NON_FINITE))))


def m_deep(draw, msg):
    depth = draw(st.one_of(st.integers(1, 300), st.integers(1, 300), st.sampled_from([1000, 5000, 20000, 32000]),
                           st.just(40000)))
    shape = draw(st.sampled_from(["[%s]", '{"a":%s}', "[%s", '{"%s":1}']))
    if shape == "[%s]":
        text = "[" * depth + "]" * depth
    elif shape == '{"a":%s}':
        text = '{"a":' * depth + "0" + "}" * depth
    elif shape == "[%s":
        text = "[" * depth
    else:
        text = "{" + '"k":' * depth + "1}"
    return replace(msg, draw(_at(msg)), Raw(text))


def m_long_string(draw, msg):
    n = draw(st.one_of(st.integers(65, 3000), st.integers(65, 3000), st.sampled_from([257, 10_000, 30_000, 65_000]),
                       st.sampled_from([66_000, 100_000])))
    text = draw(st.sampled_from(["x", "V", "\u00e9", "\u20ac", "\U0001f600", '"', "\\"])) * n
    return replace(msg, draw(_at(msg, _leaf_paths(msg, (str,)))), text)


def m_unicode(draw, msg):
    text = draw(st.one_of(st.sampled_from(TRICKY), st.text(TEXT, min_size=1, max_size=24)))
    return replace(msg, draw(_at(msg, _leaf_paths(msg, (str,)))), text)


def m_type(draw, msg):
    return {**msg, "type": draw(st.one_of(st.sampled_from(TYPES), st.sampled_from(list(SCHEMAS)).map(str.upper)))}


def m_wrap(draw, msg):
    return draw(st.sampled_from([[msg], {"message": msg}, [msg, msg], msg.get("type", "pose"), 0, None]))


TREE_MUTATIONS = {"drop": m_drop, "wrong_type": m_wrong_type, "extra": m_extra, "bound": m_bound,
                  "non_finite": m_non_finite, "deep": m_deep, "long_string": m_long_string, "unicode": m_unicode,
                  "type": m_type, "wrap": m_wrap}


def s_plain(draw, msg):
    return dump(msg, draw(st.booleans()))


def s_duplicate_key(draw, msg):
    if not isinstance(msg, dict) or not msg:
        return dump(msg)
    key = draw(st.sampled_from(sorted(msg)))
    other = draw(st.one_of(ANY_JSON, st.just(msg[key])))
    items = list(msg.items())
    items.insert(draw(st.integers(0, len(items))), (key, other))
    return dump(Pairs(tuple(items)), draw(st.booleans()))


def s_whitespace(draw, msg):
    seps = (draw(st.sampled_from([",", ", ", ",\n", " ,\t"])), draw(st.sampled_from([":", ": ", " : ", ":\r\n"])))
    pad = st.sampled_from(["", " ", "\n", "\t\r\n ", "\u00a0", "\u3000"])
    return draw(pad) + dump(msg, draw(st.booleans()), seps) + draw(pad)


def s_truncated(draw, msg):
    text = dump(msg)
    return text[:draw(st.integers(0, max(0, len(text) - 1)))]


def s_garbage(draw, msg):
    junk = st.sampled_from(["\ufeff", "x", ",", "}", "]", "//c", "/*c*/", "\x00", "null", "{}", "\\"])
    text = dump(msg)
    return draw(junk) + text if draw(st.booleans()) else text + draw(junk)


def s_quotes(draw, msg):
    text = dump(msg)
    return text.replace('"', "'") if draw(st.booleans()) else text[:-1] + ",}" if text.endswith("}") else text + ","


SERIALISATIONS = {"plain": s_plain, "duplicate_key": s_duplicate_key, "whitespace": s_whitespace,
                  "truncated": s_truncated, "garbage": s_garbage, "quotes": s_quotes}


@dataclass(frozen=True)
class Frame:
    kind: str
    """"text" or "binary"; "bad_utf8" (bytes in a text frame: the connection closes, 1007)."""
    payload: str | bytes
    label: str

    @property
    def size(self) -> int:
        return len(self.payload.encode()) if isinstance(self.payload, str) else len(self.payload)

    def __repr__(self) -> str:  # hypothesis prints rounds of these: keep it readable
        p = self.payload if len(self.payload) <= 120 else self.payload[:120]
        return f"Frame({self.kind}, {self.label}, {self.size} B, {p!r}...)"


@st.composite
def valid_frame(draw):
    msg = draw(VALID)
    return Frame("text", dump(msg, draw(st.booleans())), f"valid:{msg['type']}")


@st.composite
def mutant_frame(draw):
    msg = draw(VALID)
    names = draw(st.lists(st.sampled_from(sorted(TREE_MUTATIONS)), min_size=0, max_size=3))
    for name in names:
        if isinstance(msg, dict):  # (after a "wrap" the message is no object any more)
            msg = TREE_MUTATIONS[name](draw, msg)
    ser = draw(st.sampled_from(sorted(SERIALISATIONS)))
    names += [ser] if ser != "plain" else []
    return Frame("text", SERIALISATIONS[ser](draw, msg), "mutant:" + "+".join(names or ["none"]))


RAW_FRAMES = weighted(
    (3, st.text(TEXT, max_size=300).map(lambda t: Frame("text", t, "raw:unicode"))),
    (3, st.text(alphabet='{}[]":,0123456789.eE+-truefalsnyp \\', max_size=120).map(
        lambda t: Frame("text", t, "raw:jsonish"))),
    (2, st.binary(max_size=300).map(lambda b: Frame("binary", b, "raw:binary"))),
    (2, VALID.map(lambda m: Frame("binary", dump(m).encode(), "raw:binary_json"))),
)


@st.composite
def near_limit_frame(draw):
    """A valid pose padded to just at the 64 KiB limit (still a frame: answered)."""
    body = dump(draw(MESSAGES["pose"]))
    size = draw(st.sampled_from([MAX_FRAME_BYTES - 1, MAX_FRAME_BYTES]))
    return Frame("text", body + " " * (size - len(body.encode())), "edge:64KiB")


@st.composite
def terminal_frame(draw):
    """A frame after which the connection must close: over 64 KiB (1009), or not UTF-8 (1007)."""
    what = draw(weighted(*((1, st.just(w)) for w in ["pad", "string", "unicode", "binary", "deep", "bad_utf8",
                                                     "bad_utf8_json"])))
    over = draw(st.sampled_from([MAX_FRAME_BYTES + 1, MAX_FRAME_BYTES + 3, 70_000, 200_000]))
    body = dump(draw(VALID))
    if what == "pad":
        return Frame("text", body + " " * (over - len(body.encode())), "oversize:padded")
    if what == "string":
        return Frame("text", json.dumps({"type": "pick", "object": "V" * over}), "oversize:string")
    if what == "unicode":  # fewer than 64 Ki characters, more than 64 KiB
        return Frame("text", json.dumps({"type": "pick", "object": "\U0001f600" * (over // 4 + 1)},
                                        ensure_ascii=False), "oversize:unicode")
    if what == "binary":
        return Frame("binary", draw(st.binary(min_size=8, max_size=8)) * (over // 8 + 1), "oversize:binary")
    if what == "deep":
        return Frame("text", "[" * over, "oversize:deep")
    bad = draw(st.sampled_from([b"\xff", b"\xc0\xaf", b"\xed\xa0\x80", b"\xf5\x80\x80\x80", b"\x80", b"\xe2\x82"]))
    if what == "bad_utf8":
        payload, label = draw(st.binary(max_size=20)) + bad, "bad_utf8:raw"
    else:
        cut = draw(st.integers(0, len(body)))
        payload, label = body[:cut].encode() + bad + body[cut:].encode(), "bad_utf8:json"
    with contextlib.suppress(UnicodeDecodeError):  # (random bytes may have completed a sequence)
        payload.decode("utf-8")
        payload += b"\xff"
    return Frame("bad_utf8", payload, label)


FRAME = weighted((40, mutant_frame()), (32, valid_frame()), (26, RAW_FRAMES), (2, near_limit_frame()))


@st.composite
def burst(draw):
    frames = draw(st.lists(FRAME, min_size=10, max_size=30))
    return frames, draw(weighted((88, st.none()), (12, terminal_frame())))


# --- the servers and the connections ----------------------------------------------------------

@dataclass
class Figures:
    sent: Counter = field(default_factory=Counter)
    """Fuzz frames sent, by what they were (valid:pose, mutant:drop+bound, raw:binary...)."""
    control: int = 0
    """Frames the harness sent around them (joins, liveness poses, burst markers)."""
    received: Counter = field(default_factory=Counter)
    errors: Counter = field(default_factory=Counter)
    closes: Counter = field(default_factory=Counter)
    skipped: Counter = field(default_factory=Counter)
    invalid: int = 0
    bad_tag_markers: int = 0
    """Burst markers on connections not joined (a bad tag: ``bad_message``; a failed hello would close)."""
    violations: list = field(default_factory=list)

    @property
    def fuzz(self) -> int:
        return sum(self.sent.values())

    def lines(self, elapsed: float) -> list[str]:
        groups = Counter()
        for label, n in self.sent.items():
            groups[label.split(":")[0]] += n
        mutations = Counter()
        for label, n in self.sent.items():
            if label.startswith("mutant:"):
                for m in label.split(":")[1].split("+"):
                    mutations[m] += n
        return [(f"fuzz frames sent: {self.fuzz} ({dict(sorted(groups.items()))}), of them invalid: {self.invalid}; "
                 f"control frames: {self.control}; total: {self.fuzz + self.control}"),
                f"mutations used: {dict(sorted(mutations.items()))}",
                f"frames received: {sum(self.received.values())} {dict(sorted(self.received.items()))}",
                f"errors received by code: {dict(sorted(self.errors.items()))}",
                f"closes by code: {dict(sorted(self.closes.items()))}",
                f"skipped (where fixed bugs were found, see the regression tests): {dict(self.skipped) or 0}",
                f"violations: {len(self.violations)}; elapsed: {elapsed:.1f} s"]


@dataclass
class Served:
    mode: str
    sync: SyncManager
    log: EventLog
    port: int
    server: object
    thread: object

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def get(self, path: str) -> dict:
        return api(self.port, path, TIMEOUT)

    def error_rows(self, kind: str = "error") -> list[dict]:
        rows, after = [], 0
        while page := self.log.events(after=after, limit=1000, kind=kind):
            rows += page
            after = page[-1]["id"]
        return rows

    def logged_errors(self) -> int:
        """Error frames the log accounts for: a row each, or counted in a ``refused`` row."""
        return len(self.error_rows()) + sum(sum(r["data"]["counts"].values()) for r in self.error_rows("refused"))


@contextlib.contextmanager
def serving(tmp_path, mode: str, limits: Limits | None):
    session = Session(SCENE, make_planner("pihr", SCENE.thresholds), SessionConfig(mode=mode))
    sync = SyncManager(session, dict(TOKENS), session_id=SESSION_ID, limits=limits)
    log = EventLog(tmp_path / f"fuzz-{mode}.db")
    server, thread, port = serve_in_thread(sync, log, log_level="critical")
    try:
        yield Served(mode, sync, log, port, server, thread)
    finally:
        server.should_exit = True
        thread.join(10)
        log.close()


GENEROUS = Limits(messages_per_second=1e6, burst=1e6, hello_timeout_s=3600.0)
"""The fuzz's limits: no flood limit, and no hello timeout either: connections C and D never join,
and are opened again only after a terminal frame, which may be many rounds (on a loaded machine
more than the default 10 s) away. The timeouts are ``test_limits.py``'s."""


class Violation(AssertionError):
    pass


class Conn:
    """One client connection and what the server owes it. ``user``: the user it joins as, or None
    for a connection that never joins."""

    def __init__(self, served: Served, name: str, user: str | None, figures: Figures) -> None:
        self.served, self.name, self.user, self.fig = served, name, user, figures
        self.ws = None
        self.joined = False
        self.markers = 0
        self.probe_seq = 10**12
        self.history: list[Frame] = []
        """The last frames sent, for the report of a violation."""
        self.rate_limited_ok = False

    async def open(self) -> None:
        self.ws = await websockets.connect(self.served.url, max_size=None, max_queue=None, open_timeout=TIMEOUT,
                                           close_timeout=2, ping_interval=None)
        self.joined = False
        await self.settle([], 0)  # joins (a user's connection) and checks the connection answers

    def violation(self, what: str, detail: str = "") -> Violation:
        sent = "\n".join(f"    {f!r}" for f in self.history[-12:])
        text = f"[{self.served.mode}/{self.name} joined={self.joined}] {what}\n  {detail}\n  last frames sent:\n{sent}"
        self.fig.violations.append(text)
        return Violation(text)

    def expect(self, frame: Frame) -> list[tuple] | str:
        """What the server owes ``frame`` from the protocol edge, in order (session errors and
        side frames aside); updates ``joined``. A string: the frame is not to be sent (why)."""
        if frame.kind == "binary":
            return [("error", "bad_message")]
        try:
            msg = parse_client(frame.payload)
        except ValidationError as e:
            if not self.joined and e.errors()[0].get("loc", ())[:1] == ("hello",):
                return FAILED_HELLO
            return [("error", "bad_message")]
        if isinstance(msg, Hello):
            if not self.joined and (msg.protocol.split(".")[0] != PROTOCOL_VERSION.split(".")[0]
                                    or msg.session not in (None, SESSION_ID) or TOKENS.get(msg.user) != msg.token):
                return FAILED_HELLO
            if msg.protocol.split(".")[0] != PROTOCOL_VERSION.split(".")[0]:
                return [("error", "protocol")]
            if msg.session not in (None, SESSION_ID):
                return [("error", "unknown_session")]
            if self.joined:
                return [("error", "already_joined")]
            if TOKENS.get(msg.user) != msg.token:
                return [("error", "auth")]
            if msg.user != self.user:
                return "would join as another user"  # and take over that user's connection
            self.joined = True
            return [("welcome",)]
        if not self.joined:
            return [("error", "hello_first")]
        far = lambda p: p is not None and max(abs(p[0]), abs(p[1])) > ENVELOPE
        if (isinstance(msg, PoseMsg) and (far(msg.hand) or any(far(v) for v in (msg.props or {}).values()))) or \
                (isinstance(msg, PlacedMsg) and far(msg.position)):
            return "coordinates beyond the envelope (virtual hand past 10 km: offset unparseable, plan crash)"
        if isinstance(msg, Bye):
            self.joined = False
            return []
        if isinstance(msg, PoseMsg):
            return [("offset", msg.seq)]
        return [("event",)]

    async def send(self, frame: Frame, control: bool = False) -> list[tuple] | None:
        owed = self.expect(frame)
        if isinstance(owed, str):
            self.fig.skipped[owed] += 1
            return None
        self.history = self.history[-40:] + [frame]
        await asyncio.wait_for(self.ws.send(frame.payload), TIMEOUT)
        if control:
            self.fig.control += 1
        else:
            self.fig.sent[frame.label] += 1
            self.fig.invalid += owed == [("error", "bad_message")]
        return owed

    def received(self, raw) -> tuple | None:
        """Check one frame from the server; its deterministic item (None: a side frame)."""
        if not isinstance(raw, str):
            raise self.violation("the server sent a binary frame", repr(raw[:200]))
        try:
            msg = parse_server(raw)
        except ValidationError as e:
            raise self.violation("a server frame does not parse with pihr.protocol.parse_server",
                                 f"{raw[:400]}\n  {str(e)[:600]}") from None
        self.fig.received[msg.type] += 1
        if msg.type == "error":
            self.fig.errors[msg.code] += 1
            if msg.code in DETERMINISTIC_CODES:
                return ("error", msg.code, msg.message)
            if msg.code in SESSION_CODES:
                return ("session_error", msg.code)
            if msg.code == "rate_limited" and self.rate_limited_ok:
                return ("error", msg.code, msg.message)
            raise self.violation(f"an unexpected error code {msg.code!r}", raw[:400])
        if msg.type == "offset":
            return ("offset", msg.seq)
        if msg.type == "welcome":
            if any(token in raw for token in TOKENS.values()):
                raise self.violation("a welcome shows a token", raw[:400])
            return ("welcome",)
        if msg.type in SIDE_FRAMES:
            return None
        raise self.violation(f"an unexpected {msg.type}", raw[:400])

    def holding(self) -> bool:
        """Whether this connection's user holds a prop in free mode (read once the connection's
        frames are answered: only its own frames change it)."""
        return self.served.mode == "free" and self.served.sync.session.users[self.user].phase == "holding"

    def is_bye(self, frame: Frame) -> bool:
        try:
            return frame.kind == "text" and isinstance(parse_client(frame.payload), Bye)
        except ValidationError:
            return False

    async def burst(self, frames: list[Frame], terminal: Frame | None) -> None:
        """Send the frames, then settle (every answer checked), then the terminal frame if any."""
        owed: list[tuple] = []
        events = 0
        for f in frames:
            if f.size > MAX_FRAME_BYTES:  # the generator made a frame too big: it ends the burst
                terminal = terminal or f
                continue
            if self.user is not None and self.joined and self.is_bye(f):
                await self.settle(owed, events)
                owed, events = [], 0
                if self.holding():  # leaving now would lock the user out (the rejoin crashes)
                    self.fig.skipped["bye while holding (rejoin crashes)"] += 1
                    continue
            got = await self.send(f)
            if got is not None:
                events += got.count(("event",))
                owed += [o for o in got if o != ("event",)]
        await self.settle(owed, events)
        if terminal is not None:
            if self.user is not None and self.holding():
                self.fig.skipped["close while holding (rejoin crashes)"] += 1
            else:
                await self.close_with(terminal)

    async def settle(self, owed: list[tuple], events: int) -> None:
        """Join again (after a bye), send a liveness pose and the marker that ends the burst, and
        check every answer owed since the last settle came, in order, and nothing else."""
        owed = list(owed)
        if self.user is not None and not self.joined:
            owed += await self.send(Frame("text", dump({"type": "hello", "protocol": PROTOCOL_VERSION,
                                                        "user": self.user, "token": TOKENS[self.user]}), "join"),
                                    control=True)
        self.probe_seq += 1
        owed += await self.send(Frame("text", dump({"type": "pose", "seq": self.probe_seq, "t": 0.0,
                                                    "hand": [1.0, 1.0, 0.0]}), "probe"), control=True)
        self.markers += 1
        marker = f"~{self.name}.{self.markers}~"
        if self.joined:  # a failed hello closes a connection that has not joined: there, a bad tag
            owed += await self.send(Frame("text", dump({"type": "hello", "protocol": marker, "user": "u1",
                                                        "token": "x"}), "marker"), control=True)
        else:
            owed += await self.send(Frame("text", dump({"type": marker}), "marker"), control=True)
            self.fig.bad_tag_markers += 1
        got: list[tuple] = []
        session_errors: list[str] = []
        deadline = time.monotonic() + TIMEOUT
        while True:
            try:
                raw = await asyncio.wait_for(self.ws.recv(), max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                raise self.violation("stuck: the burst was not answered in time",
                                     f"owed {owed[len(got):][:8]}, got {len(got)} of {len(owed)}") from None
            except websockets.ConnectionClosed as e:
                self.fig.closes[e.rcvd.code if e.rcvd else 1006] += 1
                raise self.violation("the connection closed in the middle of a burst",
                                     f"{e!r}; owed {owed[len(got):][:8]}") from None
            item = self.received(raw)
            if item is None:
                continue
            if item[0] == "session_error":
                session_errors.append(item[1])
                continue
            if item[0] == "error":
                done = (item[1] == "protocol" and item[2].endswith(f"not {marker}")) or \
                    (item[1] == "bad_message" and f"'{marker}'" in item[2])
                item = item[:2]
            else:
                done = False
            got.append(item)
            if len(got) > len(owed) or got[-1] != owed[len(got) - 1]:
                raise self.violation("an answer out of place",
                                     f"answer #{len(got)} is {got[-1]}, owed {owed[len(got) - 1:len(got)]}; "
                                     f"owed {owed[:len(got) + 2]}..., got {got}")
            if done:
                break
        if len(got) != len(owed):
            raise self.violation("answers missing", f"owed {owed}, got {got}")
        if len(session_errors) > events:
            raise self.violation("more session errors than events", f"{session_errors} for {events} events")

    async def close_with(self, frame: Frame) -> None:
        """Send a frame the connection must close on, check the code, and connect again."""
        want = CLOSE_BAD_UTF8 if frame.kind == "bad_utf8" else CLOSE_OVERSIZE
        self.history = self.history[-40:] + [frame]
        self.fig.sent[frame.label] += 1
        if frame.kind == "bad_utf8":
            await self.ws.send(frame.payload, text=True)
        else:
            await self.ws.send(frame.payload)
        deadline = time.monotonic() + TIMEOUT
        try:
            while True:
                raw = await asyncio.wait_for(self.ws.recv(), max(0.0, deadline - time.monotonic()))
                item = self.received(raw)
                if item is not None:
                    raise self.violation(f"an answer to a frame that must close the connection: {item}")
        except TimeoutError:
            raise self.violation(f"stuck: no close ({want}) after {frame!r}") from None
        except websockets.ConnectionClosed as e:
            code = e.rcvd.code if e.rcvd else 1006
            self.fig.closes[code] += 1
            if code != want:
                raise self.violation(f"closed with {code}, not {want}", repr(e)) from None
        self.joined = False
        while self.user is not None and self.user in connected(await asyncio.to_thread(self.served.get, "/session")):
            # the seat is freed (before the user comes back)
            if time.monotonic() > deadline:
                raise self.violation(f"{self.user} still connected after its connection closed")
            await asyncio.sleep(0.005)
        await self.open()

    async def close(self) -> None:
        if self.ws is not None:
            await self.ws.close()


def fuzz_settings(rounds: int):
    return settings(max_examples=rounds, derandomize=True, database=None, deadline=None, phases=[Phase.generate],
                    suppress_health_check=list(HealthCheck), report_multiple_bugs=False, print_blob=False)


def alive(served: Served) -> None:
    assert served.thread.is_alive(), "the uvicorn thread died"
    health = served.get("/health")
    assert health["status"] == "ok", health


# --- the fuzz ---------------------------------------------------------------------------------

def test_fuzzing_the_protocol_on_a_live_server(tmp_path, report_figures):
    figures = Figures()
    t0 = time.monotonic()
    loop = asyncio.new_event_loop()
    try:
        for mode, rounds in ROUNDS.items():
            with serving(tmp_path, mode, GENEROUS) as served:
                fuzz_one_server(loop, served, rounds, figures)
    finally:
        loop.close()
        elapsed = time.monotonic() - t0
        report_figures("protocol fuzz", figures.lines(elapsed))
        print("\n".join(figures.lines(elapsed)))
    assert not figures.violations, figures.violations[0]
    assert figures.fuzz >= MIN_MESSAGES, figures.fuzz
    assert figures.invalid >= MIN_MESSAGES // 3, figures.invalid  # the fuzz is mostly garbage
    assert figures.errors["bad_message"] == figures.invalid + figures.bad_tag_markers
    assert set(figures.closes) <= {CLOSE_OVERSIZE, CLOSE_BAD_UTF8} and figures.closes[CLOSE_OVERSIZE] > 0
    assert figures.received["offset"] > 0 and figures.received["welcome"] > 0


def fuzz_one_server(loop, served: Served, rounds: int, figures: Figures) -> None:
    errors_before = sum(figures.errors.values())
    conns = [Conn(served, "A", "u1", figures), Conn(served, "B", "u2", figures), Conn(served, "C", None, figures),
             Conn(served, "D", None, figures)]

    def run(*coros):
        async def together():
            return await asyncio.gather(*coros)
        return loop.run_until_complete(together())

    run(*(c.open() for c in conns))
    stop: list[Exception] = []

    @given(st.tuples(*(burst() for _ in conns)))
    @fuzz_settings(rounds)
    def one_round(bursts):
        if stop:
            return
        try:
            run(*(c.burst(frames, terminal) for c, (frames, terminal) in zip(conns, bursts)))
            alive(served)
        except Exception as e:  # noqa: BLE001 - report it once, then stop the fuzz
            stop.append(e)

    try:
        one_round()
        if stop:
            raise stop[0]
        # the end: the table is still one the protocol can tell (every prop and object within
        # bounds), and every error frame sent went to the log
        state = served.get("/session")
        StateMsg.model_validate({k: state[k] for k in ("props", "objects", "users")})
        assert set(state["users"]) == set(USERS)
        run(*(c.close() for c in conns))
        alive(served)
        received = sum(figures.errors.values()) - errors_before
        deadline = time.monotonic() + TIMEOUT
        while (rows := served.logged_errors()) < received and time.monotonic() < deadline:
            time.sleep(0.05)
        assert rows == received, f"{rows} error frames logged for {received} error frames sent"
    finally:
        with contextlib.suppress(Exception):
            run(*(c.close() for c in conns))


# --- the default limiter, lightly -------------------------------------------------------------

@st.composite
def limiter_frames(draw):
    """Frames owed exactly one answer each whatever the state: invalid ones and poses."""
    frames = draw(st.lists(weighted((5, mutant_frame()), (3, RAW_FRAMES), (2, valid_frame())), min_size=60,
                           max_size=60))
    out = []
    for f in frames:
        if f.size > MAX_FRAME_BYTES:
            continue
        if f.kind == "binary":
            out.append(f)
            continue
        try:
            msg = parse_client(f.payload)
        except ValidationError:
            out.append(f)
            continue
        if isinstance(msg, PoseMsg) and max(abs(msg.hand[0]), abs(msg.hand[1])) <= ENVELOPE and msg.props is None:
            out.append(f)
    return out


def test_the_default_limiter_under_fuzz(tmp_path, report_figures):
    """1200 fuzz frames back to back on a joined connection of a server with the default flood
    limits, the limiter on a clock the test holds (``tests.support.clock``): the burst's worth answered
    one for one, in order, then one ``rate_limited`` and every other frame dropped unanswered;
    once the clock has moved on by a full refill, every frame answered again. Exact counts: the
    server's speed, on a loaded machine too, changes none of them (the rule itself, on other
    clocks, is ``tests/sync/test_bad_input.py``'s)."""
    drawn: list[list[Frame]] = []

    @given(limiter_frames())
    @settings(max_examples=30, derandomize=True, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    def draw_frames(frames):
        drawn.append(frames)

    draw_frames()
    frames = [f for frames in drawn for f in frames][:1200]
    assert len(frames) == 1200
    figures = Figures()

    async def main(served: Served):
        limits = served.sync.limits
        clock = HeldClock().hold_frames(served.sync, {"u1"})
        conn = Conn(served, "A", "u1", figures)
        conn.rate_limited_ok = True
        await conn.open()  # the hello (a full bucket, less one), then the check's pose and marker, held
        before = clock.frames
        owed: list[tuple] = []
        for f in frames:
            owed += await conn.send(f)
        await until(lambda: clock.frames == before + len(frames), TIMEOUT, "the flood to reach the limiter")
        first = int(limits.burst) - 3  # what the hello, the pose and the marker left in the bucket
        assert len(owed) == len(frames) > first  # one answer owed each: more than the bucket holds
        got: list[tuple] = []
        while len(got) < first + 1:
            item = conn.received(await asyncio.wait_for(conn.ws.recv(), TIMEOUT))
            if item is not None:
                got.append(item[:2])
        # answered in order up to the empty bucket, then one error; the rest dropped without a word
        # (an answer to any of them would come before the next burst's, which ``burst`` checks)
        assert got == owed[:first] + [("error", "rate_limited")]
        clock.advance(limits.burst / limits.messages_per_second)  # the bucket refills, all of it
        await conn.burst(frames[:200], None)  # every frame answered again, no rate_limited
        await conn.close()
        return len(owed), first, 1

    t0 = time.monotonic()
    # the default limiter; outbound queues that never coalesce (the flood is sent before a byte is
    # read: on a loaded machine its answers could pile up past ``queue_soft``, and a slow reader's
    # stale offsets are dropped by design, see tests/net/reliability/test_faults.py)
    with serving(tmp_path, "free", Limits(queue_soft=100_000, queue_hard=100_000)) as served:
        limits = served.sync.limits
        assert (limits.messages_per_second, limits.burst) == (Limits().messages_per_second, Limits().burst)
        sent, answered, limited = asyncio.run(asyncio.wait_for(main(served), 60))
        alive(served)
    figures.errors["rate_limited"] = limited
    flood = f"flood of {sent} fuzz frames: {answered} answered, {sent - answered} dropped, {limited} rate_limited"
    report_figures("default limiter", [flood, *figures.lines(time.monotonic() - t0)])
    assert not figures.violations, figures.violations[0]


# --- the strategies themselves ----------------------------------------------------------------

@given(VALID)
@settings(max_examples=400, derandomize=True, database=None, deadline=None)
def test_the_schema_strategies_make_messages_the_server_takes(msg):
    """The JSON Schema (as the strategies read it) and the pydantic models agree on validity."""
    parsed = parse_client(dump(msg))
    assert parsed.type == msg["type"]


def test_every_client_schema_has_a_strategy():
    assert set(MESSAGES) == {m.model_fields["type"].default for m in protocol.CLIENT_MESSAGES}


# --- regressions: bugs the fuzzer found (fixed), replayed with their exact inputs ----------------

DECIDED = ("pick", "place")
"""Frames whose answer (a plan, or the session's error) is decided apart, in the planner thread."""


def _steps(served: Served, frames: list[dict]) -> list[list]:
    """Send each frame on a fresh u1 connection, collecting what comes back after each. A step ends
    at the answer to a marker sent right behind its frame (a ``hello`` of a protocol nobody speaks:
    on a joined connection, a ``protocol`` error that names it, left out here), and a pick or place
    only once its plan or error came too: no window of silence decides which step a frame is of."""
    async def main():
        out = []
        async with websockets.connect(served.url, max_size=None, open_timeout=TIMEOUT) as ws:
            hello = {"type": "hello", "protocol": PROTOCOL_VERSION, "user": "u1", "token": TOKENS["u1"]}
            for n, f in enumerate([hello] + frames):
                marker = f"~step {n}~"
                await ws.send(json.dumps(f))
                await ws.send(json.dumps({"type": "hello", "protocol": marker, "user": "u1", "token": "x"}))
                got, marked, decided = [], False, f["type"] not in DECIDED
                while not (marked and decided):
                    raw = await asyncio.wait_for(ws.recv(), TIMEOUT)
                    msg = json.loads(raw)
                    if msg["type"] == "error" and msg["code"] == "protocol" and msg["message"].endswith(marker):
                        marked = True
                        continue
                    decided = decided or msg["type"] in ("plan", "error")
                    got.append(raw)
                out.append(got)
        return out
    return asyncio.run(asyncio.wait_for(main(), 60))


def _kinds(step: list) -> list[str]:
    """The frames of a step a frame is owed, in order: side frames (a ``state`` refresh of the
    hands, say) may come at any time and are left out."""
    return [t for t in (json.loads(a)["type"] for a in step) if t not in SIDE_FRAMES]


FAR_POSE = {"type": "pose", "seq": 1, "t": 0.0, "hand": [10000.0, 10000.0, 0.0]}
NEAR_BOUND_POSE = {"type": "pose", "seq": 2, "t": 0.0, "hand": [-10000.0, -10000.0, 0.0]}


def test_every_offset_parses_even_with_the_hand_at_the_bound(tmp_path):
    with serving(tmp_path, "free", None) as served:
        answers = _steps(served, [FAR_POSE, {"type": "pick", "object": "V1"}, NEAR_BOUND_POSE])
    offsets = [a for step in answers for a in step if json.loads(a)["type"] == "offset"]
    assert len(offsets) == 2
    for raw in offsets:
        parse_server(raw)


def test_a_virtual_hand_past_the_bound_neither_kills_the_connection_nor_locks_the_user_out(tmp_path):
    with serving(tmp_path, "free", None) as served:
        answers = _steps(served, [FAR_POSE, {"type": "pick", "object": "V1"}, NEAR_BOUND_POSE,
                                  {"type": "grabbed"}, {"type": "place", "target": [1.0, 1.0, 0.0]},
                                  {"type": "pose", "seq": 3, "t": 0.0, "hand": [1.0, 1.0, 0.0]}])
        assert _kinds(answers[-1]) == ["offset"], answers[-2:]
        assert [m["seq"] for m in map(json.loads, answers[-1]) if m["type"] == "offset"] == [3]
        for raw in (a for step in answers for a in step):
            parse_server(raw)
        again = _steps(served, [{"type": "pose", "seq": 4, "t": 0.0, "hand": [1.0, 1.0, 0.0]}])
        assert _kinds(again[0])[:1] == ["welcome"] and _kinds(again[1]) == ["offset"]
        alive(served)


def test_the_client_schemas_require_the_type_the_server_requires():
    missing = [kind for kind, s in SCHEMAS.items() if "type" not in s.get("required", [])]
    assert not missing, missing


def test_a_user_who_left_while_holding_a_prop_can_join_again(tmp_path):
    with serving(tmp_path, "free", None) as served:
        _steps(served, [{"type": "pick", "object": "V1"}, {"type": "reset_done"}, {"type": "grabbed"}])
        assert served.sync.session.users["u1"].phase == "holding"
        deadline = time.monotonic() + TIMEOUT
        while connected(served.get("/session")):
            assert time.monotonic() < deadline
            time.sleep(0.01)
        again = _steps(served, [{"type": "pose", "seq": 1, "t": 0.0, "hand": [1.0, 1.0, 0.0]}])
        assert _kinds(again[0])[:1] == ["welcome"], again
        assert _kinds(again[1]) == ["offset"], again
        alive(served)
