"""Chess games on the chess scene (docs/chess.md), of three kinds of players: random legal moves, a
low-skill Stockfish (seeded), and replays of the master games in config/games/*.pgn. Does a task model that
knows the legal moves (``--task-model chess``) save resets over PIHR and over the look-ahead's uniform
assumption?

Conditions, the same games for all within a kind (random and engine: the seeds 0..N-1; replay: each PGN game
once, so at most as many as there are): cc1; pihr/weighted (reset-aware, as ``pihr simulate`` runs it by
default); expected with task model uniform; expected with chess; lookahead1 with chess (in free mode: the
next move sampled from the model); expected with chess-engine (the moves weighted by Stockfish's light score).
Per kind and
condition: reset rate (mean, sd, 95 % CI), hand distance per move, the users' reset-rate gap, the warm decision
p99 (per game, and pooled over every warm decision of every game); paired differences against pihr/weighted,
and of the chess model against expected/uniform (paired t-tests over games). The issue's goal (19, item 4),
per kind: the chess model ≥ 20 % fewer resets than PIHR and ≥ 10 % fewer than expected/uniform, within 11 ms
p99. Charts (PNG and SVG): reset rate per condition and kind, the paired differences per game, reset rate
against warm p99.

    python bench/chess_study.py [--games 30] [--kinds random,engine,replay] [--max-plies 80] [--workers 2]
        [--json runs/bench/chess.json] [--charts runs/bench/chess-charts | --no-charts]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

from pihr.server.engine import EngineSettings
from pihr.server.scenes.scene_file import load_scene
from pihr.server.study.simulator import RunConfig
from pihr.server.study.simulator.chess_movers import KINDS
from pihr.server.study.simulator.chess_run import MAX_PLIES, check_players, run_games
from pihr.server.study.simulator.runner import SimulationError

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "config/scenes/chess-free.toml"
REFERENCE = "pihr/weighted"
CONDITIONS = {
    "cc1": RunConfig("cc1"),
    REFERENCE: RunConfig("pihr", "weighted", named_strategy=True, settings=EngineSettings(reset_aware=True)),
    "expected/uniform": RunConfig("expected", task_model="uniform"),
    "expected/chess": RunConfig("expected", task_model="chess"),
    "lookahead1/chess": RunConfig("lookahead1", task_model="chess"),
    "expected/chess-engine": RunConfig("expected", task_model="chess-engine"),
}
METRICS = ("reset_rate", "hand_distance_per_move_m", "reset_rate_gap")
P99_GOAL_MS = 11.0
UNIFORM = "expected/uniform"
CHESS = ("expected/chess", "lookahead1/chess", "expected/chess-engine")
"""The chess model's conditions: the goal's, and compared with expected/uniform too."""
CHARTS = ("chess-reset-rate", "chess-paired-diff", "chess-rate-vs-p99")
WHO = {"random": "random players", "engine": "Stockfish at a low skill (seeded)",
       "replay": "replays of config/games/*.pgn"}


def paired(a: np.ndarray, b: np.ndarray) -> dict:
    """Mean of ``a − b`` over games and the paired t-test's p (None when every difference is the same)."""
    d = a - b
    p = None if np.allclose(d, d[0]) else float(stats.ttest_rel(a, b).pvalue)
    return {"mean_diff": float(d.mean()), "p": p}


def reduction(cond: np.ndarray, ref: np.ndarray) -> float | None:
    """How many fewer resets (fraction of the reference's mean reset rate)."""
    return None if ref.mean() == 0 else float((ref.mean() - cond.mean()) / ref.mean())


def ci95(v: np.ndarray) -> float:
    """Half-width of the 95 % confidence interval of ``v``'s mean (Student's t; 0 for one value)."""
    if len(v) < 2:
        return 0.0
    return float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))


def summarise(runs: dict[str, list[dict]]) -> dict:
    """One kind's figures per condition, its paired tests, and the goal's verdict."""
    ref = runs[REFERENCE]
    out: dict = {}
    for name, rs in runs.items():
        e: dict = {"games": len(rs), "plies_mean": float(np.mean([r["plies"] for r in rs]))}
        for k in METRICS:
            v = np.array([r[k] for r in rs], dtype=float)
            e[k] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "ci95": ci95(v)}
            if name != REFERENCE:
                e[k]["vs_pihr"] = paired(v, np.array([r[k] for r in ref], dtype=float))
        if name in CHESS and UNIFORM in runs:
            e["reset_rate"]["vs_uniform"] = paired(np.array([r["reset_rate"] for r in rs], dtype=float),
                                                   np.array([r["reset_rate"] for r in runs[UNIFORM]], dtype=float))
        p99s = np.array([r["decision_ms"]["p99"] for r in rs])
        pooled = np.concatenate([r["decision_times_ms"][1:] for r in rs])
        e["warm_p99_ms"] = {"median_of_games": float(np.median(p99s)), "max_of_games": float(p99s.max()),
                            "pooled": float(np.percentile(pooled, 99))}
        out[name] = e
    rate = {n: np.array([r["reset_rate"] for r in rs]) for n, rs in runs.items()}
    goal = {}
    for name in CHESS:
        if name not in runs:
            continue
        vs_pihr = reduction(rate[name], rate[REFERENCE])
        vs_uniform = reduction(rate[name], rate[UNIFORM]) if UNIFORM in runs else None
        p99 = out[name]["warm_p99_ms"]["pooled"]
        goal[name] = {"fewer_resets_than_pihr": vs_pihr, "fewer_resets_than_expected_uniform": vs_uniform,
                      "pooled_warm_p99_ms": p99,
                      "met": bool(vs_pihr is not None and vs_pihr >= 0.20 and vs_uniform is not None
                                  and vs_uniform >= 0.10 and p99 <= P99_GOAL_MS)}
    return {"conditions": out, "goal": goal}


