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


def budget_chart(rows: list[dict], path: Path, title: str = "") -> None:
    """``bench/budget.py``: reset rate against the decision budget, one curve per method (± 1 se of
    the paired difference to no budget), no budget drawn at the right edge."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    finite = sorted({r["budget_ms"] for r in rows if r["budget_ms"] is not None})
    edge = finite[-1] * 2 if finite else 1.0
    for method in dict.fromkeys(r["method"] for r in rows):
        sel = sorted((r for r in rows if r["method"] == method), key=lambda r: r["budget_ms"] or edge)
        x = [r["budget_ms"] or edge for r in sel]
        y = [r["reset_rate"] for r in sel]
        se = [r.get("diff_vs_none_se", 0.0) for r in sel]
        ax.errorbar(x, y, yerr=se, marker="o", ms=4, capsize=2, label=method)
    ax.set_xscale("log")
    ax.set_xticks(finite + [edge], [f"{b:g}" for b in finite] + ["none"])
    ax.set_xlabel("decision budget (ms)")
    ax.set_ylabel("reset rate")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    save(fig, path)
