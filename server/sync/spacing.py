"""Spacing: let things of one kind through at most ``rate`` a second, each at its own time. Pure.

Used where a flood must not cost the poses: the handshakes of an address in back-off
(``admission``), the ``/events`` pages (``pihr.server.net.app``). A newcomer is never refused
while its turn comes within ``longest``; it is told how long to wait, and waiting costs the
server a timer, not work.
"""

from __future__ import annotations

from collections.abc import Hashable


class Spacing:
    def __init__(self, rate_per_s: float, keep: int = 1024) -> None:
        if not rate_per_s > 0:
            raise ValueError("rate_per_s must be > 0")
        self.gap = 1.0 / rate_per_s
        self.keep = keep
        self._next: dict[Hashable, float] = {}
        """key → when its next one may go."""

    def wait(self, key: Hashable, now: float, longest: float) -> float | None:
        """How long the next one of ``key`` waits from ``now`` (0: at once), its turn taken; or
        None when that would be longer than ``longest`` (no turn taken: refuse it)."""
        at = max(self._next.get(key, now), now)
        if at - now > longest:
            return None
        self._next[key] = at + self.gap
        if len(self._next) > self.keep:
            self._forget(now)
        return at - now

    def _forget(self, now: float) -> None:
        """Keys whose turn has come hold nothing: dropped, so many keys cost no memory."""
        for key in [k for k, at in self._next.items() if at <= now]:
            del self._next[key]
