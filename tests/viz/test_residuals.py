"""The viewer's residuals are the solver's: windows are exact, keypoint
residuals and reprojections are the factor's, per-frame calibrations are
honoured, and every family's series are those the blueprint expects."""

import dataclasses

import numpy as np
import pytest

from egograph import lie
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch
from egograph.factors.imu_orientation import imu_orientation_residual, measured_at_frame
from egograph.factors.keypoints import KeypointConfig, linearize_keypoints
from egograph.solvers.graph import FactorsConfig, contact_beliefs, linearize_all, problem_template_lengths
from egograph.viz import entities as ent
from egograph.viz.residuals import (
    estimate_body,
    linearize_estimate,
    reprojections,
    residuals_at,
    state_from_estimate,
)

CONFIG = FactorsConfig().with_learned_prior()


def all_residuals(problem, estimate, window_frames):
    """Residuals of every frame, window by window, concatenated."""
    windows = linearize_estimate(problem, estimate, CONFIG, window_frames)
    parts = [residuals_at(lins, frames, problem.rig, CONFIG) for frames, lins, _ in windows]
    costs = {f: np.concatenate([p.costs[f] for p in parts]) for f in parts[0].costs}
    series = {s.path: np.concatenate([p.series[i].values for p in parts]) for i, s in enumerate(parts[0].series)}
    return costs, series


@pytest.fixture(scope="module")
def whole(problem, estimate):
    """The solver's own linearisation of the whole recording at the estimate."""
    state = state_from_estimate(estimate, problem.rig)
    weights = contact_beliefs(problem, state, CONFIG)
    return linearize_all(problem, state, weights, problem_template_lengths(problem, CONFIG), CONFIG)


def test_windows_are_exact_and_count_every_factor_once(problem, estimate, whole):
    one_costs, one_series = all_residuals(problem, estimate, 1000)
    costs, series = all_residuals(problem, estimate, 37)
    assert one_costs.keys() == costs.keys() and one_series.keys() == series.keys()
    for family in costs:
        np.testing.assert_allclose(costs[family], one_costs[family], rtol=1e-9, atol=1e-12, err_msg=family)
    for path in series:
        np.testing.assert_allclose(series[path], one_series[path], rtol=1e-9, atol=1e-12, err_msg=path)
    for family in costs:
        total = sum(float(np.sum(lin.cost)) for lin in whole if lin.family == family)
        per_frame = costs[family]
        if all(lin.frames.shape[1] == 0 for lin in whole if lin.family == family):
            np.testing.assert_allclose(per_frame, total, rtol=1e-9)  # the whole cost at every frame
        else:
            assert np.nansum(per_frame) == pytest.approx(total, rel=1e-9), family


def test_keypoint_residuals_are_the_factors(problem, estimate):
    res = residuals_at(next(linearize_estimate(problem, estimate, CONFIG))[1], np.arange(problem.num_frames), problem.rig, CONFIG)
    body = estimate_body(estimate)
    for cam in problem.cameras:
        for row in (3, 117, 230):
            t = int(cam.frames[row])
            batch = BodyBatch(body, *BodyModel.from_q(estimate.q[[t]]))
            meas = (cam.pixels[[row]], cam.depth[[row]], cam.confidence[[row]], cam.visible[[row]])
            lin = linearize_keypoints(batch, np.array([t]), *meas, cam.camera, KeypointConfig())
            got = res.cameras[cam.camera.name]
            np.testing.assert_allclose(got.raw[t], lin.raw[0], rtol=1e-10, atol=1e-9)
            np.testing.assert_allclose(got.weight[t], lin.meta["weights"][0], rtol=1e-10)
            used = lin.meta["used"][0]
            assert used.sum() >= 5
            # the reprojection is where the factor predicts the keypoint
            rep = reprojections(batch, [cam.camera])[0][cam.camera.name][0]
            np.testing.assert_allclose(rep[used], cam.pixels[row][used] + lin.raw[0][used, :2], atol=1e-9)


def test_every_family_has_its_series(problem, estimate):
    frames, lins, _ = next(linearize_estimate(problem, estimate, CONFIG))
    res = residuals_at(lins, frames, problem.rig, CONFIG)
    assert set(res.costs) == set(ent.FAMILY_SERIES)
    cameras = tuple(c.name for c in problem.rig.cameras)
    expected = {p for family in ent.FAMILY_SERIES for p in ent.family_series_paths(family, cameras)}
    assert {s.path for s in res.series} == expected
    for s in res.series:
        assert s.values.shape == (len(frames), len(s.labels)), s.path
        assert np.isfinite(s.values).any(), s.path


def test_per_frame_calibration_is_honoured(problem, estimate):
    n = len(estimate.stamps_ns)
    half = n // 2
    turn = lie.so3_exp(np.deg2rad(10.0) * np.array([0.0, 1.0, 0.0]))
    mountings = {}
    for name, q in estimate.imu_mountings.items():
        R = np.tile(lie.quat_to_matrix(q), (n, 1, 1))
        R[half:] = R[half:] @ turn
        mountings[name] = lie.matrix_to_quat(R)
    online = dataclasses.replace(estimate, imu_mountings=mountings)
    windows = [frames for frames, _, _ in linearize_estimate(problem, online, CONFIG)]
    assert [(w[0], w[-1]) for w in windows] == [(0, half - 1), (half, n - 1)]
    _, series = all_residuals(problem, online, 1000)
    angle = series[ent.residual_series("imu_orientation", "angle_deg")]
    body = estimate_body(online)
    kin = body.forward_kinematics(*BodyModel.from_q(online.q))
    for imu in problem.imus:
        name = imu.name
        R_mount = lie.quat_to_matrix(mountings[name][imu.frames])
        heading = online.imu_heading_offsets[name][imu.frames]
        M = measured_at_frame(imu.R_world_sensor, imu.omega_sensor, imu.lead_s, online.imu_clock_offsets.get(name, np.zeros(n))[imu.frames])
        expected = np.rad2deg(np.linalg.norm(
            imu_orientation_residual(M, kin.R_world_seg[imu.frames, imu.segment], R_mount, heading), axis=-1,
        ))
        np.testing.assert_allclose(angle[imu.frames, imu.index], expected, rtol=1e-9, atol=1e-9)
        # the turned half really differs from the static calibration
        static = np.rad2deg(np.linalg.norm(
            imu_orientation_residual(M, kin.R_world_seg[imu.frames, imu.segment], R_mount[0], heading[0]), axis=-1
        ))
        assert np.abs(expected - static)[imu.frames >= half].mean() > 2.0


def test_an_estimate_of_other_frames_is_refused(problem, estimate):
    shifted = dataclasses.replace(estimate, stamps_ns=estimate.stamps_ns + 1)
    with pytest.raises(ValueError, match="not the recording's frames"):
        next(linearize_estimate(problem, shifted, CONFIG))


def test_accelerometer_errors_are_counted_at_their_middle_frame(problem, estimate, whole):
    _, series = all_residuals(problem, estimate, 37)
    error = series[ent.residual_series("imu_acceleration", "error_m_s2")]
    lins = [lin for lin in whole if lin.family == "imu_acceleration"]
    assert len(lins) == len(problem.imus)
    for lin in lins:
        i = int(lin.imu[0])
        np.testing.assert_allclose(error[lin.frames[:, 1], i], np.linalg.norm(lin.raw, axis=1), rtol=1e-9)
        first_and_last = [0, problem.num_frames - 1]
        assert np.all(np.isnan(error[first_and_last, i]))  # no neighbour on one side
