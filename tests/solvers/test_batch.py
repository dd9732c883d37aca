"""The offline smoother: it improves on its initialisation, recovers a
wrong IMU mounting and wrong bone lengths, and is not pulled by outliers.

Each test runs a few Levenberg-Marquardt iterations on 8 s of procedural
motion (240 frames); accuracy bounds are regression bounds with margin,
speed is measured by ``egograph bench``, not here.
"""

import dataclasses

import gtsam
import numpy as np
import pytest

from egograph import keys, lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.eval.metrics import evaluate
from egograph.factors.core import CalibrationState
from egograph.recording import UNDETERMINED_CLOCK_SIGMA_S
from egograph.io.retarget import fit_configuration
from egograph.sim.profile import ClockProfile, load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.batch import BatchConfig, estimate_from_state, optimise, smooth
from egograph.solvers.initialise import initialise
from egograph.solvers.state import State
from egograph.solvers.problem import build_problem

from conftest import MOCAP_DIR, require

MOTION = "procedural:8"
CONFIG = BatchConfig(max_iterations=8, progress=False)

MOUNTING_ERROR_DEG = 15.0
"""Rotation of the starting IMU mountings away from the true ones."""

LENGTH_SCALE = 1.10
"""Starting bone lengths: the true ones, 10 % too long."""


def blind(rec):
    return dataclasses.replace(rec, truth=None, estimate=None)


def mpjpe_cm(rec, problem, state) -> float:
    return evaluate(rec.truth, estimate_from_state(problem, state, "test"), scene=rec.scene)["mpjpe_cm"]


# ------------------------------------------------------------------ improves on its start


@pytest.fixture(scope="module")
def noisy():
    rec = simulate(load_motion(MOTION), load_profile(None), seed=0)
    problem = build_problem(blind(rec))
    start = initialise(problem, CONFIG.factors.headset, CONFIG.factors.init)
    state, report = optimise(problem, start, CONFIG)
    return rec, problem, start, state, report


def test_smoother_improves_on_its_initialisation(noisy):
    rec, problem, start, state, report = noisy
    assert report.cost_final < report.cost_initial
    assert 1 <= report.iterations <= CONFIG.max_iterations
    before, after = mpjpe_cm(rec, problem, start), mpjpe_cm(rec, problem, state)
    assert after < before, f"MPJPE {before:.2f} cm at the initialisation, {after:.2f} cm after smoothing"


def test_a_float32_factor_solves_as_well_as_float64(noisy):
    """The LM's steps come from a single-precision factor by default (the
    gain ratio judges each step on the float64 cost): the same iterations
    end at the same cost and accuracy as with a float64 factor, to within
    what two slightly different paths through 8 iterations give."""
    rec, problem, start, state, report = noisy
    assert CONFIG.factor_precision == "float32"
    double, report64 = optimise(problem, start, dataclasses.replace(CONFIG, factor_precision="float64"))
    assert report.iterations == report64.iterations
    assert report.cost_final == pytest.approx(report64.cost_final, rel=0.02)
    assert mpjpe_cm(rec, problem, state) == pytest.approx(mpjpe_cm(rec, problem, double), rel=0.02)
    with pytest.raises(ValueError, match="factor_precision"):
        BatchConfig(factor_precision="float16")


def test_report_names_every_family(noisy):
    *_, report = noisy
    assert {"keypoints", "headset", "imu_orientation", "smoothness"} <= set(report.family_costs)
    assert sum(report.family_costs.values()) == pytest.approx(report.cost_final, rel=1e-9)


def test_a_smaller_body_stands_on_its_own_soles():
    """A 1.55 m body (feet 11 % smaller than the 1.75 m template's): the
    contact factors stand the estimate's own feet (the feet the benchmark
    scores) on the floor while the truth foot is planted. Measured, mean
    height of the lowest sole point in contact: 6.7 mm after these 8
    iterations (2.3 mm after the default 40), against 15.3 (11.4) while the
    factors used the template's feet."""
    from egograph.sim.procedural import procedural_motion

    rec = simulate(procedural_motion(8.0, height=1.55), load_profile(None), seed=0)
    est, _ = smooth(blind(rec), CONFIG)
    row = evaluate(rec.truth, est, scene=rec.scene)
    assert 0.0 <= row["sole_height_contact_mm"] < 10.0, row["sole_height_contact_mm"]


# ------------------------------------------------------------------ calibration


