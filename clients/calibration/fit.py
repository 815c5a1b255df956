"""The fit of ``table_from_tracking`` to recorded point pairs (least squares, :func:`fit_rigid`)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from pihr.clients.trackers.transform import Rigid, fit_rigid


def calibrate(recorded: Sequence[tuple[Sequence[float], Sequence[float]]], scale: bool = False
              ) -> tuple[Rigid, float, np.ndarray]:
    """Fit ``table_from_tracking`` to recorded ``(tracking_xyz, table_xyz)`` pairs (metres).

    Returns the transform, the RMS residual (m) and each pair's residual distance ``(N,)`` (m),
    so that a badly recorded point can be named. Rigid (scale 1) unless ``scale``. Raises
    ValueError for fewer than 3 pairs or collinear tracking points."""
    if len(recorded) < 3:
        raise ValueError(f"too few points: {len(recorded)}, need at least 3 that are not collinear")
    src = np.array([p[0] for p in recorded], dtype=float)
    dst = np.array([p[1] for p in recorded], dtype=float)
    if src.shape != (len(recorded), 3) or dst.shape != src.shape:
        raise ValueError("each recorded pair is (tracking x, y, z), (table x, y, z)")
    fit, rms = fit_rigid(src, dst, scale=scale)
    per_point = np.linalg.norm(dst - fit.apply(src), axis=1)
    return fit, rms, per_point
