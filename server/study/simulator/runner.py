"""Replay a scripted study on the session state machine with simulated users.

One run = one method (and strategy) on one seed's scene and script. Runs spread over cores
with ``concurrent.futures``; each run rebuilds its scene from the seed, so results do not
depend on how the runs are scheduled.
"""

from __future__ import annotations

import os
import time
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from pihr.server.engine import EngineSettings, Thresholds, make_planner
from pihr.server.engine.ahead import Task as NextTask
from pihr.server.engine.ahead import Upcoming
from pihr.server.engine.geometry import footprint_fits, nearest_free_location
from pihr.server.engine.strategies import WeightedParams, object_weights
from pihr.server.engine.warmup import warm_up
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
    task_model: str = "uniform"
    """What a look-ahead planner assumes of the next pick (``SessionConfig.task_model``; docs/design.md
    §11); other methods ignore it."""
    warm_up: bool = True
    """Make one throwaway decision before the first real one (:func:`warm_session`), so that the
    first is not run cold; it changes no decision. Off: the first real decision runs cold (to
    measure what the warm-up saves)."""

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
                                                   detect_from_pose=False, weighted=config.weighted,
                                                   task_model=config.task_model))
    model = config.user_model
    noise = np.random.default_rng(np.random.SeedSequence([int(seed), 2]))
    clock = 0.0
    decision_ms: list[float] = []
    warm_ms = warm_session(session) if config.warm_up and oracle is None else None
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
    record = run_record(session, config.condition, seed, decision_ms, warm_ms)
    if oracle is not None:
        # The session counts the plan's resets itself: they must be the plan's.
        if record["resets"] != oracle["planned_resets"]:
            raise SimulationError(f"oracle planned {oracle['planned_resets']} resets, the session counted "
                                  f"{record['resets']}")
        record["oracle"] = oracle
    if config.keep_times:
        record["decision_times_ms"] = [float(x) for x in decision_ms]
    return record


def first_upcoming(session: Session) -> Upcoming:
    """What a look-ahead planner is told at the script's first pick, before anything has moved:
    every user's hands and points, the objects each may move, the first move's target, the next
    ``planner.horizon`` tasks and who plays after the first move and each of them (as the
    session tells it then)."""
    spec = session.spec
    users = list(session.users.values())
    order = {u.id: i for i, u in enumerate(users)}
    nan = np.full(2, np.nan)
    first = spec.script[0]
    horizon = int(session.planner.horizon)
    future = spec.script[1:2 + horizon]
    tasks = tuple(NextTask(order[m.user], session.object_index[m.object], np.asarray(m.target, dtype=float))
                  for m in future[:horizon])
    return Upcoming(order[first.user], np.array([u.hand_real for u in users]),
                    np.array([u.hand_virtual for u in users]), np.array([u.reset_point for u in users]),
                    np.array([nan if u.rest_point is None else u.rest_point for u in users]),
                    np.array([[o in (None, u.id) for o in session.owners] for u in users], dtype=bool),
                    np.asarray(first.target, dtype=float), tasks, tuple(order[m.user] for m in future))


def warm_session(session: Session) -> float:
    """The warm-up before ``session``'s first decision (``pihr.server.engine.warmup``): the first
    task's selection and a placement at its target, by the session's planner on a copy of its
    scene, from the first user's hand, with that user's weights (and a look-ahead planner's
    context); thrown away. The session is not touched. Returns how long it took (ms)."""
    spec, scene, planner = session.spec, session.scene, session.planner
    if spec.script:
        uid, obj, target = spec.script[0].user, session.object_index[spec.script[0].object], spec.script[0].target
    else:
        uid, obj, target = next(iter(session.users)), 0, None
    user = session.users[uid]
    strategy = session.config.strategy
    if strategy == "weighted":
        hands = {u.id: (u.hand_real.copy(), u.hand_virtual.copy()) for u in session.users.values()}

        def weights(d_valid: float, r_region: float) -> np.ndarray:
            return object_weights("weighted", session.owners, uid, hands=hands, props=scene.props.copy(),
                                  objects=scene.objects.copy(), d_valid=d_valid, r_region=r_region,
                                  params=session.config.weighted)
    else:
        weights = object_weights(strategy, session.owners, uid)
    upcoming = first_upcoming(session) if planner.uses_upcoming and spec.script else None
    t0 = time.perf_counter()
    warm_up(planner, scene, obj, target, hand_real=user.hand_real, hand_virtual=user.hand_virtual,
            reset_point=user.reset_point, rest_point=user.rest_point, weights=weights, upcoming=upcoming)
    return (time.perf_counter() - t0) * 1e3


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


