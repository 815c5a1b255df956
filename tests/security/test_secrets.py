"""Secrets at rest: the log is 0600, tokens are kept hashed (old logs' plain ones hashed on read),
scene-file tokens are long enough and distinct."""

from __future__ import annotations

import json
import os
import stat

import pytest

from pihr.server.scenes.scenario import generate
from pihr.server.scenes.scene_file import SceneFileError, dump_scene, load_scene
from pihr.server.store.eventlog import EventLog
from pihr.server.store.journal import identity, open_log, stored_token_hashes
from pihr.server.sync.build import build_sync
from pihr.server.sync.manager import token_hash


def test_the_log_and_its_wal_and_shm_are_private(tmp_path):
    log = EventLog(tmp_path / "run.db")
    log.record(0.0, None, "join", {})
    for name in ("run.db", "run.db-wal", "run.db-shm"):
        assert stat.S_IMODE(os.stat(tmp_path / name).st_mode) == 0o600, name
    log.close()


def test_tokens_are_kept_hashed_and_an_old_logs_plain_tokens_still_resume(tmp_path):
    spec = generate("two-user", 3, 3)
    log = EventLog(tmp_path / "run.db")
    log.set_meta({"tokens": json.dumps({"u1": "old-plain-token-u1-xyz", "u2": "old-plain-token-u2-xyz"})})
    sync, tokens = build_sync(spec, "pihr", "weighted", "free", known_hashes=stored_token_hashes(log))
    assert tokens == {"u1": None, "u2": None}  # known only hashed: cannot be shown again
    open_log(log, sync, identity(sync, "pihr", "weighted", "free"))
    meta = log.meta()
    assert "tokens" not in meta and "old-plain-token" not in json.dumps(meta)
    assert json.loads(meta["token_hashes"])["u1"] == token_hash("old-plain-token-u1-xyz")
    hello = json.dumps({"type": "hello", "protocol": "1.0", "user": "u1", "token": "old-plain-token-u1-xyz"})
    assert sync.receive("c", hello, 0.0).frames[0].message.type == "welcome"
    assert not hasattr(sync, "tokens")
    log.close()


@pytest.mark.parametrize("tokens, problem", [(("short-token", None), "users[0].token: String should have at least 16"),
                                             (("same-token-0123456", "same-token-0123456"),
                                              "users[1].token: the same token as users[0]")])
def test_scene_file_tokens_must_be_long_and_distinct(tmp_path, tokens, problem):
    text = dump_scene(generate("two-user", 3, 3))
    for user, token in zip(("u1", "u2"), tokens):
        if token is not None:
            text = text.replace(f'id = "{user}"\n', f'id = "{user}"\ntoken = "{token}"\n', 1)
    path = tmp_path / "scene.toml"
    path.write_text(text)
    with pytest.raises(SceneFileError, match=problem.replace("[", r"\[").replace("]", r"\]")):
        load_scene(path)


def test_generated_tokens_never_collide():
    spec = generate("two-user", 3, 3)
    with pytest.raises(ValueError, match="another user's"):
        build_sync(spec, "pihr", "weighted", "free", token_factory=lambda: "always-the-same-token")


def test_pihr_serve_writes_no_token_to_its_log_and_prints_each_once(tmp_path):
    """A real ``pihr serve``: the scene's user tokens, the viewer's and the experimenter's (given in
    the environment) appear nowhere in the log's bytes, and the output says the viewer token once."""
    import socket
    import subprocess
    import sys
    import time
    import urllib.request

    spec = generate("two-user", 3, 3)
    text = dump_scene(spec)
    for u in ("u1", "u2"):
        text = text.replace(f'id = "{u}"\n', f'id = "{u}"\ntoken = "scene-token-of-{u}-0123456789"\n', 1)
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    db = tmp_path / "run.db"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    secrets_ = {"PIHR_VIEWER_TOKEN": "viewer-secret-0123456789", "PIHR_ADMIN_TOKEN": "admin-secret-0123456789"}
    proc = subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(scene), "--port",
                             str(port), "--db", str(db)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, **secrets_})
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None and time.monotonic() < deadline, "pihr serve did not start"
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2)
                break
            except OSError:
                time.sleep(0.05)
    finally:
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
    stored = b"".join(p.read_bytes() for p in tmp_path.glob("run.db*"))
    for token in [*secrets_.values(), "scene-token-of-u1-0123456789", "scene-token-of-u2-0123456789"]:
        assert token.encode() not in stored, token
    assert out.count(secrets_["PIHR_VIEWER_TOKEN"]) == 1  # the view link, once
    assert secrets_["PIHR_ADMIN_TOKEN"] not in out  # given by the experimenter: not echoed


def test_a_generated_token_is_one_a_shell_passes_as_it_is():
    """``pihr track --token T`` must take every token ``pihr serve`` prints: never one that starts
    with ``-`` (argparse would read an option), only URL-safe characters, 144 bits of randomness."""
    import re

    from pihr.server.sync.build import new_token

    tokens = [new_token() for _ in range(2000)]
    assert all(re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]{24}", t) for t in tokens), tokens[:3]
    assert len(set(tokens)) == len(tokens)
