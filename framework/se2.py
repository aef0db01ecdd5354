"""SE(2): planar poses ``(x, y, yaw)``, composed, inverted and related, shared by every role.

Arrays of poses are ``(K, 3)`` float64; angles are wrapped to ``[-pi, pi)``.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def compose_poses(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(K, 3)`` poses ``a b``: the ``(K, 3)`` poses ``b``, given in the frames of the ``(K, 3)``
    poses ``a``, in the frame ``a`` is given in. The inverse of :func:`relative_poses`:
    ``compose_poses(a, relative_poses(a, b)) == b`` (yaw wrapped)."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.stack([a[:, 0] + c * b[:, 0] - s * b[:, 1], a[:, 1] + s * b[:, 0] + c * b[:, 1],
                     wrap_angle(a[:, 2] + b[:, 2])], axis=1)


def relative_poses(frm: np.ndarray, to: np.ndarray) -> np.ndarray:
    """``(K, 3)`` poses ``to`` in the frames of the ``(K, 3)`` poses ``frm``: ``frm^-1 to``."""
    c, s = np.cos(frm[:, 2]), np.sin(frm[:, 2])
    dx, dy = to[:, 0] - frm[:, 0], to[:, 1] - frm[:, 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(to[:, 2] - frm[:, 2])], axis=1)


def inverse_poses(p: np.ndarray) -> np.ndarray:
    """``(K, 3)`` inverses ``p^-1``: ``compose_poses(p, inverse_poses(p))`` is the identity."""
    return relative_poses(p, np.zeros_like(p))


def weighted_mean_pose(poses: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted mean of (x, y) and circular mean of yaw of ``(N, 3)`` poses."""
    x = float(np.dot(w, poses[:, 0]))
    y = float(np.dot(w, poses[:, 1]))
    yaw = float(np.arctan2(np.dot(w, np.sin(poses[:, 2])), np.dot(w, np.cos(poses[:, 2]))))
    return np.array([x, y, yaw])
