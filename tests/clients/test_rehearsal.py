"""Rehearsing a two-user study without hardware: the mock world (one table shared by the mock users
of a process, or a table of its own in a process that learns the other users' placements from the
server), the mock hand that lands on its goals, the streamer's plan lines and its end on
``session_done``, and ``pihr track``'s several users and their tokens."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
import websockets

from pihr.clients.track import MockRoles, StatusBoard, Streamer, done_lines, print_status
from pihr.clients.trackers.mock import MockConfig, MockTracker, MockWorld, hand_serial, prop_serial
from pihr.protocol import Phase, PlanMsg, SessionDoneMsg, StateMsg, UserFigures, UserStatus, Welcome, parse_client
from pihr.server.cli import main
from pihr.server.scenes.scenario import generate
from pihr.server.sync.manager import public_scene

SPEC = generate("two-user", 0, 2)
START = {p.id: np.asarray(p.position, dtype=float) for p in SPEC.props}
PROP = SPEC.props[0].id
SPOT = np.array([1.0, 1.0])
"""Where the tests' placements put ``PROP``."""


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _welcome(user: str) -> Welcome:
    return Welcome(protocol="1.0", user=user, scene=public_scene(SPEC),
                   thresholds={"angular_deg": 1, "translation": 1, "name": "x"})


def _state(props: dict | None = None, **users: tuple[Phase, int]) -> StateMsg:
    """A ``state``: every prop where ``props`` (else where it started), and each user's (phase, moves)."""
    where = {**START, **(props or {})}
    status = {uid: UserStatus(phase=ph, connected=True, hand_real=(0.0, 0.0, 0.0), hand_virtual=(0.0, 0.0, 0.0),
                              moves=n, resets=0, redirections=0) for uid, (ph, n) in users.items()}
    return StateMsg(props={k: (float(v[0]), float(v[1]), 0.0) for k, v in where.items()}, objects={}, users=status)


def _plan(phase: str, target, **kw) -> PlanMsg:
    base = {"phase": phase, "object": SPEC.objects[0].id, "prop": PROP, "physical_target": (*target, 0.0),
            "virtual_target": (*target, 0.0), "origin_real": (0.0, 0.0, 0.0), "origin_virtual": (0.0, 0.0, 0.0),
            "reset": False, "reset_point": (1.9, 0.1, 0.0)}
    return PlanMsg(**{**base, **kw})


def _run(mocks, clock: Clock, seconds: float, dt: float = 0.01) -> list[dict]:
    """Advance the mocks ``seconds``; the events they said."""
    events = []
    for _ in range(round(seconds / dt)):
        clock.t += dt
        for m in mocks:
            events += m.poses().events
    return events


def _reported(mock: MockTracker) -> dict[str, np.ndarray]:
    """The prop trackers in ``mock``'s next frame (table frame: the mock's tracking space here)."""
    frame = mock.poses()
    return {serial: d.position[:2] for serial, d in frame.devices.items() if serial != hand_serial(mock.user)}


def _pick_and_place(mover: MockTracker, others, clock: Clock) -> None:
    mover.observe(_plan("pick", START[PROP]))
    assert _run([mover, *others], clock, 3.0) == [{"kind": "grabbed"}] and mover.held == PROP
    mover.observe(_plan("place", SPOT))
    events = _run([mover, *others], clock, 3.0)
    assert [e["kind"] for e in events] == ["placed"] and mover.held is None


# --- one table, shared by the mock users of one process ----------------------------------------

def test_a_prop_u1_places_is_where_u2s_mock_reports_it_and_an_old_state_does_not_move_it_back():
    clock, world = Clock(), MockWorld()
    u1, u2 = (MockTracker(u, MockConfig(speed=2.0, dwell=0.0), clock=clock, world=world) for u in ("u1", "u2"))
    for m in (u1, u2):
        m.observe(_welcome(m.user))
        m.observe(_state(u1=(Phase.IDLE, 0), u2=(Phase.IDLE, 0)))
    assert np.allclose(_reported(u2)[prop_serial(PROP)], START[PROP])
    _pick_and_place(u1, [u2], clock)
    for m in (u1, u2):  # one table: both report it where u1's hand put it
        assert np.allclose(_reported(m)[prop_serial(PROP)], SPOT)
    # A state the server sent before the placement (u1 still holding) reaches u2 late: the prop stays.
    u2.observe(_state(u1=(Phase.CARRYING, 0), u2=(Phase.IDLE, 0)))
    assert np.allclose(_reported(u2)[prop_serial(PROP)], SPOT)
    # Nor does a state after it move it: no user of another process placed anything.
    u2.observe(_state({PROP: SPOT + 0.3}, u1=(Phase.RETURNING, 1), u2=(Phase.IDLE, 0)))
    assert np.allclose(_reported(u1)[prop_serial(PROP)], SPOT) and np.allclose(world.props[PROP][:2], SPOT)


