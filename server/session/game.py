"""The chess game a session follows (``[game] kind = "chess"``; docs/design.md §10): pure, on python-chess.

The session is the table (props, objects, hands); this is the game on it: python-chess's board, which scene
object is which piece (each stands on its square), and what a ``pick`` or a ``place`` means for the game. The
session asks it before a pick (whose turn, whose piece, a legal move) and before a place (a legal destination),
and tells it when the piece is put down: the move is made then. A castling is the king's move, then the rook's
as a task of its own for the same user; the turn passes once the rook is down.

No clock, no randomness, nothing from outside but the moves: the same moves in the same order give the same
game, and a game is stored as its moves (``to_dict``) and made again from them (``from_dict``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import chess

from pihr.server.scenes.scenario import GameSpec, ObjectSpec, Point

PROMOTIONS = {"q": chess.QUEEN, "r": chess.ROOK, "b": chess.BISHOP, "n": chess.KNIGHT}
"""A ``place``'s ``promotion`` → the piece a pawn on its last rank becomes (a queen when not given)."""
SIDES = {chess.WHITE: "white", chess.BLACK: "black"}


class GameError(ValueError):
    """A game that cannot be set up (its position, or the scene's pieces on it), or a stored game that does not
    replay on this scene."""


def start_board(fen: str) -> chess.Board:
    """The board of ``fen``: a valid, legal position whose game is not over already (else GameError)."""
    try:
        board = chess.Board(fen)
    except ValueError as e:
        raise GameError(f"not a valid FEN: {e}") from None
    status = board.status()
    if status != chess.STATUS_VALID:
        flags = ", ".join(f.name.lower().replace("_", " ") for f in chess.Status if f and f in status)
        raise GameError(f"not a legal chess position ({flags})")
    outcome = board.outcome(claim_draw=False)
    if outcome is not None:
        raise GameError(f"the game is over already in this position ({_termination(outcome)})")
    return board


def _termination(outcome: chess.Outcome) -> str:
    return outcome.termination.name.lower()


def _piece_name(piece: chess.Piece) -> str:
    return f"{SIDES[piece.color]} {chess.piece_name(piece.piece_type)}"


def piece_squares(game: GameSpec, board: chess.Board, objects: Sequence[ObjectSpec]) -> tuple[dict[str, int], list]:
    """Which square each object stands on, and the problems as (scene file key, problem): an object off the
    board or on a square the position has empty, two objects on one square, a piece of the position with no
    object, an object owned by the other side's player. Every object of a game scene is a piece."""
    squares: dict[str, int] = {}
    on: dict[int, int] = {}
    problems: list[tuple[str, str]] = []
    players = {chess.WHITE: game.white, chess.BLACK: game.black}
    for i, o in enumerate(objects):
        sq = game.square_at(o.position)
        key = f"objects[{i}].position"
        if sq is None:
            problems.append((key, f"{o.id!r} at {tuple(o.position)} is off the board: every object of a [game] "
                                  "scene is a piece on its square"))
            continue
        piece = board.piece_at(sq)
        if piece is None:
            problems.append((key, f"{o.id!r} stands on {chess.square_name(sq)}, which game.fen has empty"))
            continue
        if sq in on:
            problems.append((key, f"{o.id!r} stands on {chess.square_name(sq)} with {objects[on[sq]].id!r} "
                                  f"(objects[{on[sq]}]): one piece a square"))
            continue
        on[sq] = i
        squares[o.id] = sq
        player = players[piece.color]
        if o.owner is not None and o.owner != player:
            problems.append((f"objects[{i}].owner", f"{o.id!r} is the {_piece_name(piece)} on "
                                                    f"{chess.square_name(sq)}: its owner is {player} (or none), "
                                                    f"not {o.owner}"))
    for sq, piece in sorted(board.piece_map().items()):
        if sq not in on:
            problems.append(("game.fen", f"no object stands on {chess.square_name(sq)} (a {_piece_name(piece)})"))
    return squares, problems


@dataclass(frozen=True)
class Pending:
    """The rook of a castling, still to carry: ``user`` moves ``piece`` from ``origin`` to ``square``."""

    user: str
    piece: str
    origin: int
    square: int


@dataclass(frozen=True)
class Made:
    """What putting a piece down did: the pieces it captured (they leave the table), the rook task of a
    castling (user, piece, its square's centre), and whether the game is over now."""

    captured: tuple[str, ...] = ()
    task: tuple[str, str, Point] | None = None
    over: bool = False


