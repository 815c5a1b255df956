"""The Unity package (clients/unity) outside Unity: its layout, its C#, and its client against the
real server on loopback.

With Mono's ``mcs``, against Newtonsoft.Json, each assembly as Unity builds it: the engine-free
runtime (``Runtime/``, assembly ``Pihr``) alone, with no UnityEngine; the MonoBehaviours
(``Runtime/Components/``) and the sample ``Samples~/TwoUserChess`` against stand-ins for the
UnityEngine members they use, then run on them (by reflection, as Unity calls them); the editor
tests (``Tests/Editor/``) against NUnit (Debian's, when installed) or stand-ins for the NUnit
attributes and asserts they use, run by a small reflection runner (and by ``nunit-console`` with
the real NUnit), their sample of every message printed by a small driver and read with the
server's own models; and the sample console client (``Samples~/ConsoleClient``), which plays user u1
of a two-user scripted session (u2 is the Python bot) and checks every ``offset`` against its own
local body warp. Skipped only where Mono cannot be had; in CI (``CI`` set, ``.ci/run`` installs
mono-mcs) a missing Mono fails.
"""

from __future__ import annotations

import asyncio
import glob
import inspect
import json
import os
import re
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest

from pihr.clients.bot import ScriptedUser
from pihr.clients.netbot import NetBot
from pihr.protocol import PlanMsg, Thresholds, Welcome, parse_client, parse_server
from pihr.protocol.messages import SessionDoneMsg, UserFigures
from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.study.simulator import RunConfig, run_one
from pihr.server.sync.manager import SyncManager
from tests.support import REPO
from tests.support.servers import serve_in_thread

UNITY = REPO / "clients" / "unity"
RUNTIME, COMPONENTS = UNITY / "Runtime", UNITY / "Runtime" / "Components"
EDITOR_TESTS, SAMPLE = UNITY / "Tests" / "Editor", UNITY / "Samples~" / "ConsoleClient"
CHESS_SAMPLE = UNITY / "Samples~" / "TwoUserChess"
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


def _nunit() -> str | None:
    """The real NUnit framework (Debian: libnunit-framework2.6.3-cil), if installed; else None."""
    env = os.environ.get("PIHR_NUNIT_DLL")
    if env and Path(env).is_file():
        return env
    found = sorted(glob.glob("/usr/lib/cli/nunit.framework*/nunit.framework.dll"))
    return found[0] if found else None


def _run(cmd, timeout=120.0, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=timeout, **kw)


def _sources(folder: Path) -> list[Path]:
    found = sorted(folder.glob("*.cs"))
    assert found, f"no {folder.relative_to(UNITY.parents[1])}/*.cs"
    return found


class Mono:
    """mcs and mono, and the runtime built once as Unity builds its assembly ``Pihr``."""

    def __init__(self, mcs: str, mono: str, newtonsoft: str, out: Path):
        self.mcs, self.mono, self.newtonsoft, self.out = mcs, mono, newtonsoft, out
        self.runtime = out / "Pihr.dll"

    def compile(self, out: Path, sources: list[Path], refs=(), library=True, text: str | None = None) -> Path:
        """``sources`` (and ``text``, C# written beside ``out``) into ``out``, warnings as errors."""
        files = [str(f) for f in sources]
        if text is not None:
            out.with_suffix(".cs").write_text(text)
            files.append(str(out.with_suffix(".cs")))
        cmd = [self.mcs, *(["-target:library"] if library else []), "-warnaserror+",
               *(f"-r:{r}" for r in refs), f"-out:{out}", *files]
        built = _run(cmd)
        assert built.returncode == 0, " ".join(cmd) + "\n" + built.stdout + built.stderr
        return out


@pytest.fixture(scope="module")
def toolchain(tmp_path_factory) -> Mono:
    mcs, mono, dll = shutil.which("mcs"), shutil.which("mono"), _newtonsoft()
    if not (mcs and mono and dll):
        missing = ", ".join(n for n, v in (("mcs", mcs), ("mono", mono), ("Newtonsoft.Json.dll", dll)) if not v)
        if os.environ.get("CI"):
            pytest.fail(f"{missing} missing: .ci/run installs mono-mcs and libnewtonsoft-json5.0-cil")
        pytest.skip(f"{missing} missing (apt-get install mono-mcs libnewtonsoft-json5.0-cil)")
    out = tmp_path_factory.mktemp("unity-build")
    shutil.copy(dll, out / "Newtonsoft.Json.dll")
    m = Mono(mcs, mono, str(out / "Newtonsoft.Json.dll"), out)
    # Runtime alone, as the Unity package's assembly Pihr: no UnityEngine (none to reference), no warnings
    m.compile(m.runtime, _sources(RUNTIME), refs=[m.newtonsoft])
    return m


@pytest.fixture(scope="module")
def cli(toolchain) -> list[str]:
    """The sample console client, built as its own assembly on the runtime's (as Unity does)."""
    exe = toolchain.compile(toolchain.out / "ConsoleClient.exe", _sources(SAMPLE),
                            refs=[toolchain.newtonsoft, toolchain.runtime], library=False)
    return [toolchain.mono, str(exe)]


@pytest.fixture(scope="module")
def samples(toolchain, tmp_path_factory) -> str:
    """``MessageTests.Samples()`` (Tests/Editor: the one sample of every message), printed by
    SAMPLES_DRIVER from the editor tests' assembly (built against the real NUnit when installed):
    a line per message, its direction then its frame."""
    out = tmp_path_factory.mktemp("unity-samples")
    tests = _editor_tests(toolchain, out, "nunit" if _nunit() else "stand-in")
    driver = toolchain.compile(out / "PrintSamples.exe", [], refs=[toolchain.runtime, tests], library=False,
                               text=SAMPLES_DRIVER)
    printed = _run([toolchain.mono, str(driver)], timeout=30, cwd=out)
    assert printed.returncode == 0 and printed.stdout.strip(), printed.stdout + printed.stderr
    return printed.stdout