def truth_state(rec) -> State:
    """The truth as a state of the estimator: the template body with the true
    bone lengths fitted to the true keypoints and segment rotations, and the
    true IMU mountings and (initial) headings."""
    t = rec.truth
    assert t.segment_names == sk.SEGMENTS
    body = BodyModel.template().with_bone_lengths(t.bone_lengths)
    fit = fit_configuration(
        body, t.keypoints, joints=sk.KEYPOINT_JOINTS, R_target=lie.quat_to_matrix(t.q_world_segment), rotation_weight_m=0.1
    )
    assert np.max(fit.rms_m) < 1e-3  # the procedural skeleton is the template's shape
    names = [p.name for p in rec.rig.imus]
    R_mount = np.stack([lie.quat_to_matrix(t.imu_mountings[n]) for n in names])
    heading = np.array([t.imu_heading_offsets[n][0] for n in names])
    return State(fit.T_world_pelvis, fit.R_local, t.bone_lengths.copy(), CalibrationState(R_mount, heading))


def perturbed(state: State) -> State:
    """Every mounting turned by MOUNTING_ERROR_DEG about a different axis
    (one of them the segment's long axis), every bone LENGTH_SCALE too long."""
    axes = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0]])
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    n = len(state.calib.heading)
    turn = lie.so3_exp(np.deg2rad(MOUNTING_ERROR_DEG) * axes[np.arange(n) % len(axes)])
    calib = CalibrationState(state.calib.R_seg_imu @ turn, state.calib.heading.copy())
    return dataclasses.replace(state, lengths=LENGTH_SCALE * state.lengths, calib=calib)


def _calibrate(config: BatchConfig):
    """Noise-free recording, optimised from the truth with wrong calibration
    by ``config`` for 10 iterations; the metrics before and after (with the
    rig: the mountings' swing and twist)."""
    rec = simulate(load_motion(MOTION), load_profile(None).without_noise(), seed=0)
    problem = build_problem(blind(rec))
    start = perturbed(truth_state(rec))
    state, report = optimise(problem, start, dataclasses.replace(config, max_iterations=10))
    before = evaluate(rec.truth, estimate_from_state(problem, start, "start"), scene=rec.scene, rig=rec.rig)
    after = evaluate(rec.truth, estimate_from_state(problem, state, "optimised"), scene=rec.scene, rig=rec.rig)
    return rec, before, after


@pytest.fixture(scope="module")
def calibrated():
    return _calibrate(CONFIG)


@pytest.fixture(scope="module")
def calibrated_without_contacts():
    families = tuple(f for f in CONFIG.factors.families if f.name not in ("contact", "floor_clearance"))
    return _calibrate(dataclasses.replace(CONFIG, factors=dataclasses.replace(CONFIG.factors, families=families)))


def test_wrong_bone_lengths_are_corrected(calibrated):
    _, before, after = calibrated
    assert before["bone_length_cm"] > 1.5  # the start is 10 % off
    assert after["bone_length_cm"] < 0.5 * before["bone_length_cm"], (
        f"bone length error {before['bone_length_cm']:.2f} cm -> {after['bone_length_cm']:.2f} cm"
    )


def test_wrong_wrist_mountings_are_corrected_where_the_keypoints_see_them(calibrated):
    """The wrists' mountings 15 deg off (swing 15 deg): the swing, which the
    forearm's keypoints reveal, comes back within a degree (measured 0.10 /
    0.13 deg). Their twist about the forearm is the body's own forearm twist's
    confound (no keypoint turns with a pronation), so it follows the priors:
    3.4 / 7.1 deg after the solve from 1.6 / 0.3 at the start."""
    _, before, after = calibrated
    for name in ("l_wrist", "r_wrist"):
        assert before[f"imu_offset_swing_end_deg/{name}"] > 14.0
        assert after[f"imu_offset_swing_end_deg/{name}"] < 1.0, after[f"imu_offset_swing_end_deg/{name}"]


def test_without_the_contact_family_the_ankle_mountings_are_corrected(calibrated_without_contacts):
    """The ankles' mounting error after the solve is the contact model's: the
    same solve without the contact and floor families brings both within
    2.5 deg (measured 0.67 / 1.59; 0.22 / 0.44 after 40 iterations), where
    with them they end 7.3 / 5.4 deg off (the xfail below)."""
    _, before, after = calibrated_without_contacts
    for name in ("l_ankle", "r_ankle"):
        assert before[f"imu_offset_end_deg/{name}"] == pytest.approx(MOUNTING_ERROR_DEG)
        assert after[f"imu_offset_end_deg/{name}"] < 2.5, after[f"imu_offset_end_deg/{name}"]


