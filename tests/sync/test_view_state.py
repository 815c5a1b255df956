"""The view state's account of the session: who it is run for, by which method, strategy and mode,
and whether it is finished (the page then says "finished", not "live"), read from the session and
never made up."""

from __future__ import annotations

import json

import pytest

from pihr.server.engine import make_planner
from pihr.server.scenes.scene_file import load_scene
from pihr.server.scenes.shipped import shipped_scenes
from pihr.server.session import Session, SessionConfig
from pihr.server.sync.view import view_state
from tests.e2e.test_view import _play


def _session(method: str = "pihr", **config) -> Session:
    spec = load_scene(shipped_scenes()["chess"])
    return Session(spec, make_planner(method, spec.thresholds), SessionConfig(detect_from_pose=False, **config))


def test_the_participant_is_shown_when_given_and_only_by_keyword():
    s = _session(strategy="weighted")
    assert view_state(s)["participant"] is None
    assert view_state(s, set(), participant="P07")["participant"] == "P07"
    assert view_state(s, participant="P-12.b")["participant"] == "P-12.b"
    with pytest.raises(TypeError):
        view_state(s, set(), "P07")  # keyword-only: a set of users is never taken for a participant


@pytest.mark.parametrize("method, strategy, mode", [("pihr", "weighted", "script"), ("cc1", "ownership", "free"),
                                                    ("pihr", "equivalent", "free")])
def test_the_method_strategy_and_mode_are_the_session_s(method, strategy, mode):
    s = _session(method, strategy=strategy, mode=mode)
    v = view_state(s)
    assert (v["strategy"], v["mode"]) == (strategy, mode)
    assert v["method"].split(" ")[0] == s.planner.name
    json.dumps(v)


def test_finished_only_once_every_scripted_move_is_done():
    s = _session(strategy="weighted")
    assert view_state(s)["finished"] is False  # not started
    seen = []

    def check(_paths):  # after every step of the game
        v = view_state(s)
        assert v["finished"] is bool(s.done) and v["finished"] == v["figures"]["done"]
        seen.append((v["finished"], v["figures"]["cursor"]))

    _play(s, check)  # starts the session, then checks after its first plans and after every step
    v = view_state(s)
    assert s.done and v["finished"] is True and v["figures"]["cursor"] == len(s.spec.script)
    # it was False through the whole game, until the end
    assert [f for f, _ in seen].count(False) > len(s.spec.script)
    assert all(c == len(s.spec.script) for f, c in seen if f)
