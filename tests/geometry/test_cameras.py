import numpy as np
import pytest

from uns_pose.geometry.cameras import camera_centers, ndc_to_opencv, opencv_to_ndc, optical_axes, project_points, ray_convergence_point
from uns_pose.geometry.transforms import look_at


def test_project_points_hand_computed():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    T = np.eye(4)
    uv, depth = project_points(np.array([[0.2, -0.1, 2.0]]), T, K)
    np.testing.assert_allclose(uv[0], [60.0, 35.0])
    np.testing.assert_allclose(depth, [2.0])


def test_convention_ndc_isotropic_hand_computed():
    # PyTorch3D: R = I, T = (0, 0, 5), NDC focal 2, principal point 0, image 200 x 100 (W x H).
    # Isotropic NDC scale = min(W, H) / 2 = 50 px. World point (1, 0.5, 0) -> camera (1, 0.5, 5)
    # -> NDC (0.4, 0.2) with +x left, +y up -> pixel (100 - 0.4 * 50, 50 - 0.2 * 50) = (80, 40).
    cam, K = ndc_to_opencv(np.eye(3), np.array([0, 0, 5.0]), np.array([2.0, 2.0]), np.zeros(2), 200, 100, "ndc_isotropic")
    np.testing.assert_allclose(K, [[100, 0, 100], [0, 100, 50], [0, 0, 1]])
    uv, depth = project_points(np.array([[1.0, 0.5, 0.0]]), cam, K)
    np.testing.assert_allclose(uv[0], [80.0, 40.0])
    assert depth[0] == pytest.approx(5.0)


def test_convention_ndc_norm_image_bounds_hand_computed():
    # v1 format: the x and y NDC ranges are scaled by W/2 and H/2 separately.
    cam, K = ndc_to_opencv(np.eye(3), np.array([0, 0, 5.0]), np.array([2.0, 3.0]), np.array([0.1, -0.2]), 200, 100,
                           "ndc_norm_image_bounds")
    np.testing.assert_allclose(K, [[200, 0, 100 - 0.1 * 100], [0, 150, 50 + 0.2 * 50], [0, 0, 1]])
    # World (1, 0.5, 0): NDC x = 2 * 1/5 + 0.1 = 0.5 -> u = 100 - 0.5 * 100 = 50;
    # NDC y = 3 * 0.5/5 - 0.2 = 0.1 -> v = 50 - 0.1 * 50 = 45.
    uv, _ = project_points(np.array([[1.0, 0.5, 0.0]]), cam, K)
    np.testing.assert_allclose(uv[0], [50.0, 45.0])


@pytest.mark.parametrize("fmt", ["ndc_isotropic", "ndc_norm_image_bounds"])
@pytest.mark.parametrize("size", [(640, 480), (300, 500)])
def test_ndc_round_trip_and_pytorch3d_projection(fmt, size):
    rng = np.random.default_rng(0)
    W, H = size
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    T = rng.normal(size=3) + [0, 0, 6]
    focal, pp = rng.uniform(1, 3, 2), rng.uniform(-0.2, 0.2, 2)
    cam, K = ndc_to_opencv(R, T, focal, pp, W, H, fmt)
    back = opencv_to_ndc(cam, K, W, H, fmt)
    np.testing.assert_allclose(back["R"], R, atol=1e-12)
    np.testing.assert_allclose(back["T"], T, atol=1e-12)
    np.testing.assert_allclose(back["focal_length"], focal, atol=1e-12)
    np.testing.assert_allclose(back["principal_point"], pp, atol=1e-12)
    # Independent PyTorch3D-style projection: row vectors, NDC, then NDC -> pixels.
    X = rng.normal(size=(10, 3))
    Xc = X @ R + T
    ndc = focal * Xc[:, :2] / Xc[:, 2:] + pp
    scale = np.array([W / 2, H / 2]) if fmt == "ndc_norm_image_bounds" else np.full(2, min(W, H) / 2)
    expected = np.array([W / 2, H / 2]) - ndc * scale
    uv, _ = project_points(X, cam, K)
    np.testing.assert_allclose(uv, expected, atol=1e-9)


def test_unknown_intrinsics_format():
    with pytest.raises(ValueError, match="intrinsics_format"):
        ndc_to_opencv(np.eye(3), np.zeros(3), np.ones(2), np.zeros(2), 10, 10, "screen")


def test_ray_convergence_point_recovers_the_target():
    rng = np.random.default_rng(1)
    target = np.array([0.3, -1.0, 2.0])
    origins = rng.normal(size=(12, 3)) * 4
    c = ray_convergence_point(origins, target - origins)
    np.testing.assert_allclose(c, target, atol=1e-9)


def test_camera_centers_and_axes():
    eye = np.array([1.0, 2.0, 3.0])
    T = look_at(eye, np.zeros(3))
    np.testing.assert_allclose(camera_centers(T), eye, atol=1e-12)
    np.testing.assert_allclose(optical_axes(T), -eye / np.linalg.norm(eye), atol=1e-12)