@pytest.mark.xfail(
    strict=True,
    reason=(
        "the contact model's bias: from the truth with 15 deg wrong mountings (noise-free, 10 iterations) the "
        "ankles' mountings end 7.3 / 5.4 deg off (swing 7.2 / 2.9) with the contact family and 0.7 / 1.6 "
        "without it (the test above): the contact family's pull, as on their clock offsets (measured 2026-12-25)"
    ),
)
def test_wrong_ankle_mountings_are_corrected(calibrated):
    _, before, after = calibrated
    errors = {n: after[f"imu_offset_end_deg/{n}"] for n in ("l_ankle", "r_ankle")}
    assert before["imu_offset_end_deg"] == pytest.approx(MOUNTING_ERROR_DEG)
    assert all(e < 5.0 for e in errors.values()), f"ankle mounting errors after optimising [deg]: {errors}"


# ------------------------------------------------------------------ outliers


@pytest.fixture(scope="module")
def outlier_rec():
    profile = load_profile(None)
    assert profile.detections.outlier_rate < 0.2
    profile = dataclasses.replace(profile, detections=dataclasses.replace(profile.detections, outlier_rate=0.2))
    return simulate(load_motion(MOTION), profile, seed=0)


def test_outliers_do_not_pull_the_estimate(outlier_rec):
    config = dataclasses.replace(CONFIG, max_iterations=5)
    keypoints = dataclasses.replace(config.factors.keypoints, kernel=None)
    least_squares = dataclasses.replace(config, factors=dataclasses.replace(config.factors, keypoints=keypoints))
    assert config.factors.keypoints.kernel is not None
    robust, _ = smooth(blind(outlier_rec), config)
    plain, _ = smooth(blind(outlier_rec), least_squares)
    m_robust = evaluate(outlier_rec.truth, robust, scene=outlier_rec.scene)["mpjpe_cm"]
    m_plain = evaluate(outlier_rec.truth, plain, scene=outlier_rec.scene)["mpjpe_cm"]
    assert m_robust < m_plain, f"MPJPE {m_robust:.2f} cm robust ({config.factors.keypoints.kernel}), {m_plain:.2f} cm least squares"


@pytest.fixture(scope="module")
def windowed(noisy):
    """The noisy clip smoothed whole and in windows of 100 frames overlapping
    by 30, both with the default iterations. Part-way the windows lag behind
    the whole solve (measured after 8 iterations: 3.56 against 2.32 cm; 12:
    2.76 against 1.97): each window has fewer frames for the bone lengths and
    mountings. And a contact update or the accelerometers' entry can leave a
    foot 1-3 cm under the floor for a few frames (measured after 8, 20 and
    25 iterations), which later iterations undo."""
    rec = noisy[0]
    config = dataclasses.replace(CONFIG, max_iterations=BatchConfig().max_iterations)
    whole, _ = smooth(blind(rec), config)
    est, report = smooth(blind(rec), dataclasses.replace(config, window_frames=100, window_overlap_frames=30))
    return whole, est, report


def test_long_recordings_are_solved_in_overlapping_windows(noisy, windowed):
    from egograph.eval.metrics import jitter_terms
    from egograph.solvers.batch import window_bounds

    rec = noisy[0]
    whole, est, report = windowed
    n = len(rec.truth.stamps_ns)
    bounds = window_bounds(n, 100, 30)
    assert len(bounds) == 3 and report.iterations >= 3
    assert est.imu_mountings["l_wrist"].shape == (n, 4)  # each frame carries its window's calibration
    assert est.keypoint_sigma.shape == (n, len(sk.KEYPOINTS)) and np.all(np.isfinite(est.keypoint_sigma))
    assert set(est.imu_clock_sigmas) == set(est.imu_clock_offsets)  # each frame its window's clock sigmas
    assert all(s.shape == (n,) and np.all(np.isfinite(s)) and np.all(s > 0) for s in est.imu_clock_sigmas.values())
    m_whole = evaluate(rec.truth, whole, scene=rec.scene)["mpjpe_cm"]
    m_windowed = evaluate(rec.truth, est, scene=rec.scene)["mpjpe_cm"]
    assert m_windowed < 1.25 * m_whole + 0.5, (m_windowed, m_whole)
    # no jump at the seams: the second difference there is like anywhere else
    jitter = jitter_terms(est.keypoints).mean(axis=-1)  # (n,), NaN at both ends
    seams = np.array([b[2] for b in bounds[1:]])
    around = np.concatenate([seams - 1, seams])
    assert np.all(jitter[around] < 5 * np.nanmedian(jitter) + 0.01), (jitter[around], np.nanmedian(jitter))


