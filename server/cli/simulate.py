"""``pihr simulate``: replay a scripted study offline with simulated users on the session state
machine the server runs, and print the paper's kind of table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pihr.server.cli.options import (DEFAULT_METHOD, DEFAULT_STRATEGY, add_decision_budget, add_reset_aware,
                                     add_translation_rule, csv_list, thresholds_from, with_rule)
from pihr.server.engine import EngineSettings
from pihr.server.engine.gains import PRESETS
from pihr.server.engine.methods import METHODS
from pihr.server.engine.settings import CELL_RULES, PLACEMENTS
from pihr.server.engine.strategies import STRATEGIES
from pihr.server.scenes.shipped import scene_path

SIM_METHODS = (*METHODS, "oracle")
"""What ``pihr simulate`` runs: the engine's methods and the oracle bound (never a live method)."""
BASELINES = ("cc1", "cc2")
"""The paper's baselines, which ``pihr simulate`` compares the default method with unless --methods says."""


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="replay the paper's study offline with simulated users",
                       description="Replay a scripted study with simulated users on the same session "
                                   "state machine the server runs, and print the paper's kind of table.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scene", type=scene_path, help="scene file (TOML), or the name of a shipped one")
    src.add_argument("--generate", type=str.upper, choices=["U", "C", "TWO-USER"],
                     help="the paper's random scene, laid out from the seed: U, C (single user) or two-user")
    p.add_argument("--threshold", default=None, choices=sorted(PRESETS),
                   help="gain thresholds preset (by default the scene's, T2 for generated scenes)")
    p.add_argument("--angular", type=float, help="custom angular threshold (degrees)")
    p.add_argument("--translation", type=float, help="custom translation-gain threshold")
    add_translation_rule(p)
    p.add_argument("--methods", type=csv_list, default=[DEFAULT_METHOD, *BASELINES],
                   help="comma list of " + ",".join(SIM_METHODS) + " (oracle: the bound of a beam search over "
                        "the whole known script; docs/ahead.md)")
    p.add_argument("--beam", type=int, default=64, help="oracle: beam width of its search")
    from pihr.server.session.task_models import TASK_MODELS
    p.add_argument("--task-model", default="uniform", choices=sorted(TASK_MODELS),
                   help="what the look-ahead planners (expected, lookahead1..3) assume of the next pick: uniform (each "
                        "object a user may move alike), script (the script's next task), chess (the legal moves of the "
                        "side to move); other methods ignore it (docs/design.md §11)")
    add_reset_aware(p, both=True)
    add_decision_budget(p)
    p.add_argument("--placement", choices=PLACEMENTS, default=EngineSettings.placement,
                   help="PIHR's placement search: coarse-to-fine, or full (every grid point, the search before "
                        "coarse-to-fine; docs/design.md §6)")
    p.add_argument("--cell-rule", choices=CELL_RULES, default=EngineSettings.cell_rule,
                   help="PIHR's placement grid cell: follows the scene's D (scene) or the fixed 3 cm (fixed)")
    p.add_argument("--strategies", type=csv_list, default=[DEFAULT_STRATEGY],
                   help="comma list of " + ",".join(STRATEGIES) + " (PIHR's, for several users; with one user "
                        "they are the same)")
    p.add_argument("--seeds", type=int, default=10, help="number of seeds")
    p.add_argument("--seed-start", type=int, default=0)
    p.add_argument("--moves", type=int, default=None,
                   help="moves per user (by default 50; 25 for two-user, as in the paper's study 2)")
    p.add_argument("--noise", type=float, default=0.0, help="placement noise σ of the simulated user (m)")
    p.add_argument("--json", type=Path, help="write runs and summary to this JSON file")
    p.add_argument("--workers", type=int, default=None, help="worker processes (by default all cores)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run on the workers of the Dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786) instead of "
                        "local worker processes, with the same results; needs the cluster extra and the same pihr on "
                        "every worker (docs/results.md)")
    from pihr.server.study.simulator.chess_movers import ENGINE_DEPTH, ENGINE_SKILL, KINDS
    p.add_argument("--game", choices=["chess"], default=None,
                   help="play a [game] scene's game with bots instead of a script (docs/chess.md)")
    p.add_argument("--players", choices=KINDS, default="random",
                   help="--game: who chooses the moves: random legal moves, Stockfish at a low skill (engine; "
                        "apt-get install stockfish), or replays of the master games in config/games/*.pgn (replay: "
                        "as many games as there are)")
    p.add_argument("--skill", type=int, default=ENGINE_SKILL, help="--players engine: Stockfish's skill, 0 to 20")
    p.add_argument("--depth", type=int, default=ENGINE_DEPTH, help="--players engine: search depth (plies)")
    p.add_argument("--games", type=int, default=10, help="--game: number of games (the seeds 0..N-1)")
    p.add_argument("--max-plies", type=int, default=80,
                   help="--game: stop a game after this many plies (long random endgames would dominate)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pihr.server.scenes.scene_file import load_scene
    from pihr.server.study.simulator import RunConfig, UserModel, run_many, summarise
    from pihr.server.study.simulator.cluster import WORKERS_BESIDE_DASK, ClusterError
    from pihr.server.study.simulator.runner import FixedScene, GeneratedScene

    for m in args.methods:
        if m not in SIM_METHODS:
            raise SystemExit(f"pihr: unknown method {m!r}; choose from {', '.join(SIM_METHODS)}")
    if args.beam < 1:
        raise SystemExit("pihr: --beam must be at least 1")
    for s in args.strategies:
        if s not in STRATEGIES:
            raise SystemExit(f"pihr: unknown strategy {s!r}; choose from {', '.join(STRATEGIES)}")
    if args.moves is None:
        args.moves = 25 if (args.generate or "").upper() == "TWO-USER" else 50
    if args.seeds < 1 or args.moves < 1:
        raise SystemExit("pihr: --seeds and --moves must be at least 1")
    if args.dask and args.workers is not None:
        raise SystemExit(f"pihr: {WORKERS_BESIDE_DASK}")
    if args.scene:
        spec = load_scene(args.scene)
        if spec.game is not None and getattr(args, "game", None) == "chess":
            return run_game(args, spec)
        if spec.game is not None:
            raise SystemExit(f"pihr simulate: {args.scene}: a scene with a [game] is played by its players, not "
                             "by a script; play it with --game chess")
        if args.threshold or args.angular is not None:
            spec = spec.with_thresholds(thresholds_from(args, spec.thresholds.translation_rule))
        spec = with_rule(spec, args)
        factory = FixedScene(spec, args.moves)
        label = f"scene {spec.name}"
        if spec.script:
            args.moves = len(spec.script)  # the file's own script, for the title and the JSON
        thresholds = spec.thresholds
    else:
        kind = (args.generate or "U").upper()
        args.threshold = args.threshold or "T2"
        thresholds = thresholds_from(args)
        factory = GeneratedScene(kind, args.moves, thresholds)
        label = f"scene {kind}"
    model = UserModel(placement_noise=args.noise)
    several = len(factory(args.seed_start).users) > 1 or len(args.strategies) > 1
    # With one user every strategy weighs every object 1 (object_weights: a scene's owners are its
    # users): the same runs whichever is asked for, under the paper's name for the condition, `pihr`.
    strategies = args.strategies if several else ["equivalent"]
    configs = []
    ways = {"off": [False], "on": [True], "both": [False, True]}[args.reset_aware]
    for m in args.methods:
        for s in (strategies if m == "pihr" else ["equivalent"]):
            for aware in (ways if m == "pihr" else [False]):
                configs.append(RunConfig(method=m, strategy=s, user_model=model, named_strategy=several,
                                         beam=args.beam, task_model=args.task_model, settings=EngineSettings(
                                             reset_aware=aware, decision_budget_ms=args.decision_budget_ms,
                                             placement=args.placement, cell_rule=args.cell_rule)))
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    try:
        runs = run_many(factory, configs, seeds, workers=args.workers, progress=False if args.no_progress else None,
                        dask=args.dask)
    except ClusterError as e:
        raise SystemExit(f"pihr: {e}") from None
    summary = summarise(runs)
    title = f"{label}, thresholds {thresholds.name} ({thresholds.angular_deg:g}°, {thresholds.translation:g}, " \
            f"{thresholds.translation_rule}), " \
            f"{args.seeds} seeds from {args.seed_start}, {args.moves} moves" + ("" if args.scene else " per user")
    return _report(args, configs, runs, title, {
        "command": " ".join(["pihr"] + args.argv), "scene": label, "threshold": thresholds.name,
        "thresholds": {"angular_deg": thresholds.angular_deg, "translation": thresholds.translation,
                       "translation_rule": thresholds.translation_rule},
        "seeds": list(seeds), "moves": args.moves, "runs": runs, "summary": summary})


def _report(args: argparse.Namespace, configs, runs: list[dict], title: str, doc: dict) -> int:
    """The summary table against PIHR (weighted) where it ran, the per-user table with two users or
    more, and ``doc`` written to ``--json``."""
    from pihr.server.study.simulator.table import format_per_user, format_table

    conditions = [c.condition for c in configs]
    reference = next((c for c in ("pihr/weighted+reset-aware", "pihr/weighted") if c in conditions), None)
    print(format_table(runs, title=title, reference=reference))
    if len(runs[0]["users"]) > 1:
        print("\n" + format_per_user(runs))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1))
        print(f"\nwrote {args.json}")
    return 0