def test_the_runtime_reads_and_writes_every_message_as_the_server_does(cli, samples):
    """Every sample the editor tests read back as written (MessageTests) is what the server's
    own models read and write; and server frames as pydantic writes them read back the same."""
    seen = {"client": set(), "server": set()}
    for line in samples.splitlines():
        side, frame = line.split(" ", 1)
        msg = parse_client(frame) if side == "client" else parse_server(frame)  # the server's own models
        seen[side].add(msg.type)
        assert json.loads(msg.model_dump_json(exclude_none=True)) == \
            {k: v for k, v in json.loads(frame).items() if v is not None}
    index = json.loads((Path(inspect.getfile(parse_client)).parent / "schema" / "index.json").read_text())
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
    # session_done as pydantic writes it (participant null or given; whole floats as 12.0): the same back
    figures = {"u1": UserFigures(moves=2, redirections=4, resets=1, reset_rate=0.25, hand_distance_m=3.0),
               "u2": UserFigures(moves=1, redirections=2, resets=0, reset_rate=0.0, hand_distance_m=1 / 3)}
    for participant in (None, "P07"):
        done = SessionDoneMsg(participant=participant, ended_at="2026-12-16T18:04:05+00:00", completion_time_s=12.0,
                              reset_rate=1 / 6, users=figures)
        back = _run([*cli, "--parse", done.model_dump_json()], timeout=30)
        assert back.returncode == 0, back.stderr
        assert parse_server(back.stdout.strip()) == done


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
               "--rate", "100", "--speed", "2.0", "--timeout", "30", "--tolerance", str(TOLERANCE), "--wait-done"]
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
    # --wait-done: the client read the session_done the server wrote, once, as the server has it
    assert summary["session_done_events"] == 1
    assert parse_server(json.dumps(summary["session_done"])) == sync.session_done()
    sim = run_one(spec, RunConfig("pihr", "equivalent"), SEED)
    assert [[i.phase, i.object, i.prop, bool(i.needs_reset)] for i in sync.session.interactions] == sim["decisions"]


@pytest.mark.parametrize("right", [True, False], ids=["pinned", "wrong-pin"])
def test_the_csharp_client_connects_to_wss_with_the_pinned_fingerprint(cli, tmp_path, right):
    """wss:// to a server with a ``pihr cert`` certificate: the right pin is welcomed, a wrong one is
    fatal ("tls_pin", no retry). Mono 6.8's ClientWebSocket ignores the validation callbacks (its
    BoringSSL handshake fails with CERTIFICATE_VERIFY_FAILED before calling any): then xfail, saying so."""
    pytest.importorskip("cryptography")
    import hashlib
    import ssl

    import uvicorn
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    from pihr.server.cli.cert import make
    from pihr.server.net.app import create_app

    cert_pem, key_pem = make(["127.0.0.1"], 30)
    (tmp_path / "cert.pem").write_bytes(cert_pem)
    (tmp_path / "key.pem").write_bytes(key_pem)
    der = x509.load_pem_x509_certificate(cert_pem).public_bytes(serialization.Encoding.DER)
    pin = hashlib.sha256(der).hexdigest() if right else "00" * 32
    spec = generate("two-user", SEED, MOVES)
    tokens = {u.id: f"token-{u.id}" for u in spec.users}
    sync = SyncManager(Session(spec, make_planner("pihr", spec.thresholds), SessionConfig()), tokens)
    server = uvicorn.Server(uvicorn.Config(create_app(sync, None), host="127.0.0.1", port=0, log_level="warning",
                                           ssl_certfile=str(tmp_path / "cert.pem"),
                                           ssl_keyfile=str(tmp_path / "key.pem")))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while not server.started:
            assert time.monotonic() < deadline and thread.is_alive(), "the TLS server did not start"
            time.sleep(0.02)
        port = server.servers[0].sockets[0].getsockname()[1]
        assert ssl.get_server_certificate(("127.0.0.1", port)).strip() == cert_pem.decode().strip()
        proc = _run([*cli, "--url", f"wss://127.0.0.1:{port}/ws", "--user", "u1", "--token", tokens["u1"],
                     "--moves", "1", "--timeout", "8", "--tls-fingerprint", pin], timeout=45)
    finally:
        server.should_exit = True
        thread.join(10)
    assert proc.stdout.strip(), f"no summary (rc {proc.returncode}): {proc.stderr}"
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    if summary["connections"] == 0 and summary["fatal"] is None:
        pytest.xfail("this Mono's ClientWebSocket ignores Options.RemoteCertificateValidationCallback (and "
                     "ServicePointManager's): its TLS handshake fails with CERTIFICATE_VERIFY_FAILED, so it "
                     "cannot reach a self-signed wss:// server, pinned or not")
    if right:
        assert summary["welcomes"] >= 1 and summary["fatal"] != "tls_pin", summary
    else:
        assert summary["fatal"] == "tls_pin" and summary["connections"] == 0 and summary["welcomes"] == 0, summary


# --- the package's layout, the components, the editor tests ------------------------------------


def _asmdef(folder: Path) -> dict:
    found = sorted(folder.glob("*.asmdef"))
    assert len(found) == 1, f"{folder}: one .asmdef, found {found}"
    data = json.loads(found[0].read_text())
    assert data["name"] == found[0].stem, "the asmdef file is named after its assembly"
    return data