def test_windowed_estimate_does_not_depend_on_the_number_of_processes(noisy):
    """The chains of windows solved in one process or in two forked ones give
    the same estimate: it is a function of the configuration only."""
    rec = noisy[0]
    config = dataclasses.replace(CONFIG, max_iterations=3, window_frames=60, window_overlap_frames=20, uncertainty=False)
    one, report_one = smooth(blind(rec), dataclasses.replace(config, workers=1))
    two, report_two = smooth(blind(rec), dataclasses.replace(config, workers=2))
    np.testing.assert_allclose(one.q, two.q, atol=1e-9)
    np.testing.assert_allclose(one.bone_lengths, two.bone_lengths, atol=1e-12)
    assert report_one.iterations == report_two.iterations


def test_windowed_frames_go_with_the_estimates_bone_lengths(windowed):
    """Every window is solved with the bone lengths the estimate reports: its
    keypoints are the forward kinematics of its configurations with them, and
    the soles stay on the floor in every window (the first window re-read
    with later lengths put them 30 mm under the floor on the kick clip)."""
    from egograph.eval.metrics import plane_heights, sole_points

    _, est, report = windowed
    body = BodyModel.template().with_bone_lengths(est.bone_lengths)
    kin = body.forward_kinematics(*BodyModel.from_q(est.q))
    np.testing.assert_allclose(kin.keypoints(), est.keypoints, atol=1e-9)
    lowest = plane_heights(sole_points(body, kin)).reshape(len(est.q), -1).min(axis=1)
    assert lowest.min() > -0.01, lowest.min()
    assert set(report.family_costs) >= {"keypoints", "imu_orientation", "smoothness"}


# ------------------------------------------------------------------ assembly


def _random_linearization(rng, family, roles, frames, n=4, rows=3, imu=None):
    from egograph.factors.core import ROLE_DIMS, Linearization

    jac = {r: rng.normal(size=(n, rows, ROLE_DIMS[r])) for r in roles}
    return Linearization.dense(family, frames, rng.normal(size=(n, rows)), jac, imu=imu)


def test_stream_system_of_wide_narrow_and_tiled_items_is_the_dense_normal_equations():
    """A five-role item (three frames, lengths, calibration: the accelerometer's
    shape), three-role items over the same frames, a tiled family and a
    unary item stack into the Jacobian of their rows; its HessianFactor has
    the dense normal equations and the linearised cost. Keys no role touches
    get no columns; a touched key whose Jacobian is zero keeps its columns;
    an item whose frame roles repeat a frame is refused."""
    from egograph.factors.core import ROLE_DIMS, Linearization, tile_dense
    from egograph.solvers.assembly import stack

    rng = np.random.default_rng(4)
    triples = np.array([[0, 1, 2], [1, 2, 3], [0, 1, 2], [2, 3, 4]])
    wide = _random_linearization(rng, "wide", ["frame0", "frame1", "frame2", "lengths", "calibration"], triples,
                                 imu=np.array([0, 1, 1, 0]))
    narrow = _random_linearization(rng, "narrow", ["frame0", "frame1", "frame2"], triples[:2], n=2, rows=5)
    # sparse columns; row 5 in no group of the tiles, so without a Jacobian
    sparse = {r: rng.normal(size=(3, 6, 75)) * (rng.random(75) < 0.3) * (np.arange(6) < 5)[:, None] for r in ["frame0", "frame1"]}
    dense = Linearization.dense("tiled", triples[:3, 1:], rng.normal(size=(3, 6)), sparse)
    groups = np.array([[0, 1, 2], [3, 4, -1]])
    tiled = Linearization.tiled("tiled", dense.frames, dense.residual,
                                {r: tile_dense(J, groups) for r, J in dense.jacobians.items()}, groups)
    unary = Linearization.dense("unary", np.array([[4]]), rng.normal(size=(1, 3)),
                                {"frame0": rng.normal(size=(1, 3, 75)), "calibration": np.zeros((1, 3, ROLE_DIMS["calibration"]))}, imu=np.array([2]))
    frame_keys = [keys.config(10 + t) for t in range(6)]  # frame 5 is in no item
    system = stack([wide, narrow, tiled, unary], frame_keys, num_imus=4)

    ordered = frame_keys[:5] + [keys.lengths()] + [keys.imu_calibration(i) for i in range(3)]
    dims = [75] * 5 + [ROLE_DIMS["lengths"]] + [ROLE_DIMS["calibration"]] * 3
    assert system.keys == ordered
    offset = dict(zip(ordered, np.cumsum([0] + dims[:-1])))
    J_rows, b_rows = [], []
    for lin in (wide, narrow, dense, unary):
        for i in range(lin.residual.shape[0]):
            J = np.zeros((lin.residual.shape[1], sum(dims)))
            for role, Jr in lin.jacobians.items():
                if role.startswith("frame"):
                    k = frame_keys[lin.frames[i, int(role[-1])]]
                elif role == "lengths":
                    k = keys.lengths()
                else:
                    k = keys.imu_calibration(lin.imu[i])
                J[:, offset[k]:offset[k] + Jr.shape[2]] += Jr[i]
            J_rows.append(J)
            b_rows.append(-lin.residual[i])
    J, b = np.concatenate(J_rows), np.concatenate(b_rows)
    np.testing.assert_allclose(system.J, J, atol=1e-12)
    np.testing.assert_allclose(system.b, b, atol=1e-12)

    factor = system.hessian_factor()
    assert sorted(factor.keys()) == sorted(ordered)
    graph = gtsam.GaussianFactorGraph()
    graph.push_back(factor)
    ordering = gtsam.Ordering()
    for k in ordered:
        ordering.push_back(k)
    H, eta = graph.hessian(ordering)
    np.testing.assert_allclose(H, J.T @ J, atol=1e-9)
    np.testing.assert_allclose(eta, J.T @ b, atol=1e-9)
    dx = gtsam.VectorValues()
    step = rng.normal(size=sum(dims))
    for k, d in zip(ordered, dims):
        dx.insert(k, step[offset[k]:offset[k] + d])
    assert graph.error(dx) == pytest.approx(0.5 * np.sum((J @ step - b) ** 2), rel=1e-9)

    repeated = _random_linearization(rng, "repeated", ["frame0", "frame1"], np.array([[1, 2], [3, 3]]), n=2)
    with pytest.raises(ValueError, match="repeat a frame"):
        stack([repeated], frame_keys, num_imus=4)
    assert stack([], frame_keys, num_imus=4).hessian_factor() is None