def _diff(vs: dict | None) -> str:
    if vs is None:
        return ""
    return f"{vs['mean_diff']:+.3f} ({'-' if vs['p'] is None else format(vs['p'], '.2g')})"


def table(summary: dict) -> str:
    """One kind's compact table, and its goal verdicts."""
    head = (f"{'condition':21} {'reset rate ± CI95':>17} {'Δ vs pihr (p)':>16} {'Δ vs unif (p)':>16} "
            f"{'dist m':>6} {'gap':>5} {'p99 med':>7} {'max':>6} {'pooled':>6}")
    lines = [head]
    for name, e in summary["conditions"].items():
        rr, p = e["reset_rate"], e["warm_p99_ms"]
        lines.append(f"{name:21} {rr['mean']:8.3f} ± {rr['ci95']:.3f} {_diff(rr.get('vs_pihr')):>16} "
                     f"{_diff(rr.get('vs_uniform')):>16} {e['hand_distance_per_move_m']['mean']:6.2f} "
                     f"{e['reset_rate_gap']['mean']:5.3f} {p['median_of_games']:7.2f} {p['max_of_games']:6.2f} "
                     f"{p['pooled']:6.2f}")
    for name, g in summary["goal"].items():
        a, b = g["fewer_resets_than_pihr"], g["fewer_resets_than_expected_uniform"]
        a, b = (("n/a" if x is None else f"{x:+.1%}") for x in (a, b))
        lines.append(f"goal, {name}: {a} fewer resets than pihr (≥ 20%), {b} than expected/uniform "
                     f"(≥ 10%), pooled warm p99 {g['pooled_warm_p99_ms']:.2f} ms (≤ {P99_GOAL_MS:g}): "
                     f"{'MET' if g['met'] else 'NOT met'}")
    return "\n".join(lines)


def _save(fig, out: Path, stem: str) -> list[Path]:
    """``fig`` as ``stem``.png and ``stem``.svg under ``out``."""
    from pihr.bench.charts import save
    out.mkdir(parents=True, exist_ok=True)
    png, svg = out / f"{stem}.png", out / f"{stem}.svg"
    fig.tight_layout()
    fig.savefig(svg, metadata={"Date": None})
    save(fig, png, tight=False, dpi=120)
    return [png, svg]


