"""A chess-playing user (sans-I/O): a :class:`~clients.bot.ScriptedUser` whose free moves a chess player
chooses, one at a time, when the server says it is this user's turn.

The server follows the game and is its authority: every ``state`` carries the position (FEN), whose
turn it is and a castling's rook still to move (``GameStatus``, docs/protocol.md). The bot keeps a
python-chess board made from that FEN; when ``to_move`` is its user, nothing is pending and it is idle,
it asks its :class:`~clients.chess_players.Player` for a move and makes it as a free move: ``pick`` the
piece standing on the move's square, ``place`` at the centre of the destination square (with the
promotion letter), following the plans exactly as the scripted bot does (reset, grab, place, back to
rest). A castling is the king's move; the server then names the rook (``pending``, and a ``task``),
which the bot moves like a scripted task. After ``session_done`` it does nothing more.

Where the board lies comes from ``welcome.scene``: its ``game`` table (a1's corner and the square's side,
files along +x and ranks along +y; docs/design.md §10) when it has one, else a fit to the pieces' starting
positions (each id, e.g. ``wPe2``, names its square). Which colour the bot plays is the game's ``white`` /
``black`` (else the colour of the pieces its user owns). A piece is the object whose position, in the last
``state``, is on the move's square. Clients import ``pihr.protocol`` only.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import chess
import numpy as np
from pydantic import BaseModel

from pihr.clients.bot import ScriptedUser, Step
from pihr.clients.chess_players import Player
from pihr.protocol import GameStatus, Phase, PlaceMsg, SessionDoneMsg, StateMsg, TaskMsg, Welcome

PIECE_ID = re.compile(r"^(?P<colour>[wb])(?P<kind>[KQRBNP])(?P<square>[a-h][1-8])$")
"""A piece's object id: its colour, its kind and its starting square (server/scenes/chess.py)."""

SNAP = 0.3
"""A position counts as on a square when it is within this share of a square's size of its centre."""


class ChessBotError(RuntimeError):
    """What the server says and what the bot can make of it disagree (a bug on one side)."""


@dataclass(frozen=True)
class BoardGeometry:
    """Where the board lies on the table: square a1's corner and a square's size along x and y
    (negative when the files or ranks run the other way)."""

    origin: tuple[float, float]
    size: tuple[float, float]

    @classmethod
    def from_scene(cls, scene: dict) -> BoardGeometry:
        """The scene's ``game`` board, else one fitted (least squares) to the starting positions of its pieces."""
        game = scene.get("game")
        if isinstance(game, dict) and game.get("square") is not None and game.get("origin") is not None:
            side, origin = float(game["square"]), game["origin"]
            if not side > 0:
                raise ChessBotError(f"the scene's game.square is {side}, not a positive size")
            return cls((float(origin[0]), float(origin[1])), (side, side))
        files, ranks, xs, ys = [], [], [], []
        for o in scene.get("objects", []):
            m = PIECE_ID.match(str(o.get("id", "")))
            if m is None:
                continue
            sq = chess.parse_square(m["square"])
            files.append(chess.square_file(sq) + 0.5)
            ranks.append(chess.square_rank(sq) + 0.5)
            xs.append(float(o["position"][0]))
            ys.append(float(o["position"][1]))
        if len(set(files)) < 2 or len(set(ranks)) < 2:
            raise ChessBotError("the scene has no chess board: too few pieces named like wPe2 on two files and ranks")
        (ox, sx), (oy, sy) = (_line(np.array(files), np.array(xs)), _line(np.array(ranks), np.array(ys)))
        geometry = cls((ox, oy), (sx, sy))
        worst = max(max(abs(ox + sx * f - x) for f, x in zip(files, xs)),
                    max(abs(oy + sy * r - y) for r, y in zip(ranks, ys)))
        if min(abs(sx), abs(sy)) < 1e-6 or worst > SNAP * min(abs(sx), abs(sy)):
            raise ChessBotError(f"the scene's pieces do not stand on a square grid (off by up to {worst:.3f} m)")
        return geometry

    def centre(self, square: chess.Square) -> tuple[float, float]:
        """The centre of ``square`` in the table frame."""
        return (self.origin[0] + self.size[0] * (chess.square_file(square) + 0.5),
                self.origin[1] + self.size[1] * (chess.square_rank(square) + 0.5))

    def square_at(self, x: float, y: float) -> chess.Square | None:
        """The square whose centre ``(x, y)`` is near, else None (off the board, or between squares)."""
        f, r = (x - self.origin[0]) / self.size[0] - 0.5, (y - self.origin[1]) / self.size[1] - 0.5
        fi, ri = round(f), round(r)
        if not (0 <= fi < 8 and 0 <= ri < 8) or abs(f - fi) > SNAP or abs(r - ri) > SNAP:
            return None
        return chess.square(fi, ri)