def test_calibration_learns_only_on_seen_segments_when_asked(noisy):
    """With ``calibrate_on_seen_segments_only`` an IMU orientation factor's
    calibration Jacobian is zero exactly on the frames whose segment no
    camera sees both ends of; its residual and frame Jacobian are unchanged;
    a segment in ``headings_on_every_frame`` keeps its heading column, one
    in ``mountings_on_every_frame`` its mounting columns on the frames its
    gyroscope reads under ``mountings_max_rate_rad_s``."""
    from egograph.body import skeleton as sk
    from egograph.factors.core import CALIBRATION_HEADING
    from egograph.solvers.graph import contact_beliefs, linearize_all, problem_template_lengths
    from egograph.solvers.problem import segment_seen

    _, problem, start, _, _ = noisy
    factors = CONFIG.factors
    args = (problem, start, contact_beliefs(problem, start, factors), problem_template_lengths(problem, factors))
    every = [lin for lin in linearize_all(*args, factors) if lin.family == "imu_orientation"]
    seen_only = [lin for lin in linearize_all(*args, dataclasses.replace(factors, calibrate_on_seen_segments_only=True))
                 if lin.family == "imu_orientation"]
    assert len(every) == len(seen_only) == len(problem.imus)
    for imu, a, b in zip(problem.imus, every, seen_only):
        seen = segment_seen(problem, imu.segment)[a.frames[:, 0]]
        assert 0 < seen.sum() < len(seen)
        np.testing.assert_array_equal(a.residual, b.residual)
        np.testing.assert_array_equal(a.jacobians["frame0"], b.jacobians["frame0"])
        np.testing.assert_array_equal(b.jacobians["calibration"][seen], a.jacobians["calibration"][seen])
        assert np.all(b.jacobians["calibration"][~seen] == 0) and np.any(a.jacobians["calibration"][~seen] != 0)
    # a segment's heading exempted: only its heading column stays on the unseen frames
    shanks = dataclasses.replace(factors, calibrate_on_seen_segments_only=True, headings_on_every_frame=("l_shank", "r_shank"))
    exempt = [lin for lin in linearize_all(*args, shanks) if lin.family == "imu_orientation"]
    heading = CALIBRATION_HEADING
    for imu, a, b, c in zip(problem.imus, every, seen_only, exempt):
        expected = a if sk.SEGMENTS[imu.segment] in shanks.headings_on_every_frame else b
        np.testing.assert_array_equal(c.jacobians["calibration"][..., heading], expected.jacobians["calibration"][..., heading])
        np.testing.assert_array_equal(np.delete(c.jacobians["calibration"], heading, -1), np.delete(b.jacobians["calibration"], heading, -1))
    with pytest.raises(ValueError, match="no segments"):
        dataclasses.replace(factors, headings_on_every_frame=("l_ankle",))
    # a segment's mounting exempted below a gyroscope rate: its mounting columns stay on the unseen slow frames
    from egograph.factors.core import CALIBRATION_MOUNTING

    limit = 2.0
    mounted = dataclasses.replace(shanks, mountings_on_every_frame=("l_shank", "r_shank"), mountings_max_rate_rad_s=limit)
    slow_exempt = [lin for lin in linearize_all(*args, mounted) if lin.family == "imu_orientation"]
    for imu, a, c, d in zip(problem.imus, every, exempt, slow_exempt):
        mounting = d.jacobians["calibration"][..., CALIBRATION_MOUNTING]
        np.testing.assert_array_equal(np.delete(d.jacobians["calibration"], CALIBRATION_MOUNTING, -1),
                                      np.delete(c.jacobians["calibration"], CALIBRATION_MOUNTING, -1))
        if sk.SEGMENTS[imu.segment] not in mounted.mountings_on_every_frame:
            np.testing.assert_array_equal(mounting, c.jacobians["calibration"][..., CALIBRATION_MOUNTING])
            continue
        rate = np.linalg.norm(imu.orientations.omega_sensor, axis=-1)
        seen = segment_seen(problem, imu.segment)[a.frames[:, 0]]
        informs = seen | (rate <= limit)
        assert np.any(~seen & (rate <= limit)) and np.any(~seen & (rate > limit))
        np.testing.assert_array_equal(mounting[informs], a.jacobians["calibration"][informs][..., CALIBRATION_MOUNTING])
        assert np.all(mounting[~informs] == 0)
    with pytest.raises(ValueError, match="mountings_max_rate_rad_s"):
        dataclasses.replace(factors, mountings_max_rate_rad_s=0.0)