def charts(kinds: dict[str, dict], out: Path) -> list[Path]:
    """The three charts of ``kinds`` (kind → its ``runs`` and ``summary``): (a) reset rate per condition and
    kind, 95 % CI; (b) per game, each condition's reset rate minus pihr/weighted's (box and points); (c) reset
    rate against pooled warm p99, the goal's 11 ms marked (accuracy against speed, as the project charts it)."""
    import matplotlib.ticker

    from pihr.bench.charts import pyplot
    plt = pyplot()
    names = list(CONDITIONS)
    colours = {n: plt.get_cmap("tab10")(i) for i, n in enumerate(names)}
    markers = dict(zip(KINDS, "osD"))
    written: list[Path] = []

    fig, ax = plt.subplots(figsize=(8, 4.2))
    width = 0.8 / len(kinds)
    for j, (kind, k) in enumerate(kinds.items()):
        c = k["summary"]["conditions"]
        x = np.arange(len(names)) + (j - (len(kinds) - 1) / 2) * width
        ax.bar(x, [c[n]["reset_rate"]["mean"] for n in names], width,
               yerr=[c[n]["reset_rate"]["ci95"] for n in names], capsize=3, label=f"{kind} ({k['games']} games)",
               color=plt.get_cmap("Set2")(j), edgecolor="black", linewidth=0.5)
    ax.set_xticks(np.arange(len(names)), names, fontsize=8)
    ax.set_ylabel("reset rate (mean, 95 % CI)")
    ax.set_title("Chess: reset rate per condition and kind of players", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    written += _save(fig, out, CHARTS[0])

    others = [n for n in names if n != REFERENCE]
    fig, axes = plt.subplots(1, len(kinds), figsize=(3.6 * len(kinds) + 0.6, 4), sharey=True, squeeze=False)
    rng = np.random.default_rng(0)  # the points' jitter only
    for ax, (kind, k) in zip(axes[0], kinds.items()):
        ref = np.array([r["reset_rate"] for r in k["runs"][REFERENCE]])
        diffs = [np.array([r["reset_rate"] for r in k["runs"][n]]) - ref for n in others]
        ax.boxplot(diffs, widths=0.5, showfliers=False)
        for i, (n, d) in enumerate(zip(others, diffs), start=1):
            ax.scatter(i + rng.uniform(-0.15, 0.15, len(d)), d, s=10, color=colours[n], alpha=0.7, zorder=3)
        ax.axhline(0, color="grey", lw=0.8)
        ax.set_xticks(range(1, len(others) + 1), others, rotation=30, ha="right", fontsize=8)
        ax.set_title(f"{kind} ({k['games']} games)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("reset rate − pihr/weighted's, per game")
    written += _save(fig, out, CHARTS[1])

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for kind, k in kinds.items():
        c = k["summary"]["conditions"]
        for n in names:
            ax.errorbar(c[n]["warm_p99_ms"]["pooled"], c[n]["reset_rate"]["mean"], yerr=c[n]["reset_rate"]["ci95"],
                        marker=markers.get(kind, "o"), color=colours[n], capsize=2, ms=6, ls="none")
    ax.axvline(P99_GOAL_MS, color="red", ls="--", lw=0.8)
    ax.text(P99_GOAL_MS, ax.get_ylim()[1], f" {P99_GOAL_MS:g} ms", color="red", va="top", fontsize=8)
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1, 2, 5)))
    ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("pooled warm decision p99 (ms, log)")
    ax.set_ylabel("reset rate (mean, 95 % CI)")
    ax.set_title("Chess: accuracy against speed", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    handles = [plt.Line2D([], [], color=colours[n], marker="o", ls="none", label=n) for n in names]
    handles += [plt.Line2D([], [], color="black", marker=markers.get(kind, "o"), ls="none", label=kind)
                for kind in kinds]
    ax.legend(handles=handles, fontsize=7, loc="best")
    written += _save(fig, out, CHARTS[2])
    return written


def run_kind(spec, kind: str, games: int, max_plies: int, workers: int | None) -> dict:
    """Every condition on the same ``games`` games of ``kind`` (a replay: at most as many as there are)."""
    available = check_players(kind)
    n = games if available is None else min(games, available)
    configs = [replace(c, keep_times=True) for c in CONDITIONS.values()]
    t0 = time.perf_counter()
    flat = run_games(spec, configs, range(n), max_plies=max_plies, workers=workers, progress=False, players=kind)
    runs = {name: flat[i * n:(i + 1) * n] for i, name in enumerate(CONDITIONS)}
    for name, rs in runs.items():
        for r in rs:
            r["method"] = name
    return {"games": n, "asked": games, "seconds": time.perf_counter() - t0, "summary": summarise(runs),
            "runs": runs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--games", type=int, default=30,
                    help="games per kind (the seeds 0..N-1; a replay: at most the PGN games there are); 5 for a "
                         "quick run")
    ap.add_argument("--kinds", default=",".join(KINDS), help="comma list of " + ",".join(KINDS))
    ap.add_argument("--max-plies", type=int, default=MAX_PLIES)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", type=Path, default=None, help="write the runs and summary here")
    ap.add_argument("--charts", type=Path, default=Path("runs/bench/chess-charts"),
                    help="write the charts (PNG and SVG) in this folder")
    ap.add_argument("--no-charts", action="store_true")
    args = ap.parse_args(argv)
    if args.games < 2:
        raise SystemExit("bench/chess_study.py: --games must be at least 2 (paired tests)")
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise SystemExit(f"bench/chess_study.py: --kinds: {', '.join(bad) or 'none'}: choose from {', '.join(KINDS)}")
    spec = load_scene(SCENE)
    done: dict[str, dict] = {}
    for kind in kinds:
        try:
            done[kind] = k = run_kind(spec, kind, args.games, args.max_plies, args.workers)
        except SimulationError as e:
            raise SystemExit(f"bench/chess_study.py: --kinds {kind}: {e}") from None
        if k["games"] < 2:
            raise SystemExit(f"bench/chess_study.py: --kinds {kind}: only {k['games']} game(s); paired tests need 2")
        results = sorted({r["result"] for r in k["runs"][REFERENCE]})
        capped = f" (--games {args.games} capped to the {k['games']} there are)" if k["games"] < args.games else ""
        print(f"\n{kind}: {WHO[kind]}, {k['games']} games{capped}, at most {args.max_plies} plies (played "
              f"{min(r['plies'] for r in k['runs'][REFERENCE])}–{max(r['plies'] for r in k['runs'][REFERENCE])}, "
              f"results {' '.join(results)}), {k['seconds']:.0f} s\n" + table(k["summary"]))
    if not args.no_charts:
        paths = charts(done, args.charts)
        print(f"\nwrote {len(paths)} charts in {args.charts}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        for k in done.values():
            for rs in k["runs"].values():
                for r in rs:
                    r.pop("decision_times_ms", None)
        args.json.write_text(json.dumps({"command": " ".join(["python", "bench/chess_study.py",
                                                              *(sys.argv[1:] if argv is None else argv)]),
                                         "games": args.games, "max_plies": args.max_plies, "kinds": done},
                                        indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
