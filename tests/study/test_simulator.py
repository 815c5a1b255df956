"""The offline study simulator: generated scenes, reproducible runs, the JSON and the table of
``pihr simulate`` (docs/design.md §4, §9; the issue's point 4)."""

from __future__ import annotations

import io
import json
import re
from contextlib import redirect_stdout
from dataclasses import replace

import numpy as np
import pytest

import pihr.server.study.simulator.runner as runner
from pihr.server.cli import main
from pihr.server.engine import PRESETS
from pihr.server.scenes.scenario import CLUSTER_RADIUS, OBJECT_SIZE, SceneSpec, UserSpec, generate
from pihr.server.session import Placed, Plan
from pihr.server.study.simulator import RunConfig, UserModel, run_many, run_one, summarise
from pihr.server.study.simulator.runner import FixedScene, GeneratedScene
from pihr.server.study.simulator.table import comparison_rows, format_table

METHODS = ["pihr", "cc1", "cc2"]
RUN_KEYS = {"method", "seed", "redirections", "resets", "reset_rate", "hand_distance_per_move_m",
            "completion_time_s", "decision_ms"}
SUMMARY_METRICS = ("reset_rate", "hand_distance_per_move_m", "completion_time_s")


def untimed(run: dict) -> dict:
    """A run without its wall-clock fields (decision times)."""
    return {k: v for k, v in run.items() if k != "decision_ms"}


def props_of(spec: SceneSpec) -> np.ndarray:
    return np.array([p.position for p in spec.props])


def of_plans(outs) -> list:
    return [o for o in outs if isinstance(o, Plan)]


@pytest.fixture
def sessions(monkeypatch):
    """Every Session the runner builds, and each Placed it receives with the plan it followed."""
    made = []

    class Recording(runner.Session):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.placements = []  # (planned location, placed position, props after)
            self._planned = {}
            self.plans = []
            made.append(self)

        def handle(self, event):
            out = super().handle(event)
            self.plans += of_plans(out)
            for o in out:
                if isinstance(o, Plan) and o.phase == "place":
                    self._planned[o.user] = np.asarray(o.physical_target, dtype=float).copy()
            if isinstance(event, Placed):
                self.placements.append((self._planned[event.user], np.asarray(event.position, dtype=float),
                                        self.scene.props.copy()))
            return out

        def start(self, t=0.0):
            out = super().start(t)
            self.plans += of_plans(out)
            for o in out:
                if isinstance(o, Plan) and o.phase == "place":
                    self._planned[o.user] = np.asarray(o.physical_target, dtype=float).copy()
            return out

    monkeypatch.setattr(runner, "Session", Recording)
    return made


def legal(props: np.ndarray, size: float = 0.10, table=(2.0, 2.0)) -> tuple[bool, bool]:
    """(every footprint on the table, no two footprints overlapping)."""
    half = size / 2
    on = bool(np.all(props - half >= -1e-9) and np.all(props + half <= np.asarray(table) + 1e-9))
    gap = np.abs(props[:, None, :] - props[None, :, :]).max(axis=2) + np.eye(len(props)) * 9
    return on, bool(np.all(gap >= size - 1e-9))


# --- generated scenes -------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["U", "C"])
def test_generate_is_deterministic(kind):
    a = generate(kind, 5, moves=20)
    np.random.seed(1234)  # the global generator plays no part
    np.random.random(10)
    b = generate(kind, 5, moves=20)
    assert a == b
    assert a != generate(kind, 6, moves=20)
    assert GeneratedScene(kind, 20, PRESETS["T2"])(5) == a


@pytest.mark.parametrize("kind", ["U", "C"])
def test_layout_does_not_depend_on_moves_or_thresholds(kind):
    short = generate(kind, 3, moves=10, thresholds=PRESETS["T2"])
    long = generate(kind, 3, moves=30, thresholds=PRESETS["T1"])
    assert (short.props, short.objects, short.users, short.table) == (long.props, long.objects, long.users, long.table)
    assert long.script[:10] == short.script
    assert long.thresholds == PRESETS["T1"] and short.thresholds == PRESETS["T2"]


@pytest.mark.parametrize("kind", ["U", "C"])
@pytest.mark.parametrize("seed", range(4))
def test_generated_scene_is_the_papers_task(kind, seed):
    spec = generate(kind, seed, moves=50)
    assert len(spec.props) == 5 and len(spec.objects) == 10 and len(spec.script) == 50
    assert [u.id for u in spec.users] == ["u1"] and spec.users[0].reset_point == (1.95, 0.05)
    assert legal(props_of(spec)) == (True, True)
    cubes = {o.id: np.asarray(o.position) for o in spec.objects}
    assert legal(np.array(list(cubes.values())), OBJECT_SIZE) == (True, True)
    for mv in spec.script:  # each target on the table, clear of the other cubes as they stand then
        assert mv.user == "u1" and mv.object in cubes
        cubes[mv.object] = np.asarray(mv.target)
        assert legal(np.array(list(cubes.values())), OBJECT_SIZE) == (True, True)
    assert len({mv.object for mv in spec.script}) > 3  # random objects, not one