# ------------------------------------------------------------------ clocks


def test_imu_clock_offsets_are_estimated_where_the_limb_moves():
    """IMU stamps 20 ms ahead of the cameras (the egovip-realistic clocks'
    range): the wrists' offsets come back within a few ms (measured
    2026-12-25: 21.2 and 20.5 ms) and the estimate is no worse than that of
    the same motion without the offset (1.93 against 2.25 cm). The ankles'
    offsets are not asserted: the contact model pulls them (measured: 17 and
    35 ms here, -9 and 7 with no offset; the README's status)."""
    base = load_profile(None)
    errors = {}
    for offset in (0.0, 0.02):
        rec = simulate(load_motion(MOTION), dataclasses.replace(base, clocks=ClockProfile(imu_offset_s=(offset, offset))), seed=0)
        est, _ = smooth(blind(rec), BatchConfig(progress=False))
        errors[offset] = evaluate(rec.truth, est, scene=rec.scene)["mpjpe_cm"]
        for wrist in ("l_wrist", "r_wrist"):
            assert abs(est.imu_clock_offsets[wrist][-1] - offset) < 0.003, (wrist, offset, est.imu_clock_offsets[wrist][-1])
        for wrist in ("l_wrist", "r_wrist"):  # determined, and the error within the estimate's own sigma
            sigma = est.imu_clock_sigmas[wrist][-1]
            assert sigma < UNDETERMINED_CLOCK_SIGMA_S and abs(est.imu_clock_offsets[wrist][-1] - offset) < 3.0 * sigma, (wrist, sigma)
    assert errors[0.02] < 1.05 * errors[0.0], errors


def test_an_imu_that_reports_no_motion_has_an_undetermined_clock(caplog):
    """A wrist IMU whose stream is frozen at its first sample (no rotation,
    no rate, no change of specific force) holds no timing information: its
    clock offset's sigma is its prior's, and the smoother says so."""
    import logging

    rec = simulate(load_motion(MOTION), load_profile(None), seed=0)
    frozen = {}
    for name, s in rec.imus.items():
        if name == "l_wrist":
            n = len(s.stamps_ns)
            s = dataclasses.replace(s, q_world_sensor=np.repeat(s.q_world_sensor[:1], n, axis=0),
                                    specific_force=np.repeat(s.specific_force[:1], n, axis=0),
                                    angular_velocity=np.zeros((n, 3)))  # fmt: skip
        frozen[name] = s
    config = BatchConfig(max_iterations=10, acceleration_start_iteration=4, floor_stage_iterations=0, progress=False)
    with caplog.at_level(logging.WARNING):
        est, _ = smooth(blind(dataclasses.replace(rec, imus=frozen)), config)
    prior = config.factors.calibration_prior.sigma_clock_offset_s
    assert est.imu_clock_sigmas["l_wrist"][-1] > 0.9 * prior
    assert est.imu_clock_sigmas["r_wrist"][-1] < UNDETERMINED_CLOCK_SIGMA_S
    warned = [r.message for r in caplog.records if "not determined" in r.message]
    assert len(warned) == 1 and "l_wrist" in warned[0], warned


