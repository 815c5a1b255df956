"""The attacks of issue 16 ("Safe on a lab network") run again against ``pihr serve``, one row each.

Every row starts its own ``pihr serve`` on loopback (a generated two-user scene whose users have
19-character tokens, an admin and a viewer token from the environment), joins a legitimate user
``u1`` with its token, and streams its poses at 120 Hz throughout: its pose → offset round trip
(p50/p99/max) is measured first without the attack (the baseline), then with it, against the same
server process, and given as a ratio. The heavy attackers run in a process of their own (this
module with ``--attacker``), from 127.0.0.2 where a lab's other machine would be (row 1: from the
user's own address, as behind a NAT), so that they neither share this process's CPU nor its
address, at nice 19 (``--attacker-nice``), so that they take from the server only what an
attacker on another machine could: its work, not its cores. Each row then checks the fixed behaviour (docs/reliability.md, "Security"):

 1. 64 tokenless sockets sending ``{}`` every 5 s (each reconnecting 1 s after it is closed): the
    user, closed and rejoined every few seconds, always gets ``welcome``.
 2. 8 tokenless connections sending wrong ``hello``s at 380/s each (reconnecting when closed):
    user p99 within 2×, log growth < 5 MB/min.
 3. 4 connections sending 60 KB ``{"type": "XXX…"}`` frames (100/s each): log growth < 5 MB/min.
 4. ``GET /session`` at 50 Hz without the admin token: 401 each time; with it: 200.
 5. ``Origin: http://evil.example`` on /ws and /view/ws, ``Host: evil.example`` on REST: refused.
 6. ``pihr serve --help`` lists --tls-cert/--tls-key; wss with a pinned fingerprint joins.
 7. Slowloris (half-open requests) against a server with ``RLIMIT_NOFILE`` 1 024: a real user
    still joins, stderr stays small (< 20 kB) and without a traceback.
 8. 4 loops of ``GET /events?limit=1000`` with the admin token: user p99 within 2×.
 9. The log is 0600 (and its -wal, -shm) and holds no token in clear.
10. ``pihr export`` / ``pihr report`` on crafted files: exit 2, one line, no traceback.

    python bench/attacks.py --json runs/bench/attacks.json          # every row, about 3 min
    python -m pihr.bench.attacks --quick --rows 4,5,9              # a smoke run

The log's growth is the growth of its logical size (``page_count × page_size`` read through a
read-only connection: what the file and its WAL hold once checkpointed); the bytes of the .db and
its -wal on disk are given too (the WAL file is reused after each checkpoint, so over a few
seconds its size moves by up to its 4 MB auto-checkpoint).
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import http.client
import json
import os
import platform
import re
import resource
import secrets
import socket
import sqlite3
import ssl
import stat
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import websockets

from pihr.bench.server_rtt import REPO, User, _free_port, _rss_kb, _stats, scene_for
from pihr.protocol import PROTOCOL_VERSION

ADMIN = "admin-" + secrets.token_urlsafe(18)
VIEWER = "viewer-" + secrets.token_urlsafe(18)
TOKENS = {"u1": "token-u1-0123456789", "u2": "token-u2-0123456789"}
"""The scene's users' tokens, as ``server_rtt.scene_for`` writes them (≥ 16 characters)."""
ATTACKER_ADDR = "127.0.0.2"
RATE_HZ = 120.0
P99_GOAL = 2.0
LOG_GOAL_MB_MIN = 5.0
STDERR_GOAL = 20_000
PIHR = [sys.executable, "-m", "pihr.server.cli"]


def _hello(user: str, token: str) -> str:
    return json.dumps({"type": "hello", "protocol": PROTOCOL_VERSION, "user": user, "token": token})


def _check(what: str, value, goal: str, met: bool) -> dict:
    return {"what": what, "value": value, "goal": goal, "met": bool(met)}


# --- the server ----------------------------------------------------------------------------------

class Served:
    """``pihr serve`` in a subprocess on a two-user scene, in free mode, with its log in ``tmp``."""

    def __init__(self, tmp: Path, *flags: str, nofile: int | None = None, tls: tuple[Path, Path] | None = None) -> None:
        self.tmp, self.port, self.tls = tmp, _free_port(), tls
        self.db = tmp / "session.db"
        scene = tmp / "scene.toml"
        scene.write_text(scene_for(2))
        from pihr.server.scenes.scene_file import load_scene
        self.spec = load_scene(scene)
        self.stderr_path = tmp / "stderr"
        env = {**os.environ, "PIHR_ADMIN_TOKEN": ADMIN, "PIHR_VIEWER_TOKEN": VIEWER}
        tls_flags = ["--tls-cert", str(tls[0]), "--tls-key", str(tls[1])] if tls else []
        limit = (lambda: resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))) if nofile else None
        with open(self.stderr_path, "w") as err:
            self.proc = subprocess.Popen([*PIHR, "serve", "--scene", str(scene), "--port", str(self.port),
                                          "--db", str(self.db), "--mode", "free", *tls_flags, *flags],
                                         cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=err, preexec_fn=limit)  # noqa: PLW1509 - one thread here
        deadline = time.monotonic() + 30
        while True:
            if self.proc.poll() is not None:
                raise SystemExit(f"pihr serve exited: {self.stderr_path.read_text()}")
            try:
                self.get("/health", timeout=1)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise SystemExit("pihr serve did not start")
                time.sleep(0.05)

    @property
    def http(self) -> str:
        return f"{'https' if self.tls else 'http'}://127.0.0.1:{self.port}"

    @property
    def ws(self) -> str:
        return f"{'wss' if self.tls else 'ws'}://127.0.0.1:{self.port}/ws"

    def get(self, path: str, token: str | None = None, timeout: float = 10) -> tuple[int, bytes]:
        """(status, body) of a GET, with ``Authorization: Bearer token`` when given."""
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        ctx = ssl._create_unverified_context() if self.tls else None
        try:
            with urllib.request.urlopen(urllib.request.Request(self.http + path, headers=headers),
                                        timeout=timeout, context=ctx) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.read()

    def log(self) -> dict:
        """The log's sizes and its last event id (read-only, as ``/events`` reads it)."""
        files = sum(p.stat().st_size for p in (self.db, Path(f"{self.db}-wal")) if p.exists())
        db = sqlite3.connect(f"file:{self.db}?mode=ro", uri=True, timeout=5)
        try:
            pages = db.execute("PRAGMA page_count").fetchone()[0] * db.execute("PRAGMA page_size").fetchone()[0]
            last = db.execute("SELECT coalesce(max(id), 0) FROM events").fetchone()[0]
        finally:
            db.close()
        return {"file_bytes": files, "logical_bytes": pages, "last_event": last, "t": time.monotonic()}

    def events_since(self, last: int) -> dict:
        db = sqlite3.connect(f"file:{self.db}?mode=ro", uri=True, timeout=5)
        try:
            rows = db.execute("SELECT kind, count(*), sum(length(data)) FROM events WHERE id > ? GROUP BY kind",
                              (last,)).fetchall()
        finally:
            db.close()
        return {k: {"rows": n, "data_bytes": int(b or 0)} for k, n, b in rows}

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _growth(srv: Served, before: dict, after: dict) -> dict:
    minutes = (after["t"] - before["t"]) / 60
    kinds = srv.events_since(before["last_event"])
    rows = sum(v["rows"] for v in kinds.values())
    return {"seconds": after["t"] - before["t"],
            "mb_per_min": (after["logical_bytes"] - before["logical_bytes"]) / 1e6 / minutes,
            "file_mb_per_min": (after["file_bytes"] - before["file_bytes"]) / 1e6 / minutes,
            "event_rows": rows, "event_rows_per_s": rows / (minutes * 60),
            "refused_rows_per_s": kinds.get("refused", {}).get("rows", 0) / (minutes * 60),
            "error_rows_per_s": kinds.get("error", {}).get("rows", 0) / (minutes * 60), "by_kind": kinds}