def test_scene_c_is_clustered():
    def spread(spec):
        p = props_of(spec)
        return float(np.linalg.norm(p - p.mean(axis=0), axis=1).mean())

    seeds = range(20)
    u = [spread(generate("U", s, 1)) for s in seeds]
    c = [spread(generate("C", s, 1)) for s in seeds]
    assert np.mean(c) < 0.6 * np.mean(u)
    for s in seeds:
        p = props_of(generate("C", s, 1))
        assert np.all(p.max(axis=0) - p.min(axis=0) <= 2 * CLUSTER_RADIUS + 1e-9)


# --- same scene and script for every method, same numbers every run ---------------------------

def test_every_method_gets_the_same_scene_and_script(sessions):
    factory = GeneratedScene("U", 12, PRESETS["T2"])
    runs = {m: run_one(factory(4), RunConfig(method=m), 4) for m in METHODS}
    specs = [s.spec for s in sessions]
    assert len(specs) == 3 and specs[0] == specs[1] == specs[2] == generate("U", 4, 12)
    script_objects = [mv.object for mv in specs[0].script]
    for m, run in runs.items():
        assert run["method"] == m and run["scene"] == specs[0].name
        picks = [d[1] for d in run["decisions"] if d[0] == "pick"]
        places = [d[1] for d in run["decisions"] if d[0] == "place"]
        assert picks == places == script_objects
    # ... and the session ends with the same virtual layout for all (the script's), whatever the props did
    for s in sessions[1:]:
        assert np.array_equal(s.scene.objects, sessions[0].scene.objects)
    assert not all(np.array_equal(s.scene.props, sessions[0].scene.props) for s in sessions[1:])


@pytest.mark.parametrize("method", METHODS)
def test_run_one_gives_the_same_numbers_every_time(method):
    spec = generate("U", 2, 15)
    a = run_one(spec, RunConfig(method=method), 2)
    b = run_one(generate("U", 2, 15), RunConfig(method=method), 2)
    assert untimed(a) == untimed(b)
    assert set(a["decision_ms"]) >= {"p50", "p99"}
    assert 0 <= a["decision_ms"]["p50"] <= a["decision_ms"]["p99"]


def test_run_many_does_not_depend_on_the_number_of_workers():
    factory = GeneratedScene("C", 8, PRESETS["T2"])
    configs = [RunConfig(method=m) for m in METHODS]
    seeds = [0, 1, 2]
    one = run_many(factory, configs, seeds, workers=1, progress=False)
    two = run_many(factory, configs, seeds, workers=2, progress=False)
    assert [untimed(r) for r in one] == [untimed(r) for r in two]
    assert [(r["method"], r["seed"]) for r in one] == [(m, s) for m in METHODS for s in seeds]
    assert [untimed(r) for r in one] == [untimed(run_one(factory(s), c, s)) for c in configs for s in seeds]


def test_fixed_scene_keeps_its_script_or_generates_one_per_seed():
    spec = generate("U", 0, 6)
    with_script = FixedScene(spec, 3)
    assert with_script(0) is spec and with_script(9) is spec
    bare = FixedScene(spec.with_script(()), 4)
    assert len(bare(0).script) == 4 and bare(0) == bare(0) and bare(0).script != bare(1).script
    assert (bare(1).props, bare(1).objects) == (spec.props, spec.objects)


def test_two_users_with_rest_points_run_to_completion():
    base = generate("U", 1, 1)
    users = (UserSpec("u1", (1.95, 0.05), rest_point=(1.5, 0.3)), UserSpec("u2", (0.05, 0.05), rest_point=(0.5, 0.3)))
    objects = tuple(replace(o, owner="u1" if i < 5 else "u2") for i, o in enumerate(base.objects))
    spec = replace(base, users=users, objects=objects, script=())
    run = run_one(FixedScene(spec, 4)(7), RunConfig(method="pihr", strategy="ownership"), 7)
    assert run["moves"] == 8 and run["redirections"] == 16
    assert run["users"]["u1"]["moves"] == run["users"]["u2"]["moves"] == 4
    assert run["method"] == "pihr/ownership"


# --- the CLI's JSON and table -----------------------------------------------------------------

