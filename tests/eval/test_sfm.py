import numpy as np
from scipy.spatial.transform import Rotation

from uns_pose.eval.sfm import relative_rotation_errors


def test_relative_rotation_errors_are_frame_independent():
    rng = np.random.default_rng(0)
    R = Rotation.random(5, random_state=rng).as_matrix()
    G = Rotation.random(random_state=rng).as_matrix()
    np.testing.assert_allclose(relative_rotation_errors(R, R @ G), 0, atol=1e-5)  # another world frame: no error
    assert relative_rotation_errors(R, R).shape == (10,)  # all pairs i < j


def test_relative_rotation_errors_see_one_wrong_camera():
    rng = np.random.default_rng(1)
    R = Rotation.random(4, random_state=rng).as_matrix()
    wrong = R.copy()
    wrong[2] = Rotation.from_rotvec([0, 0, np.deg2rad(20)]).as_matrix() @ R[2]
    errors = relative_rotation_errors(R, wrong)
    i, j = np.triu_indices(4, k=1)
    involved = (i == 2) | (j == 2)
    np.testing.assert_allclose(errors[involved], 20.0, atol=1e-6)
    np.testing.assert_allclose(errors[~involved], 0.0, atol=1e-6)
