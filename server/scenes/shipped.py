"""The scene files shipped with pihr (``config/scenes``, installed as ``pihr.config``), found by
name with ``importlib.resources`` so that ``--scene chess`` works from a plain install."""

from __future__ import annotations

import argparse
from importlib.resources import files
from pathlib import Path


def shipped_scenes() -> dict[str, Path]:
    """Name → file of every shipped scene."""
    folder = files("pihr.config").joinpath("scenes")
    return {Path(t.name).stem: Path(str(t)) for t in folder.iterdir() if t.name.endswith(".toml")}


def scene_path(value: str) -> Path:
    """A scene argument: a path (a missing file is then the scene loader's clear error), else the
    shipped scene of that name."""
    path = Path(value)
    if path.suffix or len(path.parts) > 1 or path.exists():
        return path
    shipped = shipped_scenes()
    if value in shipped:
        return shipped[value]
    raise argparse.ArgumentTypeError(
        f"no scene file {value!r} and no shipped scene of that name (shipped: {', '.join(sorted(shipped))})")


DEMO_SCENE = "chess"
"""The shipped scene ``pihr demo`` plays."""
