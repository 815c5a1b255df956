"""Who may hold a connection before saying a valid ``hello``: the admission policy, pure.

The clock is passed in (``now``, session seconds) and nothing here does I/O: the SyncManager
consults it, the app closes what it is told to. The rules (numbers in ``limits.Limits``):

- connections that have not joined have their own pool (``max_unjoined``, and
  ``max_unjoined_per_address``), apart from the joined users' ``max_connections``. A new one over
  either cap closes the oldest not-joined connection (of its address, or of all), so strangers
  can never keep a user with a valid token out, even from the same address (NAT, loopback);
- a connection's hello deadline counts from its opening, whatever it sends meanwhile;
- each failed hello closes its connection (one guess per connection), and an address with
  ``auth_failures`` failed hellos within ``auth_window_s`` is in back-off: a failed hello from it
  is answered (error, close) only ``backoff_delay_s`` later, while the connection keeps its place
  in the address's pool of ``max_unjoined_per_address``. So a guesser gets at most that many
  answers per delay, and a valid hello from the same address (NAT, loopback) is still let in at
  once: back-off slows the wrong tokens, never the right one;
- and while an address is in back-off its new connections are read at most
  ``backoff_handshakes_per_s``, spaced (``pace``): a guesser that reconnects as soon as it is
  closed (by its own failed hello, or by a newer connection of its address taking its place)
  would otherwise make the server parse hundreds of handshakes a second while poses wait.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from pihr.server.sync.limits import CLOSE_FULL, Limits
from pihr.server.sync.spacing import Spacing


@dataclass(frozen=True)
class Admit:
    """What the app does with a new connection: ``close`` it at once (code, reason), or keep it
    and close the ``evict``-ed older not-joined ones to make room."""

    close: tuple[int, str] | None = None
    evict: list[str] = field(default_factory=list)


class Admission:
    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self.pending: dict[str, tuple[str | None, float]] = {}
        """conn → (address, when it opened), for connections not joined; oldest first."""
        self.addresses: dict[str, str | None] = {}
        """conn → address, for every open connection."""
        self._failures: dict[str | None, deque[float]] = {}
        self._handshakes = Spacing(limits.backoff_handshakes_per_s)

    def open(self, conn: str, address: str | None, now: float, joined: int) -> Admit:
        """A new connection from ``address``, with ``joined`` connections holding users."""
        lim = self.limits
        if joined >= lim.max_connections:
            return Admit(close=(CLOSE_FULL, f"the server has {lim.max_connections} connections"))
        evict: list[str] = []
        same = [c for c, (a, _) in self.pending.items() if a == address]
        if len(same) >= lim.max_unjoined_per_address:
            evict.append(same[0])
        if len(self.pending) - len(evict) >= lim.max_unjoined:
            evict.append(next(c for c in self.pending if c not in evict))
        for c in evict:
            del self.pending[c]
        self.pending[conn] = (address, now)
        self.addresses[conn] = address
        return Admit(evict=evict)

    def pace(self, address: str | None, now: float) -> float | None:
        """Before a new connection from ``address`` is read: how long it waits first (0 unless
        the address is in back-off), or None to close it at once (its turn would come after the
        header timeout, which would close it anyway)."""
        if not self.backed_off(address, now):
            return 0.0
        return self._handshakes.wait(address, now, self.limits.header_timeout_s)

    def hello_deadline(self, conn: str) -> float | None:
        """When ``conn`` must have joined (None: joined, or unknown): counted from its opening."""
        p = self.pending.get(conn)
        return None if p is None else p[1] + self.limits.hello_timeout_s

    def joined(self, conn: str) -> None:
        self.pending.pop(conn, None)

    def failed(self, conn: str, now: float) -> float:
        """A failed hello on ``conn``: counted against its address. Returns how long to wait before
        answering it: 0, or ``backoff_delay_s`` while the address is in back-off."""
        address = self.addresses.get(conn)
        late = self.backed_off(address, now)
        q = self._failures.setdefault(address, deque())
        q.append(now)
        self._expire(address, now)
        return self.limits.backoff_delay_s if late else 0.0

    def backed_off(self, address: str | None, now: float) -> bool:
        self._expire(address, now)
        return len(self._failures.get(address, ())) >= self.limits.auth_failures

    def closed(self, conn: str) -> None:
        self.pending.pop(conn, None)
        self.addresses.pop(conn, None)

    def _expire(self, address: str | None, now: float) -> None:
        q = self._failures.get(address)
        if q is None:
            return
        while q and q[0] <= now - self.limits.auth_window_s:
            q.popleft()
        if not q:
            del self._failures[address]
