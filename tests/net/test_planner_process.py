"""``pihr serve`` makes its decisions in a worker process (``--decisions process``, the default):
the plan comes from there, it is the decision the session makes inline, and the worker goes away
with the server, even when the server is killed with SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from websockets.sync.client import connect

from pihr.server.engine import make_planner
from pihr.server.scenes.scene_file import dump_scene
from pihr.server.session import Pick, Plan, Session, SessionConfig
from tests.session.test_session import two_user_scene
from tests.support import REPO
from tests.support.crashes import free_port
from tests.support.servers import ADMIN_TOKEN, api


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_the_plan_comes_from_the_worker_process_and_the_worker_dies_with_the_server(tmp_path):
    from dataclasses import replace
    spec = two_user_scene()
    spec = replace(spec, users=tuple(replace(u, token=f"token-of-{u.id}-for-tests") for u in spec.users))
    scene = tmp_path / "scene.toml"
    scene.write_text(dump_scene(spec))
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(scene), "--port", str(port),
                             "--db", str(tmp_path / "s.db"), "--mode", "free", "--method", "pihr", "--strategy",
                             "equivalent", "--reset-aware", "off"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=open(tmp_path / "stderr", "w"), env={**os.environ, "PIHR_ADMIN_TOKEN": ADMIN_TOKEN})
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                api(port, "/health")
                break
            except OSError:
                assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "stderr").read_text()
                time.sleep(0.05)
        workers = [c for c in _children(proc.pid) if "multiprocessing" in Path(f"/proc/{c}/cmdline").read_text()]
        assert workers, "no planner process"
        with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=30) as ws:
            ws.send(json.dumps({"type": "hello", "protocol": "1.0", "user": "u1", "token": "token-of-u1-for-tests"}))
            assert json.loads(ws.recv(timeout=30))["type"] == "welcome"
            ws.send(json.dumps({"type": "pick", "object": "V1"}))
            while (plan := json.loads(ws.recv(timeout=60)))["type"] != "plan":
                pass
        # the decision the session makes inline, on the same scene, method and settings
        from pihr.server.engine import EngineSettings
        inline = Session(spec, make_planner("pihr", spec.thresholds, EngineSettings(reset_aware=False)),
                         SessionConfig(mode="free", strategy="equivalent"))
        expected = next(o for o in inline.handle(Pick("u1", 0.0, "V1")) if isinstance(o, Plan))
        assert plan["prop"] == expected.prop
        assert np.allclose(plan["physical_target"][:2], expected.physical_target)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
        deadline = time.monotonic() + 30
        while any(_alive(w) for w in workers):  # the worker sees its server gone and exits
            assert time.monotonic() < deadline, "the planner process outlived its server"
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