def test_the_package_follows_unitys_layout():
    """Runtime/ (engine-free) and Runtime/Components/ (MonoBehaviours), Tests/Editor/, Samples~/,
    CHANGELOG.md, LICENSE.md; every asset with a .meta of its own GUID; no name that stutters."""
    package = json.loads((UNITY / "package.json").read_text())
    assert package["name"] == "com.pihr.client" and package["license"] == "MIT"
    console_entry, chess_entry = package["samples"]
    assert console_entry["displayName"] == "Console Client" and console_entry["description"]
    assert console_entry["path"] == "Samples~/ConsoleClient"
    assert (UNITY / console_entry["path"] / "Program.cs").is_file()
    assert chess_entry["displayName"] == "Two-User Chess" and chess_entry["description"]
    assert chess_entry["path"] == "Samples~/TwoUserChess" and (UNITY / chess_entry["path"] / "README.md").is_file()
    changelog = (UNITY / "CHANGELOG.md").read_text()
    assert "keepachangelog.com" in changelog and "## [Unreleased]" in changelog
    assert re.search(rf"^## \[{re.escape(package['version'])}\] - \d{{4}}-\d\d-\d\d$", changelog, re.MULTILINE), \
        "CHANGELOG.md: a section for package.json's version"
    license_text = (UNITY / "LICENSE.md").read_text()
    assert license_text.startswith("MIT License") and "Copyright (c) 2026 pihr contributors" in license_text

    runtime, components = _asmdef(RUNTIME), _asmdef(COMPONENTS)
    tests, sample, chess = _asmdef(EDITOR_TESTS), _asmdef(SAMPLE), _asmdef(CHESS_SAMPLE)
    assert runtime["name"] == "Pihr" and runtime["references"] == [] and runtime["noEngineReferences"] is True
    assert components["name"] == "Pihr.Components" and components["references"] == ["Pihr"]
    assert components["noEngineReferences"] is False
    assert tests["name"] == "Pihr.Editor.Tests" and tests["includePlatforms"] == ["Editor"]
    assert {"Pihr", "UnityEngine.TestRunner", "UnityEditor.TestRunner"} <= set(tests["references"])
    assert "nunit.framework.dll" in tests["precompiledReferences"] and tests["overrideReferences"] is True
    assert tests["defineConstraints"] == ["UNITY_INCLUDE_TESTS"] and tests["autoReferenced"] is False
    assert sample["references"] == ["Pihr"] and sample["autoReferenced"] is False
    # the chess sample is scene scripts: for every platform, on the components
    assert chess["references"] == ["Pihr", "Pihr.Components"] and chess["autoReferenced"] is False
    assert chess["includePlatforms"] == [] and chess["noEngineReferences"] is False
    for folder, asmdef in ((RUNTIME, runtime), (COMPONENTS, components), (EDITOR_TESTS, tests), (SAMPLE, sample),
                           (CHESS_SAMPLE, chess)):
        for cs in folder.glob("*.cs"):
            text = cs.read_text()
            namespaces = re.findall(r"^namespace ([\w.]+)", text, re.MULTILINE)
            assert namespaces and all(n == asmdef["rootNamespace"] or n.startswith(asmdef["rootNamespace"] + ".")
                                      for n in namespaces), (cs.name, namespaces)
            for behaviour in re.findall(r"class (\w+) : MonoBehaviour", text):  # Unity: the file named after it
                assert behaviour == cs.stem
    core = "".join(p.read_text() for p in RUNTIME.glob("*.cs"))
    assert not re.search(r"^using UnityEngine", core, re.MULTILINE), "the runtime core stays engine-free"
    everything = "".join(p.read_text() for p in UNITY.rglob("*.cs"))
    assert not re.findall(r"\b(?:class|struct|enum|interface) Pihr\w*", everything), "no type repeats the namespace"
    assert not re.search(r"namespace Pihr\.Client\b", everything)

    # .meta: every file and folder Unity imports has one, with a GUID of its own; none is left over.
    # Unity skips folders whose name ends in "~" (Samples~): no .meta for them; the sample's files
    # keep theirs, for the copy that "Import" puts in Assets/Samples.
    guids: dict[str, Path] = {}
    for path in sorted(UNITY.rglob("*")):
        rel = path.relative_to(UNITY)
        if path.suffix == ".meta":
            asset = path.with_suffix("")
            assert asset.exists(), f"{rel}: a .meta without its asset"
            assert not asset.name.endswith("~"), f"{rel}: Unity skips {asset.name}; no .meta"
            text = path.read_text()
            guid = re.search(r"^guid: ([0-9a-f]{32})$", text, re.MULTILINE)
            assert guid, f"{rel}: no guid"
            assert guid[1] not in guids, f"{rel}: the guid of {guids.get(guid[1])}"
            guids[guid[1]] = rel
            assert ("folderAsset: yes" in text) == asset.is_dir(), rel
        elif not path.name.endswith("~"):
            assert path.with_name(path.name + ".meta").is_file(), f"{rel}: no .meta"


def test_the_components_type_check_against_unityengine_stand_ins(toolchain, tmp_path):
    """Runtime/Components (HartAdapter, TableCalibration), as the assembly Pihr.Components, and the
    sample Samples~/TwoUserChess, as its own assembly on them, against the runtime and stand-ins
    for the UnityEngine members they use (a translation-only Transform); then, on the stand-ins:
    the defaults, the table-frame conversion, the calibration's captures, and the adapter fed
    server messages (Client.Handle) and its LateUpdate called as Unity would — a captured piece
    hidden, the piece in hand moving with the virtual hand and put at the place plan's virtual
    target, the partner's hand from the state (eased) with the piece it carries, session_done
    raised once — and the sample's partner hand and "session over" panel."""
    engine = toolchain.compile(tmp_path / "UnityEngine.dll", [], text=UNITYENGINE_STAND_INS)
    for dll in (toolchain.runtime, Path(toolchain.newtonsoft)):
        shutil.copy(dll, tmp_path / dll.name)
    built = toolchain.compile(tmp_path / "Pihr.Components.dll", _sources(COMPONENTS),
                              refs=[toolchain.newtonsoft, toolchain.runtime, engine])
    chess = toolchain.compile(tmp_path / "Pihr.Samples.TwoUserChess.dll", _sources(CHESS_SAMPLE),
                              refs=[toolchain.newtonsoft, toolchain.runtime, engine, built])
    smoke = toolchain.compile(tmp_path / "ComponentsSmoke.exe", [], refs=[toolchain.runtime, engine, built, chess],
                              library=False, text=COMPONENTS_SMOKE)
    ran = _run([toolchain.mono, str(smoke)], timeout=30, cwd=tmp_path)
    print(ran.stdout)
    assert ran.returncode == 0 and ran.stdout.strip().splitlines()[-1] == "ok", ran.stdout + ran.stderr
    assert ran.stdout.count("PASS ") == COMPONENTS_SMOKE.count("Check(") - 1  # every check ran (less its definition)


