"""The real app on loopback for tests: uvicorn in a thread (port 0) or as a task of a running loop."""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
import urllib.request

import uvicorn

from pihr.server.net.app import create_app
from pihr.server.net.guard import uvicorn_settings

ADMIN_TOKEN = "admin-token-of-the-tests"
"""The experimenter's token of every test server (``pihr serve --admin-token`` in subprocesses)."""
ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def api(port: int, path: str, timeout: float = 5.0, token: str = ADMIN_TOKEN):
    """GET ``path`` of the REST API on loopback with the experimenter's token; the JSON it answers."""
    request = urllib.request.Request(f"http://127.0.0.1:{port}{path}", headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(request, timeout=timeout) as r:
        return json.loads(r.read())


def connected(state: dict) -> list[str]:
    """The users ``/session`` says are connected (``/health`` gives only their number)."""
    return sorted(u for u, s in state["users"].items() if s["connected"])


def _server(sync, log, port: int, log_level: str, viewer_token: str | None = None) -> uvicorn.Server:
    app = create_app(sync, log, viewer_token=viewer_token, admin_token=ADMIN_TOKEN, decisions="thread")
    return uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level=log_level,
                                         **uvicorn_settings(sync.limits, app.state.pace)))


def serve_in_thread(sync, log=None, log_level: str = "warning", viewer_token: str | None = None):
    """Start the app in a thread; returns (server, thread, port). Stop: ``server.should_exit = True``."""
    server = _server(sync, log, 0, log_level, viewer_token)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.01)
    return server, thread, server.servers[0].sockets[0].getsockname()[1]


@contextlib.contextmanager
def served_in_thread(sync, log=None, log_level: str = "warning", viewer_token: str | None = None):
    """``serve_in_thread`` as a context: yields the port, stops the server on the way out."""
    server, thread, port = serve_in_thread(sync, log, log_level, viewer_token)
    try:
        yield port
    finally:
        server.should_exit = True
        thread.join(10)


async def serve_task(sync, port: int, log=None):
    """Start the app in the running loop on ``port``; returns (server, task)."""
    server = _server(sync, log, port, "warning")
    task = asyncio.create_task(server.serve())
    while not server.started:
        assert not task.done(), "uvicorn did not start"
        await asyncio.sleep(0.01)
    return server, task
