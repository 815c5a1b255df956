"""Recording the calibration points: a tracker held on known table points, one after another.

For each table point the user is asked to put the tracker there and confirm; the tracker's
position is then averaged over ``samples`` valid frames (invalid frames are waited out), and the
spread of those samples is reported so that a tracker that moved while recording is seen. The
pairs go to a CSV (:func:`pihr.clients.calibration.points.write_points`) that
``pihr calibrate --points`` reads.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from pihr.clients.trackers.base import TrackerBackend, TrackerError


def record(backend: TrackerBackend, serial: str, table_points: Sequence[Sequence[float]], samples: int = 60,
           ready: Callable[[int, Sequence[float]], None] = lambda i, p: None, timeout: float = 30.0,
           sleep: Callable[[float], None] = time.sleep) -> list[tuple[tuple, tuple, float]]:
    """(tracking position, table point, spread in m) per table point. ``ready(i, point)`` returns
    once the tracker is on point ``i`` (it prompts the user, or in a test moves a mock)."""
    out = []
    for i, point in enumerate(table_points):
        ready(i, point)
        got: list[np.ndarray] = []
        deadline = time.monotonic() + timeout
        while len(got) < samples:
            if time.monotonic() > deadline:
                raise TrackerError(f"tracker {serial}: only {len(got)} of {samples} valid poses on point {i + 1} "
                                   f"within {timeout:g} s (is it switched on and seen by the base stations?)")
            d = backend.poses().devices.get(serial)
            if d is not None and d.valid:
                got.append(np.asarray(d.position, dtype=float))
            sleep(1.0 / backend.rate_hz)
        arr = np.array(got)
        mean = arr.mean(axis=0)
        spread = float(np.sqrt(((arr - mean) ** 2).sum(axis=1).mean()))
        out.append((tuple(float(v) for v in mean), tuple(float(v) for v in point), spread))
    return out