def test_a_late_headset_clock_is_estimated_and_the_estimate_follows_it():
    """Headset poses 20 ms late against the cameras (the pose stamped t was
    tracked at t - 20 ms): the estimated offset comes back part of the way
    (measured: 9.6 ms; the cost's other terms hold it near 0, the README's
    status) and the estimate is closer to the truth than with the clocks
    taken as one (measured: 1.56 against 1.91 cm)."""
    base = load_profile(None)
    rec = simulate(load_motion("procedural:10"), dataclasses.replace(base, clocks=ClockProfile(headset_offset_s=0.02)), seed=3)
    rows = {}
    for estimated in (True, False):
        factors = BatchConfig().factors
        factors = dataclasses.replace(factors, headset=dataclasses.replace(factors.headset, estimate_clock_offset=estimated))
        est, _ = smooth(blind(rec), BatchConfig(factors=factors, progress=False))
        rows[estimated] = (evaluate(rec.truth, est, scene=rec.scene)["mpjpe_cm"], est.headset_clock_offset_s)
    assert rows[False][1] is None
    assert np.all(rows[True][1] == rows[True][1][-1]) and 0.005 < rows[True][1][-1] < 0.025, rows[True][1][-1]
    assert rows[True][0] < rows[False][0] - 0.15, (rows[True][0], rows[False][0])


# ------------------------------------------------------------------ accelerometers


def test_solve_stages_bring_in_the_accelerometers_after_the_other_families():
    from egograph.solvers.batch import Stage, solve_stages

    config = BatchConfig(
        max_iterations=40, acceleration_start_iteration=20, acceleration_lengths_held_iterations=10, floor_stage_clearance_sigma_m=None
    )
    stages = solve_stages(config)
    assert [(s.config.factors.imu_acceleration is not None, s.iterations, s.hold_lengths, s.hold_clocks) for s in stages] == [
        (False, 20, False, True), (True, 10, True, False), (True, 10, False, False)
    ]
    without = dataclasses.replace(config, factors=dataclasses.replace(config.factors, imu_acceleration=None))
    assert solve_stages(without) == [Stage(without, 40)]


def test_the_floor_stage_stiffens_the_clearance_over_the_last_iterations():
    from egograph.solvers.batch import solve_stages

    def summary(config):
        stages = solve_stages(config)
        return [(s.iterations, s.hold_lengths, s.config.factors.contacts.sigma_clearance_m, s.config.factors.contacts.floor_margin_m) for s in stages]

    soft, margin = BatchConfig().factors.contacts.sigma_clearance_m, BatchConfig().factors.contacts.floor_margin_m
    staged = BatchConfig(max_iterations=40, acceleration_start_iteration=20, acceleration_lengths_held_iterations=5)
    assert summary(staged) == [(20, False, soft, margin), (5, True, soft, margin), (5, False, soft, margin), (10, False, 0.002, 0.001)]
    one_stage = dataclasses.replace(staged, factors=dataclasses.replace(staged.factors, imu_acceleration=None))
    assert summary(one_stage) == [(30, False, soft, margin), (10, False, 0.002, 0.001)]
    assert summary(dataclasses.replace(one_stage, max_iterations=19)) == [(19, False, soft, margin)]  # too short to spare 10
    assert summary(dataclasses.replace(one_stage, floor_stage_iterations=0)) == [(40, False, soft, margin)]
    assert summary(dataclasses.replace(one_stage, floor_stage_margin_m=None))[-1] == (10, False, 0.002, margin)
    with pytest.raises(ValueError, match="floor_stage"):
        BatchConfig(floor_stage_clearance_sigma_m=0.0)


def test_the_floor_stage_keeps_the_soles_above_the_floor():
    """A walk (real mocap, an unreported seed), the default 40 iterations:
    the stiff clearance over the last 10 takes the frames without floor
    penetration from 74.9 to 99.0 % at the same MPJPE (1.962 / 1.963 cm),
    the planted soles still a few millimetres above the floor (3.50 / 4.27
    mm; measured)."""
    rec = simulate(load_motion(str(require(MOCAP_DIR / "dataset-1_walk_normal_001.bvh"))), load_profile(None), seed=3)
    rows = {}
    for sigma in (None, 0.002):
        est, _ = smooth(blind(rec), BatchConfig(floor_stage_clearance_sigma_m=sigma, progress=False))
        rows[sigma] = evaluate(rec.truth, est, scene=rec.scene)
    base, stiff = rows[None], rows[0.002]
    assert stiff["ngp_0mm_pct"] >= 98.0 and stiff["ngp_0mm_pct"] > base["ngp_0mm_pct"] + 5.0, (base["ngp_0mm_pct"], stiff["ngp_0mm_pct"])
    assert stiff["mpjpe_cm"] < base["mpjpe_cm"] + 0.05, (base["mpjpe_cm"], stiff["mpjpe_cm"])
    assert 0.0 < stiff["sole_height_contact_mm"] < 5.0, stiff["sole_height_contact_mm"]


