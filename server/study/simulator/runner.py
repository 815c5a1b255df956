"""Replay a scripted study on the session state machine with simulated users.

One run = one method (and strategy) on one seed's scene and script. Runs spread over cores
with ``concurrent.futures``; each run rebuilds its scene from the seed, so results do not
depend on how the runs are scheduled.
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from pihr.server.engine import EngineSettings, Thresholds, make_planner
from pihr.server.engine.geometry import footprint_fits, nearest_free_location
from pihr.server.engine.strategies import WeightedParams
from pihr.server.scenes.scenario import SceneSpec, generate
from pihr.server.session import (Error, Grabbed, MoveDone, Placed, Plan, Pose, ResetDone, Session, SessionConfig,
                                 SessionDone)
from pihr.server.study.simulator.user_model import UserModel


@dataclass(frozen=True)
class RunConfig:
    method: str = "pihr"
    strategy: str = "equivalent"
    settings: EngineSettings = field(default_factory=EngineSettings)
    user_model: UserModel = field(default_factory=UserModel)
    weighted: WeightedParams = field(default_factory=WeightedParams)
    named_strategy: bool = False
    """Name the condition ``pihr/equivalent`` too (multi-user comparisons)."""
    keep_times: bool = False
    """Keep every decision's time in the run (``decision_times_ms``), for pooled percentiles."""
    check_legal: bool = False
    """Check every decision: an available prop, a placement on the table clear of the other props."""
    beam: int = 64
    """``oracle``: the beam width of its search over the whole script."""
    per_prop: int = 1
    """``oracle``: placements kept per (state, prop) at each level of its search (1 keeps the beam
    diverse: with 4 it fills with near copies of a few states and finds worse plans)."""

    @property
    def condition(self) -> str:
        """Name of the condition in summaries: ``pihr``, or ``pihr/weighted`` etc. with a strategy
        other than the single-user default (or always, with ``named_strategy``)."""
        name = self.method
        if self.method == "pihr" and (self.strategy != "equivalent" or self.named_strategy):
            name = f"{self.method}/{self.strategy}"
        return name + ("+reset-aware" if self.method == "pihr" and self.settings.reset_aware else "")


class SimulationError(RuntimeError):
    pass


def run_one(spec: SceneSpec, config: RunConfig, seed: int) -> dict:
    """Play ``spec``'s script with bots that follow every plan exactly (but for placement noise)."""
    oracle = None
    if config.method == "oracle":
        from pihr.server.study.simulator.oracle import Replay, oracle_plan
        if config.user_model.placement_noise > 0:
            raise SimulationError("the oracle plans exact placements: run it without placement noise")
        path, search_s = oracle_plan(spec, config.settings, config.beam, config.per_prop)
        planner = Replay(spec.thresholds, config.settings, path)
        oracle = {"beam": config.beam, "per_prop": config.per_prop, "planned_resets": path.resets,
                  "search_s": search_s}
    else:
        planner = make_planner(config.method, spec.thresholds, config.settings)
    # The bots say grabbed/placed/reset_done themselves; pose detection stays off so that an
    # event never races a detection.
    session = Session(spec, planner, SessionConfig(strategy=config.strategy, mode="script",
                                                   detect_from_pose=False, weighted=config.weighted))
    model = config.user_model
    noise = np.random.default_rng(np.random.SeedSequence([int(seed), 2]))
    clock = 0.0
    decision_ms: list[float] = []
    queue = deque(session.start(clock))
    while queue:
        out = queue.popleft()
        if isinstance(out, Error):
            raise SimulationError(f"{out.user}: {out.code}: {out.message}")
        if isinstance(out, SessionDone):
            break
        events = []
        if isinstance(out, Plan):
            decision_ms.append(out.decision_ms)
            if config.check_legal:
                _check_legal(session, out)
            user = session.users[out.user]
            hand = user.hand_real
            if out.reset:
                clock += model.reset_pause + model.movement_time(float(np.linalg.norm(out.reset_point - hand)))
                hand = out.reset_point
                events += _seen(Pose(out.user, clock, tuple(hand)), model, noise) + [ResetDone(out.user, clock)]
            dest = np.asarray(out.physical_target, dtype=float)
            if out.phase == "place" and model.placement_noise > 0:
                dest = _put_down(session, out, dest + noise.normal(0.0, model.placement_noise, 2))
            clock += model.movement_time(float(np.linalg.norm(dest - hand)))
            events += _seen(Pose(out.user, clock, tuple(dest)), model, noise)
            events.append(Grabbed(out.user, clock) if out.phase == "pick" else Placed(out.user, clock, tuple(dest)))
        elif isinstance(out, MoveDone):
            user = session.users[out.user]
            if user.rest_point is not None:  # back to the rest point, keeping the offset (docs/design.md §8)
                rest_real = user.rest_point - user.idle_offset
                clock += model.movement_time(float(np.linalg.norm(rest_real - user.hand_real)))
                events.append(Pose(out.user, clock, tuple(rest_real)))
        for ev in events:
            queue.extend(session.handle(ev))
    record = run_record(session, config.condition, seed, decision_ms)
    if oracle is not None:
        # The session counts the plan's resets itself: they must be the plan's.
        if record["resets"] != oracle["planned_resets"]:
            raise SimulationError(f"oracle planned {oracle['planned_resets']} resets, the session counted "
                                  f"{record['resets']}")
        record["oracle"] = oracle
    if config.keep_times:
        record["decision_times_ms"] = [float(x) for x in decision_ms]
    return record


