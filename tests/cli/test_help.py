"""Every command's ``--help`` shows its defaults (one formatter for all, whichever module adds the
command), and the commands that run PIHR share its default method and strategy."""

from __future__ import annotations

import argparse
import json

import pytest

from pihr.server.cli import main, parser
from pihr.server.cli.options import DEFAULT_METHOD, DEFAULT_STRATEGY, CommandParser, DefaultsHelpFormatter
from pihr.server.engine import EngineSettings
from pihr.server.engine.gains import PRESETS
from pihr.server.scenes.scenario import generate
from pihr.server.study.simulator import RunConfig, run_one

OWN_HELP = {"simulate", "serve", "demo", "calibrate", "export", "cert"}
"""Commands whose help texts no longer write a default out in words as well (``(default ...``)."""


def commands() -> dict[str, argparse.ArgumentParser]:
    top = parser()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def meaningful(action: argparse.Action) -> bool:
    """An option whose default says something: not None, False, empty or suppressed."""
    d = action.default
    return bool(action.option_strings) and d is not argparse.SUPPRESS and d is not None and d is not False \
        and d != [] and d != ""


def typed(value) -> str:
    """A default as a user types it: 8 for 8.0, a comma list for a list."""
    if isinstance(value, list):
        return ",".join(typed(v) for v in value)
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() else repr(value)
    return str(value)


def flat(text: str) -> str:
    return " ".join(text.split())  # wrapping aside


def entry(p: argparse.ArgumentParser, action: argparse.Action) -> str:
    """The lines ``p``'s help gives ``action``."""
    fmt = p.formatter_class(prog=p.prog, width=100)
    fmt.add_argument(action)
    return flat(fmt.format_help())


def help_of(command: str, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    return flat(capsys.readouterr().out)


def test_there_are_commands_to_check():
    assert {"simulate", "serve", "demo", "track", "calibrate", "export", "report", "cert"} <= set(commands())


@pytest.mark.parametrize("command", sorted(commands()))
def test_help_shows_each_default_once_and_no_empty_one(command, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")
    p = commands()[command]
    assert issubclass(p.formatter_class, DefaultsHelpFormatter), "a command added in a file of its own gets it too"
    shown = help_of(command, capsys)
    defaulted = [a for a in p._actions if meaningful(a)]
    assert defaulted or command in ("export",), f"{command}: no option with a default to check"
    for a in defaulted:
        text = f"(default: {typed(a.default)})"
        assert entry(p, a).count(text) == 1, f"{command} {a.option_strings[0]}: {entry(p, a)!r}"
        assert text in shown, f"pihr {command} --help lacks {a.option_strings[0]}'s {text}"
        if command in OWN_HELP and "%(default)" not in (a.help or ""):
            assert "(default " not in (a.help or "") and "(default:" not in (a.help or ""), \
                f"{command} {a.option_strings[0]}: its help writes the default out as well: {a.help!r}"
    for a in p._actions:
        if a.option_strings and not meaningful(a):
            assert "(default: None)" not in entry(p, a) and "(default: False)" not in entry(p, a), a.option_strings
    for noise in ("(default: None)", "(default: False)", "(default: [])", "(default: ==SUPPRESS==)"):
        assert noise not in shown


def test_the_formatter_skips_what_says_nothing_and_shows_what_has_no_help():
    p = CommandParser(prog="x")
    p.add_argument("--port", type=int, default=8765)  # no help text at all
    p.add_argument("--rate", type=float, default=60.0, help="poses per second")
    p.add_argument("--methods", default=["pihr", "cc1"], help="comma list")
    p.add_argument("--budget", type=float, default=float("inf"), help="ms")
    p.add_argument("--db", default=None, help="log (by default a new file)")
    p.add_argument("--echo", action="store_true", help="also echo")
    p.add_argument("--allow", action="append", default=[], help="repeatable")
    p.add_argument("--limit", type=float, default=5.0, help="limit (default: %(default)g)")
    out = flat(p.format_help())
    for text in ("--port PORT (default: 8765)", "poses per second (default: 60)", "comma list (default: pihr,cc1)",
                 "ms (default: inf)", "log (by default a new file) --echo", "also echo --allow",
                 "repeatable --limit", "limit (default: 5) "):
        assert text in out + " ", (text, out)
    assert out.count("(default:") == 5


def test_simulate_serve_and_demo_share_the_default_method_and_strategy():
    c = commands()
    serve, demo, simulate = c["serve"], c["demo"], c["simulate"]
    assert DEFAULT_STRATEGY == "weighted" and DEFAULT_METHOD == "pihr"  # the paper's multi-user strategy
    assert serve.get_default("method") == demo.get_default("method") == DEFAULT_METHOD
    assert simulate.get_default("methods")[0] == DEFAULT_METHOD  # the baselines are compared with it
    assert serve.get_default("strategy") == demo.get_default("strategy") == DEFAULT_STRATEGY
    assert simulate.get_default("strategies") == [DEFAULT_STRATEGY]
    args = parser().parse_args(["demo"])
    assert args.scene.name == "chess.toml" and args.scene.is_file()  # the named default, resolved as typed


def _methods(path) -> list[str]:
    return [r["method"] for r in json.loads(path.read_text())["runs"]]


def test_simulate_runs_the_default_strategy_and_names_it_only_where_it_matters(tmp_path):
    one, two = tmp_path / "u.json", tmp_path / "two.json"
    common = ["--methods", "pihr", "--seeds", "1", "--workers", "1", "--no-progress"]
    assert main(["simulate", "--generate", "U", "--moves", "4", *common, "--json", str(one)]) == 0
    assert main(["simulate", "--generate", "two-user", "--moves", "2", *common, "--json", str(two)]) == 0
    assert _methods(two) == ["pihr/weighted+reset-aware"]
    # one user: the paper's name, and the weighted strategy's decisions (with one user, every strategy's)
    assert _methods(one) == ["pihr+reset-aware"]
    run = json.loads(one.read_text())["runs"][0]
    weighted = run_one(generate("U", 0, 4, PRESETS["T2"]),
                       RunConfig("pihr", "weighted", settings=EngineSettings(reset_aware=True)), 0)
    assert run["decisions"] == weighted["decisions"] and run["resets"] == weighted["resets"]
