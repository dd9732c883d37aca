import cv2
import numpy as np
import pytest

from egograph import camera as cam

K = cam.intrinsic_matrix(229.0, 231.0, 320.0, 240.0, skew=0.4)
DISTORTIONS = {
    "none": np.zeros(4),
    "mild": np.array([-0.03, 0.01, -0.004, 0.0005]),
    "folding": np.array([0.2, -0.1, 0.02, -0.01]),  # theta_d peaks near 80 deg
}


def _points(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p[:, 2] = np.abs(p[:, 2]) * 0.5 + 1e-3
    return p * rng.uniform(0.1, 3.0, (n, 1))


def _cv2_project(D, p):
    zero = np.zeros(3)
    uv, jac = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), zero, zero, K, D, alpha=K[0, 1] / K[0, 0])
    return uv.reshape(-1, 2), jac


@pytest.mark.parametrize("name", DISTORTIONS)
def test_project_matches_opencv(name):
    D = DISTORTIONS[name]
    p = _points()
    uv, front = cam.project(K, D, p)
    ref, _ = _cv2_project(D, p)
    assert front.mean() > 0.5
    np.testing.assert_allclose(uv[front], ref[front], atol=1e-9)
    uv_cv, front_cv = cam.project_opencv(K, D, p.reshape(30, 100, 3))
    np.testing.assert_array_equal(front_cv.reshape(-1), front)
    np.testing.assert_allclose(uv_cv.reshape(-1, 2)[front], ref[front], atol=1e-9)


@pytest.mark.parametrize("name", DISTORTIONS)
def test_jacobian_matches_finite_differences_and_opencv(name):
    D = DISTORTIONS[name]
    p = np.concatenate([_points(500, 1), [[0, 0, 1.0], [1e-9, -2e-9, 0.5], [1e-5, 2e-5, 0.3]]])
    J = cam.project_jacobian(K, D, p)
    _, front = cam.project(K, D, p)
    eps = 1e-6
    J_fd = np.stack(
        [(cam.project(K, D, p + eps * e)[0] - cam.project(K, D, p - eps * e)[0]) / (2 * eps) for e in np.eye(3)],
        axis=-1,
    )
    scale = np.abs(J_fd).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose((J / scale)[front], (J_fd / scale)[front], atol=1e-6)
    # with rvec = 0, OpenCV's derivative by tvec is the derivative by the point
    # (its 15 columns: f (2), c (2), k (4), rvec (3), tvec (3), skew)
    _, jac = _cv2_project(D, p)
    J_cv = jac[:, 11:14].reshape(-1, 2, 3)
    np.testing.assert_allclose((J / scale)[front], (J_cv / scale)[front], atol=1e-7)


@pytest.mark.parametrize("name", DISTORTIONS)
def test_unproject_inverts_project(name):
    D = DISTORTIONS[name]
    p = _points()
    uv, front = cam.project(K, D, p)
    rays = cam.unproject(K, D, uv[front])
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0)
    np.testing.assert_allclose(rays, p[front] / np.linalg.norm(p[front], axis=-1, keepdims=True), atol=1e-9)


@pytest.mark.parametrize("name", DISTORTIONS)
def test_unproject_stops_early_with_the_rays_of_every_iteration(name, monkeypatch):
    """Stopping once the Newton state repeats gives the rays of all
    iterations to the bit: pixels across and off the image, the centre, NaN."""
    D = DISTORTIONS[name]
    rng = np.random.default_rng(0)
    uv = np.stack([rng.uniform(-300.0, 940.0, 4000), rng.uniform(-300.0, 780.0, 4000)], axis=-1)
    uv[::97] = np.nan
    uv[0] = K[:2, 2]
    early = cam.unproject(K, D, uv)
    monkeypatch.setattr(cam, "_state_repeats", lambda *_: False)
    np.testing.assert_array_equal(early, cam.unproject(K, D, uv))


def test_behind_the_camera_and_valid_angle():
    D = DISTORTIONS["folding"]
    theta_max = cam.max_valid_angle(D)
    assert cam.max_valid_angle(np.zeros(4)) == pytest.approx(np.pi / 2)
    assert np.radians(75) < theta_max < np.radians(85)
    # theta_d stops increasing at theta_max
    t = np.array([theta_max - 1e-4, theta_max, theta_max + 1e-4])
    td = t * (1 + D[0] * t**2 + D[1] * t**4 + D[2] * t**6 + D[3] * t**8)
    assert td[1] >= td[0] and td[1] >= td[2]
    angles = np.array([theta_max - 0.01, theta_max + 0.01, np.pi / 2 + 0.1, np.pi])
    p = np.stack([np.sin(angles), np.zeros(4), np.cos(angles)], axis=-1)
    uv, front = cam.project(K, D, p)
    np.testing.assert_array_equal(front, [True, False, False, False])
    assert np.all(np.isfinite(uv))
    uv_cv, front_cv = cam.project_opencv(K, D, p)
    np.testing.assert_array_equal(front_cv, front)
    assert np.isnan(uv_cv[~front]).all()
    # a pixel beyond the image of the valid angle has no ray
    assert np.isnan(cam.unproject(K, np.zeros(4), np.array([320.0 + 229.0 * 1.6, 240.0]))).all()
    np.testing.assert_allclose(cam.unproject(K, D, np.array([320.0, 240.0])), [0, 0, 1])


def test_bad_inputs():
    with pytest.raises(ValueError, match="k1..k4"):
        cam.project(K, np.zeros(5), np.ones(3))
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        cam.project(np.eye(2), np.zeros(4), np.ones(3))
