"""HTTP limits: half-open requests (slowloris) cannot take the file descriptors a real user needs,
and running out of them is one log line a second, not a traceback per connection (issue 16,
item 7 of the attack list)."""

from __future__ import annotations

import json
import logging
import os
import re
import resource
import socket
import subprocess
import sys
import time

from websockets.sync.client import connect

from pihr.protocol import PROTOCOL_VERSION
from pihr.server.net.guard import OncePerSecond
from tests.support import REPO
from tests.support.crashes import free_port
from tests.support.servers import ADMIN_TOKEN, api

NOFILE = 256
"""The server's descriptor limit in the test (1 024 in the attack)."""
HALF_OPEN = 600
"""Half-open requests held by the attacker: far more than the server's descriptors."""


def _serve(tmp_path, *flags: str) -> tuple[subprocess.Popen, int, dict[str, str]]:
    port = free_port()
    limit = lambda: resource.setrlimit(resource.RLIMIT_NOFILE, (NOFILE, NOFILE))  # noqa: E731 - in the child
    proc = subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", "chess", "--port", str(port),
                             "--db", str(tmp_path / "s.db"), "--admin-token", ADMIN_TOKEN, *flags],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=open(tmp_path / "stderr", "w"), text=True,
                            preexec_fn=limit)
    tokens: dict[str, str] = {}
    for line in proc.stdout:
        if m := re.match(r"pihr: user (\S+) token (\S+)", line):
            tokens[m[1]] = m[2]
        if line.startswith("pihr: live view"):
            break
    deadline = time.monotonic() + 30
    while True:
        try:
            api(port, "/health")
            return proc, port, tokens
        except OSError:
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "stderr").read_text()
            time.sleep(0.05)


def _half_open(port: int, n: int) -> list[socket.socket]:
    """``n`` connections that start a request and never finish its headers."""
    socks = []
    for _ in range(n):
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            s.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-a: ")
            socks.append(s)
        except OSError:  # the server's backlog is full: what it is meant to survive
            pass
    return socks


def test_a_slowloris_does_not_lock_a_real_user_out_and_stderr_stays_small(tmp_path):
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, max(soft, 4 * HALF_OPEN)), hard))
    proc, port, tokens = _serve(tmp_path, "--max-pending-http", "64")
    socks: list[socket.socket] = []
    try:
        socks = _half_open(port, HALF_OPEN)
        user = next(iter(tokens))
        with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=20) as ws:  # the real user, during the attack
            ws.send(json.dumps({"type": "hello", "protocol": PROTOCOL_VERSION, "user": user, "token": tokens[user]}))
            assert json.loads(ws.recv(timeout=20))["type"] == "welcome"
        socks += _half_open(port, HALF_OPEN)  # and again, with the first ones still held
        assert api(port, "/health", timeout=20)["status"] == "ok"
        assert proc.poll() is None
    finally:
        for s in socks:
            s.close()
        proc.terminate()
        proc.wait(10)
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    err = (tmp_path / "stderr").read_text()
    assert len(err) < 20_000 and "Traceback" not in err, err[:2000]


def test_headers_not_finished_in_time_are_closed(tmp_path):
    proc, port, _ = _serve(tmp_path, "--header-timeout", "0.5")
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
            s.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            assert s.recv(100) == b""  # closed by the server, without an answer
        with socket.create_connection(("127.0.0.1", port), timeout=30) as s:  # a full request is answered
            s.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            assert s.recv(100).startswith(b"HTTP/1.1 200")
    finally:
        proc.terminate()
        proc.wait(10)


def test_out_of_descriptors_is_one_line_a_second_without_traceback():
    f = OncePerSecond(interval_s=3600)
    try:
        raise OSError(24, "Too many open files")
    except OSError:
        records = [logging.LogRecord("asyncio", logging.ERROR, __file__, 1, "socket.accept() out of system resource",
                                     None, sys.exc_info()) for _ in range(1000)]
    passed = [r for r in records if f.filter(r)]
    assert len(passed) == 1 and passed[0].exc_info is None and "Too many open files" in passed[0].getMessage()
    other = logging.LogRecord("asyncio", logging.ERROR, __file__, 1, "something else", None, None)
    assert f.filter(other) and f.skipped == 999
