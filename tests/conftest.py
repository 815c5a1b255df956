"""Shared test setup.

The tests import the installed ``pihr`` package (``pip install -e '.[dev]'``) and the helpers in
``tests/support`` as ``tests.support``; nothing here edits ``sys.path``. Hypothesis settings are
given per test (modest ``max_examples``, ``deadline=None``) rather than as a global profile, so
that other test modules keep their own."""
