"""Scripted bots (``clients.bot``, sans-I/O) playing a session over a SyncManager, every frame
through JSON, on a clock the test gives: what each user received, in order."""

from __future__ import annotations

from collections import deque

from pihr.clients.bot import ScriptedUser
from pihr.protocol import parse_server
from pihr.server.sync.manager import SyncManager


def play(m: SyncManager, users: list[str], step_s: float = 1.0, now: float = 0.0) -> tuple[dict[str, list], float]:
    """Every user (token ``token-<user>``) says hello and follows the server's plans to the end of
    the script. Returns (user → the messages it received, parsed; the clock at the end)."""
    bots = {u: ScriptedUser(u, f"token-{u}", hand_z=0.05) for u in users}
    conns = {u: f"conn-{u}" for u in bots}
    users_of = {c: u for u, c in conns.items()}
    heard: dict[str, list] = {u: [] for u in users}
    pending = deque((u, bots[u].hello()) for u in bots)
    while pending:
        u, step = pending.popleft()
        now += step_s
        out = m.receive(conns[u], step.message.model_dump_json(exclude_none=True), now).frames
        bots[u].sent(step)
        for f in out:
            msg = parse_server(f.message.model_dump_json())
            targets = [f.user] if f.user else [users_of[f.conn]] if f.conn else list(m.user_conn)
            for t in targets:
                heard[t].append(msg)
                pending.extend((t, s) for s in bots[t].receive(msg))
    return heard, now