def _editor_test_count() -> int:
    """[Test] methods and [TestCase] rows in Tests/Editor: every one must run."""
    text = "".join(p.read_text() for p in EDITOR_TESTS.glob("*.cs"))
    return len(re.findall(r"^\s*\[Test\]", text, re.MULTILINE)) + len(re.findall(r"^\s*\[TestCase\(", text, re.MULTILINE))


def _editor_tests(toolchain: Mono, folder: Path, nunit: str) -> Path:
    """Tests/Editor as the assembly Pihr.Editor.Tests, in ``folder`` beside what it needs to run:
    the runtime, Newtonsoft.Json and NUnit (``nunit``: Debian's, or the stand-ins)."""
    if nunit == "stand-in":
        framework = toolchain.compile(folder / "nunit.framework.dll", [], text=NUNIT_STAND_INS)
    else:
        framework = folder / "nunit.framework.dll"
        shutil.copy(_nunit(), framework)
    for dll in (toolchain.runtime, Path(toolchain.newtonsoft)):
        shutil.copy(dll, folder / dll.name)
    return toolchain.compile(folder / "Pihr.Editor.Tests.dll", _sources(EDITOR_TESTS),
                             refs=[toolchain.newtonsoft, toolchain.runtime, framework])


@pytest.mark.parametrize("nunit", ["stand-in", "nunit"])
def test_the_editor_tests_pass(toolchain, tmp_path, nunit):
    """Tests/Editor, as the assembly Pihr.Editor.Tests on the runtime: against stand-ins for the
    NUnit they use, or against Debian's NUnit 2.6 (skipped when not installed; Unity's Test
    Framework has NUnit 3, and the tests keep to what both have), run by a reflection runner and,
    with the real NUnit, by nunit-console too."""
    if nunit == "nunit" and not _nunit():
        pytest.skip("no NUnit (apt-get install libnunit-framework2.6.3-cil nunit-console)")
    tests = _editor_tests(toolchain, tmp_path, nunit)
    runner = toolchain.compile(tmp_path / "TestRunner.exe", [], library=False, text=TEST_RUNNER)
    ran = _run([toolchain.mono, str(runner), str(tests)], timeout=60, cwd=tmp_path)
    print(ran.stdout)
    want = _editor_test_count()
    assert want >= 40
    assert ran.returncode == 0 and ran.stdout.strip().splitlines()[-1] == f"{want} passed, 0 failed", \
        ran.stdout + ran.stderr
    console = shutil.which("nunit-console")
    if nunit == "nunit" and console:
        ran = _run([console, str(tests), "-nologo", "-noshadow", f"-xml={tmp_path / 'results.xml'}"], timeout=120,
                   cwd=tmp_path)
        print(ran.stdout)
        assert ran.returncode == 0, ran.stdout + ran.stderr
        assert re.search(rf"Tests run: {want}, Errors: 0, Failures: 0", ran.stdout), ran.stdout


# --- C# stand-ins, written to tmp by the tests above ------------------------------------------------