@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "out" / "runs.json"
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["simulate", "--generate", "U", "--seeds", "2", "--moves", "5", "--json", str(path),
                   "--no-progress", "--reset-aware", "off"])  # the paper's PIHR; the default is tested elsewhere
    return rc, buf.getvalue(), json.loads(path.read_text())


def test_cli_json_runs(cli_run):
    rc, _, doc = cli_run
    assert rc == 0
    runs = doc["runs"]
    assert [(r["method"], r["seed"]) for r in runs] == [(m, s) for m in METHODS for s in (0, 1)]
    for r in runs:
        assert RUN_KEYS <= set(r)
        assert r["redirections"] == 2 * 5
        assert 0 <= r["resets"] <= r["redirections"]
        assert r["reset_rate"] == pytest.approx(r["resets"] / r["redirections"])
        assert r["hand_distance_per_move_m"] > 0 and r["completion_time_s"] > 0
        assert 0 <= r["decision_ms"]["p50"] <= r["decision_ms"]["p99"]
        assert all(np.isfinite(r[k]) for k in ("reset_rate", "hand_distance_per_move_m", "completion_time_s"))
    # the numbers are those of run_one on the seed's scene
    again = run_one(generate("U", 1, 5), RunConfig(method="cc1"), 1)
    assert json.loads(json.dumps(untimed(again))) == untimed(runs[3])


def test_cli_json_summary(cli_run):
    _, _, doc = cli_run
    assert set(doc["summary"]) == set(METHODS)
    for m, entry in doc["summary"].items():
        vals = {k: np.array([r[k] for r in doc["runs"] if r["method"] == m]) for k in SUMMARY_METRICS}
        for k in SUMMARY_METRICS:
            assert set(entry[k]) >= {"mean", "std"}
            assert entry[k]["mean"] == pytest.approx(vals[k].mean())
            assert entry[k]["std"] == pytest.approx(vals[k].std(ddof=1))
    assert doc["summary"] == summarise(doc["runs"])


def test_cli_json_summary_every_metric_has_mean_and_std(cli_run):
    _, _, doc = cli_run
    for entry in doc["summary"].values():
        for k, v in entry.items():
            if isinstance(v, dict):
                assert {"mean", "std"} <= set(v), k


def test_cli_json_records_the_command(cli_run):
    _, _, doc = cli_run
    assert "--moves 5" in doc["command"] and "--generate U" in doc["command"]


def test_cli_table_has_every_condition_and_the_reduction(cli_run):
    _, out, doc = cli_run
    assert "scene U, thresholds T2" in out
    for title in ("Reset rate", "Hand distance per move (m)", "Task completion time (s)",
                  "Post-reset over-threshold rate"):
        assert title in out
    sections = out.split("reduction = ")[1:]
    assert len(sections) == 4
    sections[-1], times = sections[-1].split("Decision time", 1)
    time_rows = {ln.split()[0]: ln.split()[1:] for ln in times.splitlines()[2:] if ln.startswith("  ") and ln.split()}
    assert set(time_rows) == set(METHODS)
    for cells in time_rows.values():  # warm p50 ≤ p99 ≤ max, then the first decision (median, largest), in ms
        p50, p99, mx, first, first_max = map(float, cells)
        assert 0 < p50 <= p99 <= mx and 0 < first <= first_max
    for section in sections:
        assert re.search(r"condition\s+mean ± sd\s+reduction", section)
        rows = {ln.split()[0]: ln for ln in section.splitlines() if ln.startswith("  ") and ln.split()
                and ln.split()[0] in METHODS}
        assert set(rows) == set(METHODS)
        assert "%" not in rows["pihr"]
        assert "%" in rows["cc1"] and "%" in rows["cc2"]
    # the reset-rate reduction printed is (CC − PIHR) / CC of the means
    s = doc["summary"]
    reset_rows = {ln.split()[0]: ln for ln in sections[0].splitlines() if ln.split()[:1] in (["cc1"], ["cc2"])}
    for cc in ("cc1", "cc2"):
        mean_cc, mean_pihr = s[cc]["reset_rate"]["mean"], s["pihr"]["reset_rate"]["mean"]
        expected = 0.0 if mean_cc == 0 else (mean_cc - mean_pihr) / mean_cc * 100
        assert f"{expected:.1f}%" in reset_rows[cc]