class IllegalDecision(SimulationError):
    pass


def _check_legal(session: Session, plan: Plan) -> None:
    """A decision the engine must never make: a prop someone else holds, or a placement off the
    table or onto another prop (props held by other users stand where they were picked up)."""
    prop = session.prop_index[plan.prop]
    holder = session.held.get(prop)
    if holder not in (None, plan.user):
        raise IllegalDecision(f"{plan.user} was given {plan.prop}, which {holder} holds")
    if not np.all(np.isfinite(plan.physical_target)) or not np.all(np.isfinite(plan.virtual_target)):
        raise IllegalDecision(f"{plan.user}: non-finite target in {plan.phase} plan")
    if plan.phase != "place":
        return
    scene = session.scene
    sizes = scene.sizes(session.planner.settings.footprint)
    keep = np.array([i != prop and session.held.get(i) in (None, plan.user) for i in range(scene.n_props)])
    if not footprint_fits(np.asarray(plan.physical_target)[None], float(sizes[prop]), scene.table,
                          scene.props[keep], sizes[keep])[0]:
        raise IllegalDecision(f"{plan.user}: {plan.prop} placed at {tuple(plan.physical_target)}, off the table "
                              f"or onto another prop")


def _seen(pose: Pose, model: UserModel, rng: np.random.Generator) -> list:
    """The pose, unless the tracker drops it (``pose_dropout``)."""
    if model.pose_dropout > 0 and rng.random() < model.pose_dropout:
        return []
    return [pose]


def run_record(session: Session, condition: str, seed: int, decision_ms: list[float]) -> dict:
    """One run's figures and decisions, as the summaries and the JSON hold them (the simulator's
    runs and a live session's alike)."""
    spec = session.spec
    m = session.metrics()
    ms = np.asarray(decision_ms) if decision_ms else np.zeros(1)
    return {
        "method": condition,
        "seed": int(seed),
        "scene": spec.name,
        "threshold": spec.thresholds.name,
        "translation_rule": spec.thresholds.translation_rule,
        "moves": m["moves"],
        "redirections": m["redirections"],
        "resets": m["resets"],
        "reset_rate": m["reset_rate"],
        "hand_distance_per_move_m": m["hand_distance_per_move_m"],
        "hand_distance_per_redirection_m": m["hand_distance_per_redirection_m"],
        "completion_time_s": m["completion_time_s"],
        "post_reset_over_threshold": m["post_reset_over_threshold"],
        "post_reset_over_threshold_rate": m["post_reset_over_threshold_rate"],
        "reset_rate_gap": m["reset_rate_gap"],
        "decision_ms": {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
                        "max": float(ms.max())},
        "users": m["users"],
        "decisions": [[i.phase, i.object, i.prop, bool(i.needs_reset)] for i in session.interactions],
    }