def test_a_prop_the_server_moved_while_a_local_user_holds_it_stays_in_the_hand():
    clock, world = Clock(), MockWorld()
    u1 = MockTracker("u1", MockConfig(speed=2.0, dwell=0.0), clock=clock, world=world)
    u1.observe(_welcome("u1"))
    u1.observe(_state(u1=(Phase.IDLE, 0), u2=(Phase.IDLE, 0)))
    u1.observe(_plan("pick", START[PROP]))
    _run([u1], clock, 3.0)
    assert u1.held == PROP
    # u2 (another process) placed something: the state is read, but not for the prop in u1's hand
    other = SPEC.props[1].id
    u1.observe(_state({PROP: SPOT, other: SPOT + 0.2}, u1=(Phase.HOLDING, 0), u2=(Phase.RETURNING, 1)))
    seen = _reported(u1)
    assert np.allclose(seen[prop_serial(PROP)], u1.hand[:2]) and np.allclose(seen[prop_serial(other)], SPOT + 0.2)


# --- a table of its own: the two-process layout ---------------------------------------------------

def test_a_mock_alone_reports_the_other_users_placement_from_the_state_not_its_initial_copy():
    clock = Clock()
    u1 = MockTracker("u1", MockConfig(dwell=0.0), clock=clock)  # props reported; u2 is another process
    u1.observe(_welcome("u1"))
    assert _reported(u1) == {}  # the welcome's scene is the file's: nothing reported before a state
    u1.observe(_state(u1=(Phase.IDLE, 0), u2=(Phase.REACHING, 0)))
    assert np.allclose(_reported(u1)[prop_serial(PROP)], START[PROP])
    # u2 holds a prop: no prop is reported (one in flight when u2's placement lands would undo it)
    u1.observe(_state(u1=(Phase.IDLE, 0), u2=(Phase.HOLDING, 0)))
    assert _reported(u1) == {}
    u1.observe(_state(u1=(Phase.IDLE, 0), u2=(Phase.CARRYING, 0)))
    assert _reported(u1) == {}
    # u2 placed it: the state says where, and that is what u1's mock reports from now on
    u1.observe(_state({PROP: SPOT}, u1=(Phase.IDLE, 0), u2=(Phase.RETURNING, 1)))
    seen = _reported(u1)
    assert np.allclose(seen[prop_serial(PROP)], SPOT)
    assert all(np.allclose(seen[prop_serial(p)], START[p]) for p in START if p != PROP)
    # its own user's placement is reported where its hand put it, an older state notwithstanding
    u1.observe(_plan("pick", SPOT))
    _run([u1], clock, 3.0)
    u1.observe(_plan("place", START[PROP]))
    _run([u1], clock, 3.0)
    u1.observe(_state({PROP: SPOT}, u1=(Phase.CARRYING, 0), u2=(Phase.IDLE, 1)))
    assert np.allclose(_reported(u1)[prop_serial(PROP)], START[PROP])


def test_a_new_connection_reads_the_table_from_the_next_state_again():
    clock = Clock()
    u1 = MockTracker("u1", MockConfig(dwell=0.0), clock=clock)
    u1.observe(_welcome("u1"))
    u1.observe(_state(u1=(Phase.IDLE, 0), u2=(Phase.IDLE, 0)))
    assert prop_serial(PROP) in _reported(u1)
    u1.observe(_welcome("u1"))  # reconnected (a restarted server, say)
    assert _reported(u1) == {}
    u1.observe(_state({PROP: SPOT}, u1=(Phase.IDLE, 0), u2=(Phase.IDLE, 0)))
    assert np.allclose(_reported(u1)[prop_serial(PROP)], SPOT)


