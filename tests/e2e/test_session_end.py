"""A real ``pihr serve --participant P07 --exit-when-done``: two bots play a short script; both get
``session_done``; the server prints the summary and exits 0; the log keeps the participant and the
end; started again on that log, the server refuses it and names the end and the way out. Without
``--db``, each start makes a new log named after the scene, the participant and the time."""

from __future__ import annotations

import asyncio
import re
import sqlite3
import subprocess
import sys

from pihr.clients.bot import ScriptedUser
from pihr.clients.netbot import NetBot
from pihr.protocol import SessionDoneMsg
from pihr.server.cli.serve import new_log_path
from pihr.server.scenes.scenario import generate
from pihr.server.scenes.scene_file import dump_scene
from tests.support import REPO
from tests.support.crashes import free_port, get

TOKENS = {"u1": "token-u1-0123456789", "u2": "token-u2-0123456789"}


def scene_file(tmp_path):
    text = dump_scene(generate("two-user", 4, 2))
    for u, t in TOKENS.items():
        text = text.replace(f'id = "{u}"\n', f'id = "{u}"\ntoken = "{t}"\n', 1)
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


def serve(scene, port, *extra, cwd=REPO):
    return subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(scene), "--port",
                             str(port), "--admin-token", "admin-token-0123456789", "--viewer-token",
                             "viewer-token-0123456789", *extra],
                            cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_up(proc, port):
    import time
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stdout.read()
        try:
            if get(port, "/health")["status"] == "ok":
                return
        except OSError:
            time.sleep(0.05)
    raise AssertionError("pihr serve did not start")


async def play(port) -> dict[str, list]:
    heard = {u: [] for u in TOKENS}
    stop = asyncio.Event()
    bots = [NetBot(f"ws://127.0.0.1:{port}/ws", ScriptedUser(u, t, movement_time=lambda d: 0.01),
                   on_message=lambda bot, m: heard[bot.user].append(m)) for u, t in TOKENS.items()]
    tasks = [asyncio.create_task(b.run(stop)) for b in bots]
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 120
    while not all(any(isinstance(m, SessionDoneMsg) for m in h) for h in heard.values()):
        assert loop.time() < deadline, "no session_done"
        for t in tasks:
            if t.done():
                t.result()
        await asyncio.sleep(0.02)
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    return heard


def test_the_session_ends_for_everybody_and_its_log_is_never_continued(tmp_path):
    scene, db, port = scene_file(tmp_path), tmp_path / "p07.db", free_port()
    proc = serve(scene, port, "--db", str(db), "--participant", "P07", "--exit-when-done")
    try:
        wait_up(proc, port)
        heard = asyncio.run(play(port))
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    done = {u: [m for m in h if isinstance(m, SessionDoneMsg)] for u, h in heard.items()}
    assert all(len(d) == 1 and d[0].participant == "P07" for d in done.values())
    assert done["u1"][0] == done["u2"][0]
    summary = done["u1"][0]
    assert re.search(rf"session done for participant P07 at {re.escape(summary.ended_at)}", out), out
    for uid, f in summary.users.items():  # one line per user, its resets and redirections
        assert re.search(rf"^{uid}\s+{f.moves}\s+{f.redirections}\s+{f.resets}\s", out, re.M), out
    log = sqlite3.connect(db)
    meta = dict(log.execute("SELECT key, value FROM meta"))
    assert meta["participant"] == "P07" and meta["source"] == "live"
    assert log.execute("SELECT COUNT(*) FROM events WHERE kind = 'session_done'").fetchone()[0] >= 1
    log.close()
    again = subprocess.run([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(scene), "--port",
                            str(free_port()), "--db", str(db)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2
    assert "finished session" in again.stderr and summary.ended_at in again.stderr
    assert "without --db" in again.stderr


def test_without_db_each_start_gets_a_new_log(tmp_path):
    first = new_log_path(tmp_path, "chess", "P07")
    assert re.fullmatch(r"chess-P07-\d{8}-\d{6}\.db", first.name)
    first.touch()
    second = new_log_path(tmp_path, "chess", "P07", now=__import__("datetime").datetime.strptime(
        first.name[len("chess-P07-"):-3], "%Y%m%d-%H%M%S"))
    assert second != first and not second.exists() and second.name.startswith(first.stem)
    assert re.fullmatch(r"chess-\d{8}-\d{6}\.db", new_log_path(tmp_path, "chess", None).name)


def test_a_participants_log_is_not_continued_for_another(tmp_path):
    scene, db = scene_file(tmp_path), tmp_path / "p07.db"
    port = free_port()
    proc = serve(scene, port, "--db", str(db), "--participant", "P07")
    try:
        wait_up(proc, port)
    finally:
        proc.kill()
        proc.wait(10)
    again = subprocess.run([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(scene), "--port",
                            str(free_port()), "--db", str(db), "--participant", "P08"], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "P07" in again.stderr and "P08" in again.stderr
