"""Chess scenes (the paper's Fig. 1): two users, 32 pieces on an 8×8 board, 4 props beside it.

    python -m pihr.server.scenes.chess > config/scenes/chess.toml            # the scripted Opera game
    python -m pihr.server.scenes.chess --free > config/scenes/chess-free.toml  # a game the users play
    python -m pihr.server.scenes.chess --free --square 0.10 --origin 0.5 0.5 > my-chess.toml

By default the board has 12 cm squares (a 10 cm prop fits a square) and is centred on a 2 m × 2 m table;
``--square`` sets the square's side (m), ``--origin`` the corner of a1 (x, y on the table), ``--table`` the
table's size. White (u1) sits at the near edge (y = 0), black (u2) at the far one. The props stand beside the
board, two on each of its left and right sides (or, when a side has no room, on the two widest free sides).

Scripted (the default): the moves of a short real game, told to the users one by one (script mode).
``--free``: a ``[game]`` scene, played in free mode (``pihr serve --mode free``): the users choose their moves,
and the server follows the game by its rules (docs/design.md §10).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import chess

from pihr.server.engine import Table
from pihr.server.engine.gains import PRESETS
from pihr.server.scenes.scenario import (CHESS_START, GameSpec, MoveSpec, ObjectSpec, Point, PropSpec, SceneSpec,
                                         UserSpec)
from pihr.server.scenes.scene_file import DEFAULT_PROP_SIZE, SceneFileError, dump_scene, parse_scene, scene_to_dict
from pihr.server.session.game import start_board

SQUARE = 0.12
TABLE = (2.0, 2.0)
BOARD_ORIGIN = ((TABLE[0] - 8 * SQUARE) / 2, (TABLE[1] - 8 * SQUARE) / 2)

OPERA_GAME = (
    "e2e4 e7e5 g1f3 d7d6 d2d4 c8g4 d4e5 g4f3 d1f3 d6e5 f1c4 g8f6 f3b3 d8e7 b1c3 c7c6 c1g5 b7b5 "
    "c3b5 c6b5 c4b5 b8d7 e1c1+a1d1 a8d8 d1d7 d8d7 h1d1 e7e6 b5d7 f6d7 b3b8 d7b8 d1d8"
).split()
"""Plies in from-to squares; ``+`` joins the king's and the rook's move of a castling."""

BACK_RANK = "RNBQKBNR"

SCRIPT_HEADER = """\
The chess scene (the paper's Fig. 1): two users, 32 pieces on an 8×8 board of 12 cm squares at
the table's centre (a 10 cm prop fits a square), 4 props, and the moves of a short real game.

    python -m pihr.server.scenes.chess > config/scenes/chess.toml

The game is Morphy against the Duke of Brunswick and Count Isouard, Paris 1858 (the "Opera
game"), 17 moves; castling is two script moves (king, then rook), a capture takes the captured
piece off the board once the capturing move is done."""
"""The scripted scene file's header (config/scenes/chess.toml, as it has always been written)."""

FREE_HEADER = """\
A chess game the two users play, u1 white at the near edge, u2 black (free mode: pihr serve
--mode free): 32 pieces on an 8×8 board of {square:g} m squares, a1's corner at {origin}, 4 props
beside it. The users pick and place the pieces themselves; the server follows the game by its
rules (docs/design.md §10): whose turn, legal moves, captures, castling (the king, then the rook
as its own task), en passant, promotion, check, mate and the automatic draws.

    python -m pihr.server.scenes.chess {args}"""

PROP_GAP = 0.22
"""A prop's centre stands this far out from the board's edge (m; less on a narrower side)."""
PROP_SPREAD = 0.25
"""The two props of a side stand this far either side of the board's middle (m; less on a small table)."""
MIN_SIDE = DEFAULT_PROP_SIZE + 0.02
"""A side of the board with less free table than this (m) has no room for a prop."""


def centred(square: float = SQUARE, table: Point = TABLE) -> Point:
    """a1's corner of a board centred on the table."""
    return ((table[0] - 8 * square) / 2, (table[1] - 8 * square) / 2)


def square_centre(square: str, size: float = SQUARE, origin: Point = BOARD_ORIGIN) -> Point:
    f = "abcdefgh".index(square[0])
    r = int(square[1]) - 1
    return (round(origin[0] + size * (f + 0.5), 6), round(origin[1] + size * (r + 0.5), 6))


def start_pieces(size: float = SQUARE, origin: Point = BOARD_ORIGIN) -> tuple[dict[str, str], list[ObjectSpec]]:
    """The 32 pieces on their start squares: square → piece id (``wNb1``: colour, kind, start square), and the
    objects (u1 owns white's, u2 black's)."""
    board: dict[str, str] = {}
    objects = []
    for user, colour, back, pawns in (("u1", "w", "1", "2"), ("u2", "b", "8", "7")):
        for f, piece in zip("abcdefgh", BACK_RANK):
            board[f + back] = f"{colour}{piece}{f}{back}"
            board[f + pawns] = f"{colour}P{f}{pawns}"
        for sq in [f + back for f in "abcdefgh"] + [f + pawns for f in "abcdefgh"]:
            objects.append(ObjectSpec(board[sq], square_centre(sq, size, origin), user))
    return board, objects


def fen_pieces(fen: str, size: float = SQUARE, origin: Point = BOARD_ORIGIN) -> list[ObjectSpec]:
    """The pieces of a position (FEN) on their squares' centres, named as at the start (``wNb1``: colour, kind,
    the square it stands on at the start of the scene), u1 owning white's and u2 black's; each side's from
    its own back rank forward, files a to h (the start position gives ``start_pieces``'s objects)."""
    board = start_board(fen)  # a clear error for a bad position
    objects = []
    for colour, user, first in ((chess.WHITE, "u1", "w"), (chess.BLACK, "u2", "b")):
        mine = [sq for sq, p in board.piece_map().items() if p.color == colour]
        mine.sort(key=lambda sq: (chess.square_rank(sq) if colour == chess.WHITE else -chess.square_rank(sq),
                                  chess.square_file(sq)))
        for sq in mine:
            name = chess.square_name(sq)
            objects.append(ObjectSpec(f"{first}{board.piece_at(sq).symbol().upper()}{name}",
                                      square_centre(name, size, origin), user))
    return objects


def beside(size: float, origin: Point, table: Point) -> tuple[Point, ...]:
    """Four prop positions beside the board: two on its left and two on its right side, each ``PROP_GAP`` out
    from the board (half the side's free width when that is less) and ``PROP_SPREAD`` either side of its
    middle (at most half the board's side); when the left or the right side has no room, on the two widest
    sides that have. ValueError when fewer than two sides have room."""
    w, h = table
    side = 8 * size
    free = {"left": origin[0], "right": w - origin[0] - side, "near": origin[1], "far": h - origin[1] - side}
    if min(free.values()) < -1e-9:
        raise ValueError(f"the {side:g} m board (8 squares of {size:g} m) from {tuple(origin)} runs off the "
                         f"{w:g} × {h:g} m table")
    if min(free["left"], free["right"]) >= MIN_SIDE:
        sides = ["left", "right"]
    else:
        sides = [s for s in sorted(free, key=lambda s: -free[s]) if free[s] >= MIN_SIDE][:2]
    if len(sides) < 2:
        raise ValueError(f"no room beside the {side:g} m board at {tuple(origin)} on the {w:g} × {h:g} m table "
                         f"for 4 props of {DEFAULT_PROP_SIZE:g} m (two sides need {MIN_SIDE:g} m of free table "
                         "each): make the board smaller or move it")
    half = DEFAULT_PROP_SIZE / 2
    out: list[Point] = []
    for s in sides:
        gap = min(PROP_GAP, free[s] / 2)
        along, length = (origin[1], h) if s in ("left", "right") else (origin[0], w)
        mid = along + side / 2
        spread = min(PROP_SPREAD, max(side / 2, half + 0.01), mid - half, length - half - mid)
        if spread < half:
            raise ValueError(f"no room for two {DEFAULT_PROP_SIZE:g} m props along the {s} side of the board")
        across = {"left": origin[0] - gap, "right": origin[0] + side + gap,
                  "near": origin[1] - gap, "far": origin[1] + side + gap}[s]
        pair = [(across, mid - spread), (across, mid + spread)] if s in ("left", "right") else \
            [(mid - spread, across), (mid + spread, across)]
        out += [(round(x, 6), round(y, 6)) for x, y in pair]
    return tuple(out)


def _users(table: Point) -> tuple[UserSpec, ...]:
    w, h = table
    return (UserSpec("u1", (w - 0.05, 0.05), rest_point=(w / 2, 0.2)),
            UserSpec("u2", (0.05, h - 0.05), rest_point=(w / 2, h - 0.2)))


def _props(size: float, origin: Point, table: Point) -> tuple[PropSpec, ...]:
    return tuple(PropSpec(f"R{i + 1}", p) for i, p in enumerate(beside(size, origin, table)))


def chess_scene(plies: list[str] = list(OPERA_GAME), square: float = SQUARE, origin: Point | None = None,
                table: Point = TABLE) -> SceneSpec:
    """The scripted scene: ``plies`` told to the users one by one (castling two script moves, a capture
    taking the captured piece off the board once the capturing move is done)."""
    origin = tuple(origin) if origin is not None else centred(square, table)
    board, objects = start_pieces(square, origin)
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
            script.append(MoveSpec(user, piece, square_centre(dst, square, origin)))
    return SceneSpec("chess-opera-game", Table(size=tuple(table)), PRESETS["T2"], _users(table),
                     _props(square, origin, table), tuple(objects), tuple(script), tuple(captures))


def chess_free_scene(square: float = SQUARE, origin: Point | None = None, table: Point = TABLE,
                     name: str = "chess-free", fen: str = CHESS_START) -> SceneSpec:
    """The game scene: the pieces of ``fen`` (the start position by default) on their squares and a ``[game]``
    (u1 white, u2 black), no script."""
    origin = tuple(round(float(x), 6) for x in (origin if origin is not None else centred(square, table)))
    objects = fen_pieces(fen, square, origin)
    game = GameSpec("u1", "u2", float(square), (float(origin[0]), float(origin[1])), fen)
    return SceneSpec(name, Table(size=tuple(table)), PRESETS["T2"], _users(table), _props(square, origin, table),
                     tuple(objects), game=game)


def _comment(text: str) -> str:
    return "# " + text.strip().replace("\n", "\n# ").replace("# \n", "#\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pihr.server.scenes.chess", description=__doc__.split("\n\n")[0])
    p.add_argument("--free", action="store_true", help="a [game] scene the users play (free mode), no script")
    p.add_argument("--square", type=float, default=SQUARE, help=f"a square's side, m (default {SQUARE})")
    p.add_argument("--origin", type=float, nargs=2, metavar=("X", "Y"), default=None,
                   help="a1's outer corner on the table, m (default: the board centred)")
    p.add_argument("--table", type=float, nargs=2, metavar=("W", "H"), default=TABLE, help="the table's size, m")
    p.add_argument("--name", default=None, help="the scene's name (default chess-free / chess-opera-game)")
    p.add_argument("--fen", default=CHESS_START, help="with --free: the start position (FEN; default the standard one)")
    args = p.parse_args(argv)
    if not args.square > 0:
        p.error(f"--square must be a positive number of metres, not {args.square}")
    if args.fen != CHESS_START and not args.free:
        p.error("--fen goes with --free (the scripted scene plays its own game from the start)")
    table = (float(args.table[0]), float(args.table[1]))
    origin = None if args.origin is None else (float(args.origin[0]), float(args.origin[1]))
    try:
        if args.free:
            spec = chess_free_scene(args.square, origin, table, args.name or "chess-free", args.fen)
        else:
            spec = chess_scene(square=args.square, origin=origin, table=table)
            if args.name:
                spec = dataclasses.replace(spec, name=args.name)
        parse_scene(scene_to_dict(spec), "<generated>")  # the scene it writes is a valid scene file
    except (ValueError, SceneFileError) as e:
        print(f"pihr.server.scenes.chess: {e}", file=sys.stderr)
        return 2
    if args.free:
        given = " ".join(argv if argv is not None else sys.argv[1:])
        g = spec.game
        header = FREE_HEADER.format(square=g.square, origin=f"({g.origin[0]:g}, {g.origin[1]:g})", args=given)
    else:
        header = SCRIPT_HEADER
    sys.stdout.write(_comment(header) + dump_scene(spec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