UNITYENGINE_STAND_INS = r"""// Stand-ins for the UnityEngine members the components and the chess sample use
// (Transform is translation-only, Quaternion carries nothing; a component and its transform
// share a GameObject).
using System;

namespace UnityEngine
{
    public class Object
    {
        public string name { get; set; }
    }

    public class Component : Object
    {
        internal GameObject _gameObject;
        public GameObject gameObject { get { return _gameObject ?? new GameObject(this as Transform ?? new Transform(), this); } }
        public Transform transform { get { return this as Transform ?? gameObject.transform; } }
    }

    public class Behaviour : Component
    {
        public bool enabled { get; set; }
    }

    public class MonoBehaviour : Behaviour { }

    public class Transform : Component
    {
        public Vector3 position { get; set; }
        public Quaternion rotation { get; set; }
        public Vector3 up { get { return Vector3.up; } }
        public Vector3 right { get { return Vector3.right; } }
        public Vector3 forward { get { return Vector3.forward; } }
        public Vector3 lossyScale { get { return Vector3.one; } }
        public Vector3 InverseTransformPoint(Vector3 position) { return position - this.position; }
        public Vector3 TransformPoint(Vector3 position) { return position + this.position; }
        public Vector3 TransformVector(Vector3 vector) { return vector; }
        public void SetPositionAndRotation(Vector3 position, Quaternion rotation) { this.position = position; this.rotation = rotation; }
    }

    public sealed class GameObject : Object
    {
        private readonly Transform _transform;
        public GameObject() : this(new Transform(), null) { }
        internal GameObject(Transform transform, Component component)
        {
            _transform = transform;
            transform._gameObject = this;
            if (component != null) component._gameObject = this;
            activeSelf = true;  // as Unity makes them
        }
        public Transform transform { get { return _transform; } }
        public bool activeSelf { get; private set; }
        public void SetActive(bool value) { activeSelf = value; }
    }

    public sealed class TextMesh : Component
    {
        public string text { get; set; }
    }

    public struct Vector3
    {
        public float x, y, z;
        public Vector3(float x, float y, float z) { this.x = x; this.y = y; this.z = z; }
        public static Vector3 zero { get { return new Vector3(0f, 0f, 0f); } }
        public static Vector3 one { get { return new Vector3(1f, 1f, 1f); } }
        public static Vector3 up { get { return new Vector3(0f, 1f, 0f); } }
        public static Vector3 right { get { return new Vector3(1f, 0f, 0f); } }
        public static Vector3 forward { get { return new Vector3(0f, 0f, 1f); } }
        public float magnitude { get { return (float)Math.Sqrt(x * x + y * y + z * z); } }
        public Vector3 normalized { get { float m = magnitude; return m > 1e-5f ? this / m : zero; } }
        public static Vector3 operator +(Vector3 a, Vector3 b) { return new Vector3(a.x + b.x, a.y + b.y, a.z + b.z); }
        public static Vector3 operator -(Vector3 a, Vector3 b) { return new Vector3(a.x - b.x, a.y - b.y, a.z - b.z); }
        public static Vector3 operator -(Vector3 a) { return new Vector3(-a.x, -a.y, -a.z); }
        public static Vector3 operator *(Vector3 a, float d) { return new Vector3(a.x * d, a.y * d, a.z * d); }
        public static Vector3 operator *(float d, Vector3 a) { return a * d; }
        public static Vector3 operator /(Vector3 a, float d) { return new Vector3(a.x / d, a.y / d, a.z / d); }
        public static float Dot(Vector3 a, Vector3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
        public static Vector3 Cross(Vector3 a, Vector3 b)
        {
            return new Vector3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
        }
        public override string ToString() { return "(" + x + ", " + y + ", " + z + ")"; }
    }

    public struct Quaternion
    {
        public static Quaternion identity { get { return new Quaternion(); } }
        public static Quaternion LookRotation(Vector3 forward, Vector3 upwards) { return identity; }
    }

    public struct Color
    {
        public float r, g, b, a;
        public Color(float r, float g, float b, float a) { this.r = r; this.g = g; this.b = b; this.a = a; }
        public static Color red { get { return new Color(1f, 0f, 0f, 1f); } }
        public static Color green { get { return new Color(0f, 1f, 0f, 1f); } }
        public static Color blue { get { return new Color(0f, 0f, 1f, 1f); } }
    }

    public static class Mathf
    {
        public static float Min(float a, float b) { return a < b ? a : b; }
        public static float Max(float a, float b) { return a > b ? a : b; }
        public static float Abs(float f) { return Math.Abs(f); }
    }

    public static class Time
    {
        public static float deltaTime { get { return 1f / 90f; } }
        public static float unscaledDeltaTime { get { return 1f / 90f; } }
    }

    public static class Debug
    {
        public static void Log(object message) { Console.Error.WriteLine(message); }
        public static void LogWarning(object message) { Console.Error.WriteLine("warning: " + message); }
        public static void LogError(object message) { Console.Error.WriteLine("error: " + message); }
    }

    public static class Gizmos
    {
        public static Color color { get; set; }
        public static void DrawLine(Vector3 from, Vector3 to) { }
    }

    public abstract class PropertyAttribute : Attribute { }

    [AttributeUsage(AttributeTargets.Field, AllowMultiple = true)]
    public sealed class HeaderAttribute : PropertyAttribute
    {
        public readonly string header;
        public HeaderAttribute(string header) { this.header = header; }
    }

    [AttributeUsage(AttributeTargets.Field, AllowMultiple = true)]
    public sealed class TooltipAttribute : PropertyAttribute
    {
        public readonly string tooltip;
        public TooltipAttribute(string tooltip) { this.tooltip = tooltip; }
    }

    [AttributeUsage(AttributeTargets.Field)]
    public sealed class RangeAttribute : PropertyAttribute
    {
        public readonly float min, max;
        public RangeAttribute(float min, float max) { this.min = min; this.max = max; }
    }

    [AttributeUsage(AttributeTargets.Class)]
    public sealed class AddComponentMenu : Attribute
    {
        public AddComponentMenu(string menuName) { }
    }

    [AttributeUsage(AttributeTargets.Class)]
    public sealed class DefaultExecutionOrder : Attribute
    {
        public DefaultExecutionOrder(int order) { }
    }

    [AttributeUsage(AttributeTargets.Method, AllowMultiple = true)]
    public sealed class ContextMenu : Attribute
    {
        public ContextMenu(string itemName) { }
    }
}

namespace UnityEngine.Events
{
    public delegate void UnityAction();

    public class UnityEvent
    {
        private UnityAction _listeners;
        public void AddListener(UnityAction call) { _listeners += call; }
        public void RemoveListener(UnityAction call) { _listeners -= call; }
        public void Invoke() { var h = _listeners; if (h != null) h(); }
    }
}
"""


