"""A SyncManager for a scene: the planner, the session and each user's token."""

from __future__ import annotations

import secrets
from typing import Callable

from pihr.server.engine import EngineSettings, make_planner
from pihr.server.scenes.scenario import SceneSpec
from pihr.server.session import Session, SessionConfig
from pihr.server.sync.limits import Limits
from pihr.server.sync.manager import SyncManager


def build_sync(spec: SceneSpec, method: str, strategy: str, mode: str, token_factory: Callable[[], str] | None = None,
               known_tokens: dict[str, str] | None = None, limits: Limits | None = None,
               settings: EngineSettings | None = None) -> tuple[SyncManager, dict[str, str]]:
    """The SyncManager for ``spec`` and the users' tokens: each from the scene file, else the one the
    log remembers (``known_tokens``), else a new random one."""
    make = token_factory or (lambda: secrets.token_urlsafe(12))
    known = known_tokens or {}
    tokens = {u.id: u.token or known.get(u.id) or make() for u in spec.users}
    session = Session(spec, make_planner(method, spec.thresholds, settings), SessionConfig(strategy=strategy, mode=mode))
    return SyncManager(session, tokens, limits=limits), tokens