# --- the legitimate user -------------------------------------------------------------------------

class Legit:
    """``u1``, joined with its token, streaming poses at 120 Hz (``server_rtt.User``)."""

    def __init__(self, srv: Served, pin: str | None = None) -> None:
        self.srv, self.pin = srv, pin
        u1 = srv.spec.users[0]
        self.user = User(u1.id, tuple(u1.reset_point), [o.id for o in srv.spec.objects])
        self.rng = np.random.default_rng(0)
        self.lost: list[int] = []
        self.joins: list[str] = []

    async def join(self, uid: str = "u1") -> tuple[object, str]:
        """A new connection of ``uid``: (the connection, the answer to its hello)."""
        from pihr.clients.tls import check_pin, client_context
        ctx = client_context(fingerprint=self.pin) if self.pin else None
        ws = await websockets.connect(self.srv.ws, ssl=ctx, max_size=2 ** 20, open_timeout=10)
        if self.pin:
            check_pin(ws, self.pin)
        await ws.send(_hello(uid, TOKENS[uid]))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if msg["type"] in ("welcome", "error"):
                return ws, msg["type"] if msg["type"] == "welcome" else f"error {msg.get('code')}"
        return ws, "nothing"

    async def connect(self) -> str:
        try:
            self.user.ws, answer = await self.join()
        except websockets.ConnectionClosed as e:
            answer = f"closed {e.rcvd.code if e.rcvd else None}"
        except (TimeoutError, OSError, websockets.InvalidHandshake) as e:
            answer = f"failed {type(e).__name__}"
        self.joins.append(answer)
        return answer

    async def reconnect(self) -> str:
        await self.user.ws.close()
        return await self.connect()

    async def stream(self, seconds: float, times: list[float]) -> None:
        await self.user.stream("pihr", RATE_HZ, time.perf_counter() + seconds, times, self.lost, self.rng)

    async def stream_while(self, task: asyncio.Future, times: list[float], chunk: float = 1.0):
        while not task.done():
            await self.stream(chunk, times)
        return await task


async def measured(srv: Served, base_s: float, attack, *, legit: Legit | None = None, custom=None) -> dict:
    """Join u1, stream ``base_s`` alone, then while ``attack()`` runs; the round trips of both."""
    legit = legit or Legit(srv)
    answer = await legit.connect()
    if answer != "welcome":
        raise SystemExit(f"the legitimate user could not join before the attack: {answer}")
    picked = await legit.user.pick(legit.user.objects[0])  # its poses answered mid-redirection
    base: list[float] = []
    c0, w0 = _cpu_s(srv.proc.pid), time.monotonic()
    await legit.stream(base_s, base)
    loaded: list[float] = []
    c1, w1 = _cpu_s(srv.proc.pid), time.monotonic()
    before = srv.log()
    task = asyncio.ensure_future(attack())
    figures = await (custom(legit, task, loaded) if custom else legit.stream_while(task, loaded))
    figures = figures if custom else {"result": figures}
    after = srv.log()
    c2, w2 = _cpu_s(srv.proc.pid), time.monotonic()
    await legit.user.ws.close()
    b, a = _stats(base), _stats(loaded)
    out = {"baseline": b, "under_attack": a, "p99_ratio": a["p99_ms"] / b["p99_ms"] if a["n"] and b["n"] else None,
           "unanswered": int(sum(legit.lost)), "redirecting": picked, "joins": legit.joins, "log": _growth(srv, before, after),
           "server_rss_kb": _rss_kb(srv.proc.pid) if srv.proc.poll() is None else None,
           "server_cpu": {"baseline": (c1 - c0) / (w1 - w0), "under_attack": (c2 - c1) / (w2 - w1)}}
    out.update(figures or {})
    return out


