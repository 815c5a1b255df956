"""The Unity client's C# runtime (clients/unity/Runtime) against the real server on loopback.

Runtime and the console client (clients/unity/Cli) are compiled with Mono's ``mcs`` against
Newtonsoft.Json; the console client plays user u1 of a two-user scripted session (u2 is the
Python bot) and checks every ``offset`` against its own local body warp. Skipped only where Mono
cannot be had; in CI (``CI`` set, ``.ci/run`` installs mono-mcs) a missing Mono fails.
"""

from __future__ import annotations

import asyncio
import glob
import json
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest
from servers import serve_in_thread

from clients.bot import ScriptedUser
from clients.netbot import NetBot
from protocol import PlanMsg, Thresholds, Welcome, parse_client, parse_server
from server.retargeting import make_planner
from server.scenario import generate
from server.session import Session, SessionConfig
from server.simulator import RunConfig, run_one
from server.sync import SyncManager

UNITY = Path(__file__).resolve().parents[1] / "clients" / "unity"
SEED, MOVES = 3, 2
"""two-user seed 3: u1's first pick needs a reset, and so does its first place (an offset of
object − prop carried to the reset point and unwound there)."""
TOLERANCE = 1e-6


def _newtonsoft() -> str | None:
    env = os.environ.get("PIHR_NEWTONSOFT_DLL")
    if env and Path(env).is_file():
        return env
    found = sorted(glob.glob("/usr/lib/cli/Newtonsoft.Json*/Newtonsoft.Json.dll")) + \
        sorted(glob.glob("/usr/lib/mono/**/Newtonsoft.Json.dll", recursive=True))
    return found[0] if found else None


