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
