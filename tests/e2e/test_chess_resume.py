"""A chess game survives SIGKILL: ``pihr serve --mode free`` on a ``[game]`` scene, two users over real
WebSockets, the server killed mid-castling (the king down, the rook still to move) after an en passant and a
promotion, and started on the same ``--db``; the users reconnect and the game goes on where it stood: the
position, the castling's rook still pending, the pawn taken en passant off the table, the promoted pawn a
queen on its square under its own id (docs/design.md §10). The snapshot round trip at more points is in
tests/session/test_chess_game.py. And the live view, in a real headless Chromium, shows the game: the board,
whose move, the last move, a castling's rook, the result."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import chess
import pytest
from websockets.sync.client import connect

from pihr.server.scenes.chess import chess_free_scene
from pihr.server.scenes.scene_file import dump_scene
from pihr.server.sync.build import build_sync
from tests.support import REPO
from tests.support.crashes import free_port, get
from tests.support.servers import ADMIN_TOKEN, served_in_thread

FEN = "r3k3/1P6/8/8/3p4/8/4P3/R3K2R w KQq - 0 1"
"""White may castle, e2-e4 lets black's d4 pawn take en passant, b7 promotes."""
TOKENS = {"u1": "token-u1-chess-0123456789", "u2": "token-u2-chess-0123456789"}
WAIT_S = 60.0
"""A bound on a hang only (a loaded machine is slow): every wait ends as soon as its frame is there."""


class Server:
    """``pihr serve`` in a process this test starts and kills (by its own handle)."""

    def __init__(self, scene: Path, db: Path) -> None:
        self.scene, self.db, self.port = scene, db, free_port()
        self.proc: subprocess.Popen | None = None
        self.lives = 0

    def start(self) -> None:
        self.lives += 1
        out = self.db.with_name(f"serve-{self.lives}.log")  # a file, not a pipe nobody reads: it never fills
        with out.open("w") as log:  # the process keeps its own copy of the file
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "pihr.server.cli", "serve", "--scene", str(self.scene), "--mode", "free",
                 "--port", str(self.port), "--db", str(self.db), "--admin-token", ADMIN_TOKEN,
                 "--decisions", "thread"],  # decided apart, as served; no planner process to start
                cwd=REPO, stdout=log, stderr=subprocess.STDOUT, text=True,
                env={**os.environ, "PIHR_VIEWER_TOKEN": "viewer-token-of-the-chess-test"})
        deadline = time.monotonic() + WAIT_S
        while True:
            if self.proc.poll() is not None:
                raise AssertionError(f"pihr serve exited ({self.proc.returncode}): {out.read_text()}")
            assert time.monotonic() < deadline, "pihr serve did not start"
            try:
                if get(self.port, "/health")["status"] == "ok":
                    return
            except OSError:
                time.sleep(0.05)

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)


