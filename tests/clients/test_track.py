"""The pose streamer (pihr track) with the mock tracker against a live server, its reconnects and
give-ups, the mock tracker itself, and the OpenVR backend (without SteamVR, and on a stand-in
for the openvr module)."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from pihr.clients.track import GiveUp, MockRoles, Streamer
from pihr.clients.trackers.base import TrackerError
from pihr.clients.trackers.mock import MockConfig, MockTracker, MockWorld, hand_serial
from pihr.server.engine import make_planner
from pihr.server.scenes.scenario import generate
from pihr.server.session import Session, SessionConfig
from pihr.server.sync.manager import SyncManager
from tests.support import REPO
from tests.support.servers import serve_task


def _sync(spec, strategy="weighted"):
    session = Session(spec, make_planner("pihr", spec.thresholds), SessionConfig(strategy=strategy))
    return SyncManager(session, {u.id: f"token-{u.id}" for u in spec.users})


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _start(sync, port):
    return await serve_task(sync, port)


async def _until(pred, timeout):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.02)


FAST = dict(speed=5.0, dwell=0.03)


def test_mock_streamers_complete_a_scripted_session_through_latency_jitter_and_dropouts():
    spec = generate("two-user", 3, 3)
    sync = _sync(spec)
    world = MockWorld()
    cfg = dict(latency=0.01, jitter=0.001, dropout=0.03, dropout_frames=3, placement_noise=0.005, **FAST)
    streamers = [Streamer("", u.id, f"token-{u.id}", MockTracker(u.id, MockConfig(seed=i, **cfg), world=world),
                          MockRoles(), net_delay=0.003) for i, u in enumerate(spec.users)]

    async def main():
        port = _port()
        server, serving = await _start(sync, port)
        stop = asyncio.Event()
        for s in streamers:
            s.url = f"ws://127.0.0.1:{port}/ws"
        tasks = [asyncio.create_task(s.run(stop)) for s in streamers]
        try:
            # each ends on the server's session_done (or fails)
            await _until(lambda: all(t.done() for t in tasks) or any(t.done() and t.exception() for t in tasks), 60)
        finally:
            stop.set()
            results = await asyncio.gather(*tasks, return_exceptions=True)
            server.should_exit = True
            await serving
        return results

    results = asyncio.run(main())
    assert results == ["done", "done"]  # each stopped on the server's session_done
    s = sync.session
    assert s.done and s.metrics()["moves"] == len(spec.script)
    assert s.metrics()["resets"] > 0
    for st in streamers:
        assert st.errors == []
        assert st.skipped > 0  # dropouts: frames without a valid hand pose are not sent
        answered = sorted(st.offsets)
        # every pose answered once, in order; only the last few, in flight at the end, may go unanswered
        assert answered and answered == list(range(1, len(answered) + 1)) and len(answered) <= st.seq
    for pid, pos in world.props.items():  # the real placements won: the scene is where the props stand
        assert np.linalg.norm(s.scene.props[s.prop_index[pid]] - pos[:2]) < 0.006


def test_the_streamer_reconnects_when_the_server_comes_back_and_the_session_goes_on():
    spec = generate("two-user", 5, 2)
    sync = _sync(spec)
    world = MockWorld()
    streamers = [Streamer("", u.id, f"token-{u.id}", MockTracker(u.id, MockConfig(seed=i, **FAST), world=world),
                          MockRoles(), backoff=(0.05, 0.2)) for i, u in enumerate(spec.users)]

    async def main():
        port = _port()
        for s in streamers:
            s.url = f"ws://127.0.0.1:{port}/ws"
        server, serving = await _start(sync, port)
        stop = asyncio.Event()
        tasks = [asyncio.create_task(s.run(stop)) for s in streamers]
        await _until(lambda: sync.session.cursor >= 1, 30)
        server.should_exit = True  # the server goes away mid-session...
        await serving
        await asyncio.sleep(0.3)
        server, serving = await _start(sync, port)  # ...and comes back with its state
        await _until(lambda: all(t.done() for t in tasks), 60)  # each ends on session_done
        stop.set()
        results = await asyncio.gather(*tasks, return_exceptions=True)
        server.should_exit = True
        await serving
        return results

    assert asyncio.run(main()) == ["done", "done"]
    assert all(s.connections >= 2 for s in streamers)
    assert sync.session.metrics()["moves"] == len(spec.script)


def test_a_wrong_token_gives_up_at_once_and_no_server_gives_up_after_the_attempts():
    spec = generate("two-user", 0, 1)
    sync = _sync(spec)

    async def wrong_token():
        port = _port()
        server, serving = await _start(sync, port)
        s = Streamer(f"ws://127.0.0.1:{port}/ws", "u1", "not-the-token", MockTracker("u1"), MockRoles())
        try:
            with pytest.raises(GiveUp, match="refused u1: auth"):
                await asyncio.wait_for(s.run(), 10)
        finally:
            server.should_exit = True
            await serving
        return s.connections

    assert asyncio.run(wrong_token()) == 1

    async def nobody():
        s = Streamer(f"ws://127.0.0.1:{_port()}/ws", "u1", "t", MockTracker("u1"), MockRoles(),
                     max_attempts=3, backoff=(0.01, 0.02))
        with pytest.raises(GiveUp, match=r"gave up after 3 failed connections .*Connect"):
            await asyncio.wait_for(s.run(), 10)

    asyncio.run(nobody())


def test_openvr_without_steamvr_fails_with_one_clear_line():
    done = subprocess.run([sys.executable, "-m", "pihr.server.cli", "track", "--server", "ws://127.0.0.1:9/ws",
                           "--user", "u1", "--token", "t", "--backend", "openvr",
                           "--roles", str(REPO / "config" / "trackers" / "example-roles.toml")],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = [ln for ln in (done.stdout + done.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert "OpenVR did not start" in lines[0] and "(code " in lines[0] and "Traceback" not in lines[0]


# --- the mock tracker --------------------------------------------------------------------------

class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _welcomed(mock: MockTracker, spec):
    from pihr.protocol import Welcome
    from pihr.server.sync.manager import public_scene
    mock.observe(Welcome(protocol="1.0", user=mock.user, scene=public_scene(spec),
                         thresholds={"angular_deg": 1, "translation": 1, "name": "x"}))


def _plan(**kw):
    from pihr.protocol import PlanMsg
    base = dict(phase="pick", object="V1", prop="R1", physical_target=(1.0, 1.0, 0.0), virtual_target=(1.1, 1.0, 0.0),
                origin_real=(0.0, 0.0, 0.0), origin_virtual=(0.0, 0.0, 0.0), reset=False, reset_point=(1.9, 0.1, 0.0))
    return PlanMsg(**{**base, **kw})


def test_the_mock_hand_moves_at_its_speed_reports_late_and_drops_out_in_bursts():
    spec = generate("two-user", 0, 1)
    clock = Clock()
    mock = MockTracker("u1", MockConfig(speed=1.0, dwell=0.0, latency=0.05), clock=clock)
    _welcomed(mock, spec)
    start = np.array(spec.users[0].start_hand)
    mock.poses()
    target = np.array([1.0, 1.0])
    mock.observe(_plan(physical_target=(*target, 0.0)))
    seen = []
    for _ in range(40):
        clock.t += 0.01
        f = mock.poses()
        seen.append((f.t, f.devices[hand_serial("u1")].position[:2].copy(), mock.hand[:2].copy()))
    # the true hand moved 1 m/s toward the target; the reported one is 50 ms behind it
    direction = (target - start) / np.linalg.norm(target - start)
    t, reported, true = seen[-1]
    assert np.allclose(true, start + direction * 0.40, atol=1e-9)
    assert np.allclose(reported, start + direction * 0.35, atol=1e-9) and t == pytest.approx(0.35)
    # dropouts come in bursts of dropout_frames
    drop = MockTracker("u1", MockConfig(dropout=0.2, dropout_frames=4, seed=3), clock=clock)
    _welcomed(drop, spec)
    valid = []
    for _ in range(400):
        clock.t += 0.01
        valid.append(drop.poses().devices[hand_serial("u1")].valid)
    runs, k = [], 0
    for v in valid + [True]:
        if not v:
            k += 1
        elif k:
            runs.append(k)
            k = 0
    assert runs and all(r % 4 == 0 for r in runs)


def test_the_mock_carries_the_prop_and_puts_it_down_with_placement_noise():
    spec = generate("two-user", 0, 1)
    clock = Clock()
    mock = MockTracker("u1", MockConfig(speed=2.0, dwell=0.0, placement_noise=0.01, seed=1), clock=clock)
    _welcomed(mock, spec)
    mock.poses()
    prop = spec.props[0]
    mock.observe(_plan(prop=prop.id, physical_target=(*prop.position, 0.0)))
    events = []
    for _ in range(300):
        clock.t += 0.01
        events += mock.poses().events
    assert events == [{"kind": "grabbed"}] and mock.held == prop.id
    mock.observe(_plan(phase="place", prop=prop.id, physical_target=(1.0, 1.0, 0.0)))
    for _ in range(300):
        clock.t += 0.01
        events += mock.poses().events
    placed = events[-1]
    assert placed["kind"] == "placed" and mock.held is None
    where = np.array(placed["position"][:2])
    assert 0 < np.linalg.norm(where - [1.0, 1.0]) < 0.05  # off the planned spot by the noise
    assert np.allclose(mock.world.props[prop.id][:2], where)


# --- OpenVR, on a stand-in for the openvr module (no SteamVR here) -------------------------------

def _fake_openvr(matrices: dict[int, np.ndarray], classes: dict[int, int], serials: dict[int, str],
                 invalid: set[int], events: list):
    class OpenVRError(Exception):
        pass

    class InitError_Init_HmdNotFound(OpenVRError):
        def __init__(self):
            super().__init__("")
            self.error_value = 108

    class Pose:
        def __init__(self, m, valid):
            self.mDeviceToAbsoluteTracking = m.tolist()
            self.bPoseIsValid = valid
            self.bDeviceIsConnected = True

    class System:
        def isTrackedDeviceConnected(self, i):
            return i in classes

        def getTrackedDeviceClass(self, i):
            return classes.get(i, 0)

        def getStringTrackedDeviceProperty(self, i, prop):
            return serials[i].encode()

        def pollNextEvent(self, event):
            if not events:
                return False
            kind, index = events.pop(0)
            event.eventType, event.trackedDeviceIndex = kind, index
            return True

        def getDeviceToAbsoluteTrackingPose(self, origin, predict, poses):
            return [Pose(matrices.get(i, np.zeros((3, 4))), i not in invalid) for i in range(8)]

    fail = {"value": False}

    def init(kind):
        if fail["value"]:
            raise InitError_Init_HmdNotFound()
        return System()

    mod = SimpleNamespace(
        OpenVRError=OpenVRError, VRApplication_Background=3, VRApplication_Other=4, init=init, shutdown=lambda: None,
        k_unMaxTrackedDeviceCount=8, TrackedDeviceClass_HMD=1, TrackedDeviceClass_Controller=2,
        TrackedDeviceClass_GenericTracker=3, Prop_SerialNumber_String=1002, VREvent_TrackedDeviceActivated=100,
        VREvent_TrackedDeviceDeactivated=101, TrackingUniverseStanding=1, VREvent_t=lambda: SimpleNamespace(),
        getVRInitErrorAsEnglishDescription=lambda code: f"Hmd Not Found ({code})")
    return mod, fail


def _m34(rotvec, t):
    from scipy.spatial.transform import Rotation
    return np.hstack([Rotation.from_rotvec(rotvec).as_matrix(), np.reshape(t, (3, 1))])


def test_openvr_backend_finds_trackers_by_class_and_serial_follows_hot_plug_and_skips_invalid_poses():
    from scipy.spatial.transform import Rotation

    from pihr.clients.trackers.openvr_backend import OpenVRBackend

    matrices = {0: _m34([0, 0, 0], [0, 1.6, 0]), 1: _m34([0, np.pi, 0], [0.5, 1.0, -0.2]),
                2: _m34([0.3, 0.2, 0.1], [0.1, 0.9, 0.4]), 3: _m34([np.pi, 0, 0], [0, 0, 0]),
                5: _m34([0, 0, np.pi / 2], [1, 1, 1])}
    classes = {0: 1, 1: 3, 2: 3, 3: 2}  # HMD, two trackers, a controller
    serials = {0: "HMD", 1: "LHR-A", 2: "LHR-B", 3: "CTRL", 5: "LHR-NEW"}
    events: list = []
    mod, fail = _fake_openvr(matrices, classes, serials, invalid={2}, events=events)
    vr = OpenVRBackend(90.0, module=mod)
    frame = vr.poses()
    assert set(frame.devices) == {"LHR-A", "LHR-B", "CTRL"}  # no HMD
    assert {e["device"] for e in frame.events} == {"LHR-A", "LHR-B", "CTRL"}
    a = frame.devices["LHR-A"]
    assert a.valid and np.allclose(a.position, [0.5, 1.0, -0.2])
    q = Rotation.from_matrix(matrices[1][:, :3]).as_quat()
    assert np.allclose(a.quaternion, q) or np.allclose(a.quaternion, -q)  # a 180° turn
    assert not frame.devices["LHR-B"].valid  # OpenVR says not tracked: reported invalid, skipped upstream
    classes[5] = 3
    events += [(100, 5), (101, 1)]  # a tracker switched on, another off
    frame = vr.poses()
    assert "LHR-NEW" in frame.devices and "LHR-A" not in frame.devices
    assert {"kind": "connected", "device": "LHR-NEW"} in frame.events
    assert {"kind": "disconnected", "device": "LHR-A"} in frame.events
    fail["value"] = True
    with pytest.raises(TrackerError, match=r"OpenVR did not start: InitError_Init_HmdNotFound \(code 108\); "
                                           r"Hmd Not Found"):
        OpenVRBackend(module=mod)


def test_recorded_points_from_a_tracker_give_back_the_calibration(tmp_path):
    """pihr calibrate --record's recording on the mock tracker: a known tracking → table transform,
    jitter of 1 mm, a dropout now and then; the points recorded and fitted give it back."""
    from scipy.spatial.transform import Rotation

    from pihr.clients.calibration.fit import calibrate
    from pihr.clients.calibration.points import load_points, write_points
    from pihr.clients.calibration.record import record
    from pihr.clients.trackers.transform import Rigid

    table_from_tracking = Rigid(Rotation.from_rotvec([0.2, -1.1, 0.3]).as_matrix(), np.array([1.0, -0.3, -0.75]))
    tracking_from_table = table_from_tracking.inverse()
    spec = generate("two-user", 0, 1)
    mock = MockTracker("u1", MockConfig(jitter=0.001, dropout=0.05, seed=2), to_tracking=tracking_from_table.apply,
                       clock=Clock())
    _welcomed(mock, spec)
    points = [(0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.0, 2.0, 0.0), (2.0, 2.0, 0.0), (1.0, 1.0, 0.3)]

    def ready(i, p):  # the hand tracker is put on the point
        mock.hand = np.array(p, dtype=float)

    got = record(mock, hand_serial("u1"), points, samples=50, ready=ready, sleep=lambda s: None)
    assert all(0.0005 < spread < 0.003 for _, _, spread in got)  # the jitter, seen
    write_points(tmp_path / "points.csv", got)
    fit, rms, _ = calibrate(load_points(tmp_path / "points.csv"))
    assert rms < 0.001
    assert np.allclose(fit.rotation, table_from_tracking.rotation, atol=2e-3)
    assert np.allclose(fit.translation, table_from_tracking.translation, atol=2e-3)


def test_the_latency_benchmark_shows_the_local_warp_beating_the_last_offset(tmp_path):
    """bench/latency_error.py end to end, briefly: one move, 0 and 30 ms."""
    import json

    out = tmp_path / "lat.json"
    subprocess.run([sys.executable, str(REPO / "bench" / "latency_error.py"), "--latencies", "0", "30", "--moves",
                    "1", "--speed", "2", "--json", str(out)], check=True, timeout=180, cwd=REPO, capture_output=True)
    r0, r30 = json.loads(out.read_text())["results"]
    assert r0["moving_frames"] > 50 and r30["moving_frames"] > 50
    assert r30["last_offset"]["mean_mm"] > 2 * r0["last_offset"]["mean_mm"]  # stale offsets cost more with latency
    assert r30["local_warp"]["p95_mm"] < 0.01 < r30["last_offset"]["p95_mm"]  # the local warp does not wait
