"""Object weights of the multi-user strategies (DESIGN §8, the paper's §3.4) on hand-made scenes,
and the paper's Fig. 7 situation on the real planner.

Every expected number is worked out by hand in the test, with non-default w1, w2, w3 so that a
default baked into the code cannot pass for the specified rule.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.retargeting import PIHR, PRESETS, Scene, Table, gains, needs_reset, object_weights
from server.retargeting.strategies import STRATEGIES, WeightedParams, user_closeness

T2 = PRESETS["T2"]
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


@pytest.mark.xfail(strict=True, reason=(
    "server/retargeting/strategies.py object_weights: the w3 balance compares the users' "
    "closeness with exact float equality (`hi > lo`, `c == lo`), so two users whose layouts are "
    "mirror images get ×w3 / ÷w3 on rounding noise: here u1 −0.32756678708318400, "
    "u2 −0.32756678708318393"))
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
