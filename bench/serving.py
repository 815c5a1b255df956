"""What the benchmarks that start ``pihr serve`` share: waiting until it answers."""

from __future__ import annotations

import subprocess
import time
import urllib.request


def wait_healthy(proc: subprocess.Popen, url: str, seconds: float = 60.0) -> subprocess.Popen:
    """``proc`` once ``url`` (its ``/health``) answers; SystemExit with its stderr if it exits first."""
    deadline = time.monotonic() + seconds
    while True:
        if proc.poll() is not None:
            raise SystemExit(f"pihr serve exited: {proc.stderr.read() if proc.stderr else ''}")
        try:
            urllib.request.urlopen(url, timeout=1).read()
            return proc
        except OSError:
            if time.monotonic() > deadline:
                raise SystemExit("pihr serve did not start") from None
            time.sleep(0.05)
