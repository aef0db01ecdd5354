"""The odometry corruption protocol: a documented, seeded way to make good odometry bad.

Dataset option ``odometry_noise: {...}`` (``carmen``; ``null`` = off). Each odometry step -- the
relative motion between consecutive odometry poses, expressed in the frame of the earlier pose
(``dx`` forward, ``dy`` left, ``dyaw``), with translation ``d = hypot(dx, dy)`` -- becomes::

    (dx', dy') = scale * (dx, dy) + N(0, (sigma_trans_frac * d)^2 I_2)
    dyaw'      = dyaw + radians(yaw_drift_deg_per_m) * d
                      + N(0, radians(sigma_rot_deg_per_rad * |dyaw| + sigma_rot_deg)^2)

and the corrupted poses are re-integrated from the first pose (which is kept). So the default
model is a 2 % odometer scale error, a systematic 0.2 deg/m yaw drift (a badly calibrated wheel
base), and zero-mean noise of 2 % of the distance and 1 deg per radian turned + 0.1 deg per step.

A step with no motion at all (identical consecutive poses: the robot stands still) is left exactly
still: real odometry does not drift while the wheels do not turn.

The noise is drawn from ``numpy.random.default_rng(seed)``, independent of the run's seed: the
corrupted data set is a fixed input, the same for every filter seed.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class OdometryNoise(BaseModel):
    """Parameters of the corruption protocol (see the module docstring for the exact model)."""

    model_config = ConfigDict(extra="forbid")

    scale: float = Field(1.02, gt=0.0, description="multiplies every translation step")
    yaw_drift_deg_per_m: float = Field(0.2, description="systematic yaw added per metre travelled (deg/m)")
    sigma_trans_frac: float = Field(
        0.02, ge=0.0, description="std of the translation noise per axis, as a fraction of the step length"
    )
    sigma_rot_deg_per_rad: float = Field(
        1.0, ge=0.0, description="std of the yaw noise per radian turned in the step (deg/rad)"
    )
    sigma_rot_deg: float = Field(0.1, ge=0.0, description="std of the yaw noise added to every moving step (deg)")
    seed: int = Field(0, description="seed of the corruption noise (independent of the run seed)")

    def corrupt(self, poses: np.ndarray) -> np.ndarray:
        return corrupt(poses, self)


def relative_steps(poses: np.ndarray) -> np.ndarray:
    """``(N, 3)`` poses -> ``(N-1, 3)`` steps ``(dx, dy, dyaw)`` in the frame of the earlier pose."""
    p = np.asarray(poses, dtype=np.float64)
    d = p[1:, :2] - p[:-1, :2]
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    dx = c * d[:, 0] + s * d[:, 1]
    dy = -s * d[:, 0] + c * d[:, 1]
    dyaw = np.arctan2(np.sin(p[1:, 2] - p[:-1, 2]), np.cos(p[1:, 2] - p[:-1, 2]))
    return np.stack([dx, dy, dyaw], axis=1)


def integrate_steps(start: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Inverse of :func:`relative_steps`: chain ``steps`` from ``start``; yaw is wrapped to [-pi, pi)."""
    steps = np.asarray(steps, dtype=np.float64)
    n = steps.shape[0] + 1
    out = np.empty((n, 3))
    out[0] = start
    # Yaw first (a cumulative sum), then the translations rotated by the yaw *before* each step.
    yaw = float(start[2]) + np.concatenate([[0.0], np.cumsum(steps[:, 2])])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    out[1:, 0] = start[0] + np.cumsum(c * steps[:, 0] - s * steps[:, 1])
    out[1:, 1] = start[1] + np.cumsum(s * steps[:, 0] + c * steps[:, 1])
    out[:, 2] = (yaw + np.pi) % (2.0 * np.pi) - np.pi
    return out


def corrupt_steps(steps: np.ndarray, noise: OdometryNoise, rng: np.random.Generator) -> np.ndarray:
    """Apply the protocol to ``(K, 3)`` relative steps (see the module docstring)."""
    steps = np.asarray(steps, dtype=np.float64)
    k = steps.shape[0]
    d = np.hypot(steps[:, 0], steps[:, 1])
    moving = (d > 0.0) | (steps[:, 2] != 0.0)
    # Draw for every step (moving or not) so that the noise of step i does not depend on others.
    n_xy = rng.standard_normal((k, 2))
    n_yaw = rng.standard_normal(k)
    out = steps.copy()
    out[:, :2] = noise.scale * steps[:, :2] + (noise.sigma_trans_frac * d)[:, None] * n_xy
    sigma_yaw = np.deg2rad(noise.sigma_rot_deg_per_rad * np.abs(steps[:, 2]) + noise.sigma_rot_deg)
    out[:, 2] = steps[:, 2] + np.deg2rad(noise.yaw_drift_deg_per_m) * d + sigma_yaw * n_yaw
    out[~moving] = 0.0
    return out


def corrupt(poses: np.ndarray, noise: OdometryNoise | None = None) -> np.ndarray:
    """Corrupt an ``(N, 3)`` odometry track with the protocol; returns a new ``(N, 3)`` array.

    ``noise=None`` uses the default protocol. The first pose is kept; yaw is wrapped.
    """
    noise = OdometryNoise() if noise is None else noise
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must be (N, 3), got {poses.shape}")
    if poses.shape[0] < 2:
        return poses.copy()
    rng = np.random.default_rng(noise.seed)
    steps = corrupt_steps(relative_steps(poses), noise, rng)
    return integrate_steps(poses[0], steps)
