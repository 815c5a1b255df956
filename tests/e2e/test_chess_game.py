"""Two chess bots play a whole game over real WebSockets against the server on a free chess scene
(``[game] kind = "chess"``, free mode): the game the server follows is the one their players play
offline, move for move, to its end, with the pieces where the final position has them (captures off
the table, the castling rook on its square), and both bots get ``session_done`` with the result."""

from __future__ import annotations

import asyncio
import json
import re

import chess
import pytest

from pihr.clients.chess_players import RandomPlayer
from pihr.clients.chessbot import ChessBot
from pihr.clients.netbot import play
from pihr.protocol import SessionDoneMsg, StateMsg
from pihr.server.cli import main
from pihr.server.scenes.chess import chess_scene
from pihr.server.scenes.scene_file import dump_scene, load_scene
from pihr.server.scenes.shipped import shipped_scenes
from pihr.server.sync.build import build_sync
from tests.support.servers import served_in_thread

CASTLING = (11, 59)
"""White's and black's seeds: a short random game (checkmate at ply 25) with a castling and captures."""
UNDERPROMOTION = (109, 110)
"""A random game (checkmate at ply 126) with a pawn promoted to another piece than a queen."""


def free_chess_scene(tmp_path):
    """config/scenes/chess-free.toml, else the chess scene's board as a scene file with a ``[game]``."""
    shipped = shipped_scenes().get("chess-free")
    if shipped is not None:
        return load_scene(shipped)
    path = tmp_path / "chess-free.toml"
    text = dump_scene(chess_scene([])).replace('name = "chess-opera-game"', 'name = "chess-free"')
    path.write_text(text + '\n[game]\nkind = "chess"\n')
    return load_scene(path)


def offline_game(white, black) -> tuple[list[str], chess.Board]:
    board = chess.Board()
    sans = []
    while not board.is_game_over():
        move = (white if board.turn == chess.WHITE else black).choose(chess.Board(board.fen()))
        sans.append(board.san(move))
        board.push(move)
    return sans, board


@pytest.mark.parametrize("seeds", [CASTLING, UNDERPROMOTION], ids=["castling", "underpromotion"])
def test_two_random_bots_play_a_whole_game_over_the_wire(tmp_path, seeds):
    sans, final = offline_game(RandomPlayer(seeds[0]), RandomPlayer(seeds[1]))
    shown = {CASTLING: lambda s: s.startswith("O-O"), UNDERPROMOTION: lambda s: re.search(r"=[RBN]", s)}[seeds]
    assert final.is_checkmate() and any(shown(s) for s in sans)  # what this game is chosen to show
    spec = free_chess_scene(tmp_path)
    sync, tokens = build_sync(spec, "pihr", "weighted", "free")
    users = [u.id for u in spec.users]
    bots = [ChessBot(u, tokens[u], RandomPlayer(seed)) for u, seed in zip(users, seeds)]
    heard: dict[str, list] = {u: [] for u in users}
    with served_in_thread(sync) as port:
        asyncio.run(play(f"ws://127.0.0.1:{port}/ws", bots, lambda: all(b.finished for b in bots),
                         on_message=lambda bot, m: heard[bot.user].append(m), timeout=120))
    assert sync.session.done
    by_ply = {}
    for m in heard[users[0]]:
        if isinstance(m, StateMsg) and m.game is not None and m.game.moves:
            by_ply[m.game.moves] = m.game.last_move
    assert [by_ply[n] for n in sorted(by_ply)] == sans  # every ply, in order, as the players chose it
    assert bots[0].played == sans[0::2] and bots[1].played == sans[1::2]
    for u in users:
        done = [m for m in heard[u] if isinstance(m, SessionDoneMsg)]
        assert len(done) == 1 and done[0].game.result == final.result() and done[0].game.termination == "checkmate"
        assert done[0].game.position == final.fen() and done[0].game.to_move is None
    last = [m for m in heard[users[0]] if isinstance(m, StateMsg)][-1]
    geometry = bots[0].geometry
    on = {geometry.square_at(p[0], p[1]): oid for oid, p in last.objects.items()}
    assert len(on) == len(last.objects) == len(final.piece_map())  # captured pieces are off the table
    for sq, piece in final.piece_map().items():  # each piece's object on its square (the rook of the castling too)
        assert on[sq][0] == ("w" if piece.color == chess.WHITE else "b"), chess.square_name(sq)


def test_the_chess_demo_prints_a_line_per_ply_and_the_result(tmp_path, capsys):
    out_json = tmp_path / "game.json"
    code = main(["demo", "--game", "chess", "--seed", "7", "--speed", "1000", "--rate", "5",
                 "--db", str(tmp_path / "demo.db"), "--json", str(out_json)])
    out = capsys.readouterr().out
    assert code == 0, out
    plies = [re.match(r"\s+ply\s+(\d+)\s+\S+\s+(white|black)\s+(\S+)\s+(\S+)\s+resets (\d+) \(total\s+(\d+)\)", ln)
             for ln in out.splitlines() if ln.startswith("  ply")]
    assert plies and all(plies)
    board, running = chess.Board(), 0
    for n, m in enumerate(plies, 1):  # every ply once, in order, by the side to move, legal
        assert int(m[1]) == n and m[2] == ("white" if board.turn == chess.WHITE else "black")
        assert m[3] == {"white": "u1", "black": "u2"}[m[2]]
        board.push_san(m[4])
        running += int(m[5])
        assert int(m[6]) == running  # the total is the sum of the lines' resets
    result = re.search(r"^result (\S+) \((\w+)\) after (\d+) plies", out, re.MULTILINE)
    assert result and result[1] == board.result() and int(result[3]) == len(plies) and board.is_game_over()
    doc = json.loads(out_json.read_text())
    assert doc["moves"] == [m[4] for m in plies] and doc["game"]["position"] == board.fen()
    # the game is the one the players play offline: white's seed is --seed, black's --seed + 1
    assert [m[4] for m in plies] == offline_game(RandomPlayer(7), RandomPlayer(8))[0]
    assert sum(f["resets"] for f in doc["users"].values()) == running
