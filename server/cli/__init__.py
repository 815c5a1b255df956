"""The ``pihr`` command: it dispatches to the commands registered under the ``pihr.commands``
entry points, one module each. The server's commands are here (``simulate``, ``serve``,
``export``, ``report``); the clients register their own (``track``, ``calibrate``), and the demo and
the benchmarks theirs, so that no server module imports a client module.

A command module has ``add(subparsers)``, which adds its parser and sets ``func`` to the function
that runs it and returns the exit status. The parsers it adds show their defaults in ``--help``
(:class:`~pihr.server.cli.options.CommandParser`), so no command writes "(default ...)" itself."""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points

ORDER = ("simulate", "serve", "demo", "track", "calibrate", "bench", "export", "report", "cert")
"""The order ``pihr --help`` lists the commands in; others follow by name."""


def commands() -> dict[str, object]:
    """Name → entry point of every registered command, in help order."""
    found = {ep.name: ep for ep in entry_points(group="pihr.commands")}
    return {n: found[n] for n in sorted(found, key=lambda n: (ORDER.index(n) if n in ORDER else len(ORDER), n))}


def parser() -> argparse.ArgumentParser:
    from pihr.server.cli.options import CommandParser

    top = CommandParser(prog="pihr", description="Proxy-importance haptic retargeting server and tools.")
    # Every command's parser is a CommandParser, whichever module adds it: its --help shows its defaults.
    sub = top.add_subparsers(dest="command", required=True, parser_class=CommandParser)
    found = commands()
    if not found:
        raise SystemExit("pihr: no commands are registered: install pihr (pip install -e .)")
    for ep in found.values():
        ep.load().add(sub)
    return top


def main(argv: list[str] | None = None) -> int:
    from pihr.server.runtime import limit_threads, tune_allocator
    from pihr.server.scenes.scene_file import SceneFileError

    tune_allocator()
    limit_threads()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser().parse_args(argv)
    args.argv = argv
    try:
        return args.func(args)
    except SceneFileError as e:
        print(f"pihr: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
