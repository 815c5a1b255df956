"""Flags more than one command takes, and what they turn into; the defaults the commands share,
and the help formatter every ``pihr`` command's ``--help`` goes through."""

from __future__ import annotations

import argparse
import copy

from pihr.server.engine import EngineSettings, Thresholds
from pihr.server.engine.gains import ONE_SIDED, TRANSLATION_RULES
from pihr.server.scenes.scenario import SceneSpec
from pihr.server.sync.limits import Limits

DEFAULT_METHOD = "pihr"
"""The method ``pihr serve`` and ``pihr demo`` run, and the one ``pihr simulate`` compares the baselines with."""
DEFAULT_STRATEGY = "weighted"
"""The strategy for several users of ``pihr serve``, ``pihr demo`` and ``pihr simulate``: the paper's
multi-user strategy (docs/design.md §8). With one user every strategy weighs every object 1."""


def shows_default(action: argparse.Action) -> bool:
    """Whether ``--help`` shows ``action``'s default: an option's, unless it says nothing (None, False,
    an empty list or string: what an unset option is; its help says what happens then)."""
    d = action.default
    if d is None or d is False or d is argparse.SUPPRESS or (isinstance(d, (str, list, tuple)) and not d):
        return False
    return bool(action.option_strings) or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE)


def default_text(value: object) -> str:
    """A default as it is typed: a list comma-separated (as ``csv_list`` reads it), a float without
    trailing zeros."""
    if isinstance(value, (list, tuple)):
        return ",".join(default_text(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """argparse's ArgumentDefaultsHelpFormatter, but for the defaults that say nothing (:func:`shows_default`),
    in the form a user types them (:func:`default_text`), and for options without a help text too."""

    @staticmethod
    def _suffix(action: argparse.Action) -> str:
        return "(default: " + default_text(action.default).replace("%", "%%") + ")"

    def _get_help_string(self, action: argparse.Action) -> str:
        help = action.help or ""
        if shows_default(action) and "%(default)" not in help and self._suffix(action) not in help:
            help += (" " if help else "") + self._suffix(action)
        return help

    def _format_action(self, action: argparse.Action) -> str:
        if not action.help and shows_default(action):  # argparse prints no help line for these otherwise
            action = copy.copy(action)
            action.help = self._suffix(action)
        return super()._format_action(action)


class CommandParser(argparse.ArgumentParser):
    """The parser of ``pihr`` and of each of its commands (``add_subparsers(parser_class=...)``), so that
    every command's ``--help`` shows its defaults, whichever module defines it."""

    def __init__(self, *args, formatter_class: type[argparse.HelpFormatter] = DefaultsHelpFormatter, **kwargs) -> None:
        super().__init__(*args, formatter_class=formatter_class, **kwargs)


def csv_list(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def thresholds_from(args: argparse.Namespace, rule: str = ONE_SIDED) -> Thresholds:
    """The thresholds the flags give; the translation rule is ``rule`` unless --translation-rule says."""
    rule = args.translation_rule or rule
    if args.angular is not None or args.translation is not None:
        if args.angular is None or args.translation is None:
            raise SystemExit("pihr: --angular and --translation go together")
        return Thresholds(args.angular, args.translation, f"{args.angular:g}°/{args.translation:g}", rule)
    return Thresholds.preset(args.threshold, rule)


def add_translation_rule(p: argparse.ArgumentParser) -> None:
    p.add_argument("--translation-rule", choices=TRANSLATION_RULES, default=None,
                   help="how the translation gain is read (docs/design.md §2): one-sided |v|/|p| or two-sided "
                        "max(|v|/|p|, |p|/|v|) (by default the scene file's, one-sided when it says nothing)")


def add_reset_aware(p: argparse.ArgumentParser, both: bool = False) -> None:
    p.add_argument("--reset-aware", choices=["on", "off", "both"] if both else ["on", "off"], default="on",
                   help="PIHR, beyond the paper: judge a candidate that needs a reset by its redirection from the "
                        "reset point (off: the paper's PIHR" + ("; both: each PIHR condition both "
                        "ways, side by side" if both else "") + "; docs/ahead.md)")


def positive_ms(value: str) -> float:
    """A budget in ms: a positive number, or ``inf`` (none)."""
    try:
        ms = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of ms: {value!r}") from None
    if not ms > 0:
        raise argparse.ArgumentTypeError(f"must be above 0 (inf: no budget), got {value!r}")
    return ms


def add_decision_budget(p: argparse.ArgumentParser) -> None:
    d = EngineSettings()
    p.add_argument("--decision-budget-ms", type=positive_ms, default=d.decision_budget_ms, metavar="MS",
                   help="time a decision may take (inf: none). At the budget "
                        "the best so far is taken and the decision is marked cut; only past a fixed amount of work, "
                        "so that scenes of normal size are never cut (docs/design.md §6)")


def settings_from(args: argparse.Namespace) -> EngineSettings:
    return EngineSettings(reset_aware=args.reset_aware == "on",
                          decision_budget_ms=getattr(args, "decision_budget_ms", EngineSettings.decision_budget_ms))


def with_rule(spec: SceneSpec, args: argparse.Namespace) -> SceneSpec:
    """``spec`` with the --translation-rule given, if any."""
    if args.translation_rule is None:
        return spec
    return spec.with_thresholds(spec.thresholds.with_rule(args.translation_rule))


def add_limits(p: argparse.ArgumentParser) -> None:
    lim = p.add_argument_group("limits (docs/reliability.md)")
    d = Limits()
    lim.add_argument("--max-connections", type=int, default=d.max_connections)
    lim.add_argument("--rate-limit", type=float, default=d.messages_per_second,
                     help="messages per second per connection")
    lim.add_argument("--burst", type=float, default=d.burst, help="messages a connection may send at once")
    lim.add_argument("--hello-timeout", type=float, default=d.hello_timeout_s, help="s to join before being closed")
    lim.add_argument("--idle-timeout", type=float, default=d.idle_timeout_s, help="s of silence before being closed")
    lim.add_argument("--ping-interval", type=float, default=d.ping_interval_s, help="s between WebSocket pings")
    lim.add_argument("--ping-timeout", type=float, default=d.ping_timeout_s, help="s to answer a ping")
    http = p.add_argument_group("HTTP limits (docs/reliability.md, Security)")
    http.add_argument("--header-timeout", type=float, default=d.header_timeout_s,
                      help="s for a connection to finish its request headers (slowloris)")
    http.add_argument("--max-pending-http", type=int, default=d.max_pending_http,
                      help="connections still sending headers; one more closes the oldest")
    http.add_argument("--keep-alive", type=float, default=d.keep_alive_s, help="s an idle HTTP keep-alive stays open")
    http.add_argument("--http-concurrency", type=int, default=d.http_concurrency,
                      help="connections and tasks beyond which an HTTP request gets 503")


HTTP_FLAGS = {"header_timeout": "header_timeout_s", "max_pending_http": "max_pending_http",
              "keep_alive": "keep_alive_s", "http_concurrency": "http_concurrency"}
"""Flag → ``Limits`` field of the HTTP limits (absent from a namespace: the default)."""


def limits_from(args: argparse.Namespace) -> Limits:
    http = {field: getattr(args, flag) for flag, field in HTTP_FLAGS.items() if hasattr(args, flag)}
    return Limits(**http, messages_per_second=args.rate_limit, burst=args.burst, max_connections=args.max_connections,
                  hello_timeout_s=args.hello_timeout, idle_timeout_s=args.idle_timeout,
                  ping_interval_s=args.ping_interval, ping_timeout_s=args.ping_timeout)