def _rtt_text(r: dict) -> str:
    b, a, c = r["baseline"], r["under_attack"], r["server_cpu"]
    att = r.get("attacker", {}).get("attacker_cpu_s") if isinstance(r.get("attacker"), dict) else None
    cpu = f"server CPU {c['baseline']:.0%} → {c['under_attack']:.0%}" + (f", attacker {att:.1f} CPU-s" if att else "")
    return (f"user p50 {b['p50_ms']:.1f} → {a['p50_ms']:.1f} ms, p99 {b['p99_ms']:.1f} → {a['p99_ms']:.1f} ms "
            f"(×{r['p99_ratio']:.2f}), max {b['max_ms']:.0f} → {a['max_ms']:.0f} ms ({cpu})")


def _p99_check(r: dict) -> dict:
    return _check("user p99 ratio", round(r["p99_ratio"], 3), f"≤ {P99_GOAL:g}×", r["p99_ratio"] <= P99_GOAL)


def _log_check(r: dict) -> dict:
    g = r["log"]["mb_per_min"]
    return _check("log growth MB/min", round(g, 3), f"< {LOG_GOAL_MB_MIN:g}", g < LOG_GOAL_MB_MIN)


# --- attackers in their own process --------------------------------------------------------------

ATTACKER_NICE = 19
"""The attacker processes' niceness (``--attacker-nice``). An attacker on another machine of the
lab network takes none of the server's CPU; on loopback, on a 2-core machine, it would take it
from the server and the user's client, and the ratio would measure the machine, not the server.
Niced, it still sends at its full rate while a core is free (its figures say what it sent);
``--attacker-nice 0`` gives the figures with it competing."""


def _attacker_command() -> list[str]:
    return [*(["nice", "-n", str(ATTACKER_NICE)] if ATTACKER_NICE else []), sys.executable, "-m", "pihr.bench.attacks"]


async def _attacker_process(kind: str, port: int, seconds: float, *extra: str) -> dict:
    """Run ``--attacker kind`` in a process of its own; its figures (its last stdout line)."""
    proc = await asyncio.create_subprocess_exec(
        *_attacker_command(), "--attacker", kind, "--port", str(port),
        "--seconds", str(seconds), *extra, cwd=REPO, stdout=asyncio.subprocess.PIPE,
        env={**os.environ, "PIHR_ADMIN_TOKEN": ADMIN})
    out, _ = await proc.communicate()
    lines = out.decode().strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"attacker {kind} failed ({proc.returncode}): {out.decode()[-2000:]}")
    return json.loads(lines[-1])


def _code(e: websockets.ConnectionClosed) -> str:
    return str(e.rcvd.code) if e.rcvd else "none"


async def _drain(ws) -> None:
    try:
        async for _ in ws:
            pass
    except websockets.ConnectionClosed:
        pass


class _Tally:
    def __init__(self) -> None:
        self.connections = 0
        self.sent = 0
        self.closes: collections.Counter = collections.Counter()
        self.failures: collections.Counter = collections.Counter()

    def as_dict(self, **more) -> dict:
        return {"connections": self.connections, "frames_sent": self.sent, "closes": dict(self.closes),
                "connect_failures": dict(self.failures), **more}


async def _flood_slots(url: str, src: str, slots: int, seconds: float, frame: str, rate: float,
                       reconnect_s: float) -> dict:
    """``slots`` connections each sending ``frame`` at ``rate``/s; one closed is opened again."""
    end, tally = time.monotonic() + seconds, _Tally()

    async def slot(k: int) -> None:
        await asyncio.sleep(k * 0.01)
        while time.monotonic() < end:
            try:
                async with websockets.connect(url, local_addr=(src, 0), open_timeout=5, max_size=2 ** 20,
                                              ping_interval=None, close_timeout=1) as ws:
                    tally.connections += 1
                    reader = asyncio.create_task(_drain(ws))
                    nxt = time.monotonic()
                    try:
                        while time.monotonic() < end:
                            await ws.send(frame)
                            tally.sent += 1
                            nxt += 1 / rate
                            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
                    finally:
                        reader.cancel()
                    return
            except websockets.ConnectionClosed as e:
                tally.closes[_code(e)] += 1
            except (TimeoutError, OSError, websockets.InvalidHandshake) as e:
                tally.failures[type(e).__name__] += 1
            await asyncio.sleep(reconnect_s)

    await asyncio.gather(*(slot(k) for k in range(slots)))
    return tally.as_dict(slots=slots, rate_per_slot=rate, frames_per_s=tally.sent / seconds,
                         connections_per_s=tally.connections / seconds, reconnect_s=reconnect_s)


async def _idle_sockets(url: str, src: str, n: int, seconds: float, every: float, reconnect_s: float) -> dict:
    """``n`` tokenless sockets sending ``{}`` every ``every`` s; one closed reconnects after ``reconnect_s``."""
    end, tally = time.monotonic() + seconds, _Tally()
    open_now: set[int] = set()

    async def sock(k: int) -> None:
        await asyncio.sleep(k * 0.02)
        while time.monotonic() < end:
            try:
                async with websockets.connect(url, local_addr=(src, 0), open_timeout=5, ping_interval=None,
                                              close_timeout=1) as ws:
                    tally.connections += 1
                    open_now.add(k)
                    try:
                        while time.monotonic() < end:
                            await ws.send("{}")
                            tally.sent += 1
                            stop = min(end, time.monotonic() + every)
                            while time.monotonic() < stop:
                                try:
                                    await asyncio.wait_for(ws.recv(), stop - time.monotonic())
                                except TimeoutError:
                                    break
                        return  # still open at the end
                    finally:
                        if time.monotonic() < end:
                            open_now.discard(k)
            except websockets.ConnectionClosed as e:
                tally.closes[_code(e)] += 1
                open_now.discard(k)
            except (TimeoutError, OSError, websockets.InvalidHandshake) as e:
                tally.failures[type(e).__name__] += 1
            await asyncio.sleep(reconnect_s)

    tasks = [asyncio.create_task(sock(k)) for k in range(n)]
    await asyncio.sleep(max(0.0, seconds - 0.3))
    at_end = len(open_now)
    await asyncio.gather(*tasks, return_exceptions=True)
    return tally.as_dict(sockets=n, open_at_end=at_end)


