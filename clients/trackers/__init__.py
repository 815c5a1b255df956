"""Tracker backends: where the hand and prop poses come from (OpenVR, or a mock for tests)."""

from pihr.clients.trackers.base import DevicePose, TrackerBackend, TrackerError, TrackerFrame

__all__ = ["DevicePose", "TrackerBackend", "TrackerError", "TrackerFrame"]
