"""A served session for the security tests: the real app on loopback (uvicorn in a thread)."""

from __future__ import annotations

import pytest

from pihr.server.scenes.scene_file import load_scene
from pihr.server.scenes.shipped import shipped_scenes
from pihr.server.store.eventlog import EventLog
from pihr.server.sync.build import build_sync
from tests.support.servers import served_in_thread

TOKENS = ["token-of-u1-for-tests", "token-of-u2-for-tests"]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """(port, sync, log) of a chess session with its log."""
    sync, _ = build_sync(load_scene(shipped_scenes()["chess"]), "pihr", "weighted", "script",
                         token_factory=iter(TOKENS).__next__)
    log = EventLog(tmp_path_factory.mktemp("security") / "session.db")
    try:
        with served_in_thread(sync, log, log_level="critical", viewer_token="viewer-token-for-tests") as port:
            yield port, sync, log
    finally:
        log.close()
