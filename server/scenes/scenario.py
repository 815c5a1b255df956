"""A study scenario: the scene, its users, and the script of moves, independent of any file.

Scene files (``pihr.server.scenes.scene_file``) and the paper's generated scenes (``generate``) both produce
a :class:`SceneSpec`; the session and the simulator consume it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from pihr.server.engine import Scene, Table, Thresholds
from pihr.server.engine.gains import PRESETS

Point = tuple[float, float]

DEFAULT_RESET_INSET = 0.05
"""Reset point distance from the table's bottom-right corner in generated scenes (m)."""
OBJECT_SIZE = 0.10
"""Side of a virtual cube (m): targets and generated layouts keep cubes apart by this much."""


@dataclass(frozen=True)
class UserSpec:
    id: str
    reset_point: Point
    rest_point: Point | None = None
    hand: Point | None = None
    """Real (= virtual) hand at the start; the reset point when None."""
    token: str | None = None

    @property
    def start_hand(self) -> Point:
        return self.hand if self.hand is not None else self.reset_point


@dataclass(frozen=True)
class PropSpec:
    id: str
    position: Point
    size: float | None = None


@dataclass(frozen=True)
class ObjectSpec:
    id: str
    position: Point
    owner: str | None = None


@dataclass(frozen=True)
class MoveSpec:
    user: str
    object: str
    target: Point


CHESS_START = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"
"""The standard start position (FEN): a ``[game]`` without ``fen``."""


@dataclass(frozen=True)
class GameSpec:
    """A game the session follows (``[game]`` in a scene file; docs/design.md §10): who plays which side, the
    start position, and where the board lies on the table. ``origin`` is a1's outer corner; files run along +x,
    ranks along +y (white's side at the near edge, y = 0); each square is ``square`` m wide. Squares are
    numbered as python-chess numbers them (a1 = 0, b1 = 1, …, h8 = 63)."""

    white: str
    black: str
    square: float
    origin: Point
    fen: str = CHESS_START
    kind: str = "chess"

    def centre(self, square: int) -> Point:
        """The centre of ``square`` (0-63), to the µm (a scene file's numbers stay short)."""
        f, r = square % 8, square // 8
        return (round(self.origin[0] + self.square * (f + 0.5), 6), round(self.origin[1] + self.square * (r + 0.5), 6))

    def square_at(self, point) -> int | None:
        """The square containing ``point`` (x, y), or None off the board (a point on a line between two squares
        is in the one above or to the right)."""
        f = math.floor((float(point[0]) - self.origin[0]) / self.square)
        r = math.floor((float(point[1]) - self.origin[1]) / self.square)
        return r * 8 + f if 0 <= f < 8 and 0 <= r < 8 else None


@dataclass(frozen=True)
class SceneSpec:
    name: str
    table: Table
    thresholds: Thresholds
    users: tuple[UserSpec, ...]
    props: tuple[PropSpec, ...]
    objects: tuple[ObjectSpec, ...]
    script: tuple[MoveSpec, ...] = ()
    captures: tuple[tuple[int, str], ...] = field(default=())
    """(move index, object id): after that move, the object leaves the board (chess captures)."""
    game: GameSpec | None = None
    """A game the session follows (free mode): its moves are the users', checked by its rules."""

    def engine_scene(self, footprint: float = 0.10) -> Scene:
        sizes = np.array([p.size if p.size is not None else footprint for p in self.props])
        return Scene(self.table, np.array([p.position for p in self.props], dtype=float).reshape(-1, 2),
                     np.array([o.position for o in self.objects], dtype=float).reshape(-1, 2),
                     prop_sizes=sizes, prop_ids=tuple(p.id for p in self.props),
                     object_ids=tuple(o.id for o in self.objects))

    def with_thresholds(self, thresholds: Thresholds) -> "SceneSpec":
        return replace(self, thresholds=thresholds)

    def with_script(self, script) -> "SceneSpec":
        return replace(self, script=tuple(script))

    def user(self, user_id: str) -> UserSpec:
        for u in self.users:
            if u.id == user_id:
                return u
        raise KeyError(user_id)


# --- the paper's generated scenes -------------------------------------------------------------

