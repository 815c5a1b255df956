"""Helpers shared by the session tests: pick messages of one kind out of a session's output."""

from __future__ import annotations


def of(outs, kind) -> list:
    return [o for o in outs if isinstance(o, kind)]


def one(outs, kind):
    found = of(outs, kind)
    assert len(found) == 1, f"expected one {kind.__name__} in {outs}"
    return found[0]