# --- the mock hand on its goals --------------------------------------------------------------------

def test_a_settling_hand_is_on_its_goal_or_beyond_the_radius_and_never_skips_a_goal():
    target = np.array([1.0, 1.0])

    def distances(settle: float) -> list[float]:
        clock = Clock()
        m = MockTracker("u1", MockConfig(speed=1.0, dwell=0.0, settle_radius=settle), clock=clock)
        m.observe(_welcome("u1"))
        m.observe(_plan("pick", target))
        out = []
        for _ in range(300):
            clock.t += 1 / 120
            out.append(float(np.linalg.norm(m.poses().devices[hand_serial("u1")].position[:2] - target)))
        return out

    settled = distances(0.06)
    assert settled[-1] == 0.0 and all(d == 0.0 or d > 0.06 for d in settled)
    assert any(0.0 < d <= 0.06 for d in distances(0.0))  # without it, the hand glides in
    # however fast: a frame on the reset point, then the reset_done, then a frame on the prop
    clock = Clock()
    m = MockTracker("u1", MockConfig(speed=1000.0, dwell=0.0, settle_radius=0.06), clock=clock)
    m.observe(_welcome("u1"))
    m.observe(_plan("pick", target, reset=True, reset_point=(1.9, 0.1, 0.0)))
    frames = []
    for _ in range(10):
        clock.t += 1 / 120
        f = m.poses()
        frames.append((tuple(np.round(f.devices[hand_serial("u1")].position[:2], 9)), [e["kind"] for e in f.events]))
    at_reset = frames.index(((1.9, 0.1), []))
    at_prop = next(i for i, (h, _) in enumerate(frames) if h == (1.0, 1.0))
    done = next(i for i, (_, ev) in enumerate(frames) if "reset_done" in ev)
    grabbed = next(i for i, (_, ev) in enumerate(frames) if "grabbed" in ev)
    assert at_reset < done <= at_prop < grabbed


# --- the streamer: plan lines, session_done ---------------------------------------------------------

def _done_msg() -> SessionDoneMsg:
    return SessionDoneMsg(participant="P07", ended_at="2026-01-02T03:04:05+00:00", completion_time_s=83.25,
                          reset_rate=0.25, users={
                              "u1": UserFigures(moves=3, redirections=6, resets=2, reset_rate=1 / 3,
                                                hand_distance_m=4.567),
                              "u2": UserFigures(moves=1, redirections=2, resets=0, reset_rate=0.0,
                                                hand_distance_m=1.0)})


def test_the_plain_output_has_a_line_per_plan_and_the_session_done_summary_per_user(capsys):
    lines: list[str] = []
    s = Streamer("", "u1", "t", MockTracker("u1"), MockRoles(), status=lines.append)
    s._handle(_plan("pick", (0.5, 0.5)))
    s._handle(_plan("place", (1.0, 1.0), prop="R9", reset=True))
    assert [ln.strip() for ln in lines] == [f"u1: plan pick {SPEC.objects[0].id} with prop {PROP}, reset no",
                                            f"u1: plan place {SPEC.objects[0].id} with prop R9, reset yes"]
    for text in lines + ["\ru1 | seq 1 | the status line, redrawn on a terminal only   "]:
        print_status(text)  # capsys: not a terminal
    assert capsys.readouterr().out.splitlines() == [ln.strip() for ln in lines]
    s._handle(_done_msg())
    assert s.done == _done_msg() and s.phase == "session done"
    assert done_lines(s.done) == [
        "session done for participant P07 at 2026-01-02T03:04:05+00:00: 4 moves in 83.2 s, reset rate 0.25",
        "  u1: 3 moves, 6 redirections, 2 resets (reset rate 0.33), hand 4.57 m",
        "  u2: 1 moves, 2 redirections, 0 resets (reset rate 0.00), hand 1.00 m"]


def test_several_users_share_one_status_line_and_their_own_lines_pass_through():
    out: list[str] = []
    board = StatusBoard(out.append)
    u1, u2 = board.for_user("u1"), board.for_user("u2")
    u1("\ru1 | seq 1   ")
    u2("\ru2 | seq 7   ")
    u2("\nu2: plan pick V1 with prop R1, reset no\n")
    u1("\ru1 | seq 2   ")
    assert out == ["\ru1 | seq 1   ", "\ru1 | seq 1  ‖  u2 | seq 7   ", "\nu2: plan pick V1 with prop R1, reset no\n",
                   "\ru1 | seq 2  ‖  u2 | seq 7   "]


