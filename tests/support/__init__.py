"""Helpers the tests share (not tests themselves): servers on loopback, outputs of a session."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
"""The checkout the tests run from."""
