"""The engine's view of a scene: the table, the props and the virtual objects on the table plane.

Planar positions in metres (docs/design.md §1). Ids ride along only so that a decision can be reported;
the engine works on indices.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class Table:
    size: tuple[float, float] = (2.0, 2.0)
    origin: tuple[float, float] = (0.0, 0.0)

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.origin, dtype=float)

    @property
    def hi(self) -> np.ndarray:
        return self.lo + np.asarray(self.size, dtype=float)

    def translated(self, delta) -> "Table":
        # the origin's coordinates plus delta's, as floats (what ``lo + delta`` gives), without ``replace``'s cost
        dx, dy = np.asarray(delta, dtype=float).reshape(2).tolist()
        return type(self)(self.size, (float(self.origin[0]) + dx, float(self.origin[1]) + dy))


def _points(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: positions must be finite")
    return arr


@dataclass(frozen=True)
class Scene:
    table: Table
    props: np.ndarray
    """(K, 2) prop positions."""
    objects: np.ndarray
    """(M, 2) virtual object positions."""
    prop_sizes: np.ndarray | None = None
    """(K,) footprint sides; None: every prop has the settings' footprint."""
    prop_ids: tuple[str, ...] = field(default=())
    object_ids: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "props", _points(self.props, "props"))
        object.__setattr__(self, "objects", _points(self.objects, "objects"))
        if self.prop_sizes is not None:
            sizes = np.asarray(self.prop_sizes, dtype=float).reshape(-1)
            if sizes.shape[0] != self.props.shape[0]:
                raise ValueError("prop_sizes must have one entry per prop")
            object.__setattr__(self, "prop_sizes", sizes)
        if not self.prop_ids:
            object.__setattr__(self, "prop_ids", tuple(f"R{i + 1}" for i in range(len(self.props))))
        if not self.object_ids:
            object.__setattr__(self, "object_ids", tuple(f"V{i + 1}" for i in range(len(self.objects))))

    @property
    def n_props(self) -> int:
        return int(self.props.shape[0])

    @property
    def n_objects(self) -> int:
        return int(self.objects.shape[0])

    def sizes(self, default: float) -> np.ndarray:
        return np.full(self.n_props, default) if self.prop_sizes is None else self.prop_sizes

    def with_prop(self, index: int, position) -> "Scene":
        props = self.props.copy()
        props[index] = position
        return replace(self, props=props)

    def with_object(self, index: int, position) -> "Scene":
        objects = self.objects.copy()
        objects[index] = position
        return replace(self, objects=objects)

    def only_objects(self, keep: np.ndarray) -> "Scene":
        """The scene with only the objects where ``keep`` is true (e.g. pieces still on the board)."""
        keep = np.asarray(keep, dtype=bool)
        return replace(self, objects=self.objects[keep],
                       object_ids=tuple(i for i, k in zip(self.object_ids, keep) if k))

    def translated(self, delta) -> "Scene":
        d = np.asarray(delta, dtype=float)
        return replace(self, table=self.table.translated(d), props=self.props + d, objects=self.objects + d)