def test_the_streamer_ends_on_session_done_and_says_bye():
    """Against a stand-in server that welcomes, then says the session is done: run() returns "done"
    (no stop, no give-up) after a hello and before nothing but a bye."""
    got: list[str] = []

    async def server(ws) -> None:
        async for frame in ws:
            msg = parse_client(frame)
            got.append(msg.type)
            if msg.type == "hello":
                await ws.send(_welcome("u1").model_dump_json())
                await ws.send(_done_msg().model_dump_json())

    async def go() -> str:
        async with websockets.serve(server, "127.0.0.1", 0) as srv:
            port = srv.sockets[0].getsockname()[1]
            s = Streamer(f"ws://127.0.0.1:{port}/ws", "u1", "t", MockTracker("u1"), MockRoles(), max_attempts=1)
            result = await asyncio.wait_for(s.run(), 20)
            assert s.done is not None and s.connections == 1
            for _ in range(200):  # the bye is read by the server's own task
                if "bye" in got:
                    break
                await asyncio.sleep(0.01)
            return result

    assert asyncio.run(go()) == "done"
    assert got[0] == "hello" and got[-1] == "bye"
    assert set(got) <= {"hello", "pose", "bye"}


# --- pihr track: several users, their tokens ------------------------------------------------------

TRACK = ["track", "--server", "ws://127.0.0.1:9/ws", "--backend", "mock", "--max-attempts", "1"]


@pytest.mark.parametrize("extra, says", [
    (["--user", "u1", "--user", "u2", "--token", "a"], "2 --user but 1 --token: give one --token per --user"),
    (["--user", "u1", "--user", "u2"], "each --user needs its token"),
    (["--user", "u1", "--user", "u1", "--token", "a", "--token", "b"], "--user u1 given twice"),
    (["--user", "u1", "--token", "a", "--speed", "0"], "--speed must be a positive number, not 0"),
    (["--user", "u1", "--token", "a", "--dwell", "-1"], "--dwell must be a number ≥ 0, not -1"),
])
def test_pihr_track_refuses_users_and_tokens_that_do_not_fit_in_one_line(extra, says, capsys):
    assert main([*TRACK, *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pihr track: ") and says in err[0], err


def test_several_users_need_the_mock(capsys):
    code = main(["track", "--server", "ws://127.0.0.1:9/ws", "--backend", "openvr", "--user", "u1", "--token", "a",
                 "--user", "u2", "--token", "b"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "several --user need --backend mock" in err[0]


def test_the_tokens_file_gives_each_users_token_or_says_which_is_wrong(tmp_path, capsys):
    good = tmp_path / "tokens.toml"
    good.write_text('u1 = "tok-1"\nu2 = "tok-2"\nu3 = "somebody else\'s"\n')
    # read: the process goes on to connect (nobody listens on port 9: it gives up, exit 1)
    assert main([*TRACK, "--user", "u2", "--user", "u1", "--tokens-file", str(good)]) == 1
    assert "gave up after 1 failed connections" in capsys.readouterr().err
    from pihr.clients.cli.track import _tokens_file
    assert _tokens_file(good, ["u2", "u1"]) == ["tok-2", "tok-1"]
    for text, says in [('u1 = "tok-1"\n', f"{tmp_path / 'bad.toml'}: u2: no token for this user"),
                       ('u1 = "tok-1"\nu2 = 7\n', f"{tmp_path / 'bad.toml'}: u2: the token must be a non-empty string"),
                       ('u1 = "tok-1\n', f"{tmp_path / 'bad.toml'}: not a TOML file")]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        assert main([*TRACK, "--user", "u1", "--user", "u2", "--tokens-file", str(bad)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"pihr track: {says}"), err
    assert main([*TRACK, "--user", "u1", "--tokens-file", str(tmp_path / "none.toml")]) == 2
    assert f"{tmp_path / 'none.toml'}: cannot be read" in capsys.readouterr().err