COMPONENTS_SMOKE = r"""// The components on the stand-in UnityEngine: their defaults, the table frame conversion (an
// unrotated table origin: what the stand-in Transform can do), the calibration's captures; the
// adapter fed server messages with its LateUpdate called as Unity calls it (the world frame is
// the table frame: world (x, h, y) is table (x, y) at height h); and the chess sample on it.
using System;
using System.Reflection;
using Pihr;
using Pihr.Components;
using Pihr.Samples.TwoUserChess;
using UnityEngine;

public static class ComponentsSmoke
{
    private static int _failures;

    private static void Check(bool ok, string what)
    {
        Console.WriteLine((ok ? "PASS " : "FAIL ") + what);
        if (!ok) _failures++;
    }

    private static bool Near(Vector3 a, Vector3 b) { return (a - b).magnitude < 1e-6f; }

    private static bool Near(Vec3 a, Vec3 b) { return Vec3.Distance(a, b) < 1e-6; }

    /// <summary>Within 10 µm: single-precision sums of a few positions.</summary>
    private static bool Close(Vector3 a, Vector3 b) { return (a - b).magnitude < 1e-5f; }

    /// <summary>A private Unity message (LateUpdate, OnEnable), called as Unity calls it.</summary>
    private static void Call(object behaviour, string message)
    {
        behaviour.GetType().GetMethod(message, BindingFlags.Instance | BindingFlags.NonPublic).Invoke(behaviour, null);
    }

    private static SceneBinding Piece(string id, float x, float y)
    {
        var t = new GameObject().transform;
        t.position = new Vector3(x, 0.02f, y);  // 2 cm above the table
        return new SceneBinding { id = id, transform = t };
    }

    /// <summary>u2 in <paramref name="phase"/> with its virtual hand at (x, y); u1 in <paramref name="mine"/>,
    /// its real hand at (1, 0.2) carrying the offset (ox, oy).</summary>
    private static StateMessage State(string phase, double x, double y, bool connected = true, string mine = "idle",
                                      double ox = 0, double oy = 0)
    {
        var s = new StateMessage();
        s.Objects["wQd1"] = new Vec3(0.94, 0.58, 0);
        s.Objects["bPe7"] = new Vec3(1.06, 1.3, 0);
        s.Users["u1"] = new UserStatus { Phase = mine, Connected = true, HandReal = new Vec3(1, 0.2, 0), HandVirtual = new Vec3(1 + ox, 0.2 + oy, 0) };
        s.Users["u2"] = new UserStatus { Phase = phase, Connected = connected, HandReal = new Vec3(x, y, 0), HandVirtual = new Vec3(x, y, 0) };
        return s;
    }

    private static PlanMessage Plan(string phase, Vec3 physical, Vec3 shown, Vec3 originReal, Vec3 originVirtual)
    {
        return new PlanMessage { Phase = phase, Object = "wQd1", Prop = "R1", PhysicalTarget = physical, VirtualTarget = shown,
                                 OriginReal = originReal, OriginVirtual = originVirtual, WarpOriginReal = originReal,
                                 WarpOriginVirtual = originVirtual, Reset = false, ResetPoint = new Vec3(1.95, 0.05, 0) };
    }

    private static SessionDoneMessage Done()
    {
        var d = new SessionDoneMessage { Participant = "P07", EndedAt = "2026-12-16T18:04:05+00:00", CompletionTimeS = 312.25, ResetRate = 0.2 };
        d.Users["u1"] = new UserFigures { Moves = 9, Redirections = 18, Resets = 4, ResetRate = 4.0 / 18.0, HandDistanceM = 21.5 };
        d.Users["u2"] = new UserFigures { Moves = 8, Redirections = 16, Resets = 3, ResetRate = 0.1875, HandDistanceM = 19.0 };
        return d;
    }

    /// <summary>The adapter in a session, fed its frames (no server: its connection never opens), and the sample.</summary>
    private static void Session()
    {
        var a = new HartAdapter { serverUrl = "ws://127.0.0.1:9/ws", user = "u1", token = "t0k3n", otherHandEasing = 0f };
        a.realHand = new GameObject().transform;
        a.virtualHand = new GameObject().transform;
        SceneBinding queen = Piece("wQd1", 0.94f, 0.58f), pawn = Piece("bPe7", 1.06f, 1.3f), knight = Piece("bNg8", 1.3f, 1.42f);
        a.virtualObjects = new[] { queen, pawn, knight };
        int over = 0;
        SessionDoneMessage heard = null;
        a.onSessionDone.AddListener(() => over++);
        a.SessionDone += d => heard = d;
        var view = new ChessStudyView { adapter = a, partnerHand = new GameObject(), sessionOverPanel = new GameObject(),
                                        summaryText = new TextMesh() };
        Call(view, "OnEnable");
        Check(!view.sessionOverPanel.activeSelf, "sample: no session over panel before session_done");
        a.Connect();
        Client c = a.Client;
        try
        {
            c.Handle(State("reaching", 1.0, 1.2));
            Check(!knight.transform.gameObject.activeSelf && queen.transform.gameObject.activeSelf,
                  "a piece the state no longer lists (captured) is hidden, the others not");

            // u1 picks the queen: real hand on the prop R1, virtual hand on the piece
            c.Handle(Plan("pick", new Vec3(0.3, 0.75, 0), new Vec3(0.94, 0.58, 0), new Vec3(1, 0.2, 0), new Vec3(1, 0.2, 0)));
            a.realHand.position = new Vector3(0.3f, 0.03f, 0.75f);
            Call(a, "LateUpdate");
            Check(Close(a.virtualHand.position, new Vector3(0.94f, 0.03f, 0.58f)), "the virtual hand on the piece");
            a.NotifyGrabbed();
            Call(a, "LateUpdate");
            a.realHand.position = new Vector3(0.5f, 0.13f, 0.85f);
            Call(a, "LateUpdate");
            Check(Close(queen.transform.position, new Vector3(1.14f, 0.12f, 0.68f)),
                  "the piece in hand moves with the virtual hand: " + queen.transform.position);
            c.Handle(State("reaching", 1.0, 1.2, true, "holding", 0.64, -0.17));
            Check(Close(queen.transform.position, new Vector3(1.14f, 0.12f, 0.68f)), "a state leaves the piece in hand where it is");
            c.Handle(Plan("place", new Vec3(0.5, 0.9, 0), new Vec3(0.94, 0.82, 0), new Vec3(0.3, 0.75, 0), new Vec3(0.94, 0.58, 0)));
            Call(a, "LateUpdate");
            a.NotifyPlaced();
            Call(a, "LateUpdate");
            Check(Close(queen.transform.position, new Vector3(0.94f, 0.02f, 0.82f)),
                  "placed: at the place plan's virtual target, at its height above the table: " + queen.transform.position);

            // u2 grabs the pawn (its virtual hand on it), carries it, places it
            c.Handle(State("holding", 1.05, 1.29));
            Call(a, "LateUpdate");
            Call(view, "LateUpdate");
            Vector3 hand;
            Check(a.TryGetVirtualHand("u2", out hand) && Close(hand, new Vector3(1.05f, 0.05f, 1.29f)),
                  "the partner's hand from the state, Other Hand Height above the table");
            Check(view.Partner == "u2" && view.partnerHand.activeSelf && Close(view.partnerHand.transform.position, hand),
                  "sample: the partner's hand shown there");
            c.Handle(State("carrying", 1.25, 1.09));
            Call(a, "LateUpdate");
            Check(Close(pawn.transform.position, new Vector3(1.26f, 0.02f, 1.1f)), "the partner's piece moves with its hand");
            StateMessage placed = State("returning", 1.25, 1.09);
            placed.Objects["bPe7"] = new Vec3(1.3, 1.06, 0);
            c.Handle(placed);
            Call(a, "LateUpdate");
            Check(Close(pawn.transform.position, new Vector3(1.3f, 0.02f, 1.06f)), "the partner's piece placed where the state says");

            a.otherHandEasing = 0.05f;  // eased: one frame (1/90 s) goes 1 − e^(−(1/90)/0.05) of the way
            c.Handle(State("returning", 1.55, 1.09));
            Call(a, "LateUpdate");
            double part = 1.0 - Math.Exp(-(1.0 / 90.0) / 0.05);
            Check(a.TryGetVirtualHand("u2", out hand) && Math.Abs(hand.x - (1.25 + 0.3 * part)) < 1e-5,
                  "the partner's hand eased to the frame rate: " + hand);
            c.Handle(State("idle", 1.55, 1.09, false));
            Call(view, "LateUpdate");
            Check(!view.partnerHand.activeSelf, "sample: the partner's hand hidden while the partner is not connected");

            c.Handle(Done());
            c.Handle(Done());  // sent again on a reconnection
            Check(over == 1 && heard != null && a.Done.Participant == "P07", "session_done: raised once, its figures in Done");
            Check(view.sessionOverPanel.activeSelf && view.summaryText.text.StartsWith("Session over (P07)") &&
                  view.summaryText.text.Contains("u2: 8 moves, 3 resets in 16 redirections, hand 19.00 m"),
                  "sample: the session over panel, with the figures: " + view.summaryText.text.Replace("\n", " | "));
        }
        finally
        {
            a.Disconnect();
        }
    }

    public static int Main()
    {
        var adapter = new HartAdapter();
        Check(adapter.serverUrl == "ws://127.0.0.1:8765/ws" && adapter.user == "u1" && adapter.applyWarp &&
              adapter.poseRateHz == 90f && adapter.Client == null, "adapter defaults, no client before Connect");
        adapter.NotifyGrabbed();
        adapter.NotifyPlaced();
        adapter.NotifyResetDone();
        adapter.Disconnect();
        Check(Near(adapter.WorldToTable(new Vector3(1f, 2f, 3f)), new Vec3(1, 3, 2)), "world → table: [ux, uz, uy]");
        Check(Near(adapter.TableToWorld(new Vec3(1, 3, 2), 0.5f), new Vector3(1f, 2.5f, 3f)), "table → world, with a height");
        Check(Near(adapter.TableVectorToWorld(new Vec3(0.25, 0.5, 0)), new Vector3(0.25f, 0f, 0.5f)), "an offset → world");
        adapter.tableOrigin = new GameObject().transform;
        adapter.tableOrigin.position = new Vector3(10f, 0.75f, 20f);
        Check(Near(adapter.WorldToTable(new Vector3(11f, 2.75f, 23f)), new Vec3(1, 3, 2)), "world → table through the table origin");
        Check(Near(adapter.TableToWorld(new Vec3(1, 3, 0), 0f), new Vector3(11f, 0.75f, 23f)), "table → world through the table origin");

        var calibration = new TableCalibration();
        calibration.tableOrigin = new GameObject().transform;
        calibration.trackedPoint = new GameObject().transform;
        Check(!calibration.Apply(), "no captures: nothing applied");
        calibration.trackedPoint.position = new Vector3(1f, 0.7f, 2f);
        calibration.CaptureCorner();
        calibration.trackedPoint.position = new Vector3(1.8f, 0.7f, 2f);
        calibration.CaptureXEdge();
        calibration.trackedPoint.position = new Vector3(1.1f, 0.7f, 2.6f);
        calibration.CaptureYEdge();  // applies: the third capture
        Check(Near(calibration.tableOrigin.position, new Vector3(1f, 0.7f, 2f)), "calibrated: the table origin on the corner");
        Session();
        Console.WriteLine(_failures == 0 ? "ok" : _failures + " failed");
        return _failures == 0 ? 0 : 1;
    }
}
"""


