"""Tests that need Stockfish: skipped, saying how to install it, where it is not there (.ci/run installs it)."""

from __future__ import annotations

import pytest

from pihr.server.stockfish import locate

needs_stockfish = pytest.mark.skipif(locate() is None, reason="Stockfish is not installed (neither `stockfish` on PATH "
                                     "nor /usr/games/stockfish): apt-get install stockfish")
