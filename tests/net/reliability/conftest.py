"""Reliability tests (fuzzing the wire protocol, property-testing the REST API): the figures
each test gathers are printed in pytest's terminal summary, so they show without ``-s``."""

from __future__ import annotations

import pytest

_KEY = "_pihr_reliability_figures"


@pytest.fixture
def report_figures(request):
    """Call with a title and lines of text: they are printed at the end of the run."""
    def add(title: str, lines: list[str]) -> None:
        getattr(request.config, _KEY).append((f"{title} ({request.node.name})", lines))
    return add


def pytest_configure(config):
    setattr(config, _KEY, [])


def pytest_terminal_summary(terminalreporter, config):
    figures = getattr(config, _KEY, [])
    if not figures:
        return
    terminalreporter.section("reliability figures")
    for title, lines in figures:
        terminalreporter.write_line(title)
        for line in lines:
            terminalreporter.write_line(f"    {line}")