NUNIT_STAND_INS = r"""// Stand-ins for the NUnit attributes and asserts the editor tests use (Unity's Test Framework
// ships NUnit 3; this machine may have none).
using System;

namespace NUnit.Framework
{
    [AttributeUsage(AttributeTargets.Class)]
    public sealed class TestFixtureAttribute : Attribute { }

    [AttributeUsage(AttributeTargets.Method)]
    public sealed class TestAttribute : Attribute { }

    [AttributeUsage(AttributeTargets.Method, AllowMultiple = true)]
    public sealed class TestCaseAttribute : Attribute
    {
        public readonly object[] Arguments;
        public TestCaseAttribute(params object[] arguments) { Arguments = arguments; }
    }

    [AttributeUsage(AttributeTargets.Method)]
    public sealed class SetUpAttribute : Attribute { }

    public delegate void TestDelegate();

    public sealed class AssertionException : Exception
    {
        public AssertionException(string message) : base(message) { }
    }

    public static class Assert
    {
        private static void Fail(string message, string user)
        {
            throw new AssertionException(string.IsNullOrEmpty(user) ? message : user + ": " + message);
        }

        public static void Fail(string message) { Fail(message, null); }

        public static void IsTrue(bool condition, string message = null) { if (!condition) Fail("expected true", message); }

        public static void IsFalse(bool condition, string message = null) { if (condition) Fail("expected false", message); }

        public static void IsNull(object anObject, string message = null) { if (anObject != null) Fail("expected null, got " + anObject, message); }

        public static void IsNotNull(object anObject, string message = null) { if (anObject == null) Fail("expected not null", message); }

        public static void AreEqual(double expected, double actual, double delta, string message = null)
        {
            if (double.IsInfinity(expected) ? expected != actual : !(Math.Abs(expected - actual) <= delta))
                Fail("expected " + expected.ToString("R") + " ± " + delta + ", got " + actual.ToString("R"), message);
        }

        public static void AreEqual(object expected, object actual, string message = null)
        {
            bool same = Equals(expected, actual) ||
                        (expected is IConvertible && actual is IConvertible && !(expected is string) && !(actual is string) &&
                         !(expected is bool) && !(actual is bool) &&
                         Convert.ToDouble(expected) == Convert.ToDouble(actual));
            if (!same)
                Fail("expected " + (expected ?? "null") + ", got " + (actual ?? "null"), message);
        }

        public static void IsInstanceOf<T>(object actual, string message = null)
        {
            if (!(actual is T)) Fail("expected an instance of " + typeof(T).Name + ", got " + (actual == null ? "null" : actual.GetType().Name), message);
        }

        public static T Throws<T>(TestDelegate code, string message = null) where T : Exception
        {
            try
            {
                code();
            }
            catch (Exception e)
            {
                if (e.GetType() == typeof(T))
                    return (T)e;
                Fail("expected " + typeof(T).Name + ", got " + e.GetType().Name + ": " + e.Message, message);
            }
            Fail("expected " + typeof(T).Name + ", nothing thrown", message);
            return null;
        }
    }
}
"""


