"""Issue "the paper's numbers": the translation rule through every layer, post-reset
over-threshold redirections, reset-aware PIHR, the per-user fairness figure and the weighted
strategy's variants. docs/design.md §2, §4, §8."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pihr.server.cli import main as pihr
from pihr.server.engine import PIHR, EngineSettings, Scene, Table, Thresholds, gains, needs_reset
from pihr.server.engine.importance import punishment
from pihr.server.engine.strategies import WeightedParams, object_weights
from pihr.server.scenes.scenario import generate
from pihr.server.scenes.scene_file import SceneFileError, parse_scene, scene_to_dict
from pihr.server.session.figures import new_stats, stats_metrics
from pihr.server.study.simulator import RunConfig, run_one, runner

T2 = Thresholds.preset("T2")
T2_TWO = Thresholds.preset("T2", "two-sided")


def _session_of(spec, config: RunConfig, seed: int):
    """Run ``spec`` in the simulator and keep the session (the run record says less)."""
    kept = []
    real = runner.run_record

    def spy(session, *a, **k):
        kept.append(session)
        return real(session, *a, **k)

    runner.run_record = spy
    try:
        record = run_one(spec, config, seed)
    finally:
        runner.run_record = real
    return record, kept[0]


# ---- the translation rule ------------------------------------------------------------------------
def test_the_rule_changes_decisions_and_counts_and_both_runs_say_which():
    spec = generate("U", 3, 20, T2)
    one, s1 = _session_of(spec, RunConfig("pihr"), 3)
    two, s2 = _session_of(spec.with_thresholds(T2_TWO), RunConfig("pihr"), 3)
    assert (one["translation_rule"], two["translation_rule"]) == ("one-sided", "two-sided")
    # every recorded redirection's reset is the rule's verdict on its own gains
    for session, th in ((s1, T2), (s2, T2_TWO)):
        for i in session.interactions:
            assert i.needs_reset == bool(needs_reset(i.theta, i.gain, th))
    # a shrinking virtual path is free one-sided only: the one-sided run has g < 1 somewhere
    assert min(i.gain for i in s1.interactions) < 1.0 <= min(i.gain for i in s2.interactions)
    assert one["decisions"] != two["decisions"]


def test_scene_file_carries_the_rule_and_refuses_an_unknown_one():
    base = scene_to_dict(generate("U", 0, 2, T2))
    assert "translation_rule" not in base["thresholds"]  # the default goes unsaid
    assert parse_scene(base, "x.toml").thresholds.translation_rule == "one-sided"
    two = json.loads(json.dumps(base))
    two["thresholds"]["translation_rule"] = "two-sided"
    spec = parse_scene(two, "x.toml")
    assert spec.thresholds == T2_TWO
    assert scene_to_dict(spec)["thresholds"] == {"preset": "T2", "translation_rule": "two-sided"}
    bad = json.loads(json.dumps(base))
    bad["thresholds"]["translation_rule"] = "both"
    with pytest.raises(SceneFileError, match="translation_rule"):
        parse_scene(bad, "x.toml")


def test_simulate_json_and_flag(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert pihr(["simulate", "--generate", "U", "--methods", "pihr", "--seeds", "1", "--moves", "5",
                 "--translation-rule", "two-sided", "--no-progress", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["thresholds"]["translation_rule"] == "two-sided"
    assert {r["translation_rule"] for r in doc["runs"]} == {"two-sided"}
    assert "two-sided" in capsys.readouterr().out


def test_welcome_and_log_identity_carry_the_rule(tmp_path):
    from pihr.protocol.messages import PROTOCOL_VERSION, Hello
    from pihr.server.store.eventlog import EventLog
    from pihr.server.store.journal import LogMismatch, identity, open_log
    from pihr.server.sync.build import build_sync
    spec = generate("U", 0, 2, T2_TWO)
    sync, tokens = build_sync(spec, "pihr", "equivalent", "script")
    out = sync.receive("c1", Hello(protocol=PROTOCOL_VERSION, user="u1", token=tokens["u1"]).model_dump_json(), 0.0).frames
    welcome = next(o.message for o in out if getattr(o.message, "type", None) == "welcome")
    assert welcome.thresholds.translation_rule == "two-sided"
    log = EventLog(tmp_path / "s.db")
    open_log(log, sync, identity(sync, "pihr", "equivalent", "script"))
    other, _ = build_sync(spec.with_thresholds(T2), "pihr", "equivalent", "script", known_tokens=tokens)
    with pytest.raises(LogMismatch, match="translation_rule"):
        open_log(log, other, identity(other, "pihr", "equivalent", "script"))
    log.close()


# ---- post-reset over-threshold ------------------------------------------------------------------
@pytest.mark.parametrize("rule", ["one-sided", "two-sided"])
def test_post_reset_over_threshold_counted_by_its_rule(rule):
    th = Thresholds.preset("T2", rule)
    spec = generate("two-user", 1, 10, th)
    record, session = _session_of(spec, RunConfig("pihr", "weighted"), 1)
    counted = {u.id: 0 for u in spec.users}
    resets = {u.id: 0 for u in spec.users}
    for i in session.interactions:
        if not i.needs_reset:
            assert i.over_from_reset is None
            continue
        resets[i.user] += 1
        assert i.over_from_reset == bool(needs_reset(i.theta_from_reset, i.gain_from_reset, th))
        counted[i.user] += i.over_from_reset
    assert sum(resets.values()) > 0 and sum(counted.values()) > 0  # the scene has both kinds
    for uid in counted:
        u = record["users"][uid]
        assert u["post_reset_over_threshold"] == counted[uid]
        assert u["post_reset_over_threshold_rate"] == pytest.approx(counted[uid] / resets[uid])
    assert record["post_reset_over_threshold"] == sum(counted.values())
    assert record["post_reset_over_threshold_rate"] == pytest.approx(sum(counted.values()) / sum(resets.values()))
    rates = [u["reset_rate"] for u in record["users"].values()]
    assert record["reset_rate_gap"] == pytest.approx(max(rates) - min(rates))
    # the recorded gains from the reset point are the redirection (reset, reset) → (prop, object)
    i = next(i for i in session.interactions if i.needs_reset)
    assert i.gain_from_reset is not None and np.isfinite(i.theta_from_reset)


def test_figures_from_counters_one_rule_and_old_snapshots():
    a = {**new_stats(), "moves": 2, "redirections": 4, "resets": 2, "post_reset_over": 1, "hand_distance": 3.0,
         "first_t": 0.0, "last_t": 5.0}
    b = {**new_stats(), "moves": 2, "redirections": 4, "resets": 0, "hand_distance": 2.0, "first_t": 1.0, "last_t": 9.0}
    m = stats_metrics({"u1": a, "u2": b})
    assert m["reset_rate"] == 2 / 8 and m["reset_rate_gap"] == 0.5
    assert m["post_reset_over_threshold"] == 1 and m["post_reset_over_threshold_rate"] == 0.5
    assert m["users"]["u2"]["post_reset_over_threshold_rate"] == 0.0  # no reset: no division by zero
    assert m["completion_time_s"] == 9.0 and m["hand_distance_per_move_m"] == 5.0 / 4
    old = {k: v for k, v in a.items() if k != "post_reset_over"}  # a log written before the counter
    assert stats_metrics({"u1": {**new_stats(), **old}})["post_reset_over_threshold"] == 0
    assert stats_metrics({"u1": a})["reset_rate_gap"] == 0.0


# ---- reset-aware PIHR ---------------------------------------------------------------------------
def _corner_scene():
    """The hand far left; V1 up the diagonal from the reset corner (1.95, 0.05). R1 is near V1 but
    17° off the diagonal (over T2 from the corner); R2 lies on the diagonal beyond V1, farther
    from V1 than D (so plain PIHR never looks at it) but below T2 from the corner; R3 is 33° off."""
    props = np.array([[1.40, 1.10], [0.6, 1.4], [0.3, 0.4]])
    objects = np.array([[1.15, 0.85], [0.5, 1.5], [0.25, 0.3]])
    return Scene(Table((2.0, 2.0)), props, objects)


def test_reset_aware_selection_takes_a_prop_ready_after_the_reset():
    scene = _corner_scene()
    home = np.array([1.95, 0.05])
    hand_r, hand_v = np.array([0.1, 1.0]), np.array([0.6, 0.2])
    plain = PIHR(T2).select(scene, 0, hand_r, hand_v, reset_point=home)
    aware = PIHR(T2, EngineSettings(reset_aware=True)).select(scene, 0, hand_r, hand_v, reset_point=home)
    assert PIHR(T2).select(scene, 0, hand_r, hand_v).prop == plain.prop  # off: the reset point changes nothing
    assert plain.needs_reset and aware.needs_reset
    from_home = lambda k: bool(needs_reset(*gains(home, home, scene.props[k], scene.objects[0]), T2))  # noqa: E731
    assert from_home(plain.prop) and not from_home(aware.prop)
    assert 1 in aware.candidate_props and 1 not in plain.candidate_props
    # its PN: 1 for the reset + PN from the reset point, for every candidate that needs a reset
    pn_home = punishment(home, home, aware.candidates, scene.objects[0], T2)[0]
    pn_hand, _, _, needs = punishment(hand_r, hand_v, aware.candidates, scene.objects[0], T2)
    assert np.allclose(aware.pn, np.where(needs, 2.0 + pn_home, pn_hand))


def test_reset_aware_placement_from_the_reset_point():
    """A placement that must reset anyway is put where the warp from the reset point passes."""
    scene = _corner_scene()
    home = np.array([1.95, 0.05])
    # held far from the target, carrying a large offset: every candidate needs a reset
    origin_r, origin_v = np.array([0.2, 1.8]), np.array([1.9, 1.9])
    target = np.array([0.9, 0.6])
    aware = PIHR(T2, EngineSettings(reset_aware=True)).place(scene, 2, 1, target, origin_real=origin_r,
                                                            origin_virtual=origin_v, reset_point=home)
    assert aware.needs_reset
    assert not needs_reset(*gains(home, home, aware.location, target), T2)


def test_reset_aware_runs_are_named_so():
    spec = generate("U", 0, 10, T2)
    aware = run_one(spec, RunConfig("pihr", settings=EngineSettings(reset_aware=True)), 0)
    assert aware["method"] == "pihr+reset-aware"
    assert run_one(spec, RunConfig("pihr"), 0)["method"] == "pihr"


# ---- the weighted strategy's variants -----------------------------------------------------------
def _two_users():
    owners = ["u1", "u1", "u2", "u2"]
    props = np.array([[0.2, 0.2], [0.4, 0.3], [1.8, 1.8]])
    objects = np.array([[0.25, 0.2], [0.5, 0.4], [1.0, 1.0], [1.7, 1.9]])
    hands = {"u1": (np.array([0.3, 0.3]),) * 2, "u2": (np.array([1.5, 1.5]),) * 2}
    return owners, props, objects, hands


def test_near_within_d_instead_of_r():
    owners, props, objects, hands = _two_users()
    kw = dict(hands=hands, props=props, objects=objects, d_valid=0.3, r_region=1.5)
    no_balance = dict(w1=0.5, w2=0.2, w3=1.0)
    paper = object_weights("weighted", owners, "u1", params=WeightedParams(**no_balance), **kw)
    near_d = object_weights("weighted", owners, "u1", params=WeightedParams(near="D", **no_balance), **kw)
    # V3 is 0.71 m from u2's hands: within R (1.5), not within D (0.3); V4 is within 0.45 of them
    assert paper[2] == 0.5 and near_d[2] == 0.2
    assert paper[3] == 0.5 and near_d[3] == 0.2  # 0.45 > D: far too
    assert list(paper[:2]) == list(near_d[:2]) == [1.0, 1.0]


def test_continuous_balance_follows_the_imbalance():
    owners, props, objects, hands = _two_users()
    kw = dict(hands=hands, props=props, objects=objects, d_valid=0.3, r_region=1.5)
    step = object_weights("weighted", owners, "u1", params=WeightedParams(w1=0.5, w2=0.2, w3=1.5), **kw)
    cont = object_weights("weighted", owners, "u1", params=WeightedParams(w1=0.5, w2=0.2, w3=1.5,
                                                                         balance="continuous"), **kw)
    # u2 is the worse served (its objects far from props): both raise u2's weights, lower u1's
    assert step[2] > 0.5 and cont[2] > 0.5 and cont[0] < 1.0 and step[0] < 1.0
    # continuous never goes past the step's full factor
    assert cont[2] <= step[2] + 1e-12 and cont[0] >= step[0] - 1e-12
    # a balanced layout (mirror image) leaves the weights alone
    mirror_props = np.array([[0.2, 0.2], [1.8, 1.8]])
    mirror_objects = np.array([[0.3, 0.2], [0.5, 0.5], [1.7, 1.8], [1.5, 1.5]])
    w = object_weights("weighted", owners, "u1", hands=hands, props=mirror_props, objects=mirror_objects,
                       d_valid=0.3, r_region=1.5, params=WeightedParams(w1=0.5, w2=0.2, w3=1.5, balance="continuous"))
    assert w[0] == pytest.approx(1.0) and w[1] == pytest.approx(1.0)


def test_weighted_params_refuse_unknown_variants():
    with pytest.raises(ValueError):
        WeightedParams(near="X")
    with pytest.raises(ValueError):
        WeightedParams(balance="smooth")


def test_reset_aware_placement_adds_its_readiness_to_importance():
    """I(aware) = I(plain) − (its PN − plain PN) + weight_ready × readiness; readiness counted here
    one object and one prop at a time: the share of objects (after the move) that some prop, the
    placed one at the candidate, could proxy from the reset point with no reset."""
    scene = _corner_scene()
    home = np.array([1.95, 0.05])
    target = scene.objects[1] + np.array([0.1, -0.1])  # R2 carries V2 onto the corner's diagonal
    settings = EngineSettings(reset_aware=True).full_grid()  # every grid point scored, by both
    plain = PIHR(T2, EngineSettings().full_grid()).place(scene, 1, 1, target, reset_point=home)
    aware = PIHR(T2, settings).place(scene, 1, 1, target, reset_point=home)
    assert np.array_equal(plain.candidates, aware.candidates)
    needs = needs_reset(*gains(scene.props[1], scene.objects[1], plain.candidates, target), T2)
    assert needs.any() and not needs.all()
    pn_home = punishment(home, home, plain.candidates, target, T2)[0]
    assert np.allclose(aware.pn, np.where(needs, 2.0 + pn_home, plain.pn))
    after = scene.objects.copy()
    after[1] = target
    others = scene.props[[0, 2]]
    ready = []
    for c in plain.candidates:
        props = [c, *others]
        ok = [any(not needs_reset(*gains(home, home, p, v), T2) for p in props) for v in after]
        ready.append(sum(ok) / len(after))
    assert np.allclose(aware.importance - plain.importance,
                       -(aware.pn - plain.pn) + settings.weight_ready * np.array(ready))
    assert 0 < min(ready) < max(ready)  # the candidates differ in it: the test could fail


def test_the_commands_run_reset_aware_pihr_unless_told_off(tmp_path):
    out = tmp_path / "d.json"
    assert pihr(["simulate", "--generate", "U", "--methods", "pihr,cc1", "--seeds", "2", "--moves", "6",
                 "--no-progress", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    spec = generate("U", 1, 6, T2)
    run = next(r for r in doc["runs"] if r["method"] == "pihr+reset-aware" and r["seed"] == 1)
    direct = run_one(spec, RunConfig("pihr", settings=EngineSettings(reset_aware=True)), 1)
    assert run["decisions"] == direct["decisions"] and run["resets"] == direct["resets"]
    assert {r["method"] for r in doc["runs"]} == {"pihr+reset-aware", "cc1"}
    assert pihr(["simulate", "--generate", "U", "--methods", "pihr", "--seeds", "1", "--moves", "6",
                 "--no-progress", "--reset-aware", "both", "--json", str(out)]) == 0
    assert [r["method"] for r in json.loads(out.read_text())["runs"]] == ["pihr", "pihr+reset-aware"]


def test_resets_balance_raises_the_user_with_more_resets():
    owners, props, objects, hands = _two_users()
    kw = dict(hands=hands, props=props, objects=objects, d_valid=0.3, r_region=1.5)
    params = WeightedParams(w1=0.5, w2=0.2, w3=1.5, balance="resets")
    # u1 has had more resets: its objects ×w3 though its proxy closeness is the better one
    w = object_weights("weighted", owners, "u1", reset_rates={"u1": 0.5, "u2": 0.2}, params=params, **kw)
    assert list(w[:2]) == [1.5, 1.5] and w[2] == pytest.approx(0.5 / 1.5)
    even = object_weights("weighted", owners, "u1", reset_rates={"u1": 0.3, "u2": 0.3}, params=params, **kw)
    assert list(even) == [1.0, 1.0, 0.5, 0.5]  # a tie: no balance


def test_report_has_the_fairness_and_post_reset_figures_for_shared_sessions(tmp_path):
    pytest.importorskip("pingouin")
    from pihr.server.study.report import report
    path = tmp_path / "two.json"
    assert pihr(["simulate", "--generate", "two-user", "--seeds", "3", "--moves", "6", "--strategies",
                 "equivalent,weighted", "--no-progress", "--json", str(path)]) == 0
    result = report([path], tmp_path / "r")
    assert {"reset_rate_gap", "post_reset_over_threshold_rate"} <= set(result["metrics"])
    runs = json.loads(path.read_text())["runs"]
    gap = next(s for s in result["metrics"]["reset_rate_gap"]["summary"] if s["condition"] == "pihr/weighted+reset-aware")
    mine = [r["reset_rate_gap"] for r in runs if r["method"] == "pihr/weighted+reset-aware"]
    assert gap["mean"] == pytest.approx(sum(mine) / len(mine))
    per = [u for u in result["per_user"] if u["condition"] == "cc1"]
    assert {u["user"] for u in per} == {"u1", "u2"}
    u1 = [r["users"]["u1"]["reset_rate"] for r in runs if r["method"] == "cc1"]
    assert next(u for u in per if u["user"] == "u1")["reset_rate"] == pytest.approx(sum(u1) / len(u1))
    md = (tmp_path / "r" / "report.md").read_text()
    assert "## Reset-rate gap between users" in md and "## Per user" in md
