import numpy as np

from uns_pose.reconstruct.clean import downsample, visibility_ratio


def test_visibility_ratio_hand_built():
    # One camera at the origin looking down +z, 10x10 image, left half of the mask on.
    K = np.array([[10.0, 0, 5], [0, 10.0, 5], [0, 0, 1]])
    cams = np.stack([np.eye(4), np.eye(4)])
    mask = np.zeros((10, 10))
    mask[:, :5] = 1.0
    points = np.array([
        [-0.2, 0.0, 1.0],  # u = 3: in the mask
        [0.2, 0.0, 1.0],  # u = 7: outside the mask
        [5.0, 0.0, 1.0],  # outside the frame: counts as 0
        [-0.2, 0.0, -1.0],  # behind the camera: 0
    ])
    ratio = visibility_ratio(points, cams, np.stack([K, K]), [mask, np.ones((10, 10))])
    np.testing.assert_allclose(ratio, [1.0, 0.5, 0.0, 0.0])


def test_downsample_is_seeded_and_bounded():
    pts = np.zeros((100, 3))
    a = downsample(pts, 30, np.random.default_rng(0))
    b = downsample(pts, 30, np.random.default_rng(0))
    assert len(a) == 30 and np.array_equal(a, b) and np.all(np.diff(a) > 0)
    assert len(downsample(pts, 200, np.random.default_rng(0))) == 100
