"""clients.trackers.transform: OpenVR matrices to poses, and Rigid."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from pihr.clients.trackers.transform import (Rigid, is_rotation, nearest_rotation, pose_from_matrix34,
                                             quaternion_from_matrix)


def m34(r, t=(0.0, 0.0, 0.0)):
    return np.hstack([np.asarray(r, dtype=float), np.asarray(t, dtype=float).reshape(3, 1)])


def same_up_to_sign(q, p, atol):
    q, p = np.asarray(q), np.asarray(p)
    return np.minimum(np.abs(q - p).max(axis=-1), np.abs(q + p).max(axis=-1)) <= atol


def test_against_scipy_on_1000_random_rotations():
    rng = np.random.default_rng(0)
    rots = Rotation.random(1000, random_state=1)
    for r, want in zip(rots.as_matrix(), rots.as_quat()):
        t = rng.uniform(-3, 3, 3)
        pos, q = pose_from_matrix34(m34(r, t).tolist())  # a nested list, as OpenVR bindings give
        assert same_up_to_sign(q, want, 1e-12)
        assert abs(np.linalg.norm(q) - 1) < 1e-14
        assert np.array_equal(pos, t)


def axes_180():
    rng = np.random.default_rng(2)
    axes = list(np.eye(3)) + list(-np.eye(3))
    axes += [np.array(a) / np.linalg.norm(a) for a in ([1, 1, 0], [0, 1, -1], [1, 1, 1], [-1, 2, 0])]
    axes += [a / np.linalg.norm(a) for a in rng.normal(size=(200, 3))]
    return axes


@pytest.mark.parametrize("axis", axes_180(), ids=lambda a: np.array2string(a, precision=2))
def test_180_degree_turns(axis):
    r = Rotation.from_rotvec(np.pi * axis).as_matrix()
    assert np.trace(r) == pytest.approx(-1.0, abs=1e-12)
    _, q = pose_from_matrix34(m34(r))
    assert q[3] == 0.0  # exactly, canonical
    assert same_up_to_sign(q, np.append(axis, 0.0), 1e-12)
    first = next(c for c in q[:3] if abs(c) > 1e-9)
    assert first > 0
    assert np.allclose(Rotation.from_quat(q).as_matrix(), r, atol=1e-12)


def test_180_degree_turns_about_the_axes_exactly():
    for k, r in enumerate([np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]):
        _, q = pose_from_matrix34(m34(r))
        want = np.zeros(4)
        want[k] = 1.0
        assert np.array_equal(q, want)


def test_identity():
    pos, q = pose_from_matrix34(np.eye(3, 4))
    assert np.array_equal(q, [0.0, 0.0, 0.0, 1.0])
    assert np.array_equal(pos, [0.0, 0.0, 0.0])


@pytest.mark.parametrize("k", range(3))
@pytest.mark.parametrize("sign", [1, -1])
def test_90_degree_turns(k, sign):
    axis = np.eye(3)[k]
    r = Rotation.from_rotvec(sign * np.pi / 2 * axis).as_matrix()
    _, q = pose_from_matrix34(m34(r))
    h = np.sqrt(0.5)
    assert np.allclose(q, np.append(sign * h * axis, h), atol=1e-15)


def test_270_and_near_180_turns_are_canonical():
    for angle in (1.5 * np.pi, np.pi - 1e-3, np.pi + 1e-3, 2 * np.pi - 1e-9):
        r = Rotation.from_rotvec(angle * np.array([0.0, 0.6, -0.8])).as_matrix()
        _, q = pose_from_matrix34(m34(r))
        assert q[3] >= 0
        assert same_up_to_sign(q, Rotation.from_matrix(r).as_quat(), 1e-12)


def test_canonical_sign():
    rng = np.random.default_rng(3)
    for _ in range(200):
        p = rng.normal(size=4)
        p /= np.linalg.norm(p)
        a = quaternion_from_matrix(Rotation.from_quat(p).as_matrix())
        b = quaternion_from_matrix(Rotation.from_quat(-p).as_matrix())
        assert np.array_equal(a, b)
        assert a[3] >= 0
    # w = 0: the first nonzero of x, y, z is positive
    for p, want in ([(-1, 0, 0), (1, 0, 0)], [(0, -0.6, 0.8), (0, 0.6, -0.8)], [(0, 0, -1), (0, 0, 1)]):
        r = Rotation.from_rotvec(np.pi * np.array(p, dtype=float)).as_matrix()
        assert np.allclose(quaternion_from_matrix(r), [*want, 0.0], atol=1e-15)


def test_nearly_orthonormal_matrix():
    rng = np.random.default_rng(4)
    for r in Rotation.random(200, random_state=5).as_matrix():
        noisy = r + rng.normal(scale=1e-4, size=(3, 3))
        assert not is_rotation(noisy)
        _, q = pose_from_matrix34(m34(noisy))
        assert abs(np.linalg.norm(q) - 1) < 1e-14
        u, _ = scipy.linalg.polar(noisy)  # an independent orthonormalisation
        assert np.linalg.det(u) > 0
        assert same_up_to_sign(q, Rotation.from_matrix(u).as_quat(), 1e-10)
        assert np.allclose(nearest_rotation(noisy), u, atol=1e-12)


def test_vectorised_equals_per_matrix():
    rng = np.random.default_rng(6)
    rots = Rotation.random(24, random_state=7).as_matrix()
    rots[0] = np.diag([1.0, -1, -1])  # branches of every kind in one batch
    rots[1] = np.eye(3)
    rots[2] = Rotation.from_rotvec(np.pi * np.array([0.0, 0.6, 0.8])).as_matrix()
    mats = np.stack([m34(r + rng.normal(scale=1e-5, size=(3, 3)), rng.uniform(-2, 2, 3)) for r in rots])
    pos, q = pose_from_matrix34(mats.reshape(4, 6, 3, 4))
    assert pos.shape == (4, 6, 3) and q.shape == (4, 6, 4)
    for i, m in enumerate(mats):
        p1, q1 = pose_from_matrix34(m)
        assert np.allclose(pos.reshape(-1, 3)[i], p1, rtol=0, atol=1e-15)
        assert np.allclose(q.reshape(-1, 4)[i], q1, rtol=0, atol=1e-14)


def test_position_is_the_translation_column():
    m = [[0.0, -1.0, 0.0, 0.25], [1.0, 0.0, 0.0, -1.5], [0.0, 0.0, 1.0, 2.0]]
    pos, q = pose_from_matrix34(m)
    assert np.array_equal(pos, [0.25, -1.5, 2.0])
    assert np.allclose(q, [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)


@pytest.mark.parametrize("bad, match", [
    (np.eye(3), "3 rows of 4"),
    (np.zeros((3, 4)), "singular"),
    ([[np.nan, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], "non-finite"),
    ([[1, 0, 0, np.inf], [0, 1, 0, 0], [0, 0, 1, 0]], "non-finite"),
])
def test_bad_matrices_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        pose_from_matrix34(bad)


# ---------------------------------------------------------------------------------------------- Rigid


def random_rigid(rng, scale=1.0):
    return Rigid(Rotation.random(random_state=rng.integers(1 << 30)).as_matrix(), rng.uniform(-2, 2, 3), scale)


def test_rigid_apply_inverse_compose():
    rng = np.random.default_rng(8)
    a, b = random_rigid(rng, 1.3), random_rigid(rng)
    pts = rng.uniform(-1, 1, (5, 7, 3))
    want = 1.3 * np.einsum("ij,...j->...i", a.rotation, pts) + a.translation
    assert np.allclose(a.apply(pts), want, atol=1e-14)
    assert np.allclose(a.inverse().apply(a.apply(pts)), pts, atol=1e-12)
    assert np.allclose(a.compose(b).apply(pts), a.apply(b.apply(pts)), atol=1e-12)
    assert (a @ a.inverse()).allclose(Rigid.identity(), atol=1e-12)
    assert np.allclose(a.matrix() @ np.append(pts[0, 0], 1.0), np.append(a.apply(pts[0, 0]), 1.0))
    assert same_up_to_sign(a.quaternion(), Rotation.from_matrix(a.rotation).as_quat(), 1e-12)


def test_rigid_dict_round_trip():
    import tomllib

    import tomli_w

    rng = np.random.default_rng(9)
    a = random_rigid(rng, 0.97)
    d = a.to_dict()
    assert all(isinstance(v, float) for row in d["rotation"] for v in row)
    assert Rigid.from_dict(tomllib.loads(tomli_w.dumps(d))) == a
    assert Rigid.from_dict({"rotation": d["rotation"], "translation": d["translation"]}).scale == 1.0
    assert Rigid.from_dict(d) != Rigid.identity()
    with pytest.raises(ValueError, match="unknown"):
        Rigid.from_dict({**d, "scael": 1.0})
    with pytest.raises(ValueError, match="3×3"):
        Rigid.from_dict({**d, "rotation": d["rotation"][:2]})
    with pytest.raises(ValueError, match="scale"):
        Rigid(np.eye(3), np.zeros(3), -1.0)


def test_nearest_rotation_of_a_mirrored_matrix_is_proper():
    # singular values 1, 0.9, 0.5 and det < 0: the closest rotation flips the weakest direction
    m = Rotation.from_rotvec([0.3, 0.2, -0.1]).as_matrix()
    bad = m @ np.diag([1.0, 0.9, -0.5])
    r = nearest_rotation(bad)
    assert is_rotation(r, 1e-12)
    assert np.allclose(r, m, atol=1e-12)
    stack = nearest_rotation(np.stack([bad, m, np.diag([1.0, 1.0, -1.0]) * 0.99 + np.diag([0, 0.005, 0])]))
    assert all(np.linalg.det(x) == pytest.approx(1.0, abs=1e-12) for x in stack)
