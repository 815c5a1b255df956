"""What the study benches share: the paired p of two series over seeds, and writing a Markdown
table both to its file and to stdout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import stats


def paired_p(a: np.ndarray, b: np.ndarray) -> str:
    """The paired t-test's p over seeds, as the docs print it (1 when the series are equal)."""
    p = stats.ttest_rel(a, b).pvalue if np.any(a != b) else 1.0
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def publish(lines: list[str], path: Path) -> int:
    """Write ``lines`` to ``path`` (its folder made) and print them; the bench's exit code."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0