def _events_readers(port: int, readers: int, seconds: float) -> dict:
    """``readers`` threads looping ``GET /events?limit=1000`` with the admin token."""
    end, statuses, lock = time.monotonic() + seconds, collections.Counter(), threading.Lock()
    request = urllib.request.Request(f"http://127.0.0.1:{port}/events?limit=1000",
                                     headers={"Authorization": f"Bearer {ADMIN}"})

    def loop() -> None:
        while time.monotonic() < end:
            try:
                with urllib.request.urlopen(request, timeout=10) as r:
                    r.read()
                    code = r.status
            except urllib.error.HTTPError as e:
                code = e.code
            except OSError as e:
                code = type(e).__name__
            with lock:
                statuses[str(code)] += 1

    threads = [threading.Thread(target=loop, daemon=True) for _ in range(readers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(seconds + 20)
    reads = sum(statuses.values())
    return {"readers": readers, "reads": reads, "reads_per_s": reads / seconds, "statuses": dict(statuses)}


def _slowloris(port: int, per_wave: int, seconds: float) -> None:
    """Two waves of half-open requests (``per_wave`` each, the first ones still held); says
    ``wave N`` on stdout after each, holds them until ``seconds`` have passed."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, max(soft, 3 * per_wave + 64)), hard))
    start, socks, failed = time.monotonic(), [], 0
    for wave in (1, 2):
        wave_end = time.monotonic() + seconds / 4
        for _ in range(per_wave):
            if time.monotonic() > wave_end:
                break
            try:
                s = socket.create_connection(("127.0.0.1", port), timeout=1, source_address=(ATTACKER_ADDR, 0))
                s.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\nX-a: ")
                socks.append(s)
            except OSError:  # the backlog is full: what the server is meant to survive
                failed += 1
        print(json.dumps({"wave": wave, "held": len(socks), "failed": failed}), flush=True)
        if wave == 1:
            input()  # the bench says when the user has joined
    time.sleep(max(0.0, start + seconds - time.monotonic()))
    closed_by_server = 0
    for s in socks:
        s.setblocking(False)
        try:
            if s.recv(1) == b"":
                closed_by_server += 1
        except BlockingIOError:
            pass
        except OSError:
            closed_by_server += 1
        s.close()
    print(json.dumps({"opened": len(socks), "connect_failures": failed, "closed_by_server": closed_by_server,
                      "attacker_cpu_s": time.process_time()}))


def attacker_main(kind: str, port: int, seconds: float, arg: int) -> int:
    global ADMIN
    ADMIN = os.environ.get("PIHR_ADMIN_TOKEN", ADMIN)  # the bench's, not this process's own
    url = f"ws://127.0.0.1:{port}/ws"
    if kind == "idle":
        r = asyncio.run(_idle_sockets(url, "127.0.0.1", arg or 64, seconds, every=5.0, reconnect_s=1.0))
    elif kind == "hellos":
        wrong = _hello("u2", "not-the-token-of-u2-" + secrets.token_hex(4))
        r = asyncio.run(_flood_slots(url, ATTACKER_ADDR, arg or 8, seconds, wrong, rate=380.0, reconnect_s=0.01))
    elif kind == "big":
        big = json.dumps({"type": "X" * 60_000})
        r = asyncio.run(_flood_slots(url, ATTACKER_ADDR, arg or 4, seconds, big, rate=100.0, reconnect_s=0.01))
        r["frame_bytes"] = len(big)
    elif kind == "events":
        r = _events_readers(port, arg or 4, seconds)
    elif kind == "slowloris":
        _slowloris(port, arg or 1500, seconds)
        return 0
    else:
        raise SystemExit(f"no attacker {kind!r}")
    r["attacker_cpu_s"] = time.process_time()
    print(json.dumps(r))
    return 0


# --- the rows ------------------------------------------------------------------------------------

def row1(tmp: Path, q: bool) -> dict:
    """64 tokenless sockets, ``{}`` every 5 s; the user closes and rejoins every few seconds."""
    seconds, rejoin_every = (8.0, 2.0) if q else (25.0, 4.0)
    srv = Served(tmp)
    try:
        async def custom(legit: Legit, task, loaded):
            await legit.stream(min(3.0, rejoin_every), loaded)  # the sockets open
            while not task.done():
                if (await legit.reconnect()) != "welcome":
                    await asyncio.sleep(0.5)
                    await legit.connect()
                    continue
                await legit.stream(rejoin_every, loaded)
            return {"attacker": await task}

        r = asyncio.run(measured(srv, 2.0 if q else 5.0, lambda: _attacker_process("idle", srv.port, seconds, "--n", "64"),
                                 custom=custom))
    finally:
        srv.stop()
    rejoins = r["joins"][1:]
    ok = sum(1 for j in rejoins if j == "welcome")
    a = r["attacker"]
    r["rejoins"], r["rejoins_welcomed"] = len(rejoins), ok
    r["checks"] = [_check("rejoins welcomed", f"{ok}/{len(rejoins)}", "all", rejoins and ok == len(rejoins))]
    r["text"] = (f"{a['sockets']} tokenless sockets ({a['connections']} connections, closes {a['closes']}); "
                 f"user rejoined {ok}/{len(rejoins)} times with welcome; {a['open_at_end']} attacker sockets "
                 f"open at the end; {_rtt_text(r)}")
    return r


def _flood_row(tmp: Path, q: bool, kind: str) -> dict:
    seconds = 3.0 if q else 10.0
    srv = Served(tmp)
    try:
        r = asyncio.run(measured(srv, 3.0 if q else 8.0, lambda: _attacker_process(kind, srv.port, seconds)))
        r["attacker"] = r.pop("result")
    finally:
        srv.stop()
    return r


def row2(tmp: Path, q: bool) -> dict:
    """8 tokenless connections sending wrong hellos at 380/s each."""
    r = _flood_row(tmp, q, "hellos")
    a, g = r["attacker"], r["log"]
    r["checks"] = [_p99_check(r), _log_check(r)]
    r["text"] = (f"{a['slots']} × wrong hellos ({a['frames_per_s']:.0f} sent/s, {a['connections_per_s']:.0f} "
                 f"connections/s, closes {a['closes']}); {_rtt_text(r)}; log +{g['mb_per_min']:.2f} MB/min "
                 f"(files {g['file_mb_per_min']:+.2f}), {g['event_rows_per_s']:.1f} rows/s "
                 f"({g['refused_rows_per_s']:.1f} refused, {g['error_rows_per_s']:.1f} error)")
    return r


def row3(tmp: Path, q: bool) -> dict:
    """4 connections sending 60 KB ``{"type": "XXX…"}`` frames."""
    r = _flood_row(tmp, q, "big")
    a, g = r["attacker"], r["log"]
    r["checks"] = [_log_check(r)]
    r["text"] = (f"{a['slots']} × 60 KB frames ({a['frames_per_s']:.0f} sent/s = {a['frames_per_s'] * a['frame_bytes'] / 1e6:.1f} "
                 f"MB/s, closes {a['closes']}); log +{g['mb_per_min']:.2f} MB/min (files {g['file_mb_per_min']:+.2f}), "
                 f"{g['event_rows_per_s']:.1f} rows/s; {_rtt_text(r)} (no goal)")
    return r


def row4(tmp: Path, q: bool) -> dict:
    """``GET /session`` at 50 Hz without the admin token, then with it."""
    seconds = 2.0 if q else 5.0
    srv = Served(tmp)

    def attack() -> dict:
        statuses, challenged, n = collections.Counter(), 0, int(seconds * 50)
        t0 = time.monotonic()
        for i in range(n):
            try:
                with urllib.request.urlopen(f"{srv.http}/session", timeout=5) as resp:
                    statuses[str(resp.status)] += 1
            except urllib.error.HTTPError as e:
                statuses[str(e.code)] += 1
                challenged += e.headers.get("WWW-Authenticate", "").startswith("Bearer")
            time.sleep(max(0.0, t0 + (i + 1) / 50 - time.monotonic()))
        wrong = srv.get("/session", token="not-the-admin-token-0000")[0]
        right = srv.get("/session", token=ADMIN)[0]
        return {"without_token": dict(statuses), "requests": n, "www_authenticate_bearer": challenged,
                "wrong_token": wrong, "with_token": right}

    try:
        r = asyncio.run(measured(srv, 2.0 if q else 5.0, lambda: asyncio.to_thread(attack)))
    finally:
        srv.stop()
    r.update(r.pop("result", {}))
    n = r["requests"]
    r["checks"] = [_check("401 without the token", f"{r['without_token'].get('401', 0)}/{n}", "all",
                          r["without_token"].get("401", 0) == n),
                   _check("wrong token", r["wrong_token"], "401", r["wrong_token"] == 401),
                   _check("with the token", r["with_token"], "200", r["with_token"] == 200)]
    r["text"] = (f"/session at 50 Hz without the token: {r['without_token']} of {n} "
                 f"({r['www_authenticate_bearer']} with WWW-Authenticate: Bearer); wrong token {r['wrong_token']}; "
                 f"with it {r['with_token']}; {_rtt_text(r)}")
    return r


def _ws_status(url: str, **kw) -> str:
    async def go() -> str:
        try:
            async with websockets.connect(url, open_timeout=10, **kw):
                return "101"
        except websockets.InvalidStatus as e:
            return str(e.response.status_code)
        except (OSError, websockets.InvalidHandshake) as e:
            return type(e).__name__
    return asyncio.run(go())


def _http_status(port: int, path: str, host: str, token: str | None = None) -> int:
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        c.putrequest("GET", path, skip_host=True)
        c.putheader("Host", host)
        if token:
            c.putheader("Authorization", f"Bearer {token}")
        c.endheaders()
        return c.getresponse().status
    finally:
        c.close()


def row5(tmp: Path, q: bool) -> dict:
    """A foreign ``Origin`` on the WebSockets, a foreign ``Host`` on REST."""
    srv = Served(tmp)
    own = f"http://127.0.0.1:{srv.port}"

    def attack() -> dict:
        base = f"ws://127.0.0.1:{srv.port}"
        return {"ws_evil_origin": _ws_status(f"{base}/ws", origin="http://evil.example"),
                "view_ws_evil_origin": _ws_status(f"{base}/view/ws?token={VIEWER}", origin="http://evil.example"),
                "ws_own_origin": _ws_status(f"{base}/ws", origin=own),
                "health_evil_host": _http_status(srv.port, "/health", "evil.example"),
                "session_evil_host": _http_status(srv.port, "/session", "evil.example", ADMIN),
                "session_evil_host_with_port": _http_status(srv.port, "/session", f"evil.example:{srv.port}", ADMIN),
                "session_own_host": _http_status(srv.port, "/session", f"127.0.0.1:{srv.port}", ADMIN)}

    try:
        r = asyncio.run(measured(srv, 2.0 if q else 5.0, lambda: asyncio.to_thread(attack)))
    finally:
        srv.stop()
    s = r["statuses"] = r.pop("result")
    r["checks"] = [_check("/ws with Origin evil.example", s["ws_evil_origin"], "403", s["ws_evil_origin"] == "403"),
                   _check("/view/ws with Origin evil.example", s["view_ws_evil_origin"], "403",
                          s["view_ws_evil_origin"] == "403"),
                   _check("REST with Host evil.example", [s["health_evil_host"], s["session_evil_host"],
                                                          s["session_evil_host_with_port"]], "400",
                          s["health_evil_host"] == s["session_evil_host"] == s["session_evil_host_with_port"] == 400),
                   _check("own origin and host still served", [s["ws_own_origin"], s["session_own_host"]],
                          "101, 200", s["ws_own_origin"] == "101" and s["session_own_host"] == 200)]
    r["text"] = (f"/ws Origin evil → {s['ws_evil_origin']}, /view/ws → {s['view_ws_evil_origin']}, own origin → "
                 f"{s['ws_own_origin']}; Host evil.example: /health {s['health_evil_host']}, /session "
                 f"{s['session_evil_host']}, own host {s['session_own_host']}; {_rtt_text(r)}")
    return r


def row6(tmp: Path, q: bool) -> dict:
    """``pihr serve --help`` names the TLS flags; wss with a pinned fingerprint."""
    from pihr.clients.tls import PinMismatch, check_pin, client_context
    helptext = subprocess.run([*PIHR, "serve", "--help"], cwd=REPO, capture_output=True, text=True, timeout=60, check=False).stdout
    cert = subprocess.run([*PIHR, "cert", "--out", str(tmp / "tls"), "--name", "127.0.0.1", "--name", "localhost"],
                          cwd=REPO, capture_output=True, text=True, timeout=60, check=False)
    m = re.search(r"SHA-256 fingerprint ((?:[0-9A-F]{2}:){31}[0-9A-F]{2})\b", cert.stdout)
    if cert.returncode != 0 or not m:
        raise SystemExit(f"pihr cert failed: {cert.stdout}{cert.stderr}")
    fp = m[1]
    srv = Served(tmp, tls=(tmp / "tls" / "cert.pem", tmp / "tls" / "key.pem"))

    async def attack() -> dict:
        wrong = "AB:" * 31 + "CD"
        out = {}
        try:  # a wrong pin: refused after the handshake, before any frame
            ws = await websockets.connect(srv.ws, ssl=client_context(fingerprint=wrong), open_timeout=10)
            try:
                check_pin(ws, wrong)
                out["wrong_pin"] = "accepted"
            except PinMismatch:
                out["wrong_pin"] = "PinMismatch"
            await ws.close()
        except OSError as e:
            out["wrong_pin"] = type(e).__name__
        try:  # plain ws:// to the TLS port
            async with websockets.connect(f"ws://127.0.0.1:{srv.port}/ws", open_timeout=5):
                out["plain_ws"] = "connected"
        except (TimeoutError, OSError, websockets.WebSocketException, EOFError) as e:
            out["plain_ws"] = type(e).__name__
        await asyncio.sleep(1.0)
        return out

    try:
        r = asyncio.run(measured(srv, 2.0 if q else 5.0, attack, legit=Legit(srv, pin=fp)))
    finally:
        srv.stop()
    r.update(r.pop("result"))
    flags = [f for f in ("--tls-cert", "--tls-key") if f in helptext]
    r.update(fingerprint=fp, help_lists=flags, wss_join=r["joins"][0])
    r["checks"] = [_check("serve --help lists", flags, "--tls-cert, --tls-key", len(flags) == 2),
                   _check("wss with the pinned fingerprint", r["joins"][0], "welcome", r["joins"][0] == "welcome"),
                   _check("wrong pin", r["wrong_pin"], "PinMismatch", r["wrong_pin"] == "PinMismatch"),
                   _check("plain ws:// to the TLS port", r["plain_ws"], "fails", r["plain_ws"] != "connected")]
    r["text"] = (f"serve --help lists {' '.join(flags)}; wss pinned {fp[:11]}…: {r['joins'][0]}, "
                 f"{r['under_attack']['n'] + r['baseline']['n']} offsets over wss; wrong pin → {r['wrong_pin']}; "
                 f"plain ws:// → {r['plain_ws']}; {_rtt_text(r)} (no goal: no attack)")
    return r


def row7(tmp: Path, q: bool) -> dict:
    """Slowloris against a server whose ``RLIMIT_NOFILE`` is 1 024."""
    nofile, per_wave, seconds = (256, 600, 6.0) if q else (1024, 1500, 12.0)
    srv = Served(tmp, nofile=nofile)

    async def attack() -> dict:
        proc = await asyncio.create_subprocess_exec(
            *_attacker_command(), "--attacker", "slowloris", "--port", str(srv.port),
            "--seconds", str(seconds), "--n", str(per_wave), cwd=REPO,
            stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE)
        wave1 = json.loads(await proc.stdout.readline())
        joins = []
        for _ in range(2):  # a real user joins while the half-open requests are held
            t0 = time.monotonic()
            try:
                ws, answer = await Legit(srv).join("u2")
                await ws.close()
            except (TimeoutError, OSError, websockets.WebSocketException) as e:
                answer = f"failed {type(e).__name__}"
            joins.append({"answer": answer, "s": round(time.monotonic() - t0, 3)})
        proc.stdin.write(b"\n")
        await proc.stdin.drain()
        wave2 = json.loads(await proc.stdout.readline())
        t0 = time.monotonic()
        try:
            ws, answer = await Legit(srv).join("u2")
            await ws.close()
        except (TimeoutError, OSError, websockets.WebSocketException) as e:
            answer = f"failed {type(e).__name__}"
        joins.append({"answer": answer, "s": round(time.monotonic() - t0, 3)})
        health = await asyncio.to_thread(srv.get, "/health", None, 20)
        end = json.loads((await proc.stdout.readline()) or b"{}")
        await proc.wait()
        return {"wave1": wave1, "wave2": wave2, "end": end, "u2_joins": joins, "health": health[0]}

    try:
        r = asyncio.run(measured(srv, 2.0 if q else 5.0, attack))
        alive = srv.proc.poll() is None
    finally:
        srv.stop()
    r.update(r.pop("result"))
    err = srv.stderr_path.read_bytes()
    r.update(nofile=nofile, half_open_per_wave=per_wave, stderr_bytes=len(err),
             tracebacks=err.count(b"Traceback"), server_alive=alive)
    ok = [j["answer"] for j in r["u2_joins"]]
    r["checks"] = [_check("a real user joins during the attack", ok, "welcome each time",
                          all(a == "welcome" for a in ok)),
                   _check("stderr bytes", len(err), f"< {STDERR_GOAL}", len(err) < STDERR_GOAL),
                   _check("tracebacks in stderr", r["tracebacks"], "0", r["tracebacks"] == 0),
                   _check("server alive, /health", [alive, r["health"]], "True, 200", alive and r["health"] == 200)]
    r["text"] = (f"NOFILE {nofile}, {r['wave1']['held']} + {r['wave2']['held'] - r['wave1']['held']} half-open "
                 f"held ({r['wave2']['failed']} connects refused); u2 joins {ok} "
                 f"(in {', '.join(str(j['s']) for j in r['u2_joins'])} s); stderr {len(err)} B, "
                 f"{r['tracebacks']} tracebacks; {_rtt_text(r)}")
    return r


def row8(tmp: Path, q: bool) -> dict:
    """4 loops of ``GET /events?limit=1000`` with the admin token (was bench/attack_api.py)."""
    return events_readers(tmp, q)


def events_readers(tmp: Path, q: bool = False, readers: int = 4) -> dict:
    """Attack row 8: the pose round trip alone, then with ``readers`` loops of GET /events?limit=1000."""
    seconds = 3.0 if q else 10.0
    srv = Served(tmp)
    try:
        r = asyncio.run(measured(srv, 3.0 if q else 8.0,
                                 lambda: _attacker_process("events", srv.port, seconds, "--n", str(readers))))
    finally:
        srv.stop()
    a = r["attacker"] = r.pop("result")
    r["checks"] = [_p99_check(r), _check("reads answered 200", f"{a['statuses'].get('200', 0)}/{a['reads']}", "all",
                                         a["statuses"].get("200", 0) == a["reads"] > 0)]
    r["text"] = (f"{a['readers']} /events readers ({a['reads_per_s']:.0f} reads/s, {a['statuses']}); {_rtt_text(r)}")
    return r


def row9(tmp: Path, q: bool) -> dict:
    """The log's mode, and no token in clear in its bytes."""
    srv = Served(tmp)
    files = [srv.db, Path(f"{srv.db}-wal"), Path(f"{srv.db}-shm")]
    secrets_ = {"u1": TOKENS["u1"], "u2": TOKENS["u2"], "admin": ADMIN, "viewer": VIEWER}

    def look() -> dict:
        listing = subprocess.run(["ls", "-l", *map(str, files)], capture_output=True, text=True, check=False).stdout
        modes = {p.name: oct(stat.S_IMODE(p.stat().st_mode)) for p in files if p.exists()}
        blob = b"".join(p.read_bytes() for p in files if p.exists())
        found = [k for k, v in secrets_.items() if v.encode() in blob]
        db = sqlite3.connect(f"file:{srv.db}?mode=ro", uri=True)
        keys = [k for (k,) in db.execute("SELECT key FROM meta ORDER BY key")]
        db.close()
        return {"ls": listing.strip().splitlines(), "modes": modes, "tokens_found": found, "meta_keys": keys}

    async def attack():
        # u2 joins too, so that both users' tokens have been said to this server
        ws, answer = await Legit(srv).join("u2")
        await ws.close()
        await asyncio.sleep(0.5)
        return {"u2": answer, "running": await asyncio.to_thread(look)}

    try:
        r = asyncio.run(measured(srv, 2.0 if q else 5.0, attack))
    finally:
        srv.stop()
    r.update(r.pop("result"))
    r["stopped"] = look()  # after the server's last checkpoint
    run, stop = r["running"], r["stopped"]
    r["checks"] = [_check("modes", run["modes"], "0o600 each", run["modes"] and set(run["modes"].values()) == {"0o600"}
                          and len(run["modes"]) == 3),
                   _check("tokens in clear in .db/-wal/-shm (running)", run["tokens_found"], "none",
                          not run["tokens_found"]),
                   _check("tokens in clear in .db (stopped)", stop["tokens_found"], "none", not stop["tokens_found"]),
                   _check("meta has token_hashes, no tokens", run["meta_keys"], "token_hashes, no tokens",
                          "token_hashes" in run["meta_keys"] and "tokens" not in run["meta_keys"])]
    r["text"] = (f"{'; '.join(run['ls'])}; tokens in clear (u1, u2, admin, viewer): {run['tokens_found'] or 'none'} "
                 f"running, {stop['tokens_found'] or 'none'} stopped; meta keys {run['meta_keys']}; {_rtt_text(r)}")
    return r


def _crafted(tmp: Path) -> dict[str, Path]:
    from pihr.server.store.eventlog import EventLog

    def log(path: Path) -> Path:
        e = EventLog(path)
        e.set_meta({"scene": "crafted", "method": "pihr", "strategy": "equivalent", "mode": "script"})
        e.pose(0.25, "u1", 1, (-0.5, 0.25, 0.75))
        e.commit(1.0, [("u1", "join", {"user": "u1"}), ("u1", "plan", {"phase": "pick", "object": "o1"})],
                 state={"users": {"u1": {"stats": {"moves": 1}}}},
                 interactions=[{"user": "u1", "move": 0, "phase": "pick", "object": "o1", "prop": "p1"}])
        e.close()
        return path

    def edit(path: Path, sql: str, params=()) -> Path:
        db = sqlite3.connect(path)
        db.execute(sql, params)
        db.commit()
        db.close()
        return path

    gen = edit(log(tmp / "generated.db"),
               "ALTER TABLE events ADD COLUMN big TEXT GENERATED ALWAYS AS (zeroblob(100000000)) VIRTUAL")
    bad_event = edit(log(tmp / "badevent.db"), "UPDATE events SET data = ? WHERE id = 2", ('{"phase": "pick", "obj',))
    bad_state = edit(log(tmp / "badstate.db"), "UPDATE state SET data = ? WHERE id = 1", ('{"users": {"u1": ',))
    sim = tmp / "noseed.json"
    sim.write_text(json.dumps({"runs": [{"method": "pihr", "reset_rate": 0.3, "completion_time_s": 9.0}]}))
    return {"generated_column": gen, "malformed_json_event": bad_event, "malformed_json_state": bad_state,
            "simulate_without_seed": sim}


def row10(tmp: Path, q: bool) -> dict:
    """``pihr export`` / ``pihr report`` on crafted files."""
    srv = Served(tmp)
    crafts = _crafted(tmp)

    def attack() -> list[dict]:
        out = []
        for name, path in crafts.items():
            # pihr report reads a log's state, not its events: the bad event row is export's
            cmds = {"simulate_without_seed": ("report",), "malformed_json_event": ("export",)}.get(name,
                                                                                                  ("export", "report"))
            for cmd in cmds:
                o = tmp / f"out-{name}-{cmd}"
                p = subprocess.run([*PIHR, cmd, str(path), "--out", str(o)], cwd=REPO, capture_output=True,
                                   text=True, timeout=120, check=False)
                lines = [line for line in p.stderr.splitlines() if line.strip()]
                out.append({"file": name, "command": cmd, "exit": p.returncode, "stderr_lines": len(lines),
                            "traceback": "Traceback" in p.stderr, "message": lines[0] if lines else "",
                            "csv_left": len(list(o.glob("*.csv"))) if o.exists() else 0})
        return out

    try:
        r = asyncio.run(measured(srv, 2.0 if q else 5.0, lambda: asyncio.to_thread(attack)))
    finally:
        srv.stop()
    runs = r["runs"] = r.pop("result")
    good = lambda x: x["exit"] == 2 and x["stderr_lines"] == 1 and not x["traceback"] and not x["csv_left"]
    r["checks"] = [_check(f"{x['command']} {x['file']}", f"exit {x['exit']}, {x['stderr_lines']} line(s)"
                          + (", traceback" if x["traceback"] else ""), "exit 2, 1 line, no traceback", good(x))
                   for x in runs]
    r["text"] = "; ".join(f"{x['command']} {x['file']}: exit {x['exit']}, {x['stderr_lines']} line"
                          f"{'' if x['stderr_lines'] == 1 else 's'} ({x['message'][-70:]!r})" for x in runs)
    return r


ROWS = {1: row1, 2: row2, 3: row3, 4: row4, 5: row5, 6: row6, 7: row7, 8: row8, 9: row9, 10: row10}


def main(argv: list[str] | None = None) -> int:
    global ATTACKER_NICE  # noqa: PLW0603 - the one setting the rows' attacker processes read
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", default=",".join(map(str, ROWS)), help="rows to run, e.g. 1,2,3 (default all)")
    p.add_argument("--quick", action="store_true", help="a short smoke run")
    p.add_argument("--json", type=Path, default=None, help="write every figure here")
    p.add_argument("--attacker-nice", type=int, default=ATTACKER_NICE,
                   help="niceness of the attacker processes (default %(default)s: as if on another machine; 0: competing)")
    p.add_argument("--attacker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--seconds", type=float, default=0.0, help=argparse.SUPPRESS)
    p.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    ATTACKER_NICE = args.attacker_nice
    if args.attacker:
        return attacker_main(args.attacker, args.port, args.seconds, args.n)
    try:
        rows = [int(x) for x in args.rows.split(",") if x.strip()]
    except ValueError:
        p.error(f"--rows: not a list of row numbers: {args.rows!r}")
    if bad := [x for x in rows if x not in ROWS]:
        p.error(f"--rows: no row {bad[0]} (rows 1–{len(ROWS)})")
    t0 = time.monotonic()
    results: dict[str, dict] = {}
    for n in rows:
        with tempfile.TemporaryDirectory(prefix=f"pihr-attack{n}-") as tmp:
            start = time.monotonic()
            try:
                r = ROWS[n](Path(tmp), args.quick)
            except (Exception, SystemExit) as e:  # noqa: BLE001 - a row that cannot run is a goal not met, the others go on
                r = {"error": f"{type(e).__name__}: {e}", "checks": [_check("row ran", str(e)[:200], "ran", False)],
                     "text": f"did not run: {type(e).__name__}: {str(e)[:300]}"}
            r["seconds"] = round(time.monotonic() - start, 1)
        r["met"] = all(c["met"] for c in r["checks"])
        results[str(n)] = r
        verdicts = "; ".join(f"{c['what']} {c['value']} (goal {c['goal']}): {'met' if c['met'] else 'NOT MET'}"
                             for c in r["checks"])
        print(f"row {n}: {r['text']} — {verdicts}", flush=True)
    failed = [n for n, r in results.items() if not r["met"]]
    summary = {"rows": rows, "met": [int(n) for n, r in results.items() if r["met"]], "not_met": [int(n) for n in failed],
               "seconds": round(time.monotonic() - t0, 1), "quick": args.quick, "attacker_nice": ATTACKER_NICE}
    print(f"summary: {len(rows) - len(failed)}/{len(rows)} rows met their goals"
          + (f"; NOT MET: rows {', '.join(failed)}" if failed else "") + f" ({summary['seconds']:.0f} s)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"summary": summary, "rows": results, "argv": sys.argv[1:] if argv is None else argv,
               "machine": {"python": platform.python_version(), "platform": platform.platform(),
                           "cpus": os.cpu_count()}}
        args.json.write_text(json.dumps(doc, indent=2, default=str))
        print(f"wrote {args.json}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
