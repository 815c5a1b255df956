"""What every benchmark chart does alike: matplotlib without a screen, and the PNG written."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display here, nor in CI)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save(fig, path: Path, tight: bool = True, **kw) -> None:
    """Lay out (``tight``), write ``path`` (its folder made), and free the figure."""
    if tight:
        fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, **kw)
    fig.clf()
    pyplot().close(fig)


def write_doc(doc: dict, out: Path, name: str, script: str, argv) -> Path:
    """The benchmark's JSON under ``out``, with the command that made it and the machine."""
    doc["command"] = " ".join(["python", f"bench/{script}"] + (list(argv) if argv is not None else sys.argv[1:]))
    doc["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()}
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    path.write_text(json.dumps(doc, indent=1))
    return path