def _seq(seed: int, stream: int) -> np.random.Generator:
    """Independent random streams of one seed: 0 the layout, 1 the script."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), stream]))


def _apart(points: list[np.ndarray], p: np.ndarray, gap: float) -> bool:
    return all(np.max(np.abs(p - q)) >= gap for q in points)


def _scatter(rng: np.random.Generator, n: int, lo: np.ndarray, hi: np.ndarray, gap: float,
             taken: list[np.ndarray] | None = None, tries: int = 100_000) -> list[np.ndarray]:
    """n points uniform in the box [lo, hi], each at least ``gap`` apart (square footprints)."""
    out: list[np.ndarray] = []
    others = list(taken or [])
    for _ in range(tries):
        if len(out) == n:
            return out
        p = rng.uniform(lo, hi)
        if _apart(out + others, p, gap):
            out.append(p)
    raise ValueError(f"could not lay out {n} footprints of {gap} m apart in the box {lo}..{hi}")


CLUSTER_RADIUS = 0.30
"""Scene C: props are laid out in a square of this half-side around a random centre (m)."""


def generate(kind: str, seed: int, moves: int | None = None, thresholds: Thresholds | None = None,
             n_objects: int = 10, n_props: int = 5, table_size: Point = (2.0, 2.0)) -> SceneSpec:
    """The paper's single-user study scenes (its §4, Fig. 8; 50 moves by default): objects uniform on the table,
    props uniform (scene U) or clustered (scene C), reset point at the bottom-right corner,
    and a script of random objects to random targets, all laid out from ``seed``."""
    kind = kind.upper()
    if kind == "TWO-USER":
        return generate_two_user(seed, 25 if moves is None else moves, thresholds, n_objects, n_props, table_size)
    moves = 50 if moves is None else moves
    if kind not in ("U", "C"):
        raise ValueError(f"unknown generated scene {kind!r}; choose U, C or two-user")
    rng = _seq(seed, 0)
    table = Table(size=(float(table_size[0]), float(table_size[1])))
    half = OBJECT_SIZE / 2.0
    lo, hi = table.lo + half, table.hi - half
    objects = _scatter(rng, n_objects, lo, hi, OBJECT_SIZE)
    if kind == "U":
        props = _scatter(rng, n_props, lo, hi, OBJECT_SIZE)
    else:
        centre = rng.uniform(lo + CLUSTER_RADIUS, hi - CLUSTER_RADIUS)
        props = _scatter(rng, n_props, np.maximum(centre - CLUSTER_RADIUS, lo),
                         np.minimum(centre + CLUSTER_RADIUS, hi), OBJECT_SIZE)
    reset = (float(table.hi[0] - DEFAULT_RESET_INSET), float(table.lo[1] + DEFAULT_RESET_INSET))
    spec = SceneSpec(
        name=f"generated-{kind}-seed{seed}",
        table=table,
        thresholds=thresholds or PRESETS["T2"],
        users=(UserSpec("u1", reset),),
        props=tuple(PropSpec(f"R{i + 1}", (float(p[0]), float(p[1]))) for i, p in enumerate(props)),
        objects=tuple(ObjectSpec(f"V{i + 1}", (float(p[0]), float(p[1])), "u1") for i, p in enumerate(objects)),
    )
    return spec.with_script(generate_script(spec, seed, moves))


def generate_script(spec: SceneSpec, seed: int, moves: int) -> list[MoveSpec]:
    """``moves`` moves per user, turns alternating between users in their order: each a random
    object of that user (any object when nobody owns it) to a random target on the table where
    the cube overlaps no other cube as they stand then. The virtual layout follows the script
    alone, so every method sees the same script and the same virtual scene."""
    rng = _seq(seed, 1)
    half = OBJECT_SIZE / 2.0
    lo, hi = spec.table.lo + half, spec.table.hi - half
    positions = {o.id: np.asarray(o.position, dtype=float) for o in spec.objects}
    owner = {o.id: o.owner for o in spec.objects}
    script: list[MoveSpec] = []
    users = [u.id for u in spec.users]
    for step in range(moves * len(users)):
        user = users[step % len(users)]
        mine = [oid for oid in positions if owner[oid] in (user, None)]
        if not mine:
            raise ValueError(f"user {user!r} owns no object to move")
        oid = mine[int(rng.integers(len(mine)))]
        others = [p for k, p in positions.items() if k != oid]
        target = _scatter(rng, 1, lo, hi, OBJECT_SIZE, taken=others)[0]
        positions[oid] = target
        script.append(MoveSpec(user, oid, (float(target[0]), float(target[1]))))
    return script


REST_INSET = 0.10
"""Two-user scene: each rest point is this far in from the middle of its user's table edge (m)."""


def generate_two_user(seed: int, moves: int = 25, thresholds: Thresholds | None = None,
                      n_objects: int = 10, n_props: int = 5, table_size: Point = (2.0, 2.0)) -> SceneSpec:
    """The paper's two-user study scene (its §5, Fig. 11): objects uniform, half owned by each
    user, props uniform; user u1 at the near edge (y = 0) with its reset point at the
    bottom-right corner, u2 at the far edge with its reset point at the top-left corner; a rest
    point at the middle of each user's edge. ``moves`` moves per user, turns alternating."""
    rng = _seq(seed, 0)
    table = Table(size=(float(table_size[0]), float(table_size[1])))
    half = OBJECT_SIZE / 2.0
    lo, hi = table.lo + half, table.hi - half
    objects = _scatter(rng, n_objects, lo, hi, OBJECT_SIZE)
    props = _scatter(rng, n_props, lo, hi, OBJECT_SIZE)
    w, h = table.size
    inset = DEFAULT_RESET_INSET
    users = (
        UserSpec("u1", (w - inset, inset), rest_point=(w / 2.0, REST_INSET)),
        UserSpec("u2", (inset, h - inset), rest_point=(w / 2.0, h - REST_INSET)),
    )
    owners = ["u1" if i < n_objects // 2 else "u2" for i in range(n_objects)]
    spec = SceneSpec(
        name=f"generated-two-user-seed{seed}",
        table=table,
        thresholds=thresholds or PRESETS["T2"],
        users=users,
        props=tuple(PropSpec(f"R{i + 1}", (float(p[0]), float(p[1]))) for i, p in enumerate(props)),
        objects=tuple(ObjectSpec(f"V{i + 1}", (float(p[0]), float(p[1])), owners[i]) for i, p in enumerate(objects)),
    )
    return spec.with_script(generate_script(spec, seed, moves))