def test_reduction_and_table_from_known_runs():
    runs = [{"method": m, "seed": s, "reset_rate": v, "hand_distance_per_move_m": 2.0, "completion_time_s": 100.0}
            for m, vals in (("pihr", (0.2, 0.3, 0.4)), ("cc1", (0.4, 0.4, 0.5)), ("cc2", (0.9, 1.0, 0.95)))
            for s, v in enumerate(vals)]
    rows = {r["condition"]: r for r in comparison_rows(runs, "reset_rate", "pihr")}
    assert "reduction" not in rows["pihr"]
    assert rows["cc1"]["reduction"] == pytest.approx((1.3 / 3 - 0.3) / (1.3 / 3))
    assert rows["cc2"]["reduction"] == pytest.approx((0.95 - 0.3) / 0.95)
    assert rows["pihr"]["mean"] == pytest.approx(0.3) and rows["pihr"]["std"] == pytest.approx(0.1)
    table = format_table(runs, title="known")
    assert "30.8%" in table and "68.4%" in table


# --- the paper's results, in direction ----------------------------------------------------------

@pytest.fixture(scope="module")
def t2_runs():
    """Scene U at T2, 10 seeds of 50 moves, PIHR and CC2."""
    return run_many(GeneratedScene("U", 50, PRESETS["T2"]), [RunConfig(method="pihr"), RunConfig(method="cc2")],
                    range(10), workers=2, progress=False)


def test_redirections_and_resets_bounded(t2_runs):
    for r in t2_runs:
        assert r["redirections"] == 100 and r["moves"] == 50
        assert 0 <= r["resets"] <= r["redirections"]


def test_cc2_resets_nearly_every_redirection(t2_runs):
    """CC2 puts every prop at the geometric median: nearly every redirection needs a reset (paper: 0.98)."""
    rates = [r["reset_rate"] for r in t2_runs if r["method"] == "cc2"][:5]
    assert len(rates) == 5 and all(rate > 0.8 for rate in rates)


def test_pihr_resets_less_than_cc2(t2_runs):
    pihr = {r["seed"]: r["reset_rate"] for r in t2_runs if r["method"] == "pihr"}
    cc2 = {r["seed"]: r["reset_rate"] for r in t2_runs if r["method"] == "cc2"}
    assert len(pihr) == len(cc2) == 10
    assert np.mean(list(pihr.values())) < np.mean(list(cc2.values())) - 0.2
    assert all(pihr[s] < cc2[s] for s in pihr)


# --- placement noise --------------------------------------------------------------------------

NOISE = 0.01


def noisy(method: str, sigma: float, seeds=range(4), moves=30):
    model = UserModel(placement_noise=sigma)
    return [run_one(generate("U", s, moves), RunConfig(method=method, user_model=model), s) for s in seeds]


@pytest.mark.parametrize("method", METHODS)
def test_placement_noise_moves_the_props(sessions, method):
    quiet = noisy(method, 0.0, seeds=[0], moves=20)[0]
    quiet_props = sessions[-1].scene.props.copy()
    quiet_place = sessions[-1].placements
    loud = noisy(method, NOISE, seeds=[0], moves=20)[0]
    loud_place = sessions[-1].placements
    assert loud["redirections"] == quiet["redirections"] == 40
    assert not np.array_equal(sessions[-1].scene.props, quiet_props)
    # without noise the bot puts the prop exactly where planned; with it, about σ away per axis
    assert all(np.array_equal(plan, placed) for plan, placed, _ in quiet_place)
    errors = np.array([placed - plan for plan, placed, _ in loud_place])
    assert len(errors) == 20
    assert 0.5 * NOISE < errors.std() < 1.5 * NOISE
    assert np.allclose(errors.mean(), 0.0, atol=NOISE)
    # the noise has its own stream: the same seed gives the same noisy run
    assert untimed(noisy(method, NOISE, seeds=[0], moves=20)[0]) == untimed(loud)


@pytest.mark.parametrize("method", METHODS)
def test_runs_without_noise_keep_props_legal(sessions, method):
    noisy(method, 0.0)
    for s in sessions:
        for _, _, props in s.placements:
            assert legal(props) == (True, True)


@pytest.mark.parametrize("method", METHODS)
def test_runs_with_noise_keep_props_legal(sessions, method):
    runs = noisy(method, NOISE)
    assert all(r["redirections"] == 60 for r in runs)
    for s in sessions:
        for _, _, props in s.placements:
            assert legal(props) == (True, True)



def test_single_user_with_rest_point_picks_from_the_rest_point(sessions):
    """docs/design.md §8: after a move the user goes back to the rest point (virtual hand on it, the real
    hand keeping its offset), and the next redirection starts there."""
    base = generate("U", 1, 4)
    spec = replace(base, users=(UserSpec("u1", (1.95, 0.05), rest_point=(1.0, 0.3)),))
    run = run_one(spec, RunConfig(method="pihr"), 1)
    assert run["moves"] == 4
    picks = [p for p in sessions[0].plans if p.phase == "pick"]
    assert len(picks) == 4
    for plan in picks[1:]:
        assert np.allclose(plan.origin_virtual, (1.0, 0.3), atol=1e-9)
