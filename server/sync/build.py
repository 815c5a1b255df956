"""A SyncManager for a scene: the planner, the session and each user's token."""

from __future__ import annotations

import secrets
from typing import Callable

from pihr.server.engine import EngineSettings, make_planner
from pihr.server.scenes.scenario import SceneSpec
from pihr.server.session import Session, SessionConfig
from pihr.server.sync.limits import Limits
from pihr.server.sync.manager import SyncManager


def new_token() -> str:
    """A random token (144 bits) that a shell passes as it is: URL-safe, and never starting with
    ``-``, which ``pihr track --token`` would take for an option."""
    return "t" + secrets.token_urlsafe(18)


def build_sync(spec: SceneSpec, method: str, strategy: str, mode: str, token_factory: Callable[[], str] | None = None,
               known_tokens: dict[str, str] | None = None, limits: Limits | None = None,
               settings: EngineSettings | None = None,
               known_hashes: dict[str, str] | None = None,
               task_model: str = "uniform", move_scores: Callable | None = None
               ) -> tuple[SyncManager, dict[str, str | None]]:
    """The SyncManager for ``spec`` and the users' tokens: each from the scene file, else the one the
    log remembers (``known_tokens``; or only its hash, ``known_hashes``: then None, as the token
    cannot be shown again), else a new random one (never the same as another user's). ``move_scores``: the
    ``chess-engine`` task model's engine (``server.stockfish.EngineScores``), or None."""
    make = token_factory or new_token
    known = known_tokens or {}
    hashes = known_hashes or {}
    tokens: dict[str, str | None] = {}
    for u in spec.users:
        token = u.token or known.get(u.id)
        if token is None and u.id in hashes:
            tokens[u.id] = None
            continue
        token = token or make()
        if token in tokens.values():  # a scene file's duplicates are refused when it is read
            raise ValueError(f"the token made for user {u.id!r} is another user's")
        tokens[u.id] = token
    config = SessionConfig(strategy=strategy, mode=mode, task_model=task_model)
    session = Session(spec, make_planner(method, spec.thresholds, settings), config, move_scores=move_scores)
    plain = {u: t for u, t in tokens.items() if t is not None}
    sync = SyncManager(session, plain, limits=limits, token_hashes={u: hashes[u] for u in tokens if tokens[u] is None})
    return sync, tokens
