"""Scene files: TOML under ``config/scenes/`` into a :class:`~pihr.server.scenes.scenario.SceneSpec`.

Every problem is reported as ``FILE: KEY: PROBLEM`` (a :class:`SceneFileError`), never a
traceback: wrong or unknown keys, missing fields, non-finite numbers, positions off the table,
overlapping props, unknown users or objects, a script move of another user's object, and for a ``[game]``
(docs/design.md §10) its players, position, board and pieces.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from pihr.server.engine import Table, Thresholds
from pihr.server.engine.gains import ONE_SIDED, PRESETS
from pihr.server.scenes.scenario import (CHESS_START, OBJECT_SIZE, GameSpec, MoveSpec, ObjectSpec, PropSpec,
                                         SceneSpec, UserSpec)
from pihr.server.session.game import GameError, piece_squares, start_board

DEFAULT_PROP_SIZE = 0.10
DEFAULT_SQUARE = 0.12
"""A ``[game]``'s square side when not given (m): a 10 cm prop fits a square. The board is then centred on the
table unless ``origin`` (a1's outer corner) says where."""


class SceneFileError(ValueError):
    """A scene file that cannot be used; the message names the file, the key and the problem."""


Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite number; strict, so that TOML booleans and strings are not taken for coordinates."""
Point = tuple[Finite, Finite]
Id = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$")]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class TableModel(_Strict):
    size: tuple[Annotated[float, Field(gt=0, allow_inf_nan=False)], Annotated[float, Field(gt=0, allow_inf_nan=False)]] = (2.0, 2.0)


class ThresholdsModel(_Strict):
    preset: Literal["T1", "T2", "T3"] | None = None
    angular_deg: Annotated[float, Field(gt=0, le=180, allow_inf_nan=False)] | None = None
    translation: Annotated[float, Field(gt=1, allow_inf_nan=False)] | None = None
    translation_rule: Literal["one-sided", "two-sided"] = ONE_SIDED
    """How the translation gain is read (docs/design.md §2): one-sided |v|/|p|, or two-sided."""

    @model_validator(mode="after")
    def _one_way(self):
        custom = (self.angular_deg, self.translation)
        if self.preset is not None and any(c is not None for c in custom):
            raise ValueError("give either preset or angular_deg and translation, not both")
        if self.preset is None and any(c is None for c in custom):
            raise ValueError("give preset, or both angular_deg and translation")
        return self

    def build(self) -> Thresholds:
        if self.preset is not None:
            return PRESETS[self.preset].with_rule(self.translation_rule)
        return Thresholds(self.angular_deg, self.translation, "custom", self.translation_rule)


MIN_TOKEN_CHARS = 16
"""A scene file's token shorter than this is refused: it must resist guessing over the network."""


class UserModel(_Strict):
    id: Id
    reset_point: Point
    rest_point: Point | None = None
    hand: Point | None = None
    token: Annotated[str, Field(min_length=MIN_TOKEN_CHARS, max_length=256)] | None = None


class PropModel(_Strict):
    id: Id
    position: Point
    size: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None


class ObjectModel(_Strict):
    id: Id
    position: Point
    owner: Id | None = None


class MoveModel(_Strict):
    user: Id
    object: Id
    target: Point
    captures: Id | None = None
    """An object taken off the board when this move is done (chess)."""


class GameModel(_Strict):
    """``[game]``: a game the session follows (free mode); docs/design.md §10."""
    kind: Literal["chess"]
    white: Id | None = None
    """White's player; the scene's first user when not given."""
    black: Id | None = None
    """Black's player; the scene's second user when not given (it may be white's: one user plays both)."""
    fen: Annotated[str, Field(min_length=1, max_length=100)] | None = None
    """The start position; the standard one when not given."""
    square: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    origin: Point | None = None
    """a1's outer corner on the table; files along +x, ranks along +y."""

    def build(self, users: list[UserModel], table: tuple[float, float]) -> GameSpec:
        """The game with its defaults filled in (players, square, a board centred on the table)."""
        square = self.square if self.square is not None else DEFAULT_SQUARE
        origin = tuple(self.origin) if self.origin is not None else \
            tuple(round((t - 8 * square) / 2, 9) for t in table)
        white = self.white if self.white is not None else users[0].id
        black = self.black if self.black is not None else (users[1].id if len(users) > 1 else None)
        return GameSpec(white, black, float(square), origin, self.fen or CHESS_START, self.kind)


class SceneModel(_Strict):
    name: Annotated[str, Field(min_length=1)]
    table: TableModel = TableModel()
    thresholds: ThresholdsModel = ThresholdsModel(preset="T2")
    users: list[UserModel] = Field(min_length=1)
    props: list[PropModel] = Field(min_length=1)
    objects: list[ObjectModel] = Field(min_length=1)
    script: list[MoveModel] = []
    game: GameModel | None = None


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _problem(err: dict) -> str:
    kind = err.get("type", "")
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "missing"
    if kind == "finite_number":
        return "must be a finite number"
    return err.get("msg", "invalid").removeprefix("Value error, ")


def _semantic_checks(m: SceneModel) -> list[tuple[str, str]]:
    """Problems that need the whole scene: ids, ownership, positions on the table, overlaps."""
    errs: list[tuple[str, str]] = []
    w, h = m.table.size

    def on_table(p, key: str, half: float = 0.0) -> None:
        if not (half <= p[0] <= w - half and half <= p[1] <= h - half):
            what = "position" if half == 0 else f"{2 * half:g} m footprint at"
            errs.append((key, f"{what} {tuple(p)} is off the {w:g} × {h:g} m table"))

    for group, items in (("users", m.users), ("props", m.props), ("objects", m.objects)):
        seen: dict[str, int] = {}
        for i, it in enumerate(items):
            if it.id in seen:
                errs.append((f"{group}[{i}].id", f"duplicate id {it.id!r} (also {group}[{seen[it.id]}])"))
            seen.setdefault(it.id, i)
    tokens: dict[str, int] = {}
    for i, u in enumerate(m.users):
        if u.token is not None and u.token in tokens:
            errs.append((f"users[{i}].token", f"the same token as users[{tokens[u.token]}]: each user needs its own"))
        if u.token is not None:
            tokens.setdefault(u.token, i)
    users = {u.id for u in m.users}
    objects = {o.id: o for o in m.objects}
    for i, u in enumerate(m.users):
        for key in ("reset_point", "rest_point", "hand"):
            p = getattr(u, key)
            if p is not None:
                on_table(p, f"users[{i}].{key}")
    for i, p in enumerate(m.props):
        on_table(p.position, f"props[{i}].position", (p.size or DEFAULT_PROP_SIZE) / 2)
    for i, a in enumerate(m.props):
        for j in range(i):
            b = m.props[j]
            reach = ((a.size or DEFAULT_PROP_SIZE) + (b.size or DEFAULT_PROP_SIZE)) / 2
            reach -= 1e-12  # squares that only touch do not overlap (as in the engine's geometry)
            if abs(a.position[0] - b.position[0]) < reach and abs(a.position[1] - b.position[1]) < reach:
                errs.append((f"props[{i}].position", f"prop {a.id!r} overlaps prop {b.id!r} (props[{j}])"))
    cube = OBJECT_SIZE / 2
    for i, o in enumerate(m.objects):
        on_table(o.position, f"objects[{i}].position", cube)
        if o.owner is not None and o.owner not in users:
            errs.append((f"objects[{i}].owner", f"unknown user {o.owner!r}"))
    if not m.script and m.game is None:
        for i, u in enumerate(m.users):
            if not any(o.owner in (None, u.id) for o in m.objects):
                errs.append((f"users[{i}]", f"user {u.id!r} owns no object, so no script can be generated"
                             " for it (give a [[script]] or an object)"))
    gone: set[str] = set()
    for i, mv in enumerate(m.script):
        if mv.user not in users:
            errs.append((f"script[{i}].user", f"unknown user {mv.user!r}"))
        if mv.object not in objects:
            errs.append((f"script[{i}].object", f"unknown object {mv.object!r}"))
        else:
            owner = objects[mv.object].owner
            if owner is not None and owner != mv.user and mv.user in users:
                errs.append((f"script[{i}].object", f"object {mv.object!r} belongs to {owner!r}, not {mv.user!r}"))
            if mv.object in gone:
                errs.append((f"script[{i}].object", f"object {mv.object!r} was captured earlier"))
        on_table(mv.target, f"script[{i}].target", cube)
        if mv.captures is not None:
            if mv.captures not in objects:
                errs.append((f"script[{i}].captures", f"unknown object {mv.captures!r}"))
            gone.add(mv.captures)
    if m.game is not None:
        errs += _game_checks(m)
    return errs


def _game_checks(m: SceneModel) -> list[tuple[str, str]]:
    """A ``[game]``'s problems: its players, its position, its board on the table, the pieces on it."""
    errs: list[tuple[str, str]] = []
    g = m.game.build(m.users, m.table.size)
    users = {u.id for u in m.users}
    if m.game.black is None and len(m.users) < 2:
        errs.append(("game.black", "the scene has one user: name black's player (it may be white's)"))
    for key in ("white", "black"):
        given = getattr(m.game, key)
        if given is not None and given not in users:
            errs.append((f"game.{key}", f"unknown user {given!r}"))
    if m.script:
        errs.append(("script", "a [game] scene is played in free mode, by its users' moves: it has no [[script]]"))
    w, h = m.table.size
    side = 8 * g.square
    if side > w + 1e-9 or side > h + 1e-9:
        errs.append(("game.square", f"an 8 × {g.square:g} m board does not fit the {w:g} × {h:g} m table"))
    elif not (-1e-9 <= g.origin[0] and g.origin[0] + side <= w + 1e-9 and -1e-9 <= g.origin[1]
              and g.origin[1] + side <= h + 1e-9):
        errs.append(("game.origin", f"the {side:g} m board from {tuple(g.origin)} runs off the {w:g} × {h:g} m table"))
    try:
        board = start_board(g.fen)
    except GameError as e:
        errs.append(("game.fen", str(e)))
        return errs
    if any(k.startswith("game.") for k, _ in errs):
        return errs  # no board or no players to stand the pieces on: their own problems would only repeat it
    objects = [ObjectSpec(o.id, tuple(o.position), o.owner) for o in m.objects]
    errs += piece_squares(g, board, objects)[1]
    return errs


def parse_scene(data: dict, source: str = "<scene>") -> SceneSpec:
    try:
        m = SceneModel.model_validate(data)
    except ValidationError as e:
        lines = [f"{source}: {_loc(err['loc'])}: {_problem(err)}" for err in e.errors()]
        raise SceneFileError("\n".join(lines)) from None
    errs = _semantic_checks(m)
    if errs:
        raise SceneFileError("\n".join(f"{source}: {k}: {p}" for k, p in errs))
    return SceneSpec(
        name=m.name,
        table=Table(size=tuple(m.table.size)),
        thresholds=m.thresholds.build(),
        users=tuple(UserSpec(u.id, tuple(u.reset_point), u.rest_point and tuple(u.rest_point),
                             u.hand and tuple(u.hand), u.token) for u in m.users),
        props=tuple(PropSpec(p.id, tuple(p.position), p.size) for p in m.props),
        objects=tuple(ObjectSpec(o.id, tuple(o.position), o.owner) for o in m.objects),
        script=tuple(MoveSpec(mv.user, mv.object, tuple(mv.target)) for mv in m.script),
        captures=tuple((i, mv.captures) for i, mv in enumerate(m.script) if mv.captures is not None),
        game=None if m.game is None else m.game.build(m.users, m.table.size),
    )


def load_scene(path: str | Path) -> SceneSpec:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise SceneFileError(f"{path}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise SceneFileError(f"{path}: not a UTF-8 text file (byte {e.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneFileError(f"{path}: not valid TOML: {e}") from None
    return parse_scene(data, str(path))


def scene_to_dict(spec: SceneSpec) -> dict:
    """The inverse of :func:`parse_scene` (for saving generated scenes)."""
    th = spec.thresholds
    thresholds = {"preset": th.name} if th.name in PRESETS and PRESETS[th.name] == th.with_rule(ONE_SIDED) else \
        {"angular_deg": th.angular_deg, "translation": th.translation}
    if th.translation_rule != ONE_SIDED:  # the default is left unsaid, as in a hand-written file
        thresholds["translation_rule"] = th.translation_rule

    def pt(p):
        return [float(p[0]), float(p[1])]

    def drop_none(d):
        return {k: v for k, v in d.items() if v is not None}

    captured = dict(spec.captures)
    out = {
        "name": spec.name,
        "table": {"size": [float(x) for x in spec.table.size]},
        "thresholds": thresholds,
        "users": [drop_none({"id": u.id, "reset_point": pt(u.reset_point),
                             "rest_point": u.rest_point and pt(u.rest_point), "hand": u.hand and pt(u.hand),
                             "token": u.token}) for u in spec.users],
        "props": [drop_none({"id": p.id, "position": pt(p.position), "size": p.size}) for p in spec.props],
        "objects": [drop_none({"id": o.id, "position": pt(o.position), "owner": o.owner}) for o in spec.objects],
        "script": [drop_none({"user": mv.user, "object": mv.object, "target": pt(mv.target),
                              "captures": captured.get(i)}) for i, mv in enumerate(spec.script)],
    }
    g = spec.game
    if g is not None:  # only then: the scene of a session without a game stays as it was
        out["game"] = drop_none({"kind": g.kind, "white": g.white, "black": g.black, "square": float(g.square),
                                 "origin": pt(g.origin), "fen": None if g.fen == CHESS_START else g.fen})
        if not out["script"]:
            del out["script"]  # a game has none
    return out


def dump_scene(spec: SceneSpec) -> str:
    text = tomli_w.dumps(scene_to_dict(spec))
    # tomli-w writes every array over several lines; points read better on one.
    return re.sub(r"\[\n\s+([^\[\]\n]+),\n\s+([^\[\]\n]+),\n\]", r"[\1, \2]", text)