def _put_down(session: Session, plan: Plan, wanted: np.ndarray) -> np.ndarray:
    """Where a noisy hand really puts the prop: ``wanted`` if it fits there, else the nearest
    place that does (a real prop cannot stand off the table or inside another one)."""
    scene = session.scene
    prop = session.prop_index[plan.prop]
    size = float(scene.sizes(session.planner.settings.footprint)[prop])
    keep = np.arange(scene.n_props) != prop
    others, sizes = scene.props[keep], scene.sizes(session.planner.settings.footprint)[keep]
    if footprint_fits(wanted[None], size, scene.table, others, sizes)[0]:
        return wanted
    return nearest_free_location(wanted, size, scene.table, others, sizes,
                                 session.planner.settings.free_search_step)[0]


SceneFactory = Callable[[int], SceneSpec]


def _job(args) -> dict:
    factory, config, seed = args
    return run_one(factory(seed), config, seed)


@dataclass(frozen=True)
class GeneratedScene:
    """Picklable factory of the paper's generated scenes (for worker processes)."""

    kind: str
    moves: int
    thresholds: Thresholds

    def __call__(self, seed: int) -> SceneSpec:
        return generate(self.kind, seed, self.moves, self.thresholds)


@dataclass(frozen=True)
class FixedScene:
    """A scene from a file: the same layout for every seed; the script from the file, or
    generated from the seed when the file has none."""

    spec: SceneSpec
    moves: int

    def __call__(self, seed: int) -> SceneSpec:
        if self.spec.script:
            return self.spec
        from pihr.server.scenes.scenario import generate_script
        return self.spec.with_script(generate_script(self.spec, seed, self.moves))


def _worker_setup() -> None:
    from pihr.server.runtime import limit_threads, tune_allocator
    tune_allocator()
    limit_threads()


def run_many(factory: SceneFactory, configs: Iterable[RunConfig], seeds: Iterable[int],
             workers: int | None = None, progress: bool | None = None) -> list[dict]:
    """Every config on every seed, in parallel; results ordered by (config, seed)."""
    jobs = [(factory, c, s) for c in configs for s in seeds]
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    from tqdm import tqdm
    if workers <= 1:
        return [_job(j) for j in tqdm(jobs, desc="simulate", disable=progress is False if progress is not None else None,
                                      leave=False)]
    with ProcessPoolExecutor(max_workers=workers, initializer=_worker_setup) as pool:
        it = pool.map(_job, jobs, chunksize=max(1, len(jobs) // (workers * 8)))
        return list(tqdm(it, total=len(jobs), desc="simulate", leave=False,
                         disable=(not progress) if progress is not None else None))


METRICS = ("reset_rate", "hand_distance_per_move_m", "hand_distance_per_redirection_m", "completion_time_s",
           "post_reset_over_threshold", "post_reset_over_threshold_rate", "reset_rate_gap")


def summarise(runs: list[dict]) -> dict:
    """Per condition, each metric's mean and std (sample std, ddof=1) over seeds."""
    out: dict = {}
    for method in dict.fromkeys(r["method"] for r in runs):
        rs = [r for r in runs if r["method"] == method]
        entry = {"runs": len(rs)}
        for k in METRICS:
            vals = np.array([r[k] for r in rs], dtype=float)
            entry[k] = {"mean": float(vals.mean()), "std": float(vals.std(ddof=1)) if len(vals) > 1 else 0.0}
        p99 = np.array([r["decision_ms"]["p99"] for r in rs])
        entry["decision_ms_p99"] = {"mean": float(p99.mean()), "std": float(p99.std(ddof=1)) if len(p99) > 1 else 0.0,
                                    "max": float(p99.max())}
        out[method] = entry
    return out
