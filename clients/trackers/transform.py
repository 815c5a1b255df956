"""Poses from OpenVR matrices, and rigid transforms between tracking space and the table frame.

* :func:`pose_from_matrix34` turns OpenVR's ``HmdMatrix34_t`` (3 rows of 4: rotation ``m[:, :3]``,
  translation ``m[:, 3]``) into a position and a unit quaternion ``(x, y, z, w)``, scalar last as
  in :class:`clients.trackers.base.DevicePose` and scipy.
* :class:`Rigid` is ``p ↦ s·R·p + t`` (rotation ``R``, translation ``t``, uniform scale ``s``,
  1 for a rigid motion); :func:`fit_rigid` fits one to point pairs by least squares
  (Kabsch/Umeyama).

numpy only; everything here takes single items or stacks (``(..., 3, 4)``, ``(..., 3)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Rigid",
    "fit_rigid",
    "is_rotation",
    "nearest_rotation",
    "pose_from_matrix34",
    "quaternion_from_matrix",
]

SIGN_TOL = 1e-12
"""A quaternion component within this of zero counts as zero when fixing the sign (for the
canonical sign of 180° rotations, whose ``w`` comes out as ±1e-17 after orthonormalisation)."""

SINGULAR_TOL = 1e-6
"""A rotation block whose smallest singular value is below this is refused (OpenVR reports an
all-zero matrix for a pose it does not have)."""

COLLINEAR_TOL = 1e-6
""":func:`fit_rigid` refuses source points whose spread across their best line is below this
fraction of their spread along it (the rotation about that line would be undetermined)."""


def _finite(a: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} has non-finite entries (nan or inf)")


def nearest_rotation(r) -> np.ndarray:
    """The proper rotation (det +1) closest to ``r`` in the Frobenius norm: the orthogonal factor
    of the polar decomposition via SVD, with the reflection fix. ``r``: ``(..., 3, 3)``.

    Raises ValueError on non-finite entries or a (nearly) singular matrix."""
    r = np.asarray(r, dtype=float)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"a rotation is 3×3, got shape {r.shape}")
    _finite(r, "rotation")
    u, sv, vt = np.linalg.svd(r)
    if np.any(sv[..., -1] < SINGULAR_TOL):
        raise ValueError("rotation block is singular (an all-zero matrix of an invalid pose?)")
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def is_rotation(r, tol: float = 1e-6) -> bool:
    """Whether ``r`` (3×3) is orthonormal within ``tol`` (max |RRᵀ − I|) with determinant +1."""
    r = np.asarray(r, dtype=float)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        return False
    return bool(np.max(np.abs(r @ r.T - np.eye(3))) <= tol and np.linalg.det(r) > 0)


def _canonical_sign(q: np.ndarray) -> np.ndarray:
    """``q`` or ``-q`` (same rotation): ``w ≥ 0``; when ``w`` is zero (within SIGN_TOL), the first
    nonzero of ``x, y, z`` is positive. A ``w`` within SIGN_TOL of zero is set to 0."""
    q = q.copy()
    w = q[..., 3]
    small = np.abs(w) <= SIGN_TOL
    q[..., 3] = np.where(small, 0.0, w)
    # the component that decides: w, else the first of x, y, z clear of zero
    lead = np.where(small, 0.0, w)
    for k in (2, 1, 0):  # reverse order so the first nonzero wins
        c = q[..., k]
        lead = np.where(small & (np.abs(c) > SIGN_TOL), c, lead)
    return np.where((lead < 0)[..., None], -q, q)


def quaternion_from_matrix(r, orthonormalise: bool = True) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix ``r`` ``(..., 3, 3)``.

    Shepperd's method: of ``4w², 4x², 4y², 4z²`` (``1 + trace``, ``1 + 2R00 − trace``, ...) take
    the largest, at least 1, so the division never loses precision, 180° turns (trace −1)
    included. ``r`` is first replaced by its nearest rotation (:func:`nearest_rotation`), unless
    ``orthonormalise`` is false. The sign is canonical (:func:`_canonical_sign`), so equal
    rotations give equal quaternions."""
    r = nearest_rotation(r) if orthonormalise else np.asarray(r, dtype=float)
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    tr = r00 + r11 + r22
    # 4·q_k² for k = w, x, y, z
    sq = np.stack([1.0 + tr, 1.0 + 2.0 * r00 - tr, 1.0 + 2.0 * r11 - tr, 1.0 + 2.0 * r22 - tr], axis=-1)
    branch = np.argmax(sq, axis=-1)
    big = 0.5 * np.sqrt(np.maximum(np.take_along_axis(sq, branch[..., None], axis=-1)[..., 0], 1e-300))
    f = 0.25 / big
    # each branch: (x, y, z, w), the chosen component `big`, the others from off-diagonal sums
    cands = np.stack([
        np.stack([(r21 - r12) * f, (r02 - r20) * f, (r10 - r01) * f, big], axis=-1),  # w largest
        np.stack([big, (r01 + r10) * f, (r02 + r20) * f, (r21 - r12) * f], axis=-1),  # x largest
        np.stack([(r01 + r10) * f, big, (r12 + r21) * f, (r02 - r20) * f], axis=-1),  # y largest
        np.stack([(r02 + r20) * f, (r12 + r21) * f, big, (r10 - r01) * f], axis=-1),  # z largest
    ], axis=-2)
    q = np.take_along_axis(cands, branch[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return _canonical_sign(q)


def pose_from_matrix34(m) -> tuple[np.ndarray, np.ndarray]:
    """``(position (..., 3), quaternion (..., 4) xyzw)`` of OpenVR ``HmdMatrix34_t`` matrices.

    ``m``: a 3×4 nested list/array of rows (``R = m[:, :3]``, ``t = m[:, 3]``), or a stack
    ``(..., 3, 4)``. The rotation is re-orthonormalised first (tracker matrices drift from
    orthonormal). Raises ValueError on a wrong shape, non-finite entries or a singular rotation
    block (OpenVR's all-zero matrix for a pose it does not have: check ``bPoseIsValid`` first)."""
    m = np.asarray(m, dtype=float)
    if m.ndim < 2 or m.shape[-2:] != (3, 4):
        raise ValueError(f"an HmdMatrix34_t is 3 rows of 4, got shape {m.shape}")
    _finite(m, "matrix")
    return m[..., :, 3].copy(), quaternion_from_matrix(m[..., :, :3])


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{what} must be 3 numbers, got shape {a.shape}")
    _finite(a, what)
    return a


@dataclass(frozen=True, eq=False)
class Rigid:
    """``p ↦ scale · rotation @ p + translation``; ``scale`` is 1 for a rigid motion.

    Equality is exact (``==`` compares every number); use :meth:`allclose` for a tolerance."""

    rotation: np.ndarray
    """(3, 3)"""
    translation: np.ndarray
    """(3,)"""
    scale: float = 1.0

    def __post_init__(self) -> None:
        r = np.array(self.rotation, dtype=float)
        if r.shape != (3, 3):
            raise ValueError(f"rotation must be 3×3, got shape {r.shape}")
        _finite(r, "rotation")
        s = float(self.scale)
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"scale must be a finite positive number, got {self.scale!r}")
        t = _vec3(self.translation, "translation").copy()
        r.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)
        object.__setattr__(self, "scale", s)

    @classmethod
    def identity(cls) -> "Rigid":
        return cls(np.eye(3), np.zeros(3))

    def apply(self, points) -> np.ndarray:
        """Transform points ``(..., 3)``."""
        p = np.asarray(points, dtype=float)
        if p.shape[-1:] != (3,):
            raise ValueError(f"points must have shape (..., 3), got {p.shape}")
        return self.scale * (p @ self.rotation.T) + self.translation

    __call__ = apply

    def inverse(self) -> "Rigid":
        rt = self.rotation.T
        return Rigid(rt, -(rt @ self.translation) / self.scale, 1.0 / self.scale)

    def compose(self, other: "Rigid") -> "Rigid":
        """``self`` after ``other``: ``a.compose(b).apply(p) == a.apply(b.apply(p))``."""
        return Rigid(self.rotation @ other.rotation,
                     self.scale * (self.rotation @ other.translation) + self.translation,
                     self.scale * other.scale)

    __matmul__ = compose

    def matrix(self) -> np.ndarray:
        """The 4×4 homogeneous matrix."""
        out = np.eye(4)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.translation
        return out

    def quaternion(self) -> np.ndarray:
        """The rotation as a unit quaternion ``(x, y, z, w)``."""
        return quaternion_from_matrix(self.rotation)

    def to_dict(self) -> dict:
        """``{"rotation": 3 rows of 3 floats, "translation": 3 floats, "scale": float}`` (TOML-ready)."""
        return {"rotation": [[float(v) for v in row] for row in self.rotation],
                "translation": [float(v) for v in self.translation],
                "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, d: dict) -> "Rigid":
        """The inverse of :meth:`to_dict` (``scale`` optional, default 1). Checks shapes and
        finiteness, not orthonormality (see :func:`is_rotation`)."""
        unknown = set(d) - {"rotation", "translation", "scale"}
        if unknown:
            raise ValueError(f"unknown keys {sorted(unknown)}")
        if "rotation" not in d or "translation" not in d:
            raise ValueError("needs rotation and translation")
        return cls(d["rotation"], d["translation"], d.get("scale", 1.0))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Rigid):
            return NotImplemented
        return (np.array_equal(self.rotation, other.rotation)
                and np.array_equal(self.translation, other.translation) and self.scale == other.scale)

    __hash__ = None  # type: ignore[assignment]

    def allclose(self, other: "Rigid", atol: float = 1e-9) -> bool:
        return (np.allclose(self.rotation, other.rotation, rtol=0, atol=atol)
                and np.allclose(self.translation, other.translation, rtol=0, atol=atol)
                and abs(self.scale - other.scale) <= atol)

    def __repr__(self) -> str:
        r = np.array2string(self.rotation, precision=6, separator=", ").replace("\n", "")
        t = np.array2string(self.translation, precision=6, separator=", ")
        return f"Rigid(rotation={r}, translation={t}, scale={self.scale:g})"