def run_game(args: argparse.Namespace, spec) -> int:
    """``--game chess``: games on the scene's board between ``--players`` bots, the seeds 0..games-1; a replay
    plays each PGN game once, so at most as many games as there are (docs/chess.md)."""
    from pihr.server.study.simulator import RunConfig, summarise
    from pihr.server.study.simulator.chess_run import check_players, run_games
    from pihr.server.study.simulator.runner import SimulationError

    if spec.game.kind != "chess":
        raise SystemExit(f"pihr simulate: {args.scene}: --game chess, but the scene's game is {spec.game.kind}")
    if args.games < 1 or args.max_plies < 1:
        raise SystemExit("pihr: --games and --max-plies must be at least 1")
    if "oracle" in args.methods:
        raise SystemExit("pihr: the oracle plans a known script; it cannot play a game")
    if args.dask:
        raise SystemExit("pihr: --game runs on local worker processes (no --dask)")
    players, skill, depth = args.players, args.skill, args.depth
    engine = {"skill": skill, "depth": depth}
    try:
        available = check_players(players, **engine)
    except SimulationError as e:
        raise SystemExit(f"pihr: --players {players}: {e}") from None
    games = args.games if available is None else min(args.games, available)
    if args.threshold or args.angular is not None:
        spec = spec.with_thresholds(thresholds_from(args, spec.thresholds.translation_rule))
    spec = with_rule(spec, args)
    ways = {"off": [False], "on": [True], "both": [False, True]}[args.reset_aware]
    configs = []
    for m in args.methods:
        for s in (args.strategies if m == "pihr" else ["equivalent"]):
            for aware in (ways if m == "pihr" else [False]):
                configs.append(RunConfig(method=m, strategy=s, named_strategy=True, task_model=args.task_model,
                                         settings=EngineSettings(reset_aware=aware,
                                                                 decision_budget_ms=args.decision_budget_ms,
                                                                 placement=args.placement, cell_rule=args.cell_rule)))
    seeds = range(games)
    try:
        runs = run_games(spec, configs, seeds, max_plies=args.max_plies, workers=args.workers,
                         progress=False if args.no_progress else None, players=players, **engine)
    except SimulationError as e:
        raise SystemExit(f"pihr: {e}") from None
    t = spec.thresholds
    plies = [r["plies"] for r in runs]
    who = {"random": "random players", "replay": "replays of config/games/*.pgn"}.get(
        players, f"engine players (Stockfish skill {skill}, depth {depth})")
    capped = f" (--games {args.games} capped to the {games} PGN games)" if games < args.games else ""
    title = f"scene {spec.name}, chess, {who}, task model {args.task_model}, thresholds {t.name} " \
            f"({t.angular_deg:g}°, {t.translation:g}, {t.translation_rule}), {games} games{capped}, at most " \
            f"{args.max_plies} plies (played {min(plies)}–{max(plies)})"
    return _report(args, configs, runs, title, {
        "command": " ".join(["pihr"] + getattr(args, "argv", [])), "scene": spec.name, "game": "chess",
        "players": players, **({"engine": engine} if players == "engine" else {}),
        "task_model": args.task_model, "max_plies": args.max_plies, "seeds": list(seeds), "runs": runs,
        "summary": summarise(runs)})