def _line(u: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """(a, b) of the least-squares fit v = a + b·u."""
    a, b = np.linalg.lstsq(np.column_stack([np.ones_like(u), u]), v, rcond=None)[0]
    return float(a), float(b)


class ChessBot(ScriptedUser):
    """A ScriptedUser that plays chess in a free-mode game session; runs wherever a ScriptedUser does
    (``clients.netbot``, or a test feeding messages)."""

    def __init__(self, user: str, token: str, player: Player, **kwargs) -> None:
        if kwargs.get("free_moves"):
            raise TypeError("a ChessBot's moves are its player's: give no free_moves")
        super().__init__(user, token, **kwargs)
        self.player = player
        self.geometry: BoardGeometry | None = None
        self.colours: set[chess.Color] = set()
        """The sides this bot plays (both when the game has one user play both)."""
        self.board: chess.Board | None = None
        """The position as the server's last ``state`` gave it."""
        self.game: GameStatus | None = None
        self.objects: dict[str, tuple[float, float]] = {}
        """Each object on the table (captured ones are gone) as the last ``state`` placed it."""
        self.played: list[str] = []
        """This bot's chess moves in SAN, in order."""
        self.finished: SessionDoneMsg | None = None
        self.promotions: dict[int, str] = {}
        """Free move index → the promotion letter of its placement."""
        self._moved_from: set[str] = set()
        """The positions (FEN) this bot has started a move in: one move per position."""
        self._rooks: set[str] = set()
        """The castling rooks moved (or under way): a rook is moved for a castling once."""

    # --- in -----------------------------------------------------------------------------------

    def receive(self, msg: BaseModel) -> list[Step]:
        if self.finished is not None:
            return []
        if isinstance(msg, SessionDoneMsg):
            self.finished = msg
            if msg.game is not None:
                self._see_game(msg.game)
            return []
        if isinstance(msg, TaskMsg):  # free mode: the rook of a castling, to move as a scripted task
            return self._rook_move(msg.object, (msg.target[0], msg.target[1]))
        return self._with_promotion(super().receive(msg))

    def _welcome(self, msg: Welcome) -> list[Step]:
        steps = super()._welcome(msg)
        self.geometry = BoardGeometry.from_scene(msg.scene)
        game = msg.scene.get("game")
        if isinstance(game, dict) and (game.get("white") or game.get("black")):
            self.colours = {c for c, key in ((chess.WHITE, "white"), (chess.BLACK, "black"))
                            if game.get(key) == self.user}
        else:
            self.colours = {chess.WHITE if m["colour"] == "w" else chess.BLACK
                            for o in msg.scene.get("objects", []) if o.get("owner") == self.user
                            for m in [PIECE_ID.match(str(o.get("id", "")))] if m is not None}
        if not self.colours:
            raise ChessBotError(f"user {self.user} plays neither side of the scene's game")
        return steps

    def _see_game(self, game: GameStatus) -> None:
        self.game = game
        try:
            self.board = chess.Board(game.position)
        except ValueError as e:
            raise ChessBotError(f"the server's position is not a FEN: {game.position!r}: {e}") from None

    def _state(self, msg: StateMsg) -> list[Step]:
        if msg.game is not None:
            self._see_game(msg.game)
        self.objects = {oid: (p[0], p[1]) for oid, p in msg.objects.items()}
        me = msg.users.get(self.user)
        if self._resync and me is not None and me.phase == Phase.HOLDING and not self._under_way():
            self._adopt(me.holding)  # a bot started afresh while its user holds a piece: place it
        steps = super()._state(msg)  # after a (re)connection: the move under way, again
        return steps or self._next_move(me)

    # --- moves --------------------------------------------------------------------------------

    def _under_way(self) -> bool:
        return self.free_next < len(self.free_moves)

    def _next_move(self, me) -> list[Step]:
        """The bot's move, when the game says it is its turn (or its castling rook's) and it is idle."""
        game = self.game
        if game is None or game.result is not None or self.board is None or self.geometry is None:
            return []
        if me is None or me.phase != Phase.IDLE or self._under_way():
            return []
        if game.pending is not None:
            if game.pending.get("user") != self.user:
                return []
            square = chess.parse_square(game.pending["square"])
            return self._rook_move(game.pending["object"], self.geometry.centre(square))
        if game.to_move != self.user or game.position in self._moved_from:
            return []
        board = self.board
        if board.turn not in self.colours:
            raise ChessBotError(f"the server says it is {self.user}'s turn, but its position has "
                                f"{chess.COLOR_NAMES[board.turn]} to move: {game.position}")
        if board.is_game_over():
            return []
        move = self.player.choose(board.copy(stack=False))
        if move not in board.legal_moves:
            raise ChessBotError(f"{self.player.name} chose {move.uci()}, not a legal move in {game.position}")
        self._moved_from.add(game.position)
        piece = self._piece_on(move.from_square)
        self.played.append(board.san(move))
        promotion = chess.piece_symbol(move.promotion) if move.promotion else None
        return self._start(piece, self.geometry.centre(move.to_square), promotion)

    def _rook_move(self, rook: str, target: tuple[float, float]) -> list[Step]:
        if rook in self._rooks:
            return []  # its task and the state that names it pending: one move
        self._rooks.add(rook)
        return self._start(rook, target)

    def _start(self, obj: str, target: tuple[float, float], promotion: str | None = None) -> list[Step]:
        """Queue a free move; picked at once unless a move is still under way (then after it)."""
        self.free_moves.append((obj, (float(target[0]), float(target[1]))))
        if promotion is not None:
            self.promotions[len(self.free_moves) - 1] = promotion
        return self._with_promotion(self._free_pick()) if self.free_next == len(self.free_moves) - 1 else []

    def _piece_on(self, square: chess.Square) -> str:
        """The object standing on ``square`` in the last ``state`` (captured pieces are gone from it)."""
        found = [oid for oid, (x, y) in self.objects.items() if self.geometry.square_at(x, y) == square]
        if len(found) != 1:
            raise ChessBotError(f"{len(found)} objects stand on {chess.square_name(square)} in the scene "
                                f"({', '.join(sorted(found)) or 'none'}), where the position has one piece")
        return found[0]

    def _adopt(self, held: str | None) -> None:
        """The held piece's move: a castling's rook to its square, else the first legal move from its square
        (by UCI), as a bot that did not choose it cannot know the move its user had in mind."""
        if held is None or self.board is None or self.game is None or held not in self.objects:
            return
        pending = self.game.pending
        if pending is not None and pending.get("object") == held:
            self._rooks.add(held)
            self.free_moves.append((held, self.geometry.centre(chess.parse_square(pending["square"]))))
            return
        square = self.geometry.square_at(*self.objects[held])
        moves = sorted((m for m in self.board.legal_moves if m.from_square == square), key=chess.Move.uci)
        if not moves:
            raise ChessBotError(f"{self.user} holds {held}, which has no legal move in {self.board.fen()}")
        self._moved_from.add(self.game.position)
        self.played.append(self.board.san(moves[0]))
        self.free_moves.append((held, self.geometry.centre(moves[0].to_square)))
        if moves[0].promotion:
            self.promotions[len(self.free_moves) - 1] = chess.piece_symbol(moves[0].promotion)

    def _with_promotion(self, steps: list[Step]) -> list[Step]:
        """The placement of a promoting move says its piece (ScriptedUser's ``place`` has none)."""
        letter = self.promotions.get(self.free_next)
        if letter is None:
            return steps
        return [Step(s.delay, PlaceMsg(target=s.message.target, promotion=letter))
                if isinstance(s.message, PlaceMsg) else s for s in steps]