def fit_rigid(src, dst, scale: bool = False) -> tuple[Rigid, float]:
    """The least-squares ``T`` with ``T.apply(src) ≈ dst``, and the RMS residual (units of ``dst``).

    Kabsch/Umeyama (Umeyama 1991): SVD of the cross-covariance, with the reflection fix so that
    the rotation is proper (det +1) even when the best orthogonal fit is a mirror. ``scale``
    also fits a uniform scale (else 1). ``src``, ``dst``: ``(N, 3)``, ``N ≥ 3``, the ``src`` points
    not collinear. Raises ValueError otherwise."""
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.ndim != 2 or src.shape[1:] != (3,) or dst.shape != src.shape:
        raise ValueError(f"need two (N, 3) arrays of the same shape, got {src.shape} and {dst.shape}")
    n = src.shape[0]
    if n < 3:
        raise ValueError(f"too few points: {n}, need at least 3 that are not collinear")
    _finite(src, "source points")
    _finite(dst, "destination points")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    x, y = src - mu_s, dst - mu_d
    spread = np.linalg.svd(x, compute_uv=False)
    if spread[0] <= 1e-12 or spread[1] <= COLLINEAR_TOL * spread[0]:
        what = "coincident" if spread[0] <= 1e-12 else "collinear"
        raise ValueError(f"the {n} source points are {what}: need at least 3 that are not on one line")
    cov = y.T @ x / n
    u, d, vt = np.linalg.svd(cov)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    r = (u * sign) @ vt
    s = float((d * sign).sum() / ((x * x).sum() / n)) if scale else 1.0
    if scale and s <= 0:
        raise ValueError("the fitted scale is not positive (degenerate destination points)")
    t = mu_d - s * (r @ mu_s)
    fit = Rigid(r, t, s)
    resid = dst - fit.apply(src)
    return fit, float(np.sqrt(np.mean(np.sum(resid * resid, axis=1))))
