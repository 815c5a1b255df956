"""HTC Vive trackers (and controllers) through pyopenvr, beside a running SteamVR.

Starts as a background application (``VRApplication_Background``: no compositor, no headset
needed to be worn; ``VRApplication_Other`` on request), reads every device's pose with
``getDeviceToAbsoluteTrackingPose`` in the standing universe on the streamer's schedule, finds
devices by class (generic trackers and controllers) and serial number, follows hot-plug events
(activated / deactivated), and reports a pose as invalid when OpenVR says so (the streamer skips
it). Without SteamVR, :class:`OpenVRBackend` raises :class:`TrackerError` with OpenVR's own init
error and its code, in one line.
"""

from __future__ import annotations

import os
import tempfile
import time
from types import ModuleType

import numpy as np

from pihr.clients.trackers.base import DevicePose, TrackerError, TrackerFrame
from pihr.clients.trackers.transform import pose_from_matrix34

TRACKED_CLASSES = ("TrackedDeviceClass_GenericTracker", "TrackedDeviceClass_Controller")
"""Device classes streamed (hands and props wear trackers or hold controllers)."""


def _import_openvr() -> ModuleType:
    try:
        import openvr
    except ImportError as e:  # pragma: no cover - openvr is a dependency
        raise TrackerError(f"pyopenvr is not installed ({e}): pip install 'pihr[tracker]'") from None
    return openvr


def _flush_c_stdio() -> None:
    try:
        import ctypes
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library to flush (not on Linux/macOS)
        pass


def _init_quietly(openvr: ModuleType, app_type: int):
    """``openvr.init`` with what the native library prints meanwhile (its complaints go to the
    process's stdout and stderr) caught, so that a failure is one line of ours. Returns
    (system, error, native text)."""
    saved = {}
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        for fd in (1, 2):
            try:
                saved[fd] = os.dup(fd)
                os.dup2(tmp.fileno(), fd)
            except OSError:  # no such descriptor to redirect
                pass
        try:
            return openvr.init(app_type), None, ""
        except openvr.OpenVRError as e:
            error = e
        finally:
            _flush_c_stdio()  # the native library writes through C's buffered streams
            for fd, old in saved.items():
                os.dup2(old, fd)
                os.close(old)
        tmp.seek(0)
        return None, error, tmp.read().decode(errors="replace").strip()


def describe_init_error(openvr: ModuleType, error: Exception, native: str = "") -> str:
    """One line: OpenVR's init error, its code, its description, and what to do."""
    code = getattr(error, "error_value", None)
    text = ""
    if code is not None and hasattr(openvr, "getVRInitErrorAsEnglishDescription"):
        try:
            text = openvr.getVRInitErrorAsEnglishDescription(int(code))
            text = text.decode() if isinstance(text, bytes) else str(text)
        except Exception:  # noqa: BLE001 - the description is a nicety
            text = ""
    parts = [f"OpenVR did not start: {type(error).__name__}" + (f" (code {int(code)})" if code is not None else "")]
    parts += [x for x in (text, native.splitlines()[-1] if native else "") if x]
    parts.append("is SteamVR installed and running? (or use --backend mock)")
    return "; ".join(parts)


class OpenVRBackend:
    def __init__(self, rate_hz: float = 90.0, app_type: str = "background", module: ModuleType | None = None) -> None:
        self.rate_hz = float(rate_hz)
        self.vr_mod = module or _import_openvr()
        vr = self.vr_mod
        kind = {"background": vr.VRApplication_Background, "other": vr.VRApplication_Other}.get(app_type)
        if kind is None:
            raise TrackerError(f"unknown OpenVR application type {app_type!r}: background or other")
        self.system, error, native = _init_quietly(vr, kind)
        if error is not None:
            raise TrackerError(describe_init_error(vr, error, native))
        self._classes = {getattr(vr, c) for c in TRACKED_CLASSES if hasattr(vr, c)}
        self.serials: dict[int, str] = {}
        """OpenVR device index → serial, for the devices streamed."""
        self._pending: list[dict] = []
        self._poses = None
        for index in range(vr.k_unMaxTrackedDeviceCount):
            self._consider(index, announce=True)

    def _consider(self, index: int, announce: bool) -> None:
        """Add the device at ``index`` when it is a tracker or controller that is connected."""
        s, vr = self.system, self.vr_mod
        if not s.isTrackedDeviceConnected(index) or s.getTrackedDeviceClass(index) not in self._classes:
            return
        try:
            serial = s.getStringTrackedDeviceProperty(index, vr.Prop_SerialNumber_String)
        except vr.OpenVRError:
            return
        serial = serial.decode() if isinstance(serial, bytes) else str(serial)
        if self.serials.get(index) != serial:
            self.serials[index] = serial
            if announce:
                self._pending.append({"kind": "connected", "device": serial})

    def _events(self) -> list[dict]:
        vr = self.vr_mod
        event = vr.VREvent_t()
        while self.system.pollNextEvent(event):
            index = event.trackedDeviceIndex
            if event.eventType == vr.VREvent_TrackedDeviceActivated:
                self._consider(index, announce=True)
            elif event.eventType == vr.VREvent_TrackedDeviceDeactivated and index in self.serials:
                self._pending.append({"kind": "disconnected", "device": self.serials.pop(index)})
        out, self._pending = self._pending, []
        return out

    def poses(self) -> TrackerFrame:
        vr = self.vr_mod
        events = self._events()
        t = time.monotonic()
        self._poses = self.system.getDeviceToAbsoluteTrackingPose(vr.TrackingUniverseStanding, 0, self._poses)
        devices: dict[str, DevicePose] = {}
        for index, serial in self.serials.items():
            p = self._poses[index]
            m = np.array([[p.mDeviceToAbsoluteTracking[r][c] for c in range(4)] for r in range(3)], dtype=float)
            valid = bool(p.bPoseIsValid) and bool(p.bDeviceIsConnected) and np.all(np.isfinite(m))
            if valid:
                position, quaternion = pose_from_matrix34(m)
            else:
                position, quaternion = np.full(3, np.nan), np.array([0.0, 0.0, 0.0, 1.0])
            devices[serial] = DevicePose(position, quaternion, valid)
        return TrackerFrame(t, devices, events)

    def close(self) -> None:
        try:
            self.vr_mod.shutdown()
        except Exception:  # noqa: BLE001 - closing a runtime that is already gone
            pass
