"""Shared test setup: the repo root and tests/ (for ``reference_alg3``) on sys.path.

Hypothesis settings are given per test (modest ``max_examples``, ``deadline=None``) rather than
as a global profile, so that other test modules keep their own."""

from __future__ import annotations

import os
import sys

_TESTS = os.path.dirname(os.path.abspath(__file__))
for _path in (os.path.dirname(_TESTS), _TESTS):
    if _path not in sys.path:
        sys.path.insert(0, _path)
