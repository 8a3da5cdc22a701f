import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from neslam.errors import ShapeError
from neslam.geometry import apply_similarity, horn, similarity_matrix, umeyama


def test_umeyama_recovers_known_similarity():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(50, 3))
    R = Rotation.from_rotvec([0.3, -1.2, 0.7]).as_matrix()
    t = np.array([1.0, -2.0, 0.5])
    s = 1.7
    dst = s * src @ R.T + t
    s2, R2, t2 = umeyama(src, dst, with_scale=True)
    assert s2 == pytest.approx(s, rel=1e-10)
    assert np.allclose(R2, R, atol=1e-10) and np.allclose(t2, t, atol=1e-10)
    T = similarity_matrix(s2, R2, t2)
    assert np.allclose((T[:3, :3] @ src.T).T + T[:3, 3], dst, atol=1e-9)


def test_horn_rigid_with_noise_and_reflection_guard():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(200, 3))
    R = Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix()
    dst = src @ R.T + 0.2 + rng.normal(scale=1e-3, size=src.shape)
    R2, t2 = horn(src, dst)
    assert np.linalg.det(R2) == pytest.approx(1.0)
    assert np.abs(Rotation.from_matrix(R2 @ R.T).magnitude()) < 1e-3
    # a mirrored set must still give a proper rotation
    _, Rm, _ = umeyama(src, src * np.array([1, 1, -1]))
    assert np.linalg.det(Rm) == pytest.approx(1.0)


def test_apply_similarity_moves_poses():
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, 3] = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    R = Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix()
    out = apply_similarity(2.0, R, np.array([1.0, 0, 0]), poses)
    assert np.allclose(out[1, :3, 3], [1, 2, 0])
    assert np.allclose(out[0, :3, :3], R)


def test_bad_inputs():
    with pytest.raises(ShapeError):
        umeyama(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ShapeError):
        umeyama(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(ShapeError, match="non-finite"):
        umeyama(np.full((5, 3), np.nan), np.zeros((5, 3)))


def test_ransac_rigid_recovers_the_motion_despite_outliers():
    from scipy.spatial.transform import Rotation

    from neslam.geometry import ransac_rigid

    rng = np.random.default_rng(3)
    src = rng.uniform(-1, 1, (60, 3)) + [0, 0, 2]
    R = Rotation.from_rotvec([0.05, -0.1, 0.03]).as_matrix()
    t = np.array([0.02, -0.01, 0.03])
    dst = src @ R.T + t + rng.normal(0, 0.002, (60, 3))
    bad = rng.choice(60, 24, replace=False)  # 40 % wrong correspondences
    dst[bad] = rng.uniform(-1, 1, (24, 3)) + [0, 0, 2]
    R_est, t_est, inl = ransac_rigid(src, dst, threshold=0.01, min_inliers=10)
    np.testing.assert_allclose(R_est, R, atol=5e-3)
    np.testing.assert_allclose(t_est, t, atol=5e-3)
    assert not inl[bad].any() and inl.sum() >= 34
    # a plain Umeyama on all pairs is pulled far off by the same outliers
    from neslam.geometry import umeyama

    _, R_all, _ = umeyama(src, dst)
    assert np.abs(R_all - R).max() > 10 * np.abs(R_est - R).max()
    assert ransac_rigid(src[:2], dst[:2], 0.01) is None
