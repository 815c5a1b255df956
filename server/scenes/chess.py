"""The chess scene (the paper's Fig. 1): two users, 32 pieces on an 8×8 board of 12 cm squares at
the table's centre (a 10 cm prop fits a square), 4 props, and the moves of a short real game.

    python -m pihr.server.scenes.chess > config/scenes/chess.toml

The game is Morphy against the Duke of Brunswick and Count Isouard, Paris 1858 (the "Opera
game"), 17 moves; castling is two script moves (king, then rook), a capture takes the captured
piece off the board once the capturing move is done.
"""

from __future__ import annotations

import sys

from pihr.server.engine import Table
from pihr.server.engine.gains import PRESETS
from pihr.server.scenes.scenario import MoveSpec, ObjectSpec, PropSpec, SceneSpec, UserSpec
from pihr.server.scenes.scene_file import dump_scene

SQUARE = 0.12
TABLE = (2.0, 2.0)
BOARD_ORIGIN = ((TABLE[0] - 8 * SQUARE) / 2, (TABLE[1] - 8 * SQUARE) / 2)

OPERA_GAME = (
    "e2e4 e7e5 g1f3 d7d6 d2d4 c8g4 d4e5 g4f3 d1f3 d6e5 f1c4 g8f6 f3b3 d8e7 b1c3 c7c6 c1g5 b7b5 "
    "c3b5 c6b5 c4b5 b8d7 e1c1+a1d1 a8d8 d1d7 d8d7 h1d1 e7e6 b5d7 f6d7 b3b8 d7b8 d1d8"
).split()
"""Plies in from-to squares; ``+`` joins the king's and the rook's move of a castling."""

BACK_RANK = "RNBQKBNR"


def square_centre(square: str) -> tuple[float, float]:
    f = "abcdefgh".index(square[0])
    r = int(square[1]) - 1
    return (round(BOARD_ORIGIN[0] + SQUARE * (f + 0.5), 6), round(BOARD_ORIGIN[1] + SQUARE * (r + 0.5), 6))


def chess_scene(plies: list[str] = list(OPERA_GAME)) -> SceneSpec:
    board: dict[str, str] = {}
    objects = []
    for user, colour, back, pawns in (("u1", "w", "1", "2"), ("u2", "b", "8", "7")):
        for f, piece in zip("abcdefgh", BACK_RANK):
            board[f + back] = f"{colour}{piece}{f}{back}"
            board[f + pawns] = f"{colour}P{f}{pawns}"
        for sq in [f + back for f in "abcdefgh"] + [f + pawns for f in "abcdefgh"]:
            objects.append(ObjectSpec(board[sq], square_centre(sq), user))
    script: list[MoveSpec] = []
    captures: list[tuple[int, str]] = []
    for n, ply in enumerate(plies):
        user = "u1" if n % 2 == 0 else "u2"
        for part in ply.split("+"):
            src, dst = part[:2], part[2:]
            piece = board.pop(src, None)
            if piece is None or piece[0] != ("w" if user == "u1" else "b"):
                raise ValueError(f"ply {n + 1} {part}: no piece of {user} on {src}")
            taken = board.get(dst)
            if taken is not None:
                if taken[0] == piece[0]:
                    raise ValueError(f"ply {n + 1} {part}: {dst} holds {user}'s own piece")
                captures.append((len(script), taken))
            board[dst] = piece
            script.append(MoveSpec(user, piece, square_centre(dst)))
    w, h = TABLE
    users = (UserSpec("u1", (w - 0.05, 0.05), rest_point=(w / 2, 0.2)),
             UserSpec("u2", (0.05, h - 0.05), rest_point=(w / 2, h - 0.2)))
    props = tuple(PropSpec(f"R{i + 1}", p) for i, p in enumerate([(0.3, 0.75), (0.3, 1.25), (1.7, 0.75), (1.7, 1.25)]))
    return SceneSpec("chess-opera-game", Table(size=TABLE), PRESETS["T2"], users, props, tuple(objects),
                     tuple(script), tuple(captures))


def main() -> int:
    sys.stdout.write("# " + __doc__.strip().replace("\n", "\n# ").replace("# \n", "#\n") + "\n" + dump_scene(chess_scene()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
