"""The one small interface every tracker backend has.

``poses()`` returns the newest frame: the time it was sampled (seconds, the backend's monotonic
clock) and, per device id (a tracker's serial number), its position (metres, tracking space),
orientation (a unit quaternion ``(x, y, z, w)``, scalar last as in scipy and Unity) and whether
the pose is valid (tracked this frame). The streamer maps device ids to roles and tracking space
to the table frame (``clients.calibration``); a backend knows nothing of either.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


class TrackerError(RuntimeError):
    """The backend cannot run (no runtime, no device): the message is the one line to show."""


@dataclass(frozen=True)
class DevicePose:
    position: np.ndarray
    """(3,) metres, tracking space."""
    quaternion: np.ndarray
    """(4,) unit quaternion (x, y, z, w)."""
    valid: bool = True


@dataclass(frozen=True)
class TrackerFrame:
    t: float
    """When the poses were sampled (s, the backend's monotonic clock)."""
    devices: dict[str, DevicePose]
    events: list[dict] = field(default_factory=list)
    """Devices connected or gone since the last frame: ``{"kind": "connected"|"disconnected",
    "device": id}``; a mock user's own actions also come here (``{"kind": "grabbed"}`` ...)."""


@runtime_checkable
class TrackerBackend(Protocol):
    rate_hz: float
    """How often ``poses()`` has a new frame."""

    def poses(self) -> TrackerFrame:
        """The newest frame (called on the streamer's fixed-rate schedule)."""
        ...

    def close(self) -> None:
        ...
