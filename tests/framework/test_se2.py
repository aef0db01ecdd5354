"""SE(2) helpers: composition, relative poses and their inverses."""

import numpy as np

from pfslam import se2


def test_compose_poses_inverts_relative_poses():
    rng = np.random.default_rng(4)
    a = np.column_stack([rng.normal(0, 10, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    b = np.column_stack([rng.normal(0, 10, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    back = se2.compose_poses(a, se2.relative_poses(a, b))
    assert np.allclose(back[:, :2], b[:, :2], atol=1e-9)
    assert np.allclose(np.angle(np.exp(1j * (back[:, 2] - b[:, 2]))), 0.0, atol=1e-12)
    # a step of 1 m ahead from a pose facing +y lands 1 m up
    assert np.allclose(se2.compose_poses(np.array([[1.0, 2.0, np.pi / 2]]), np.array([[1.0, 0.0, 0.0]])),
                       [[1.0, 3.0, np.pi / 2]])


def test_inverse_poses_compose_to_identity():
    rng = np.random.default_rng(5)
    p = np.column_stack([rng.normal(0, 10, (20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    ident = se2.compose_poses(p, se2.inverse_poses(p))
    assert np.allclose(ident, 0.0, atol=1e-9)


def test_weighted_mean_pose_is_circular_in_yaw():
    poses = np.array([[0.0, 0.0, np.pi - 0.1], [2.0, 4.0, -np.pi + 0.1]])
    m = se2.weighted_mean_pose(poses, np.array([0.5, 0.5]))
    assert np.allclose(m[:2], [1.0, 2.0])
    assert abs(abs(m[2]) - np.pi) < 1e-9
