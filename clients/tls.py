"""TLS for the clients: an SSL context for ``wss://`` that trusts a CA file, or exactly one pinned
certificate (the SHA-256 of its DER bytes, as ``pihr cert`` prints it).

A lab's server has a self-signed certificate made by ``pihr cert``; no public CA vouches for it, so
the clients either pin its fingerprint (no CA and no hostname check: the one certificate is trusted,
whatever the address the lab reaches it by) or are given the certificate as their CA file (normal
verification, hostname included). A fingerprint mismatch is an attack or a wrong server, never a
transient failure: :class:`PinMismatch` is raised and the clients do not retry.

Only the stdlib ``ssl`` module is used, so that the clients need nothing the server's extras add.
"""

from __future__ import annotations

import hashlib
import re
import ssl
from pathlib import Path


class PinMismatch(ssl.SSLError):
    """The server's certificate is not the pinned one (not worth retrying)."""


def normalize_fingerprint(text: str) -> str:
    """``AB:CD:…`` (64 hex digits, colons, spaces or a ``sha256:`` prefix optional) as lowercase hex;
    ValueError when it is not a SHA-256."""
    t = text.strip().lower()
    if t.startswith("sha256:") or t.startswith("sha256="):
        t = t[7:]
    t = re.sub(r"[\s:]", "", t)
    if not re.fullmatch(r"[0-9a-f]{64}", t):
        raise ValueError(f"not a SHA-256 fingerprint (64 hex digits, colons optional): {text!r}")
    return t


def fingerprint(der: bytes) -> str:
    """The SHA-256 of a DER certificate as colon-separated uppercase hex (as ``pihr cert`` prints)."""
    return ":".join(f"{b:02X}" for b in hashlib.sha256(der).digest())


def client_context(*, fingerprint: str | None = None, ca_file: str | Path | None = None) -> ssl.SSLContext | None:
    """The context for ``wss://``: with ``ca_file``, normal verification against it (hostname
    included); with ``fingerprint``, no CA verification (the pin is checked after the handshake by
    :func:`check_pin`); with neither, None (the system's CAs, websockets' default)."""
    if fingerprint is not None and ca_file is not None:
        raise ValueError("give a pinned fingerprint or a CA file, not both")
    if ca_file is not None:
        ctx = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=str(ca_file))
        return ctx
    if fingerprint is not None:
        normalize_fingerprint(fingerprint)  # refuse a malformed pin before connecting
        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        ctx.check_hostname = False  # the pin names the one certificate; the address is moot
        ctx.verify_mode = ssl.CERT_NONE  # checked by check_pin, before any frame is sent
        return ctx
    return None


def peer_der(ws) -> bytes | None:
    """The DER certificate the server of an open ``websockets`` connection presented (None over ws://)."""
    obj = ws.transport.get_extra_info("ssl_object") if getattr(ws, "transport", None) is not None else None
    return obj.getpeercert(binary_form=True) if obj is not None else None


def check_pin(ws, pinned: str) -> None:
    """Raise :class:`PinMismatch` unless the server's certificate has the ``pinned`` SHA-256.
    Called right after the handshake, before the token is sent."""
    der = peer_der(ws)
    want = normalize_fingerprint(pinned)
    got = hashlib.sha256(der).hexdigest() if der else None
    if got != want:
        raise PinMismatch(f"the server's certificate is not the pinned one: its SHA-256 is "
                          f"{fingerprint(der) if der else '(none: not TLS)'}, expected {_colons(want)}")


def _colons(hexdigest: str) -> str:
    return ":".join(hexdigest[i:i + 2] for i in range(0, len(hexdigest), 2)).upper()
