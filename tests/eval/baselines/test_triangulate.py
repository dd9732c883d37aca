"""The ``triangulate`` baseline: exact on noise-free detections, two views
beat one, missing keypoints are held in the head frame, bad input degrades
as documented, and it never reads the truth.

All on 8 s of procedural motion (no shared data needed); accuracy bounds
are regression bounds with margin (measured 2026-12-12: MPJPE 8.3 cm total,
3.0 cm visible on seed 0).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from egograph import lie
from egograph.eval.baselines import BASELINES, BaselineError, _common
from egograph.eval.baselines import triangulate as tr
from egograph.eval.metrics import evaluate
from egograph.recording import KeypointStream
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate

MOTION = "procedural:8"


@pytest.fixture(scope="module")
def noisy():
    return simulate(load_motion(MOTION), load_profile(None), seed=0)


@pytest.fixture(scope="module")
def quiet():
    return simulate(load_motion(MOTION), load_profile(None).without_noise(), seed=0)


@pytest.fixture(scope="module")
def noisy_estimate(noisy):
    return tr.run(_common.blind(noisy))


def points(rec):
    problem = _common.visual_problem(rec)
    body = _common.body_for(problem, tr.TriangulateConfig().headset)
    return problem, tr.triangulate_points(problem, body)


def blank_frames(stream: KeypointStream, frames) -> KeypointStream:
    """The stream with nothing reported in ``frames``."""
    pixels, depth = stream.pixels.copy(), stream.depth.copy()
    conf, vis = stream.confidence.copy(), stream.visible.copy()
    pixels[frames], depth[frames], conf[frames], vis[frames] = np.nan, np.nan, 0.0, False
    return dataclasses.replace(stream, pixels=pixels, depth=depth, confidence=conf, visible=vis)


def drop_frames(stream: KeypointStream, frames) -> KeypointStream:
    """The stream without any message at ``frames`` (a gap in its stamps)."""
    keep = np.ones(len(stream.stamps_ns), dtype=bool)
    keep[frames] = False
    return dataclasses.replace(
        stream, stamps_ns=stream.stamps_ns[keep], pixels=stream.pixels[keep], depth=stream.depth[keep],
        confidence=stream.confidence[keep], visible=stream.visible[keep],
    )


def in_head_frame(problem, p_world):
    T = lie.invert_pose(problem.T_world_head)
    return np.einsum("tij,tkj->tki", T[:, :3, :3], p_world) + T[:, None, :3, 3]


# ------------------------------------------------------------------ geometry


def test_exact_on_noise_free_detections(quiet):
    _, tri = points(quiet)
    m = tri.measured
    assert m.mean() > 0.5 and (tri.views == 2).any() and (tri.views == 1).any()
    err = np.linalg.norm(tri.p_world[m] - quiet.truth.keypoints[m], axis=-1)
    assert err.max() < 1e-6, f"largest triangulation error on noise-free detections: {err.max():.2e} m"
    assert np.isnan(tri.p_world[~m]).all()


def test_two_views_are_fused_better_than_either(noisy):
    problem, tri = points(noisy)
    truth = noisy.truth.keypoints
    both = tri.views == 2
    fused = np.median(np.linalg.norm(tri.p_world[both] - truth[both], axis=-1))
    singles = []
    for c in range(len(problem.cameras)):
        p, conf, _, _ = tr._view(problem, c, tr.TriangulateConfig())
        singles.append(np.median(np.linalg.norm(p[both] - truth[both], axis=-1)))
    assert fused < 0.9 * min(singles), f"median error fused {fused * 100:.2f} cm, single views {np.round(singles, 4)} m"


def test_two_views_that_disagree_are_dropped(quiet):
    # move the left camera's detections 30 px (10 sigma) sideways: both views are then
    # noise-free but inconsistent, so a keypoint seen twice is dropped (unless the moved view
    # went beyond reach: then the other is kept alone), one seen once is kept. Not so for the
    # neck and shoulders, 20-30 cm from the cameras: there 30 px is 3 cm, mostly along the other
    # camera's ray, which its range noise (2 cm at least) explains.
    left = quiet.keypoints["left"]
    rec = dataclasses.replace(
        quiet, keypoints={**quiet.keypoints, "left": dataclasses.replace(left, pixels=left.pixels + [30.0, 0.0])}
    )
    _, before = points(quiet)
    _, after = points(rec)
    far = [tr.sk.KEYPOINTS.index(k) for k in ("pelvis", "l_elbow", "r_elbow", "l_wrist", "r_wrist", "l_hip", "r_hip")]
    seen_twice = np.zeros_like(before.measured)
    seen_twice[:, far] = before.views[:, far] == 2
    assert seen_twice.sum() > 100
    fused_after = np.mean(after.views[seen_twice] == 2)
    assert fused_after < 0.02, f"{fused_after:.0%} of the inconsistent pairs still fused"
    right_only = before.views == 1
    assert after.measured[right_only & ~np.isfinite(left.depth)].all()


def test_gross_outliers_beyond_reach_are_dropped(quiet):
    left = quiet.keypoints["left"]
    depth = left.depth.copy()
    seen = np.isfinite(depth)
    depth[seen] = 2.4  # within the range limit, but further than the body reaches from the head
    rec = dataclasses.replace(quiet, keypoints={"left": dataclasses.replace(left, depth=depth)})
    _, tri = points(rec)
    legs = [tr.sk.KEYPOINTS.index(k) for k in ("l_hip", "r_hip", "l_shoulder", "r_shoulder", "pelvis")]
    assert seen[:, legs].any() and not tri.measured[:, legs].any()


# ------------------------------------------------------------------ missing keypoints


def test_missing_keypoints_are_held_in_the_head_frame(quiet):
    t0 = 120
    streams = {n: blank_frames(s, [t0]) for n, s in quiet.keypoints.items()}
    rec = dataclasses.replace(quiet, keypoints=streams)
    problem, tri = points(rec)
    assert not tri.measured[t0].any()
    head = in_head_frame(problem, tri.p_filled)
    np.testing.assert_allclose(head[t0], head[t0 - 1], atol=1e-9)
    assert np.isfinite(tri.p_filled[t0][tri.measured[: t0].any(axis=0)]).all()


def test_leading_gap_takes_the_first_detection(quiet):
    streams = {n: blank_frames(s, [0, 1, 2]) for n, s in quiet.keypoints.items()}
    problem, tri = points(dataclasses.replace(quiet, keypoints=streams))
    head = in_head_frame(problem, tri.p_filled)
    for k in np.flatnonzero(tri.measured.any(axis=0)):
        first = int(np.argmax(tri.measured[:, k]))
        assert first >= 3
        np.testing.assert_allclose(head[:first, k], np.broadcast_to(head[first, k], (first, 3)), atol=1e-9)


def test_a_keypoint_never_seen_keeps_the_rest_pose(quiet, caplog):
    k = tr.sk.KEYPOINTS.index("l_wrist")
    streams = {}
    for n, s in quiet.keypoints.items():
        conf, vis = s.confidence.copy(), s.visible.copy()
        conf[:, k], vis[:, k] = 0.0, False
        streams[n] = dataclasses.replace(s, confidence=conf, visible=vis)
    with caplog.at_level(logging.WARNING, logger="egograph.eval.baselines.triangulate"):
        est = tr.run(dataclasses.replace(quiet, keypoints=streams, truth=None))
    assert any("l_wrist is never triangulated" in r.message for r in caplog.records)
    assert np.isfinite(est.keypoints).all()


# ------------------------------------------------------------------ the estimate


def test_estimate_accuracy(noisy, noisy_estimate):
    est = noisy_estimate
    assert est.method == "triangulate" == tr.METHOD
    np.testing.assert_array_equal(est.stamps_ns, noisy.truth.stamps_ns)
    assert est.q.shape == (240, 99) and np.isfinite(est.q).all() and np.isfinite(est.keypoints).all()
    assert est.imu_mountings == {}  # a visual baseline calibrates nothing
    row = evaluate(noisy.truth, est, scene=noisy.scene)
    assert row["mpjpe_visible_cm"] < 4.5, row["mpjpe_visible_cm"]
    assert row["mpjpe_cm"] < 12.0, row["mpjpe_cm"]
    assert row["keypoints_missing_pct"] == 0.0


def test_noise_free_visible_keypoints_are_nearly_exact(quiet):
    row = evaluate(quiet.truth, tr.run(quiet), scene=quiet.scene)
    # the IK's template body, scaled to the headset's height, is the procedural body's shape
    assert row["mpjpe_visible_cm"] < 1.0, row["mpjpe_visible_cm"]


def test_keypoints_are_the_configuration_forward_kinematics(noisy_estimate):
    from egograph.body.model import BodyModel

    est = noisy_estimate
    body = BodyModel.template().with_bone_lengths(est.bone_lengths)
    kin = body.forward_kinematics(*BodyModel.from_q(est.q))
    np.testing.assert_allclose(kin.keypoints(), est.keypoints, atol=1e-9)


def test_reads_no_truth(noisy, noisy_estimate):
    garbage = dataclasses.replace(noisy.truth, keypoints=noisy.truth.keypoints + 1.0, imu_mountings={})
    again = tr.run(dataclasses.replace(noisy, truth=garbage))
    np.testing.assert_array_equal(again.q, noisy_estimate.q)
    assert BASELINES["triangulate"] is tr.run


# ------------------------------------------------------------------ bad input


def test_frames_without_detections_and_camera_gaps(noisy, caplog):
    # the left camera misses frames 50-79, both miss 100-109 (the headset still reports them),
    # and every camera reports nothing at frame 150
    streams = {
        "left": drop_frames(noisy.keypoints["left"], list(range(50, 80)) + list(range(100, 110))),
        "right": drop_frames(noisy.keypoints["right"], range(100, 110)),
    }
    streams = {n: blank_frames(s, np.searchsorted(s.stamps_ns, noisy.truth.stamps_ns[150])) for n, s in streams.items()}
    rec = dataclasses.replace(noisy, keypoints=streams, truth=None)
    with caplog.at_level(logging.WARNING, logger="egograph.eval.baselines.triangulate"):
        est = tr.run(rec)
    assert any("no triangulated keypoint" in r.message for r in caplog.records)
    np.testing.assert_array_equal(est.stamps_ns, noisy.truth.stamps_ns)
    assert np.isfinite(est.keypoints).all()
    row = evaluate(noisy.truth, est, scene=noisy.scene)
    assert row["mpjpe_visible_cm"] < 6.0


def test_headset_dropouts_hold_the_last_pose(noisy, caplog):
    hs = noisy.headset
    keep = np.ones(len(hs.stamps_ns), dtype=bool)
    keep[[0, 1, 60, 61, 62]] = False
    headset = dataclasses.replace(
        hs, stamps_ns=hs.stamps_ns[keep], p_world_head=hs.p_world_head[keep], q_world_head=hs.q_world_head[keep]
    )
    with caplog.at_level(logging.WARNING, logger="egograph.eval.baselines._common"):
        problem = _common.visual_problem(dataclasses.replace(noisy, headset=headset))
    assert any("holding the last pose over 5 of 240" in r.message for r in caplog.records)
    assert len(problem.headset_frames) == 240
    np.testing.assert_array_equal(problem.T_world_head[60], problem.T_world_head[59])
    np.testing.assert_array_equal(problem.T_world_head[0], problem.T_world_head[2])


def test_needs_a_headset_and_cameras(noisy):
    with pytest.raises(BaselineError, match="no headset pose"):
        tr.run(dataclasses.replace(noisy, headset=None))
    with pytest.raises(BaselineError, match="no keypoint stream"):
        tr.run(dataclasses.replace(noisy, keypoints={}))


def test_a_broken_imu_does_not_stop_a_visual_baseline(noisy):
    imu = noisy.imus["l_wrist"]
    q = imu.q_world_sensor.copy()
    q[5] = np.nan
    rec = dataclasses.replace(noisy, imus={**noisy.imus, "l_wrist": dataclasses.replace(imu, q_world_sensor=q)})
    problem = _common.visual_problem(rec)
    assert problem.imus == ()


def test_config_is_validated():
    with pytest.raises(ValueError):
        tr.TriangulateConfig(gate_chi2=0.0)
    with pytest.raises(ValueError):
        tr.TriangulateConfig(sigma_px=-1.0)
