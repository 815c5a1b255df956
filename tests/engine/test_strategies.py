"""Object weights of the multi-user strategies (docs/design.md §8, the paper's §3.4) on hand-made scenes,
and the paper's Fig. 7 situation on the real planner.

Every expected number is worked out by hand in the test, with non-default w1, w2, w3 so that a
default baked into the code cannot pass for the specified rule.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pihr.server.engine import PIHR, PRESETS, Scene, Table, gains, needs_reset, object_weights
from pihr.server.engine.strategies import STRATEGIES, WeightedParams, user_closeness

T2 = PRESETS["T2"].with_rule("two-sided")
"""The hand-made layouts here (the paper's Fig. 7 below) were laid out on the two-sided reading
of the translation gain: their resets include virtual paths shorter than the real one (g = 1.31
for V4 under Equivalent), which one-sided does not limit (docs/design.md §2)."""
P = WeightedParams(w1=0.6, w2=0.25, w3=2.0)


def arr(*points) -> np.ndarray:
    return np.array(points, dtype=float).reshape(-1, 2)


def hands_of(**by_user):
    return {u: (np.asarray(real, dtype=float), np.asarray(virtual, dtype=float))
            for u, (real, virtual) in by_user.items()}


# --- equivalent and ownership ---------------------------------------------------------------

OWNERS = ["u1", "u2", None, "u3", "u1", "u2"]


@pytest.mark.parametrize("user", ["u1", "u2", "u3"])
def test_equivalent_weighs_every_object_one(user):
    w = object_weights("equivalent", OWNERS, user)
    assert w.shape == (6,)
    assert np.array_equal(w, np.ones(6))


@pytest.mark.parametrize("user, expected", [
    ("u1", [1, 0, 1, 0, 1, 0]),
    ("u2", [0, 1, 1, 0, 0, 1]),
    ("u3", [0, 0, 1, 1, 0, 0]),
])
def test_ownership_weighs_own_and_unowned_one_the_others_zero(user, expected):
    assert np.array_equal(object_weights("ownership", OWNERS, user), np.array(expected, dtype=float))


@pytest.mark.parametrize("strategy", ["equivalent", "ownership"])
def test_objects_off_the_board_weigh_zero(strategy):
    active = np.array([True, True, False, True, False, True])
    w = object_weights(strategy, OWNERS, "u1", active=active)
    full = object_weights(strategy, OWNERS, "u1")
    assert np.array_equal(w, np.where(active, full, 0.0))


def test_unknown_strategy_and_missing_inputs_are_errors():
    with pytest.raises(ValueError):
        object_weights("fair-share", OWNERS, "u1")
    with pytest.raises(ValueError):
        object_weights("weighted", OWNERS, "u1")  # no hands, layout, D, R
    assert set(STRATEGIES) == {"equivalent", "ownership", "weighted"}


# --- proxy closeness --------------------------------------------------------------------------

# Scene A: props P1 (0, 0), P2 (1, 0); D = 0.7, R = 0.35.
#   A (u1) at (0.1, 0):  P1 at 0.1 (rank 1); P2 at 0.9 ≥ D           → −0.1
#   B (u1) at (0.4, 0):  P1 at 0.4 (rank 1); P2 at 0.6 (rank 2)       → −0.4 − 0.6·√2
#   C (u2) at (1.3, 0.8): P1 at 1.52, P2 at √0.73 = 0.854, both ≥ D  → uncovered: −D·√2
#   G (u2) at (1.0, 0.3): P2 at 0.3 (rank 1); P1 at 1.044 ≥ D         → −0.3
# u1 = −0.1 − 0.4 − 0.6√2 = −1.3485 (the lowest), u2 = −0.7√2 − 0.3 = −1.2899 (the highest).
A_PROPS = arr((0, 0), (1, 0))
A_OBJECTS = arr((0.1, 0), (0.4, 0), (1.3, 0.8), (1.0, 0.3))
A_OWNERS = ["u1", "u1", "u2", "u2"]
A_D, A_R = 0.7, 0.35
A_U1 = -0.1 - 0.4 - 0.6 * math.sqrt(2)
A_U2 = -0.7 * math.sqrt(2) - 0.3


def test_user_closeness_by_hand():
    c = user_closeness(A_PROPS, A_OBJECTS, A_OWNERS, ["u1", "u2"], A_D)
    assert c["u1"] == pytest.approx(A_U1, abs=1e-12)
    assert c["u2"] == pytest.approx(A_U2, abs=1e-12)


def test_user_closeness_ignores_objects_off_the_board():
    # Without C (off the board) u2 has only G: −0.3.
    c = user_closeness(A_PROPS, A_OBJECTS, A_OWNERS, ["u1", "u2"], A_D,
                       active=np.array([True, True, False, True]))
    assert c["u1"] == pytest.approx(A_U1, abs=1e-12)
    assert c["u2"] == pytest.approx(-0.3, abs=1e-12)


# --- weighted ---------------------------------------------------------------------------------

def test_weighted_by_hand_for_user1():
    """u2's hands: real (1.0, 1.3), virtual (1.0, 0.3), midpoint (1.0, 0.8).
    C is 0.3 ≤ R from that midpoint (but 0.58 from either hand): w1. G is 0.5 > R from it: w2,
    although G lies on u2's virtual hand and on u1's own midpoint (u1's hands never count).
    Balance: u1 is the lowest (×w3), u2 the highest (÷w3)."""
    hands = hands_of(u1=((0.9, 0.3), (1.1, 0.3)), u2=((1.0, 1.3), (1.0, 0.3)))
    w = object_weights("weighted", A_OWNERS, "u1", hands=hands, props=A_PROPS, objects=A_OBJECTS,
                       d_valid=A_D, r_region=A_R, params=P)
    assert A_U1 < A_U2
    expected = [1 * 2.0, 1 * 2.0, 0.6 / 2.0, 0.25 / 2.0]
    assert w == pytest.approx(expected, abs=1e-12)


def test_weighted_by_hand_for_user2():
    """u1's hands: real (0.5, 0.3), virtual (0.7, 0.1), midpoint (0.6, 0.2): B at 0.283 ≤ R (w1),
    A at 0.539 > R (w2). u1 is still the lowest: its objects ×w3; u2's own ÷w3."""
    hands = hands_of(u1=((0.5, 0.3), (0.7, 0.1)), u2=((1.0, 1.3), (1.0, 0.3)))
    w = object_weights("weighted", A_OWNERS, "u2", hands=hands, props=A_PROPS, objects=A_OBJECTS,
                       d_valid=A_D, r_region=A_R, params=P)
    expected = [0.25 * 2.0, 0.6 * 2.0, 1 / 2.0, 1 / 2.0]
    assert w == pytest.approx(expected, abs=1e-12)


def test_weighted_near_region_is_r_around_the_hand_midpoint():
    """The same scene with R shrunk to 0.29 (< 0.3): C drops to w2; grown to 0.51: G rises to w1."""
    hands = hands_of(u1=((0.9, 0.3), (1.1, 0.3)), u2=((1.0, 1.3), (1.0, 0.3)))
    kw = dict(hands=hands, props=A_PROPS, objects=A_OBJECTS, d_valid=A_D, params=P)
    small = object_weights("weighted", A_OWNERS, "u1", r_region=0.29, **kw)
    large = object_weights("weighted", A_OWNERS, "u1", r_region=0.51, **kw)
    assert small == pytest.approx([2.0, 2.0, 0.25 / 2, 0.25 / 2], abs=1e-12)
    assert large == pytest.approx([2.0, 2.0, 0.6 / 2, 0.6 / 2], abs=1e-12)


def test_weighted_other_user_without_hands_counts_far():
    """Nothing known of u2's hands: none of u2's objects is near them."""
    w = object_weights("weighted", A_OWNERS, "u1", hands=hands_of(u1=((0.1, 0), (0.1, 0))),
                       props=A_PROPS, objects=A_OBJECTS, d_valid=A_D, r_region=A_R, params=P)
    assert w == pytest.approx([2.0, 2.0, 0.25 / 2, 0.25 / 2], abs=1e-12)


def test_weighted_no_balance_when_closeness_is_equal():
    """Props (0, 0), (1, 0); u1's object at (0.25, 0), u2's at (0.75, 0); D = 0.6: each user's
    closeness is exactly −0.25 (binary fractions), so neither is the lowest: no w3."""
    props, objects = arr((0, 0), (1, 0)), arr((0.25, 0), (0.75, 0))
    c = user_closeness(props, objects, ["u1", "u2"], ["u1", "u2"], 0.6)
    assert c["u1"] == c["u2"] == -0.25
    near = hands_of(u2=((0.75, 0.25), (0.75, 0.25)))  # 0.25 from u2's object
    far = hands_of(u2=((0.75, 1.0), (0.75, 1.0)))  # 1.0 from it
    kw = dict(props=props, objects=objects, d_valid=0.6, r_region=0.3, params=P)
    assert object_weights("weighted", ["u1", "u2"], "u1", hands=near, **kw) == pytest.approx([1.0, 0.6])
    assert object_weights("weighted", ["u1", "u2"], "u1", hands=far, **kw) == pytest.approx([1.0, 0.25])


def test_weighted_no_balance_for_mirror_image_users():
    """A chess-like mirror about y = 1: u1's piece at (0.58, 0.58) with a prop at (0.3, 0.75),
    u2's piece at (0.58, 1.42) with a prop at (0.3, 1.25). Both users are served exactly
    alike, so the balance must leave both alone."""
    props, objects = arr((0.3, 0.75), (0.3, 1.25)), arr((0.58, 0.58), (0.58, 1.42))
    hands = hands_of(u2=((1.0, 1.8), (1.0, 1.8)))  # 0.56 from u2's piece, beyond R = 0.3
    w = object_weights("weighted", ["u1", "u2"], "u1", hands=hands, props=props, objects=objects,
                       d_valid=0.6, r_region=0.3, params=P)
    assert w == pytest.approx([1.0, 0.25], rel=1e-9)


# Three users: props P1 (0, 0), P2 (1, 0), P3 (2, 0); D = 0.5, R = 0.3.
#   X1 (u1) at (0.1, 0): P1 at 0.1 → −0.1                          u1 = −0.1    (the highest)
#   X2 (u2) at (1.0, 0.2): P2 at 0.2 → −0.2                         u2 = −0.2    (the middle)
#   X3 (u3) at (2.0, 0.4): P3 at 0.4 → −0.4; X4 (u3) at (5, 5): −0.5·√3   u3 = −1.266 (the lowest)
THREE_PROPS = arr((0, 0), (1, 0), (2, 0))
THREE_OBJECTS = arr((0.1, 0), (1.0, 0.2), (2.0, 0.4), (5.0, 5.0))
THREE_OWNERS = ["u1", "u2", "u3", "u3"]
THREE_HANDS = hands_of(u1=((0.1, 0.1), (0.1, 0.3)),  # midpoint (0.1, 0.2): X1 at 0.2
                       u2=((1.0, 1.0), (1.0, 1.0)),  # X2 at 0.8: far
                       u3=((1.8, 0.4), (2.0, 0.6)))  # midpoint (1.9, 0.5): X3 at 0.14, X4 far
P3 = WeightedParams(w1=0.7, w2=0.3, w3=1.25)


def test_user_closeness_three_users_by_hand():
    c = user_closeness(THREE_PROPS, THREE_OBJECTS, THREE_OWNERS, ["u1", "u2", "u3"], 0.5)
    assert c == pytest.approx({"u1": -0.1, "u2": -0.2, "u3": -0.4 - 0.5 * math.sqrt(3)}, abs=1e-12)


@pytest.mark.parametrize("user, expected", [
    # the middle user's own objects keep 1; the highest ÷w3, the lowest ×w3
    ("u2", [0.7 / 1.25, 1.0, 0.7 * 1.25, 0.3 * 1.25]),
    ("u1", [1 / 1.25, 0.3, 0.7 * 1.25, 0.3 * 1.25]),
    ("u3", [0.7 / 1.25, 0.3, 1 * 1.25, 1 * 1.25]),
])
def test_weighted_three_users_by_hand(user, expected):
    w = object_weights("weighted", THREE_OWNERS, user, hands=THREE_HANDS, props=THREE_PROPS,
                       objects=THREE_OBJECTS, d_valid=0.5, r_region=0.3, params=P3)
    assert w == pytest.approx(expected, abs=1e-12)


def test_weighted_three_users_objects_off_the_board():
    """X4 off the board: u3 = −0.4 is still the lowest; its weight is 0 and X3 keeps ×w3."""
    active = np.array([True, True, True, False])
    w = object_weights("weighted", THREE_OWNERS, "u2", hands=THREE_HANDS, props=THREE_PROPS,
                       objects=THREE_OBJECTS, d_valid=0.5, r_region=0.3, params=P3, active=active)
    assert w == pytest.approx([0.7 / 1.25, 1.0, 0.7 * 1.25, 0.0], abs=1e-12)


def test_weighted_params_are_validated():
    with pytest.raises(ValueError):
        WeightedParams(w1=0.2, w2=0.5)
    with pytest.raises(ValueError):
        WeightedParams(w3=0.5)
    with pytest.raises(ValueError):
        WeightedParams(w1=1.5)


# --- the planner takes the weights ------------------------------------------------------------

def test_planner_calls_the_weights_with_its_own_d_and_r():
    """A callable weight is evaluated with the D and R of this very interaction (the weighted
    strategy's near/far split needs this interaction's R)."""
    scene = Scene(Table((2.0, 2.0)), arr((0.3, 0.3), (1.5, 0.5), (1.0, 1.6)),
                  arr((0.4, 0.5), (1.5, 0.4), (0.9, 1.5), (0.2, 1.7)))
    planner = PIHR(T2)
    seen = []

    def weights(d_valid, r_region):
        seen.append((d_valid, r_region))
        return np.ones(4)

    sel = planner.select(scene, 0, (1.0, 0.2), (1.0, 0.2), weights=weights)
    place = planner.place(scene, sel.prop, 0, (1.2, 1.0), weights=weights)
    assert seen == [(sel.d_valid, sel.r_region), (place.d_valid, place.r_region)]
    assert sel.prop == planner.select(scene, 0, (1.0, 0.2), (1.0, 0.2)).prop
    with pytest.raises(ValueError):
        planner.select(scene, 0, (1.0, 0.2), (1.0, 0.2), weights=lambda d, r: np.ones(3))


# --- the paper's Fig. 7 -----------------------------------------------------------------------
#
# Two users share R1–R3 on the 2 m table (T2: 15°, 1.2). User1 owns V1–V3 and has just picked V1
# with R1 (R1 at (1.00, 0.24), V1 at (0.98, 0.18): almost no offset) to carry it up the middle of
# the table to V1' = (0.99, 0.91). User2 owns V4–V6 and rests at the right edge, hands at
# (1.92, 1.17), real = virtual. The scene's D comes out ≈ 0.29 (the 5th-nearest of the 18
# prop–object pairs, 0.288) and R ≈ 1.10:
#   - V4 (1.22, 1.09) is 0.71 from user2's hands, inside R: weight w1; V5 (0.63, 0.52) and
#     V6 (0.36, 1.86) are 1.45 and 1.71 away, outside: w2. User2's objects are the worse proxied
#     (closeness −0.90 against user1's −0.58), so user2's weights are ×w3 and user1's ÷w3.
#   - User2's next move is V4. With R1 and no reset, R1 must stand 0.59–0.85 m from user2's
#     hands and within 15° of the direction to V4: a patch around V4, 0.12–0.28 m right of V1'
#     (x 1.08–1.26), towards the edge of the placement disc (radius D around V1'). Everywhere
#     else R1 needs a reset for V4; R2 (0.55, 0.64) and R3 (1.44, 1.23) need one from user2's
#     hands whatever happens.
#   - R3 stands beside V4 at about the offset of that patch from V1' (R3 − V4 ≈ (0.22, 0.14)), so
#     from R1 in the patch the next redirection to the pair (R3, V4) needs no reset: V4's pairs
#     give the patch its PR. R2 stands beside V2 (0.45, 0.91) and V5, and their pairs give PR to
#     spots left of V1'. User1's own V2 and V3 (1.66, 1.28) are 0.54 and 0.77 from V1': only 7
#     of the 293 candidates cover V2 (none in the patch), none V3, so PC hardly tells the
#     candidates apart for ownership, while 110 cover V4.
# Equivalent: V4's pairs are worth no more than V2's and V5's, PR ties (0.1) and PN, lowest at V1'
#   itself, keeps R1 at V1': (1.02, 0.97), 0.92 m from user2's hands against 0.71 m virtually:
#   g = 1.31 > 1.2, a reset for V4.
# Ownership: V4–V6 weigh 0, so only V2's pairs make PR, on the left: R1 goes to (0.90, 0.88),
#   g = 1.5 for V4, a reset.
# Weighted: V4's pairs weigh w1·w3 = 0.75, V5's and V6's only w2·w3 = 0.3: the patch's PR wins
#   over its larger PN and R1 goes to (1.17, 1.06): for V4, θ = 1.8°, g = 1.08, no reset, and
#   user2's next pick is offered R1 without one.
# Every point moved at random by up to ~1 cm (σ) keeps this in 99 draws out of 100 (checked while
# choosing the layout); `test_fig7_survives_small_displacements` replays a few draws of σ = 5 mm.

FIG7 = {
    "R1": (1.00, 0.24), "R2": (0.55, 0.64), "R3": (1.44, 1.23),
    "V1": (0.98, 0.18), "V2": (0.45, 0.91), "V3": (1.66, 1.28),
    "V4": (1.22, 1.09), "V5": (0.63, 0.52), "V6": (0.36, 1.86),
    "V1'": (0.99, 0.91), "hand2": (1.92, 1.17),
}
FIG7_OWNERS = ["u1", "u1", "u1", "u2", "u2", "u2"]
FIG7_PARAMS = [WeightedParams(0.5, 0.2, 1.5), WeightedParams(0.8, 0.1, 1.5), WeightedParams(0.5, 0.2, 1.25)]
"""Given explicitly (the first is today's default): the test must not move with the defaults."""


def fig7_scene(layout) -> Scene:
    return Scene(Table((2.0, 2.0)), arr(*(layout[k] for k in ("R1", "R2", "R3"))),
                 arr(*(layout[f"V{i}"] for i in range(1, 7))))


def fig7_place(layout, strategy, params):
    """User1's placement of V1 (R1) at V1', and user2's pick of V4 right after it."""
    scene = fig7_scene(layout)
    planner = PIHR(T2)
    hand2 = np.asarray(layout["hand2"], dtype=float)
    hands = {"u1": (scene.props[0], scene.objects[0]), "u2": (hand2, hand2)}
    used = {}

    def weights(d_valid, r_region):
        used["w"] = object_weights(strategy, FIG7_OWNERS, "u1", hands=hands, props=scene.props,
                                   objects=scene.objects, d_valid=d_valid, r_region=r_region, params=params)
        return used["w"]

    place = planner.place(scene, 0, 0, layout["V1'"], origin_real=scene.props[0],
                          origin_virtual=scene.objects[0], weights=weights)
    after = scene.with_prop(0, place.location).with_object(0, layout["V1'"])
    hands_after = {"u1": (place.location, np.asarray(layout["V1'"], dtype=float)), "u2": (hand2, hand2)}

    def weights2(d_valid, r_region):
        return object_weights(strategy, FIG7_OWNERS, "u2", hands=hands_after, props=after.props,
                              objects=after.objects, d_valid=d_valid, r_region=r_region, params=params)

    pick = planner.select(after, 3, hand2, hand2, weights=weights2)
    theta, g = gains(hand2, hand2, place.location, layout["V4"], T2.translation_rule)
    return place, pick, bool(needs_reset(theta, g, T2)), used["w"]


@pytest.mark.parametrize("params", FIG7_PARAMS, ids=lambda p: f"w1={p.w1},w2={p.w2},w3={p.w3}")
def test_fig7_weighted_leaves_r1_for_user2s_next_object(params):
    hand2 = np.asarray(FIG7["hand2"])
    reset_for_v4 = {}
    for strategy in STRATEGIES:
        place, pick, reset, w = fig7_place(FIG7, strategy, params)
        reset_for_v4[strategy] = reset
        # R1 from each placement candidate to V4: does user2's pick need a reset?
        theta, g = gains(hand2, hand2, place.candidates, FIG7["V4"], T2.translation_rule)
        usable = ~needs_reset(theta, g, T2)
        assert usable.any() and (~usable).any()
        best_usable = place.importance[usable].max()
        best_other = place.importance[~usable].max()
        if strategy == "weighted":
            # V4 near user2's hands, V5 and V6 far; user2 the worse served: ×w3, user1 ÷w3.
            w1, w2, w3 = params.w1, params.w2, params.w3
            assert w == pytest.approx([1 / w3] * 3 + [w1 * w3, w2 * w3, w2 * w3])
            assert best_usable > best_other + 0.05
            assert pick.prop == 0 and not pick.needs_reset  # user2 is offered R1, no reset
        else:
            assert best_other > best_usable + 0.05
            assert pick.needs_reset  # whichever prop user2 is offered for V4
    assert reset_for_v4 == {"equivalent": True, "ownership": True, "weighted": False}


def test_fig7_survives_small_displacements():
    rng = np.random.default_rng(2024)
    for _ in range(6):
        layout = {k: tuple(np.asarray(v) + rng.normal(0.0, 0.005, 2)) for k, v in FIG7.items()}
        outcome = {s: fig7_place(layout, s, FIG7_PARAMS[0]) for s in STRATEGIES}
        assert {s: outcome[s][2] for s in STRATEGIES} == \
            {"equivalent": True, "ownership": True, "weighted": False}, layout
        assert outcome["weighted"][1].prop == 0 and not outcome["weighted"][1].needs_reset
        assert outcome["equivalent"][1].needs_reset and outcome["ownership"][1].needs_reset


def fig7_session(strategy, params):
    from pihr.server.scenes.scenario import ObjectSpec, PropSpec, SceneSpec, UserSpec
    from pihr.server.session import Session, SessionConfig

    spec = SceneSpec("fig7", Table((2.0, 2.0)), T2,
                     (UserSpec("u1", (1.95, 0.05), hand=FIG7["R1"]), UserSpec("u2", (0.05, 1.95), hand=FIG7["hand2"])),
                     tuple(PropSpec(k, FIG7[k]) for k in ("R1", "R2", "R3")),
                     tuple(ObjectSpec(f"V{i}", FIG7[f"V{i}"], FIG7_OWNERS[i - 1]) for i in range(1, 7)))
    return Session(spec, PIHR(T2), SessionConfig(strategy=strategy, mode="free", detect_from_pose=False,
                                                 weighted=params))


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_fig7_through_the_session(strategy):
    """The same situation played through the session in free mode: user1 picks V1 (R1), places it
    at V1' where the planner said; then user2 picks V4 and is offered R1 without a reset under
    the weighted strategy only."""
    from pihr.server.session import Error, Grabbed, Pick, Place, Placed, Plan, ResetDone

    def plan_of(outs):
        assert not [o for o in outs if isinstance(o, Error)], outs
        plans = [o for o in outs if isinstance(o, Plan)]
        assert len(plans) == 1
        return plans[0]

    s = fig7_session(strategy, FIG7_PARAMS[0])
    pick1 = plan_of(s.handle(Pick("u1", 1.0, "V1")))
    assert pick1.prop == "R1"
    if pick1.reset:
        s.handle(ResetDone("u1", 2.0))
    s.handle(Grabbed("u1", 3.0))
    place1 = plan_of(s.handle(Place("u1", 4.0, FIG7["V1'"])))
    direct, _, reset_for_v4, _ = fig7_place(FIG7, strategy, FIG7_PARAMS[0])
    assert np.allclose(place1.physical_target, direct.location, atol=1e-9)
    s.handle(Placed("u1", 5.0))
    pick2 = plan_of(s.handle(Pick("u2", 6.0, "V4")))
    if strategy == "weighted":
        assert (pick2.prop, pick2.reset) == ("R1", False)
    else:
        assert pick2.reset
    assert reset_for_v4 == (strategy != "weighted")