def _run(cmd, timeout=120.0, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def cli(tmp_path_factory) -> list[str]:
    mcs, mono, dll = shutil.which("mcs"), shutil.which("mono"), _newtonsoft()
    if not (mcs and mono and dll):
        missing = ", ".join(n for n, v in (("mcs", mcs), ("mono", mono), ("Newtonsoft.Json.dll", dll)) if not v)
        if os.environ.get("CI"):
            pytest.fail(f"{missing} missing: .ci/run installs mono-mcs and libnewtonsoft-json5.0-cil")
        pytest.skip(f"{missing} missing (apt-get install mono-mcs libnewtonsoft-json5.0-cil)")
    out = tmp_path_factory.mktemp("unity-build")
    shutil.copy(dll, out / "Newtonsoft.Json.dll")
    runtime = sorted(str(p) for p in (UNITY / "Runtime").glob("*.cs"))
    assert runtime, "no clients/unity/Runtime/*.cs"
    # Runtime alone, as the Unity package's assembly: no UnityEngine, no warnings
    lib = _run([mcs, "-target:library", "-warnaserror+", f"-r:{dll}", f"-out:{out / 'Pihr.Client.dll'}", *runtime])
    assert lib.returncode == 0, lib.stdout + lib.stderr
    cli_src = sorted(str(p) for p in (UNITY / "Cli").glob("*.cs"))
    exe = out / "PihrCli.exe"
    built = _run([mcs, "-warnaserror+", f"-r:{dll}", f"-out:{exe}", *runtime, *cli_src])
    assert built.returncode == 0, built.stdout + built.stderr
    return [mono, str(exe)]


def test_the_runtime_reads_and_writes_every_message_as_the_server_does(cli):
    selftest = _run([*cli, "--selftest"], timeout=30)
    assert selftest.returncode == 0 and json.loads(selftest.stdout)["selftest"] == "ok", selftest.stdout + selftest.stderr
    samples = _run([*cli, "--samples"], timeout=30)
    assert samples.returncode == 0, samples.stderr
    seen = {"client": set(), "server": set()}
    for line in samples.stdout.splitlines():
        side, frame = line.split(" ", 1)
        msg = parse_client(frame) if side == "client" else parse_server(frame)  # the server's own models
        seen[side].add(msg.type)
        assert json.loads(msg.model_dump_json(exclude_none=True)) == \
            {k: v for k, v in json.loads(frame).items() if v is not None}
    index = json.loads((UNITY.parents[1] / "protocol" / "schema" / "index.json").read_text())
    assert seen["client"] == set(index["client_to_server"]) and seen["server"] == set(index["server_to_client"])
    # a server frame as pydantic writes it, read by the C# client and written back: the same message
    # (with the warp origin, and without it, as from an older server: absent or null)
    plan = PlanMsg(phase="place", object="V3", prop="R2", physical_target=(0.1 + 0.2, 1 / 3, 0.0),
                   virtual_target=(1.2, 0.8, 0.0), origin_real=(1e-17, 0.5, 0.0), origin_virtual=(0.7, 0.55, 0.0),
                   reset=True, reset_point=(1.95, 0.05, 0.0), warp_origin_real=(0.0123, 0.4987, 0.0),
                   warp_origin_virtual=(0.7123, 0.5487, 0.0))
    older = plan.model_copy(update={"warp_origin_real": None, "warp_origin_virtual": None})
    for frame, want in ((plan.model_dump_json(), plan), (older.model_dump_json(exclude_none=True), older),
                        (older.model_dump_json(), older)):
        back = _run([*cli, "--parse", frame], timeout=30)
        assert back.returncode == 0, back.stderr
        assert parse_server(back.stdout.strip()) == want
        assert ("warp_origin_real" in back.stdout) == (want.warp_origin_real is not None)


def test_the_runtime_keeps_the_welcomes_translation_rule(cli):
    """``thresholds.translation_rule`` as the server writes it comes back the same; a welcome
    without it (an older server) reads as one-sided; an unknown rule is refused."""
    scene = {"users": [{"id": "u1", "reset_point": [1.9, 0.1]}]}
    for rule in ("one-sided", "two-sided"):
        welcome = Welcome(protocol="1.0", user="u1", scene=scene,
                          thresholds=Thresholds(angular_deg=15.0, translation=1.2, name="T2", translation_rule=rule))
        back = _run([*cli, "--parse", welcome.model_dump_json()], timeout=30)
        assert back.returncode == 0, back.stderr
        assert parse_server(back.stdout.strip()) == welcome
    older = {"type": "welcome", "protocol": "1.0", "user": "u1", "scene": scene,
             "thresholds": {"angular_deg": 15.0, "translation": 1.2, "name": "T2"}}
    back = _run([*cli, "--parse", json.dumps(older)], timeout=30)
    assert back.returncode == 0, back.stderr
    assert json.loads(back.stdout)["thresholds"]["translation_rule"] == "one-sided"
    older["thresholds"]["translation_rule"] = "sideways"
    bad = _run([*cli, "--parse", json.dumps(older)], timeout=30)
    assert bad.returncode != 0 and "translation_rule" in bad.stderr


def _dist_xy(a, b) -> float:
    return ((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) ** 0.5


def _serve(sync):
    return serve_in_thread(sync)


def _bot_in_thread(url: str, bot: ScriptedUser, done, timeout: float):
    """u2, the Python bot, over its own WebSocket in a thread of its own until ``done()``."""
    result: dict = {}

    async def main():
        stop = asyncio.Event()
        net = NetBot(url, bot)
        task = asyncio.create_task(net.run(stop))
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline and not task.done():
            await asyncio.sleep(0.02)
        stop.set()
        await asyncio.wait_for(task, 10)
        result["net"] = net

    def run():
        try:
            asyncio.run(main())
        except BaseException as e:  # noqa: BLE001 - reported by the test
            result["error"] = e

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, result


@pytest.mark.parametrize("drop_after_plans, events, early, restart", [
    (0, True, False, False), (2, True, False, False), (0, False, False, False), (0, False, True, False),
    (2, False, True, True)], ids=["steady", "reconnects", "pose-detection-only", "early-detection", "restarted"])
def test_the_csharp_client_plays_u1_and_its_local_warp_equals_the_servers_offsets(cli, drop_after_plans, events,
                                                                                   early, restart):
    """``events``: the C# client says reset_done/grabbed/placed (its warp switching at once);
    without, the server sees them from the pose and the warp follows the plan, reset_clear and
    ``state`` alone. With ``drop_after_plans`` it vanishes (no close) right after its second
    plan, reconnects with backoff, says hello again and carries out the plan sent again; with
    ``restart`` its warp forgets everything at the drop, as a Unity app restarted mid-move.
    ``early``: the hand steps 1.5 cm at a time right up to each goal (no settling 6 cm short),
    so the server detects the grab up to 2 cm before the prop and the place plan's warp starts
    there, not at its ``origin_real`` (the prop): only the plan's warp origin says where."""
    spec = generate("two-user", SEED, MOVES)
    tokens = {u.id: f"token-{u.id}" for u in spec.users}
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig())  # grabs, resets seen from the pose
    sync = SyncManager(session, tokens)
    server, thread, port = _serve(sync)
    url = f"ws://127.0.0.1:{port}/ws"
    try:
        u2 = ScriptedUser("u2", tokens["u2"], rate_hz=100.0, movement_time=lambda d: 0.05)
        bot_thread, bot = _bot_in_thread(url, u2, lambda: sync.session.done, timeout=45)
        cmd = [*cli, "--url", url, "--user", "u1", "--token", tokens["u1"], "--moves", str(MOVES),
               "--rate", "100", "--speed", "2.0", "--timeout", "30", "--tolerance", str(TOLERANCE)]
        if drop_after_plans:
            cmd += ["--drop-after-plans", str(drop_after_plans)]
        if not events:
            cmd += ["--no-events"]
        if early:
            cmd += ["--settle", "0", "--speed", "1.5"]
        if restart:
            cmd += ["--restart-warp"]
        proc = _run(cmd, timeout=45)
        assert proc.stdout.strip(), f"no summary (rc {proc.returncode}): {proc.stderr}"
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        deadline = time.monotonic() + 20
        while not sync.session.done and time.monotonic() < deadline:  # u2's last move
            time.sleep(0.05)
        bot_thread.join(15)
        assert "error" not in bot, bot.get("error")
    finally:
        server.should_exit = True
        thread.join(10)

    print("unity-cli summary:", json.dumps({k: v for k, v in summary.items() if k != "plans"}))
    assert proc.returncode == 0, (summary, proc.stderr)
    assert summary["finished"] and not summary["timed_out"] and summary["errors"] == []
    assert summary["first_message"] == "welcome" and summary["welcomes"] >= 1  # hello → welcome
    assert summary["poses_sent"] > 0 and summary["offsets_received"] > 0
    assert summary["plans_seen"] >= 1 and summary["reset_prompts"] >= 1 and summary["reset_clears"] >= 1
    assert summary["mismatches"] == [] and summary["max_offset_diff_m"] <= TOLERANCE
    places = [p for p in summary["plans"] if p["phase"] == "place"]
    assert places and all("warp_origin_real" in p and "warp_origin_virtual" in p for p in summary["plans"])
    start_off_prop = max(_dist_xy(p["warp_origin_real"], p["origin_real"]) for p in places)
    if early:  # the warp origin matters: a warp from origin_real would be off by millimetres
        assert 1e-3 < start_off_prop <= 0.02 + 1e-9
        assert summary["max_offset_diff_without_warp_origin_m"] > 1e-4
    elif events:  # the grab said on the prop: the place plan's warp starts there
        assert start_off_prop == 0.0
    u1 = [i for i in sync.session.interactions if i.user == "u1"]
    assert summary["plans_with_reset"] == sum(i.needs_reset for i in u1) == summary["reset_clears"]
    if drop_after_plans:
        assert summary["connections"] == 2 and summary["welcomes"] == 2 and summary["plans_sent_again"] >= 1
        assert summary["offsets_compared"] >= summary["offsets_received"] - 1
    else:
        assert summary["connections"] == 1 and summary["plans_sent_again"] == 0
        assert summary["offsets_received"] == summary["poses_sent"] == summary["offsets_compared"]
        assert summary["reset_prompts"] == summary["plans_with_reset"]
    assert sync.session.done
    sim = run_one(spec, RunConfig("pihr", "equivalent"), SEED)
    assert [[i.phase, i.object, i.prop, bool(i.needs_reset)] for i in sync.session.interactions] == sim["decisions"]
