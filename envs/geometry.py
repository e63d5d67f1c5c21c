"""Angles and pairwise geometry (paper Fig. 2, eq. 4-5).

Convention: x points east, y north; a heading psi is measured from north, clockwise positive,
so a UAV's unit velocity is ``(sin psi, cos psi)``.  Angles are radians.

Eq. 5 of the paper divides the dot product by a *sum* of norms; the cosine of the angle between
two vectors needs their *product*, which is what we use, with the cosine clipped to [-1, 1].
Its numerator also uses ``p_i - p_j`` where the attacker's line of sight is ``p_j - p_i``; we
follow the definitions in the text (attack angle off the attacker's nose, defend angle off the
target's tail), so both angles are 0 in the ideal tail shot.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

_EPS = 1e-9


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap radians to (-pi, pi] (paper eq. 3 bounds the heading to +/-180 degrees)."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def unit_heading(heading: np.ndarray) -> np.ndarray:
    """Unit velocity direction ``(..., 2)`` of a compass heading."""
    return np.stack([np.sin(heading), np.cos(heading)], axis=-1)


def dot2(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``u . w`` over the last axis, of size 2 (x, y): the same numbers as
    ``np.sum(u * w, axis=-1)``, without a reduction's set-up, which on so short an axis
    costs numpy more than the products."""
    return u[..., 0] * w[..., 0] + u[..., 1] * w[..., 1]  # type: ignore[no-any-return]


def norm2(u: np.ndarray) -> np.ndarray:
    """Length of vectors (..., 2): the same numbers as ``np.linalg.norm(u, axis=-1)``."""
    return np.sqrt(dot2(u, u))


def _cos_between(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    norms = norm2(u) * norm2(w)
    return np.clip(dot2(u, w) / np.maximum(norms, _EPS), -1.0, 1.0)


def attack_angle(pos_i: np.ndarray, vel_i: np.ndarray, pos_j: np.ndarray) -> np.ndarray:
    """Angle between attacker i's velocity and its line of sight to target j (eq. 5).

    0 when i points straight at j, pi when j is dead astern of i.  Arrays broadcast over
    leading axes; the last axis holds (x, y).
    """
    return np.arccos(_cos_between(np.asarray(vel_i), np.asarray(pos_j) - np.asarray(pos_i)))


def defend_angle(pos_i: np.ndarray, pos_j: np.ndarray, vel_j: np.ndarray) -> np.ndarray:
    """Aspect angle of attacker i seen from target j's tail (eq. 5).

    The angle between j's velocity and the line from i to j: 0 when i sits dead astern of j
    (the vulnerable tail), pi when i is straight ahead of j.
    """
    return np.arccos(_cos_between(np.asarray(vel_j), np.asarray(pos_j) - np.asarray(pos_i)))


class Pairwise(NamedTuple):
    """Geometry of every ordered pair (i, j) of a batch; all arrays (B, A, A) float64."""

    dx: np.ndarray  # x_j - x_i
    dy: np.ndarray  # y_j - y_i
    dist: np.ndarray  # distance (eq. 4)
    cos_ac: np.ndarray  # cos of the attack angle of i on j
    cos_de: np.ndarray  # cos of the defend angle of j against i (1 = i on j's tail)
    sin_h: np.ndarray  # (B, A) sin of each heading
    cos_h: np.ndarray  # (B, A) cos of each heading


def pairwise(pos: np.ndarray, heading: np.ndarray) -> Pairwise:
    """Distances and attack/defend cosines for all pairs: the hot-path form of eq. 4-5.

    Works on x and y as separate (B, A) planes so every pairwise array is contiguous.
    """
    x, y = pos[..., 0], pos[..., 1]
    sin_h, cos_h = np.sin(heading), np.cos(heading)
    dx = x[:, None, :] - x[:, :, None]
    dy = y[:, None, :] - y[:, :, None]
    dist = np.sqrt(dx * dx + dy * dy)
    inv = 1.0 / np.maximum(dist, _EPS)
    cos_ac = (sin_h[:, :, None] * dx + cos_h[:, :, None] * dy) * inv
    cos_de = (sin_h[:, None, :] * dx + cos_h[:, None, :] * dy) * inv
    np.minimum(cos_ac, 1.0, out=cos_ac)
    np.maximum(cos_ac, -1.0, out=cos_ac)
    np.minimum(cos_de, 1.0, out=cos_de)
    np.maximum(cos_de, -1.0, out=cos_de)
    return Pairwise(dx, dy, dist, cos_ac, cos_de, sin_h, cos_h)