SAMPLES_DRIVER = r"""// Prints MessageTests.Samples(), one line per message: "client " or "server ", then its frame.
using System;
using Pihr;
using Pihr.Tests;

public static class PrintSamples
{
    public static int Main()
    {
        foreach (Message m in MessageTests.Samples())
            Console.WriteLine((m.FromClient ? "client " : "server ") + m.ToJson());
        return 0;
    }
}
"""


TEST_RUNNER = r"""// Runs the NUnit tests of one assembly by reflection ([Test], [TestCase], [SetUp]), whichever
// NUnit the assembly was built against; one line per test, then "N passed, N failed".
using System;
using System.Collections.Generic;
using System.Collections.ObjectModel;
using System.Globalization;
using System.Linq;
using System.Reflection;

public static class TestRunner
{
    private static bool Has(MemberInfo m, string attribute)
    {
        return m.GetCustomAttributesData().Any(a => a.AttributeType.Name == attribute);
    }

    private static object[] Arguments(CustomAttributeData a, MethodInfo m)
    {
        var values = new List<object>();
        foreach (CustomAttributeTypedArgument arg in a.ConstructorArguments)
        {
            var many = arg.Value as ReadOnlyCollection<CustomAttributeTypedArgument>;
            if (many != null && a.ConstructorArguments.Count == 1)
                values.AddRange(many.Select(x => x.Value));
            else
                values.Add(arg.Value);
        }
        ParameterInfo[] ps = m.GetParameters();
        if (values.Count != ps.Length)
            throw new ArgumentException(values.Count + " arguments for " + ps.Length + " parameters");
        for (int i = 0; i < ps.Length; i++)
            if (values[i] != null && !ps[i].ParameterType.IsInstanceOfType(values[i]))
                values[i] = Convert.ChangeType(values[i], ps[i].ParameterType, CultureInfo.InvariantCulture);
        return values.ToArray();
    }

    private static string Show(object o)
    {
        if (o == null) return "null";
        if (o is string) return "\"" + o + "\"";
        var f = o as IFormattable;
        return f != null ? f.ToString(null, CultureInfo.InvariantCulture) : o.ToString();
    }

    public static int Main(string[] args)
    {
        Assembly assembly = Assembly.LoadFrom(args[0]);
        int passed = 0, failed = 0;
        const BindingFlags Public = BindingFlags.Public | BindingFlags.Instance;
        foreach (Type t in assembly.GetTypes().Where(t => t.IsClass && t.IsPublic && !t.IsAbstract).OrderBy(t => t.FullName))
        {
            MethodInfo[] setUps = t.GetMethods(Public).Where(m => Has(m, "SetUpAttribute")).ToArray();
            foreach (MethodInfo m in t.GetMethods(Public).Where(m => Has(m, "TestAttribute") || Has(m, "TestCaseAttribute"))
                                      .OrderBy(m => m.Name))
            {
                var cases = new List<CustomAttributeData>(m.GetCustomAttributesData().Where(a => a.AttributeType.Name == "TestCaseAttribute"));
                if (Has(m, "TestAttribute") || cases.Count == 0)
                    cases.Insert(0, null);
                foreach (CustomAttributeData c in cases)
                {
                    string name = t.FullName + "." + m.Name;
                    try
                    {
                        object[] values = c == null ? new object[0] : Arguments(c, m);
                        if (values.Length > 0)
                            name += "(" + string.Join(", ", values.Select(Show)) + ")";
                        object fixture = Activator.CreateInstance(t);
                        foreach (MethodInfo s in setUps)
                            s.Invoke(fixture, null);
                        m.Invoke(fixture, values);
                        passed++;
                        Console.WriteLine("PASS " + name);
                    }
                    catch (Exception e)
                    {
                        Exception inner = e is TargetInvocationException && e.InnerException != null ? e.InnerException : e;
                        failed++;
                        Console.WriteLine("FAIL " + name + ": " + inner.GetType().Name + ": " + inner.Message.Replace("\n", " "));
                    }
                }
            }
        }
        Console.WriteLine(passed + " passed, " + failed + " failed");
        return failed == 0 && passed > 0 ? 0 : 1;
    }
}
"""