def decision_figures(decision_ms: list[float], warm_up_ms: float | None = None) -> dict:
    """A run's decision-time figures (ms), the first decision apart from the warm ones:
    ``p50``, ``p99``, ``max`` over every decision but the first (the warm ones; all of them when
    there is only one), ``first`` the first decision's, ``decisions`` how many, and ``warm_up``
    the warm-up's own time (None: no warm-up, or not known)."""
    ms = np.asarray(decision_ms, dtype=float) if len(decision_ms) else np.zeros(1)
    warm = ms[1:] if ms.size > 1 else ms
    return {"p50": float(np.percentile(warm, 50)), "p99": float(np.percentile(warm, 99)), "max": float(warm.max()),
            "first": float(ms[0]), "decisions": len(decision_ms),
            "warm_up": None if warm_up_ms is None else float(warm_up_ms)}


def run_record(session: Session, condition: str, seed: int, decision_ms: list[float],
               warm_up_ms: float | None = None) -> dict:
    """One run's figures and decisions, as the summaries and the JSON hold them (the simulator's
    runs and a live session's alike); the decision times by :func:`decision_figures`."""
    spec = session.spec
    m = session.metrics()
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
        "decision_ms": decision_figures(decision_ms, warm_up_ms),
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
             workers: int | None = None, progress: bool | None = None, dask: str | None = None) -> list[dict]:
    """Every config on every seed, in parallel; results ordered by (config, seed).

    ``dask``: the address of a Dask scheduler whose workers run the jobs instead of a local pool
    (``cluster.py``; ``workers`` is then unused): the same records in the same order."""
    jobs = [(factory, c, s) for c in configs for s in seeds]
    from tqdm import tqdm
    if dask:
        from pihr.server.study.simulator.cluster import executor
        with executor(dask, setup=_worker_setup) as pool:
            return list(tqdm(pool.map(_job, jobs), total=len(jobs), desc="simulate", leave=False,
                             disable=(not progress) if progress is not None else None))
    workers = workers or min(len(jobs), os.cpu_count() or 1)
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
    """Per condition, each metric's mean and std (sample std, ddof=1) over seeds; and of each run's
    warm p99 (``decision_ms_p99``) and first decision (``decision_ms_first``), the mean, std and
    largest."""
    out: dict = {}
    for method in dict.fromkeys(r["method"] for r in runs):
        rs = [r for r in runs if r["method"] == method]
        entry = {"runs": len(rs)}
        for k in METRICS:
            vals = np.array([r[k] for r in rs], dtype=float)
            entry[k] = {"mean": float(vals.mean()), "std": float(vals.std(ddof=1)) if len(vals) > 1 else 0.0}
        for key, name in (("p99", "decision_ms_p99"), ("first", "decision_ms_first")):
            vals = np.array([r["decision_ms"].get(key, np.nan) for r in rs], dtype=float)
            if np.isnan(vals).any():  # a run recorded before the first decision was kept apart
                continue
            entry[name] = {"mean": float(vals.mean()), "std": float(vals.std(ddof=1)) if len(vals) > 1 else 0.0,
                           "max": float(vals.max())}
        out[method] = entry
    return out
