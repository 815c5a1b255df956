"""Time one PIHR placement and one PIHR selection on the paper's scene, engine vs. plain-loop
reference, and check that both choose the same.

The scene is the paper's study layout (§4, docs/design.md §9): a 2 m × 2 m table, 10 virtual objects
uniform at random, 5 props uniform at random without overlap (scene U), thresholds T2, laid out
from a fixed seed. The selection picks a prop for the object with the most prop candidates
(props within D), with the hand at the reset point (bottom-right corner); the placement moves
that prop and object towards a virtual target chosen (from the same seed) so that the candidate
grid has 600–900 cells, as on the paper's table.

Every call is timed on its own with ``time.perf_counter`` after warm-up runs; p50/p99 are over
the repeats. The reference (``bench/reference_alg3.py``) computes D and R with its own
Algorithms 1 and 2 and scores every candidate in Python loops; it is timed on the same inputs in
the same run. Its decisions are also recomputed with the engine's D and R, which must agree with
the engine's scores to 1e-9.

    python bench/decisions.py [--json PATH] [--repeats N] [--ref-repeats N] [--no-tune]

Writes JSON (default runs/bench/decisions.json) and prints it. Exit status 1 if the engine and
the reference choose differently.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from pihr.server import runtime  # before numpy allocates anything large

SEED = 2024
TABLE = (2.0, 2.0)
N_OBJECTS = 10
N_PROPS = 5
FOOTPRINT = 0.10
RESET_POINT = (1.95, 0.05)
CANDIDATE_RANGE = (600, 900)


def build_scene(seed: int = SEED):
    """Scene U: objects uniform on the table; props uniform with their footprint on the table and
    no two overlapping (rejection sampling)."""
    import numpy as np

    from pihr.server.engine import Scene, Table

    rng = np.random.default_rng(seed)
    objects = rng.uniform(0.0, 1.0, (N_OBJECTS, 2)) * TABLE
    props: list = []
    half = FOOTPRINT / 2
    while len(props) < N_PROPS:
        p = np.array([rng.uniform(half, TABLE[0] - half), rng.uniform(half, TABLE[1] - half)])
        if all(np.max(np.abs(p - q)) >= FOOTPRINT for q in props):
            props.append(p)
    return Scene(Table(TABLE), np.array(props), objects), rng


def choose_target(planner, scene, prop, obj, rng, wanted=None):
    """The first target drawn from the seed whose candidate grid has the wanted number of cells."""
    lo, hi = wanted or CANDIDATE_RANGE
    import numpy as np

    for _ in range(10_000):
        target = rng.uniform(0.0, 1.0, 2) * TABLE
        dec = planner.place(scene, prop, obj, target)
        n = 0 if dec.candidates is None else len(dec.candidates)
        if lo <= n <= hi:
            return np.asarray(target), n
    raise RuntimeError(f"no target with {lo}-{hi} candidates; change the seed or --candidates")


def timed(fn, repeats: int, warmup: int) -> dict:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    samples.sort()

    def pct(q):
        return samples[min(len(samples) - 1, int(round(q * (len(samples) - 1))))]

    return {"repeats": repeats, "warmup": warmup, "p50_ms": 1e3 * pct(0.50), "p99_ms": 1e3 * pct(0.99),
            "mean_ms": 1e3 * statistics.fmean(samples), "min_ms": 1e3 * samples[0], "max_ms": 1e3 * samples[-1]}


def _max_diff(engine, reference) -> float:
    import numpy as np

    e, r = np.asarray(engine, float), np.asarray(reference, float)
    if e.shape != r.shape:
        return float("inf")
    inf_e, inf_r = np.isinf(e), np.isinf(r)
    if not np.array_equal(inf_e, inf_r) or not np.array_equal(e[inf_e], r[inf_r]):
        return float("inf")
    fin = ~inf_e
    return float(np.max(np.abs(e[fin] - r[fin]))) if fin.any() else 0.0


def _agreement(dec, r, ref_own) -> dict:
    fields = ("pc", "pr", "pn", "importance")
    return {
        "max_abs_diff_engine_params": {f: _max_diff(getattr(dec, f), getattr(r, f)) for f in fields},
        "max_abs_diff_reference_params": {f: _max_diff(getattr(dec, f), getattr(ref_own, f)) for f in fields},
        "d_valid": {"engine": dec.d_valid, "reference": ref_own.d_valid},
        "r_region": {"engine": dec.r_region, "reference": ref_own.r_region},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", default="runs/bench/decisions.json", help="output file")
    ap.add_argument("--repeats", type=int, default=2000, help="timed engine calls per decision")
    ap.add_argument("--ref-repeats", type=int, default=50, help="timed reference calls per decision")
    ap.add_argument("--seed", type=int, default=SEED, help="scene and target seed")
    ap.add_argument("--no-tune", action="store_true", help="leave glibc's allocator thresholds alone")
    ap.add_argument("--candidates", type=int, nargs=2, default=list(CANDIDATE_RANGE), metavar=("MIN", "MAX"),
                    help="placement candidate count wanted (default %(default)s)")
    ap.add_argument("--translation-rule", choices=("one-sided", "two-sided"), default="one-sided",
                    help="how the translation gain is read, by the engine and the reference alike")
    args = ap.parse_args(argv)

    tuned = False if args.no_tune else runtime.tune_allocator()

    import numpy as np

    import pihr.bench.reference_alg3 as ref
    from pihr.server.engine import PIHR, EngineSettings, Thresholds

    thresholds = Thresholds.preset("T2", args.translation_rule)
    planner = PIHR(thresholds, EngineSettings().full_grid())  # the reference scores the whole 3 cm grid
    scene, rng = build_scene(args.seed)
    hand = np.array(RESET_POINT)
    # the object with the most prop candidates (props within D), so that selection has a choice
    d_valid, _ = planner.scene_parameters(scene.props, scene.objects)
    within = (np.linalg.norm(scene.props[:, None] - scene.objects[None], axis=2) < d_valid).sum(axis=0)
    obj = int(np.argmax(within))

    # -- selection: hand at the reset point
    sel = planner.select(scene, obj, hand, hand)
    sel_ref_own = ref.reference_select(scene.props, scene.objects, obj, hand, hand, thresholds)
    sel_ref = ref.reference_select(scene.props, scene.objects, obj, hand, hand, thresholds,
                                   d_valid=sel.d_valid, r_region=sel.r_region)
    # -- placement: the selected prop and object to a target with 600-900 candidates
    prop = sel.prop
    target, n_cands = choose_target(planner, scene, prop, obj, rng, args.candidates)
    size = scene.table.size

    def ref_place(**kw):
        return ref.reference_place(scene.props, scene.objects, prop, obj, target, None, None, thresholds,
                                   table_origin=scene.table.origin, table_size=size, **kw)

    place = planner.place(scene, prop, obj, target)
    place_ref_own = ref_place()
    place_ref = ref_place(d_valid=place.d_valid, r_region=place.r_region)

    same_select = sel.prop == sel_ref_own.prop == sel_ref.prop
    same_place = (place.chosen == place_ref_own.chosen == place_ref.chosen
                  and np.allclose(place.location, place_ref_own.location, atol=1e-12))

    # -- timing
    t_sel = timed(lambda: planner.select(scene, obj, hand, hand), args.repeats, warmup=max(20, args.repeats // 20))
    t_place = timed(lambda: planner.place(scene, prop, obj, target), args.repeats, warmup=max(20, args.repeats // 20))
    # the same decisions by the plain functions on every lattice (the engine before the scorer), and the
    # default placement (coarse-to-fine) by either path, interleaved in this run
    import pihr.server.engine.planners as planners_mod
    default = PIHR(thresholds, EngineSettings())
    paths = {}
    for scorer in (False, True, False, True):
        planners_mod.SCORER = scorer
        key = "scorer" if scorer else "plain"
        paths[key] = {
            "select": timed(lambda: planner.select(scene, obj, hand, hand), args.repeats, warmup=20),
            "place_full_grid": timed(lambda: planner.place(scene, prop, obj, target), args.repeats, warmup=20),
            "place_coarse_to_fine": timed(lambda: default.place(scene, prop, obj, target), args.repeats, warmup=20),
        }
    planners_mod.SCORER = True
    t_sel_ref = timed(lambda: ref.reference_select(scene.props, scene.objects, obj, hand, hand, thresholds),
                      args.ref_repeats, warmup=3)
    t_place_ref = timed(ref_place, args.ref_repeats, warmup=3)

    result = {
        "benchmark": "bench/decisions.py",
        "scene": {"table_m": list(TABLE), "objects": N_OBJECTS, "props": N_PROPS, "layout": "U (uniform, non-overlapping)",
                  "thresholds": thresholds.name,
                  "translation_rule": thresholds.translation_rule, "seed": args.seed,
                  "props_xy": scene.props.round(4).tolist(), "objects_xy": scene.objects.round(4).tolist()},
        "allocator_tuned": tuned,
        "allocator_tuning_requested": not args.no_tune,
        "environment": {"python": platform.python_version(), "numpy": np.__version__,
                        "machine": platform.machine(), "system": platform.system(),
                        "cpu_count": os.cpu_count(),
                        "PIHR_NO_MALLOC_TUNING": os.environ.get("PIHR_NO_MALLOC_TUNING")},
        "placement": {
            "prop": int(prop), "object": obj, "target": target.round(6).tolist(), "candidates": n_cands,
            "chosen": place.chosen, "location": place.location.round(6).tolist(),
            "engine": t_place, "reference": t_place_ref,
            "speedup_p50": t_place_ref["p50_ms"] / t_place["p50_ms"],
            "speedup_mean": t_place_ref["mean_ms"] / t_place["mean_ms"],
            "same_choice": bool(same_place), **_agreement(place, place_ref, place_ref_own),
        },
        "paths": paths,
        "selection": {
            "object": obj, "hand": list(RESET_POINT), "candidates": int(len(sel.candidate_props)),
            "candidate_props": [int(i) for i in sel.candidate_props], "chosen_prop": int(sel.prop),
            "fallback": sel.fallback, "engine": t_sel, "reference": t_sel_ref,
            "speedup_p50": t_sel_ref["p50_ms"] / t_sel["p50_ms"],
            "speedup_mean": t_sel_ref["mean_ms"] / t_sel["mean_ms"],
            "same_choice": bool(same_select), **_agreement(sel, sel_ref, sel_ref_own),
        },
    }
    text = json.dumps(result, indent=2)
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")
    print(text)
    print(f"\nplacement ({n_cands} candidates): engine p50 {t_place['p50_ms']:.3f} ms, p99 {t_place['p99_ms']:.3f} ms; "
          f"reference p50 {t_place_ref['p50_ms']:.1f} ms; ×{result['placement']['speedup_p50']:.0f}; "
          f"same choice: {same_place}", file=sys.stderr)
    print(f"selection ({len(sel.candidate_props)} candidates): engine p50 {t_sel['p50_ms']:.3f} ms, "
          f"p99 {t_sel['p99_ms']:.3f} ms; reference p50 {t_sel_ref['p50_ms']:.2f} ms; "
          f"×{result['selection']['speedup_p50']:.0f}; same choice: {same_select}", file=sys.stderr)
    for key, row in paths.items():
        print(f"{key:6s} " + "  ".join(f"{k} p50 {v['p50_ms']:.3f} p99 {v['p99_ms']:.3f} ms" for k, v in row.items()),
              file=sys.stderr)
    print(f"allocator tuned: {tuned}; wrote {out}", file=sys.stderr)
    return 0 if (same_place and same_select) else 1


if __name__ == "__main__":
    sys.exit(main())