class User:
    """One user's connection: frames out, frames in (kept in order; ``expect`` reads up to the one wanted)."""

    def __init__(self, stack: ExitStack, port: int, user: str) -> None:
        self.user = user
        self.ws = stack.enter_context(connect(f"ws://127.0.0.1:{port}/ws", open_timeout=WAIT_S))
        self.send({"type": "hello", "protocol": "1.0", "user": user, "token": TOKENS[user]})
        self.welcome = self.expect("welcome")

    def send(self, frame: dict) -> None:
        self.ws.send(json.dumps(frame))

    def expect(self, kind: str, where=lambda m: True) -> dict:
        deadline = time.monotonic() + WAIT_S
        while True:
            m = json.loads(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            assert m["type"] != "error", (self.user, m)
            if m["type"] == kind and where(m):
                return m

    def state(self, where) -> dict:
        """The next ``state`` whose game holds ``where``."""
        return self.expect("state", lambda m: m.get("game") is not None and where(m["game"]))



def _follow(u: User, kind: str) -> None:
    """The ``plan`` of ``kind`` the last pick or place asked for, carried out up to its target."""
    plan = u.expect("plan", lambda m: m["phase"] == kind)
    if plan["reset"]:
        u.send({"type": "reset_done"})
        u.expect("reset_clear")


def play(u: User, piece: str, square: str, game) -> None:
    """``u`` moves ``piece`` to ``square``'s centre: pick, grab, place, placed (the state after it is left to
    the caller)."""
    u.send({"type": "pick", "object": piece})
    _follow(u, "pick")
    u.send({"type": "grabbed"})
    x, y = game.centre(chess.parse_square(square))
    u.send({"type": "place", "target": [x, y, 0.0]})
    _follow(u, "place")
    u.send({"type": "placed"})


def before_the_kill(u1: User, u2: User, game, offline: chess.Board) -> None:
    """1. e4 dxe3 (en passant) 2. b8=Q+ Ke7 3. O-O, the king down and the rook still to move."""
    for u, piece, uci in ((u1, "wPe2", "e2e4"), (u2, "bPd4", "d4e3"), (u1, "wPb7", "b7b8q"), (u2, "bKe8", "e8e7")):
        play(u, piece, uci[2:4], game)  # the promotion: a queen, as none is given
        offline.push_uci(uci)
        u.state(lambda g, n=len(offline.move_stack): g["moves"] == n)
    play(u1, "wKe1", "g1", game)
    offline.push_uci("e1g1")
    task = u1.expect("task")
    assert task["object"] == "wRh1" and task["target"][:2] == list(game.centre(chess.F1))
    u1.state(lambda g: g["pending"] is not None)


def after_the_kill(u1: User, u2: User, game, offline: chess.Board) -> None:
    """The game as it stood: the rook pending, the pawn taken en passant off the table, the promoted pawn a
    queen on b8 under its own id; then the rook, and black's rook takes that queen off the table."""
    st = u1.state(lambda g: True)
    g = st["game"]
    assert g["position"] == offline.fen() and g["last_move"] == "O-O" and g["moves"] == 5
    assert g["pending"] == {"user": "u1", "object": "wRh1", "square": "f1"} and g["to_move"] == "u1"
    assert "wPe2" not in st["objects"]  # taken en passant
    assert st["objects"]["bPd4"][:2] == list(game.centre(chess.E3))
    assert st["objects"]["wPb7"][:2] == list(game.centre(chess.B8)) and g["position"].startswith("rQ6/")
    assert st["objects"]["wKe1"][:2] == list(game.centre(chess.G1))
    play(u1, "wRh1", "f1", game)
    st = u1.state(lambda g: g["pending"] is None and g["to_move"] == "u2")
    assert st["objects"]["wRh1"][:2] == list(game.centre(chess.F1))
    play(u2, "bRa8", "b8", game)
    offline.push_uci("a8b8")
    st = u2.state(lambda g, n=len(offline.move_stack): g["moves"] == n)
    assert st["game"]["position"] == offline.fen() and st["game"]["last_move"] == "Rxb8"
    assert "wPb7" not in st["objects"] and st["objects"]["bRa8"][:2] == list(game.centre(chess.B8))
    assert len(st["objects"]) == len(offline.piece_map())


def test_a_chess_game_resumes_after_sigkill_mid_castling_after_en_passant_and_a_promotion(tmp_path):
    spec = chess_free_scene(fen=FEN)
    spec = dataclasses.replace(spec, users=tuple(dataclasses.replace(u, token=TOKENS[u.id]) for u in spec.users))
    scene = tmp_path / "chess-resume.toml"
    scene.write_text(dump_scene(spec), encoding="utf-8")
    server = Server(scene, tmp_path / "chess.db")
    offline = chess.Board(FEN)
    try:
        for life in (before_the_kill, after_the_kill):  # each on a new server process, on the same log
            server.start()
            with ExitStack() as stack:
                u1, u2 = User(stack, server.port, "u1"), User(stack, server.port, "u2")
                life(u1, u2, spec.game, offline)
                server.kill()  # SIGKILL: nothing flushed, nothing said goodbye
    finally:
        server.kill()


# --- the live view shows the game ----------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
VIEWER = "viewer-token-of-the-chess-view"


def _served_game(ucis: list[str], fen: str = chess.STARTING_FEN):
    """A SyncManager on the free chess scene from ``fen``, the moves ``ucis`` played (a castling's king only)."""
    from tests.session.test_chess_game import Clock, move

    spec = chess_free_scene(fen=fen)
    sync, _ = build_sync(spec, "cc1", "equivalent", "free")
    sync.session.config = dataclasses.replace(sync.session.config, detect_from_pose=False)
    clock = Clock()
    for uci in ucis:
        move(sync.session, uci, clock)
    return sync


@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"),
                    reason="Debian's chromium is not installed (.ci/run installs it; under CI this test never skips)")
def test_the_view_shows_the_board_whose_move_the_last_one_a_castling_and_the_result():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        errors = []
        page.on("pageerror", errors.append)
        text = lambda sel: page.locator(sel).text_content()  # noqa: E731
        # mid-castling: the king down, the rook to move
        sync = _served_game(["e2e4", "d4e3", "b7b8", "e8e7", "e1g1"], FEN)
        with served_in_thread(sync, viewer_token=VIEWER) as port:
            page.goto(f"http://127.0.0.1:{port}/view?token={VIEWER}")
            page.wait_for_function("window.pihrView && window.pihrView.game", timeout=10_000)
            assert page.locator("#game").is_visible()
            assert text("#game-turn") == "u1 to move (white)" and text("#game-last") == "O-O"
            assert text("#game-moves") == "5" and text("#game-check") == ""
            assert text("#game-pending") == "castling: u1 moves the rook wRh1 to f1"
            assert not page.locator("#game-result").is_visible()
            rows = text("#game-board").splitlines()
            assert rows[0] == "8 ♜ ♕ · · · · · ·" and rows[7] == "1 ♖ · · · · ♖ ♔ ·"  # after O-O: the rook on f1
            assert rows[8].split() == list("abcdefgh")
            assert page.locator("#table [data-kind='board']").count() == 64
            assert page.locator("#legend li[data-kind='board']").is_visible()
        # fool's mate: the result, nobody to move, the page finished
        sync = _served_game(["f2f3", "e7e5", "g2g4", "d8h4"])
        with served_in_thread(sync, viewer_token=VIEWER) as port:
            page.goto(f"http://127.0.0.1:{port}/view?token={VIEWER}")
            page.wait_for_selector("#status.finished", timeout=10_000)
            assert text("#game-result") == "result 0-1 (checkmate)" and text("#game-turn") == "game over"
            assert text("#game-last") == "Qh4#" and text("#game-check") == ""
            assert not page.locator("#game-pending").is_visible()
        # a session without a game shows none
        spec = chess_free_scene()
        plain = dataclasses.replace(spec, game=None)
        sync, _ = build_sync(plain, "cc1", "equivalent", "free")
        with served_in_thread(sync, viewer_token=VIEWER) as port:
            page.goto(f"http://127.0.0.1:{port}/view?token={VIEWER}")
            page.wait_for_function("window.pihrView !== undefined", timeout=10_000)
            assert not page.locator("#game").is_visible()
            assert page.locator("#table [data-kind='board']").count() == 0
            assert not page.locator("#legend li[data-kind='board']").is_visible()
        browser.close()
    assert errors == []