class ChessGame:
    """One chess game on the scene's board. The pieces are the scene's objects, by id; a promoted pawn keeps
    its id and changes its kind (``kinds``)."""

    kind = "chess"

    def __init__(self, spec: GameSpec, objects: Sequence[ObjectSpec]) -> None:
        self.spec = spec
        self.board = start_board(spec.fen)
        squares, problems = piece_squares(spec, self.board, objects)
        if problems:
            raise GameError("; ".join(f"{k}: {p}" for k, p in problems))
        self.players = {chess.WHITE: spec.white, chess.BLACK: spec.black}
        self.where: dict[str, int] = dict(squares)
        """Piece id → the square it stands on (a captured piece is gone from it)."""
        self.at: dict[int, str] = {sq: pid for pid, sq in squares.items()}
        self.kinds: dict[str, str] = {pid: self.board.piece_at(sq).symbol() for pid, sq in squares.items()}
        """Piece id → its kind as a FEN letter (upper case white): a promotion changes it."""
        self.pending: Pending | None = None
        self.moving: chess.Move | None = None
        """The move of the piece in hand, chosen by its ``place`` and made when it is put down."""
        self.last_san: str | None = None
        self._status: dict | None = None

    # --- where the game stands --------------------------------------------------------------

    @property
    def outcome(self) -> chess.Outcome | None:
        """How the game ended (claimable draws are not claimed), or None while it goes on (or a castling's rook
        is still to move)."""
        return None if self.pending is not None else self.board.outcome(claim_draw=False)

    @property
    def over(self) -> bool:
        return self.outcome is not None

    def to_move(self) -> str | None:
        """The user who must move now: the castling user until its rook is down; None once the game is over."""
        if self.pending is not None:
            return self.pending.user
        if self.over:
            return None
        return self.players[self.board.turn]

    def status(self) -> dict:
        """The game as ``state`` and ``session_done`` show it (``GameStatus``'s fields). During a castling the
        position is the one after it (the rook already on its square) and ``pending`` names the rook."""
        if self._status is None:
            outcome = self.outcome
            p = self.pending
            self._status = {
                "kind": self.kind, "position": self.board.fen(), "to_move": self.to_move(),
                "last_move": self.last_san, "moves": len(self.board.move_stack), "check": self.board.is_check(),
                "result": None if outcome is None else outcome.result(),
                "termination": None if outcome is None else _termination(outcome),
                "pending": None if p is None else {"user": p.user, "object": p.piece,
                                                   "square": chess.square_name(p.square)}}
        return dict(self._status)

    def legal_tasks(self) -> list[tuple[str, str, Point]]:
        """(user, piece id, its destination square's centre) for every legal move of the side to move, sorted by
        the move's UCI: a castling as the king's task, a promotion once per destination square; during a
        castling, the rook's task alone; none once the game is over. For task models (which move next)."""
        if self.pending is not None:
            p = self.pending
            return [(p.user, p.piece, self.spec.centre(p.square))]
        if self.over:
            return []
        user = self.players[self.board.turn]
        tasks, seen = [], set()
        for move in sorted(self.board.legal_moves, key=chess.Move.uci):
            if (move.from_square, move.to_square) in seen:
                continue
            seen.add((move.from_square, move.to_square))
            tasks.append((user, self.at[move.from_square], self.spec.centre(move.to_square)))
        return tasks

    # --- a pick and a place -----------------------------------------------------------------

    def _describe(self, piece: str) -> str:
        sq = self.where[piece]
        return f"{piece} (the {chess.piece_name(chess.Piece.from_symbol(self.kinds[piece]).piece_type)} on " \
               f"{chess.square_name(sq)})"

    def _destinations(self, origin: int) -> list[int]:
        if self.pending is not None:
            return [self.pending.square] if origin == self.pending.origin else []
        return sorted({m.to_square for m in self.board.legal_moves if m.from_square == origin})

    def refuse_pick(self, user: str, piece: str) -> tuple[str, str] | None:
        """(error code, message) when ``user`` may not pick ``piece`` now, else None."""
        outcome = self.outcome
        if outcome is not None:
            return "game_over", f"the game is over: {outcome.result()} ({_termination(outcome)})"
        if piece not in self.where:
            return "removed", f"{piece} was captured: it is off the board"
        p = self.pending
        if p is not None:
            rook = f"the rook {p.piece} from {chess.square_name(p.origin)} to {chess.square_name(p.square)}"
            if user != p.user:
                return "not_your_turn", f"{p.user} is castling and moves {rook} first; then it is your move"
            if piece != p.piece:
                return "castling", f"castling: pick {rook} first"
            return None
        mover, side = self.players[self.board.turn], SIDES[self.board.turn]
        if user != mover:
            return "not_your_turn", f"it is {mover}'s move ({side} to move), not {user}'s"
        colour = chess.Piece.from_symbol(self.kinds[piece]).color
        if colour != self.board.turn:
            return "not_owner", f"{piece} is a {SIDES[colour]} piece ({self.players[colour]}'s); {user} moves {side}"
        if not self._destinations(self.where[piece]):
            return "no_legal_move", f"{self._describe(piece)} has no legal move; pick another piece"
        return None

    def destination(self, piece: str, target, promotion: str | None = None) -> tuple[chess.Move | None, str]:
        """The move that puts ``piece`` on the square containing ``target``, and that square's name; or (None,
        the reason) when it is not a legal destination (the message lists the legal ones). ``promotion``
        (q, r, b, n; a queen when None) is read for a pawn reaching its last rank only."""
        origin = self.where[piece]
        legal = self._destinations(origin)
        names = ", ".join(chess.square_name(s) for s in legal) or "nowhere"
        where = chess.square_name(origin)
        to = self.spec.square_at(target)
        if to is None:
            return None, f"target ({float(target[0]):.3f}, {float(target[1]):.3f}) is off the board; " \
                         f"{where} can go to {names}"
        if to not in legal:
            why = " (castling: the rook's square)" if self.pending is not None else ""
            return None, f"{piece} cannot go from {where} to {chess.square_name(to)}: {where} can go to {names}{why}"
        move = chess.Move(origin, to)
        if self.pending is None and chess.Piece.from_symbol(self.kinds[piece]).piece_type == chess.PAWN \
                and chess.square_rank(to) in (0, 7):
            if (promotion or "q") not in PROMOTIONS:
                return None, f"promotion {promotion!r}: a pawn becomes q, r, b or n"
            move = chess.Move(origin, to, promotion=PROMOTIONS[promotion or "q"])
        return move, chess.square_name(to)

    def choose(self, move: chess.Move) -> None:
        """The held piece's move, from its accepted ``place``: made when the piece is put down."""
        self.moving = move

    def put_down(self, piece: str) -> Made:
        """``piece`` (the one in hand) is down on its chosen square: its move is made (the rook of a castling
        completes it)."""
        move, self.moving = self.moving, None
        if move is None or self.where.get(piece) != move.from_square:
            raise GameError(f"{piece} was put down without a chosen move")
        self._status = None
        if self.pending is not None:
            self._relocate(piece, move.to_square)
            self.pending = None
            return Made(over=self.over)
        board = self.board
        captured: list[str] = []
        if board.is_en_passant(move):
            taken = chess.square(chess.square_file(move.to_square), chess.square_rank(move.from_square))
        else:
            taken = move.to_square if board.piece_at(move.to_square) is not None else None
        if taken is not None:
            gone = self.at.pop(taken)
            del self.where[gone]
            captured.append(gone)
        user = self.players[board.turn]
        castling = board.is_castling(move)
        kingside = board.is_kingside_castling(move)
        self.last_san = board.san(move)
        board.push(move)
        self._relocate(piece, move.to_square)
        if move.promotion is not None:
            self.kinds[piece] = chess.Piece(move.promotion, board.piece_at(move.to_square).color).symbol()
        task = None
        if castling:
            rank = chess.square_rank(move.from_square)
            origin, square = (chess.square(7, rank), chess.square(5, rank)) if kingside else \
                (chess.square(0, rank), chess.square(3, rank))
            self.pending = Pending(user, self.at[origin], origin, square)
            task = (user, self.pending.piece, self.spec.centre(square))
        return Made(tuple(captured), task, self.over)

    def _relocate(self, piece: str, square: int) -> None:
        del self.at[self.where[piece]]
        self.where[piece] = square
        self.at[square] = piece

    # --- stored and made again --------------------------------------------------------------

    def to_dict(self) -> dict:
        """The game as plain JSON data: its moves (UCI), whether a castling's rook is still to move, the move of
        the piece in hand, and the position (a check when it is read back)."""
        return {"kind": self.kind, "moves": [m.uci() for m in self.board.move_stack],
                "rook_pending": self.pending is not None,
                "moving": None if self.moving is None else self.moving.uci(), "position": self.board.fen()}

    @classmethod
    def from_dict(cls, spec: GameSpec, objects: Sequence[ObjectSpec], data: dict) -> ChessGame:
        """The game of ``data`` (``to_dict``) on this scene, made again move by move from the start position."""
        game = cls(spec, objects)
        if data.get("kind") != cls.kind:
            raise GameError(f"a stored game of kind {data.get('kind')!r}, not {cls.kind}")
        moves: Iterable[str] = data["moves"]
        for n, uci in enumerate(moves):
            move = chess.Move.from_uci(uci)
            if move not in game.board.legal_moves:
                raise GameError(f"stored move {n + 1} ({uci}) is not legal in {game.board.fen()}")
            game.choose(move)
            made = game.put_down(game.at[move.from_square])
            last = n == len(data["moves"]) - 1
            if made.task is not None and not (last and data.get("rook_pending")):
                p = game.pending
                game.choose(chess.Move(p.origin, p.square))
                game.put_down(p.piece)
        if game.board.fen() != data.get("position", game.board.fen()):
            raise GameError("the stored moves do not give the stored position")
        if data.get("moving") is not None:
            game.moving = chess.Move.from_uci(data["moving"])
        return game
