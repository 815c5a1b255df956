"""The real app on loopback for tests: uvicorn in a thread (port 0) or as a task of a running loop."""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time

import uvicorn

from pihr.server.net.app import create_app


def _server(sync, log, port: int, log_level: str, viewer_token: str | None = None) -> uvicorn.Server:
    return uvicorn.Server(uvicorn.Config(create_app(sync, log, viewer_token=viewer_token), host="127.0.0.1", port=port,
                                         log_level=log_level, **sync.limits.uvicorn_settings()))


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