def test_accelerometers_steady_the_unseen_joints(noisy):
    """With the accelerometer factor the keypoints no camera sees are closer
    to the truth and jitter less than with the same iterations without it
    (the visible ones and the total are not asserted: they move by several
    per cent either way with rounding-level changes of the kinematics)."""
    rec, problem, start, _, _ = noisy
    config = BatchConfig(
        max_iterations=24, acceleration_start_iteration=12, acceleration_lengths_held_iterations=4, floor_stage_clearance_sigma_m=None,
        progress=False,
    )  # the accelerometers alone: no floor stage in either solve
    with_acc, report = optimise(problem, start, config)
    without, _ = optimise(problem, start, dataclasses.replace(config, factors=dataclasses.replace(config.factors, imu_acceleration=None)))
    m_with = evaluate(rec.truth, estimate_from_state(problem, with_acc, "with"), scene=rec.scene)
    m_without = evaluate(rec.truth, estimate_from_state(problem, without, "without"), scene=rec.scene)
    assert "imu_acceleration" in report.family_costs
    # measured: occluded 3.19 against 3.90 cm, all 1.63 against 1.74, jitter 2.64 against 5.02 mm;
    # later 2.96 against 3.90, all 1.73 against 1.75 (visible 1.01 against 0.93), jitter 2.97
    # against 4.91; after the compiled rotation and kinematics kernels (the same maths to 1e-15)
    # occluded 3.16 against 3.66, all 1.78 against 1.65 (visible 1.04 against 0.93), jitter 3.24
    # against 4.97: the two solves end in other minima
    assert m_with["mpjpe_occluded_cm"] < 0.9 * m_without["mpjpe_occluded_cm"]
    assert m_with["jitter_mm"] < 0.8 * m_without["jitter_mm"]


def test_a_solve_that_ends_before_the_accelerometers_reports_the_whole_objective(noisy):
    rec, problem, start, _, _ = noisy
    config = BatchConfig(max_iterations=2, acceleration_start_iteration=5, progress=False)
    state, report = optimise(problem, start, config)
    assert report.iterations == 2 and "imu_acceleration" in report.family_costs
    assert sum(report.family_costs.values()) == pytest.approx(report.cost_final, rel=1e-9)


def test_uncertainty_is_reported_and_larger_where_no_camera_sees(noisy):
    from egograph.solvers.batch import uncertainty

    rec, problem, _, state, _ = noisy
    sigmas = uncertainty(problem, state, CONFIG)
    sigma = sigmas.keypoint_sigma
    assert sigma.shape == (problem.num_frames, len(sk.KEYPOINTS)) and np.all(np.isfinite(sigma)) and np.all(sigma > 0)
    from egograph.recording import VISIBLE

    vis = np.stack([rec.truth.visibility[c.name] for c in rec.rig.cameras]) == VISIBLE
    seen = vis.any(axis=0)
    assert np.median(sigma[seen]) < 0.02  # about a centimetre where the cameras see
    assert np.median(sigma[~seen]) > 1.2 * np.median(sigma[seen])
    est = estimate_from_state(problem, state, "test", sigmas)
    assert est.keypoint_sigma is sigma
    assert set(est.imu_clock_sigmas) == {i.name for i in rec.rig.imus}
    assert all(np.all(s == sigmas.clock_sigma_s[i]) for i, s in enumerate(est.imu_clock_sigmas.values()))


def test_uncertainty_falls_back_then_is_left_out_with_a_warning(noisy, monkeypatch, caplog):
    import logging

    from egograph.solvers import batch

    rec, problem, _, state, _ = noisy
    monkeypatch.setattr(batch, "UNCERTAINTY_PRIOR_SIGMAS", (1e12, 1.0))  # no prior to speak of, then the usual one
    with caplog.at_level(logging.WARNING):
        sigmas = batch.uncertainty(problem, state, CONFIG)
    assert sigmas is not None and np.all(np.isfinite(sigmas.keypoint_sigma)) and np.all(np.isfinite(sigmas.clock_sigma_s))
    assert any("failed with a" in r.message for r in caplog.records)
    monkeypatch.setattr(batch, "UNCERTAINTY_PRIOR_SIGMAS", (1e12,))
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert batch.uncertainty(problem, state, CONFIG) is None
    assert any("left out of the estimate" in r.message for r in caplog.records)
