"""The learned prior: its inputs, the shipped weights, training, and the
factor family in the offline smoother."""

import dataclasses
import gzip
import logging
import shutil

import numpy as np
import pytest

from egograph import lie
from egograph.body import skeleton as sk
from egograph.io.bvh import BvhError, read_bvh
from egograph.prior import features, network, training
from egograph.prior.predict import predict_joint_rotations, prior_estimate, with_learned_prior
from egograph.sim.procedural import procedural_motion
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate
from egograph.solvers.problem import build_problem

from conftest import MOCAP_DIR, SHARED, require

TRAIN_DIR = SHARED / "data" / "mocap-train" / "bandai-namco"
LIMBS = [sk.JOINT_INDEX[n] - 1 for n in ("l_hip", "r_hip", "l_knee", "r_knee", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow")]


@pytest.fixture(scope="module")
def recording():
    """A benchmark clip (never trained on): the prior knows Bandai-Namco's
    actors, not the procedural motion's stiff spine."""
    return simulate(load_motion(str(require(MOCAP_DIR / "dataset-1_walk_normal_001.bvh"))), load_profile(None), seed=3)


def _angles_deg(R_a, R_b):
    return np.degrees(lie.rotation_angle(np.swapaxes(R_a, -1, -2) @ R_b))


def test_shipped_weights_match_the_code_and_predict_the_limbs(recording):
    """The packaged weights load into this code's architecture and, on a
    recording they never saw, predict the limbs' rotations far better than
    the rest pose, with sigmas inside the bounds that cover most errors."""
    problem = build_problem(recording)
    pred = predict_joint_rotations(problem)
    T = problem.num_frames
    assert pred.R_local.shape == (T, sk.NUM_BONES, 3, 3) and pred.sigma_rad.shape == (T, sk.NUM_BONES, 3)
    assert np.all(np.isfinite(pred.R_local)) and np.all(np.isfinite(pred.sigma_rad))
    assert np.all(pred.sigma_rad >= network.SIGMA_MIN_RAD - 1e-9) and np.all(pred.sigma_rad <= network.SIGMA_MAX_RAD + 1e-9)
    truth = training.truth_joint_rotations(recording, problem.stamps_ns)
    err = _angles_deg(pred.R_local, truth)[:, LIMBS]
    rest = _angles_deg(np.eye(3), truth)[:, LIMBS]
    assert err.mean() < 0.5 * rest.mean(), (err.mean(), rest.mean())
    e = lie.so3_log(np.swapaxes(pred.R_local, -1, -2) @ truth)
    within_2 = np.mean(np.abs(e[:, LIMBS]) <= 2 * pred.sigma_rad[:, LIMBS])
    assert within_2 > 0.7, within_2


def test_a_long_recording_is_predicted_in_chunks_as_at_once(recording, monkeypatch):
    """Chunks of frames (bounded memory on long recordings) give the same
    predictions as the whole recording at once."""
    from egograph.prior import predict

    problem = build_problem(recording)
    whole = predict_joint_rotations(problem)
    assert problem.num_frames <= predict.CHUNK_FRAMES  # the default did it at once
    monkeypatch.setattr(predict, "CHUNK_FRAMES", 37)  # chunks of 37 frames, the last one shorter
    chunked = predict_joint_rotations(problem)
    np.testing.assert_allclose(chunked.R_local, whole.R_local, atol=1e-6)
    np.testing.assert_allclose(chunked.sigma_rad, whole.sigma_rad, rtol=1e-5)


def test_the_shipped_weights_load_without_torch():
    """Inference needs numpy only: loading the shipped weights and
    predicting imports no torch (1.3 s of every process that did)."""
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from egograph.prior import features, network\n"
            "prior = network.load_prior()\n"
            "prior.predict(np.zeros((2, features.INPUT_DIM), dtype=np.float32))\n"
            "assert 'torch' not in sys.modules, 'torch imported'\n")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_inputs_do_not_change_when_the_wearer_turns_and_walks_elsewhere(recording):
    """The heading frame: the whole recording turned about the vertical and
    moved along the floor gives the same inputs."""
    problem = build_problem(recording)
    G = lie.make_pose(lie.rot_z(np.array(1.1)), np.array([3.0, -2.0, 0.0]))
    moved = dataclasses.replace(
        problem,
        T_world_head=G @ problem.T_world_head,
        imus=tuple(dataclasses.replace(i, R_world_sensor=G[:3, :3] @ i.R_world_sensor) for i in problem.imus),
    )
    np.testing.assert_allclose(features.prior_inputs(moved), features.prior_inputs(problem), atol=2e-5)


def test_the_window_is_causal(recording):
    """A frame's inputs do not depend on later measurements."""
    problem = build_problem(recording)
    t = problem.num_frames // 2
    full = features.prior_inputs(problem)
    head = features.prior_inputs(problem.window(0, t + 1))
    np.testing.assert_allclose(head[t], full[t], atol=1e-6)


def test_a_rig_without_the_wrist_imus_is_estimated_without_the_prior(recording, caplog):
    problem = build_problem(recording)
    rig = dataclasses.replace(problem.rig, imus=tuple(p for p in problem.rig.imus if "ankle" in p.name))
    ankles_only = dataclasses.replace(problem, rig=rig, imus=tuple(i for i in problem.imus if "ankle" in i.name))
    with pytest.raises(features.PriorInputError, match="l_forearm"):
        features.prior_inputs(ankles_only)
    from egograph.factors.learned_prior import LearnedPriorConfig

    with caplog.at_level(logging.WARNING):
        out = with_learned_prior(ankles_only, LearnedPriorConfig(enabled=True))
    assert out.pose_prior is None and "learned prior left out" in caplog.text


def test_detections_without_depth_are_estimated_without_the_prior(recording, caplog):
    """A 2D detector's recording (no depth anywhere) is outside what the
    network was trained on: offline it is left out, logged (the stream
    keeps it: measured better there); with depth it stays."""
    from egograph.eval.bench import without_depth
    from egograph.factors.learned_prior import LearnedPriorConfig
    from egograph.prior.network import load_prior
    from egograph.prior.predict import StreamingPrior

    problem = build_problem(without_depth(recording))
    assert features.detections_without_depth(problem)
    with caplog.at_level(logging.WARNING):
        out = with_learned_prior(problem, LearnedPriorConfig(enabled=True))
    assert out.pose_prior is None and "trained on detections with depth" in caplog.text
    streaming = StreamingPrior(load_prior(), problem.scene.ground_normal, problem.scene.ground_offset)
    assert all(streaming.push(problem.window(t, t + 1)) is not None for t in range(5))
    with_depth = build_problem(recording)
    assert not features.detections_without_depth(with_depth)
    assert with_learned_prior(with_depth, LearnedPriorConfig(enabled=True)).pose_prior is not None


def test_a_scene_with_boxes_is_estimated_without_the_prior(recording, caplog):
    """Trained on level-floor motion, the prior is left out (logged) where
    the scene has boxes to stand on, offline and in the stream."""
    from egograph.factors.learned_prior import LearnedPriorConfig
    from egograph.recording import Box
    from egograph.solvers.fixed_lag import FixedLagConfig, FixedLagEstimator

    box = Box(center=np.array([5.0, 0.0, 0.1]), half_extents=np.array([0.3, 0.3, 0.1]))
    boxed = dataclasses.replace(recording, truth=None, scene=dataclasses.replace(recording.scene, boxes=(box,)))
    with caplog.at_level(logging.WARNING):
        out = with_learned_prior(build_problem(boxed), LearnedPriorConfig(enabled=True))
    assert out.pose_prior is None and "trained on level-floor motion" in caplog.text
    config = FixedLagConfig()
    assert config.factors.learned_prior.enabled
    assert FixedLagEstimator(boxed.rig, config=config, scene=boxed.scene)._learned_prior is None
    assert FixedLagEstimator(boxed.rig, config=config, scene=recording.scene)._learned_prior is not None


def test_the_prior_alone_puts_the_head_on_the_headset(recording):
    est = prior_estimate(dataclasses.replace(recording, truth=None))
    problem = build_problem(recording)
    head = est.keypoints[problem.headset_frames, list(sk.KEYPOINTS).index("head")]
    true_head = recording.truth.keypoints[np.searchsorted(recording.truth.stamps_ns, problem.stamps_ns)][problem.headset_frames, list(sk.KEYPOINTS).index("head")]
    assert np.median(np.linalg.norm(head - true_head, axis=1)) < 0.05


def test_mirroring_twice_gives_the_motion_back():
    motion = procedural_motion(8.0)
    once = training.mirrored_motion(motion)
    twice = training.mirrored_motion(once)
    from egograph.io.retarget import retarget

    a, b, m = retarget(motion), retarget(twice), retarget(once)
    np.testing.assert_allclose(b.R_local, a.R_local, atol=1e-9)
    np.testing.assert_allclose(b.T_world_pelvis, a.T_world_pelvis, atol=1e-9)
    # once: the left elbow does what the right one did, reflected in the sagittal plane
    M = np.diag([1.0, -1.0, 1.0])
    l, r = sk.JOINT_INDEX["l_elbow"] - 1, sk.JOINT_INDEX["r_elbow"] - 1
    np.testing.assert_allclose(m.R_local[:, l], M @ a.R_local[:, r] @ M, atol=1e-9)


def test_gzipped_bvh_reads_like_the_plain_file(tmp_path):
    clip = require(SHARED / "data" / "mocap" / "bandai-namco")
    plain = sorted(clip.glob("*.bvh"))[0]
    gz = tmp_path / (plain.name + ".gz")
    with open(plain, "rb") as src, gzip.open(gz, "wb") as dst:
        shutil.copyfileobj(src, dst)
    a, b = read_bvh(plain), read_bvh(gz)
    np.testing.assert_array_equal(a.p_world_joint, b.p_world_joint)
    np.testing.assert_array_equal(a.R_world_joint, b.R_world_joint)
    gz.write_bytes(gz.read_bytes()[: len(gz.read_bytes()) // 2])
    with pytest.raises(BvhError, match="gzip"):
        read_bvh(gz)


def test_weights_of_another_layout_or_no_checkpoint_are_refused(tmp_path):
    pytest.importorskip("torch")
    archs = [network.Architecture(hidden=(8,), dropout=0.0), network.Architecture(hidden=(8, 4), kind="mlp")]
    ck = network.checkpoint_of([network.torch_model(a) for a in archs], archs, {})
    path = tmp_path / "p.npz"

    def save(checkpoint):
        with open(path, "wb") as f:
            network.write_weights(f, checkpoint)

    save(ck)
    first = path.read_bytes()
    save(ck)
    assert path.read_bytes() == first  # the same weights, the same bytes
    assert network.load_prior(path).architectures == tuple(archs)
    wrong = {**ck["members"][1], "architecture": network.Architecture(hidden=(8,), kind="mlp").as_dict()}
    save({**ck, "members": [ck["members"][0], wrong]})
    with pytest.raises(network.PriorWeightsError, match="network 1: "):
        network.load_prior(path)
    save({**ck, "members": [{**ck["members"][0], "architecture": archs[1].as_dict()}]})
    with pytest.raises(network.PriorWeightsError, match="do not fit"):
        network.load_prior(path)
    save({**ck, "members": []})
    with pytest.raises(network.PriorWeightsError, match="no networks"):
        network.load_prior(path)
    save({**ck, "layout": {**ck["layout"], "lags_s": [0.0]}})
    with pytest.raises(network.PriorWeightsError, match="trained for inputs"):
        network.load_prior(path)
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(network.PriorWeightsError, match="not a learned-prior weights file"):
        network.load_prior(path)
    save(ck)
    path.write_bytes(path.read_bytes()[:1000])  # truncated
    with pytest.raises(network.PriorWeightsError, match="not a learned-prior weights file"):
        network.load_prior(path)
    save(ck)
    data = bytearray(path.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)  # a damaged entry
    path.write_bytes(bytes(data))
    with pytest.raises(network.PriorWeightsError, match="not a learned-prior weights file"):
        network.load_prior(path)


@pytest.mark.parametrize("arch", [network.Architecture(hidden=(8, 4), kind="mlp"), network.Architecture(hidden=(8, 4), kind="mlp", dropout=0.0),
                                  network.Architecture(hidden=(8,), kind="gru")])  # fmt: skip
def test_the_expected_shapes_are_those_of_the_torch_module(arch):
    pytest.importorskip("torch")
    assert network.expected_shapes(arch) == {k: tuple(v.shape) for k, v in network.torch_model(arch).state_dict().items()}


def _random_model(arch, seed):
    import torch

    torch.manual_seed(seed)
    model = network.torch_model(arch).eval()
    model.input_mean.normal_()
    with torch.no_grad():
        for p in model.parameters():  # larger than the initial weights, so every gate and lag matters
            p.normal_(0.0, 0.3)
    return model


@pytest.mark.parametrize("arch", [network.Architecture(hidden=(16,), dropout=0.3), network.Architecture(hidden=(16, 16), dropout=0.3, kind="mlp")])
def test_numpy_inference_is_the_torch_forward(arch):
    torch = pytest.importorskip("torch")
    model = _random_model(arch, 0)
    prior = network.PosePrior.from_state(network.checkpoint_of([model], [arch], {}))
    x = np.random.default_rng(0).normal(size=(5, arch.input_dim)).astype(np.float32)
    with torch.no_grad():
        mu, lv = model(torch.from_numpy(x))
    mu_np, lv_np = prior.raw(x)
    np.testing.assert_allclose(mu_np, mu.numpy(), rtol=1e-4, atol=1e-5)  # float32 throughout
    np.testing.assert_allclose(lv_np, lv.numpy(), rtol=1e-4, atol=1e-5)


def test_the_ensemble_is_the_mixture_of_its_networks():
    """Two networks: the mean of their means, the variance theirs plus their
    spread (a member alone is itself)."""
    torch = pytest.importorskip("torch")
    archs = network.ENSEMBLE
    models = [_random_model(a, i) for i, a in enumerate(archs)]
    x = np.random.default_rng(1).normal(size=(4, archs[0].input_dim)).astype(np.float32)
    with torch.no_grad():
        outs = [m(torch.from_numpy(x)) for m in models]
    mus = np.stack([o[0].numpy() for o in outs])
    var = np.stack([np.exp(o[1].numpy()) for o in outs])
    mu, lv = network.PosePrior.from_state(network.checkpoint_of(models, archs, {})).raw(x)
    np.testing.assert_allclose(mu, mus.mean(0), rtol=1e-4, atol=1e-5)
    expected = np.minimum(var.mean(0) + mus.var(0), network.SIGMA_MAX_RAD**2)
    np.testing.assert_allclose(np.exp(lv), expected, rtol=1e-4)
    assert np.all(np.exp(lv) >= var.min(0) * (1 - 1e-5))


def test_train_prior_cli_trains_a_loadable_prior(tmp_path):
    """``egograph train-prior`` on a few training clips (linked, not copied)
    and a broken one: a checkpoint this code loads, a report with the
    calibration, the broken clip left out and named; an --out that is one of
    the clips is refused before any work."""
    clips = [c for c in sorted(require(TRAIN_DIR).glob("*.bvh.gz")) if c.read_bytes()[:2] == b"\x1f\x8b"][:4]
    motions = tmp_path / "clips"
    motions.mkdir()
    for c in clips:
        (motions / c.name).symlink_to(c)
    (motions / "broken.bvh.gz").write_bytes(b"PK\x03\x04 not a gzip file")
    own = motions / ("own-" + clips[0].name)  # a regular file of the test's own, never a link into ../shared
    own.write_bytes(clips[0].read_bytes())
    from egograph.cli import main

    common = ["--epochs", "2", "--reps", "1", "--workers", "1", "--no-progress"]
    assert main(["train-prior", "--motions", str(motions), "--out", str(own), *common]) == 2
    assert own.read_bytes() == clips[0].read_bytes()
    out, report = tmp_path / "prior.npz", tmp_path / "report.json"
    assert main(["train-prior", "--motions", str(motions), "--out", str(out), "--report", str(report), *common]) == 0
    prior = network.load_prior(out)
    assert prior.architectures == network.ENSEMBLE
    import json

    rep = json.loads(report.read_text())
    assert [len(n["history"]) for n in rep["networks"]] == [2, 2] and 0 <= rep["calibration"]["within_1sigma_pct"] <= 100
    assert list(rep["skipped_clips"]) == ["broken.bvh.gz"] and "gzip" in rep["skipped_clips"]["broken.bvh.gz"]


def test_the_smoother_with_the_prior_uses_it_and_stays_accurate(recording):
    """The offline smoother with the family: its items are in the graph, and
    the estimate is as good as without it on a recording the cameras see well."""
    from egograph.eval.metrics import evaluate
    from egograph.factors.learned_prior import LearnedPriorConfig
    from egograph.solvers.batch import BatchConfig, smooth
    from egograph.solvers.graph import FactorsConfig

    device = dataclasses.replace(recording, truth=None)
    base = BatchConfig(max_iterations=12, acceleration_start_iteration=6, uncertainty=False, progress=False)
    with_prior = dataclasses.replace(base, factors=FactorsConfig(learned_prior=LearnedPriorConfig(enabled=True)))
    est_a, _ = smooth(device, base)
    est_b, report = smooth(device, with_prior)
    assert report.family_costs.get("learned_prior", 0.0) > 0.0
    a, b = evaluate(recording.truth, est_a)["mpjpe_cm"], evaluate(recording.truth, est_b)["mpjpe_cm"]
    assert b < 1.1 * a, (a, b)


def test_measurements_that_contradict_the_prior_win(recording):
    """The walk with its left arm held straight out in front (a pose the
    prior's prediction of that walk does not expect: the walk's own
    prediction is attached, its arm swinging down): the cameras and the
    wrist IMU see the raised arm, and the smoother follows them, not the prior."""
    from egograph.eval.metrics import evaluate
    from egograph.factors.learned_prior import LearnedPriorConfig
    from egograph.io.retarget import motion_from_body, retarget
    from egograph.solvers.batch import BatchConfig, estimate_from_state, optimise
    from egograph.solvers.graph import FactorsConfig
    from egograph.solvers.initialise import initialise

    motion = load_motion(str(require(MOCAP_DIR / "dataset-1_walk_normal_001.bvh")))
    ret = retarget(motion)
    R_local = ret.R_local.copy()
    R_local[:, sk.JOINT_INDEX["l_shoulder"] - 1] = lie.so3_exp(np.radians([0.0, -80.0, 0.0]))  # upper arm forward
    R_local[:, sk.JOINT_INDEX["l_elbow"] - 1] = np.eye(3)  # straight
    raised = simulate(motion_from_body(ret.body, ret.T_world_pelvis, R_local, motion.frame_time_s, "raised"), load_profile(None), seed=3)
    walk_prediction = predict_joint_rotations(build_problem(recording))
    problem = dataclasses.replace(build_problem(dataclasses.replace(raised, truth=None)), pose_prior=walk_prediction)
    assert problem.num_frames == len(walk_prediction.R_local)
    truth = training.truth_joint_rotations(raised, problem.stamps_ns)
    shoulder = sk.JOINT_INDEX["l_shoulder"] - 1
    down = np.array([0.0, 0.0, -1.0])  # the upper arm's rest direction in its parent's frame

    def swing_deg(R_a, R_b):  # the angle between the upper arm's directions (its twist is unobservable)
        return np.degrees(np.arccos(np.clip(np.einsum("fi,fi->f", R_a @ down, R_b @ down), -1.0, 1.0)))

    assert swing_deg(walk_prediction.R_local[:, shoulder], truth[:, shoulder]).mean() > 45.0  # the prior contradicts

    config = BatchConfig(max_iterations=12, acceleration_start_iteration=6, uncertainty=False, progress=False,
                         factors=FactorsConfig(learned_prior=LearnedPriorConfig(enabled=True)))  # fmt: skip
    arm_cm = {}
    for name, prob in (("with", problem), ("without", dataclasses.replace(problem, pose_prior=None))):
        state, _ = optimise(prob, initialise(prob, config.factors.headset, config.factors.init, config.factors.calibration_prior), config)
        row = evaluate(raised.truth, estimate_from_state(prob, state, name))
        arm_cm[name] = row["mpjpe_cm/l_elbow"] + row["mpjpe_cm/l_wrist"]
    assert arm_cm["with"] < 1.25 * arm_cm["without"] + 0.5, arm_cm  # measured 2.9 cm with it, 6.2 without


def test_the_stream_predicts_what_the_offline_prior_predicts(recording):
    """Frame by frame (the last second kept) the prediction is the offline
    one, from the first headset pose on; a frame pushed twice (the stream's
    recovery) replaces itself."""
    from egograph.prior.predict import StreamingPrior

    problem = build_problem(recording)
    prior = network.load_prior()
    offline = predict_joint_rotations(problem, prior)
    stream = StreamingPrior(prior, problem.scene.ground_normal, problem.scene.ground_offset)
    first = int(problem.headset_frames[0])
    for t in range(problem.num_frames):
        out = stream.push(problem.window(t, t + 1))
        if t == 40:
            out = stream.push(problem.window(t, t + 1))
        if t < first:
            assert out is None
            continue
        np.testing.assert_allclose(out[0], offline.R_local[t], atol=1e-5)
        np.testing.assert_allclose(out[1], offline.sigma_rad[t], rtol=1e-4)
    assert len(stream._stamps) <= round(features.LAGS_S[-1] * 30) + 2  # only the last second is kept


def test_the_stream_with_the_prior_adds_its_factors(recording):
    """Each newest frame carries the prior's items (after the first headset
    pose), and the causal estimate is finite throughout."""
    from egograph.factors.learned_prior import LearnedPriorConfig
    from egograph.solvers.fixed_lag import FixedLagConfig
    from egograph.solvers.replay import stream_recording

    base = FixedLagConfig()
    config = dataclasses.replace(base, factors=dataclasses.replace(base.factors, learned_prior=LearnedPriorConfig(enabled=True)))
    seen = []

    def on_output(out, est):
        seen.append(any(lin.family == "learned_prior" for lin in est.last_linearizations))

    causal, _, _ = stream_recording(dataclasses.replace(recording, truth=None), config, on_output=on_output)
    assert np.mean(seen) > 0.95 and np.all(np.isfinite(causal.keypoints))


def test_the_command_line_holds_the_prior_by_default_and_leaves_it_out_when_told(tmp_path, capsys):
    from egograph.cli import main
    from egograph.viz import entities as ent
    from viz.rrd_reader import read_rrd

    rec = tmp_path / "rec.mcap"
    assert main(["simulate", "procedural:8", "--seed", "1", "--out", str(rec)]) == 0
    est, causal, rrd = tmp_path / "est.mcap", tmp_path / "causal.mcap", tmp_path / "view.rrd"
    assert main(["smooth", str(rec), "--out", str(est), "--iterations", "4", "--no-progress"]) == 0
    assert main(["stream", str(rec), "--out", str(causal), "--no-progress"]) == 0
    assert main(["view", str(rec), "--estimate", str(est), "--rrd", str(rrd)]) == 0
    entities = read_rrd(rrd)
    assert len(entities[ent.PRIOR_KEYPOINTS].rows["positions"]) == 240
    assert ent.residual_series("learned_prior", "angle_deg") in entities
    plain, plain_rrd = tmp_path / "plain.mcap", tmp_path / "plain.rrd"
    assert main(["smooth", str(rec), "--out", str(plain), "--no-learned-prior", "--iterations", "4", "--no-progress"]) == 0
    assert main(["view", str(rec), "--estimate", str(plain), "--no-learned-prior", "--rrd", str(plain_rrd)]) == 0
    entities = read_rrd(plain_rrd)
    assert ent.PRIOR_KEYPOINTS not in entities
    assert ent.residual_series("learned_prior", "angle_deg") not in entities


def test_the_first_guess_starts_from_the_prediction(recording):
    """With the prediction on the problem the inverse kinematics starts from
    it: the limbs' first guess is nearer the truth than from the rest pose."""
    from egograph.factors.headset import HeadsetConfig
    from egograph.factors.learned_prior import LearnedPriorConfig
    from egograph.solvers.initialise import InitConfig, initialise

    problem = with_learned_prior(build_problem(dataclasses.replace(recording, truth=None)), LearnedPriorConfig(enabled=True))
    truth = training.truth_joint_rotations(recording, problem.stamps_ns)
    errors = []
    for start in (False, True):
        state = initialise(problem, HeadsetConfig(), InitConfig(start_from_learned_prior=start))
        errors.append(_angles_deg(state.R_local, truth)[:, LIMBS].mean())
    assert errors[1] < 0.92 * errors[0], errors  # measured 37.4 -> 32.8 deg


def test_perturbed_profiles_stay_in_their_ranges_and_repeat():
    base = load_profile(None)
    a, b = training.perturbed_profile(base, 5), training.perturbed_profile(base, 5)
    assert a == b and a != training.perturbed_profile(base, 6)
    for seed in range(20):
        p = training.perturbed_profile(base, seed)
        assert 0.5 * base.detections.pixel_sigma <= p.detections.pixel_sigma <= 2.5 * base.detections.pixel_sigma
        assert 0.0 <= p.detections.outlier_rate <= 0.15 and 10.0 <= p.imus.mounting_offset_deg[1] <= 35.0
