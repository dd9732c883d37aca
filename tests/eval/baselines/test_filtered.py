"""The ``filtered`` baseline: the Kalman filter tracks constant velocity
exactly, predicts through gaps, gates outliers and deletes stale tracks;
exponential smoothing is the stated recursion; on a noisy clip the result
jitters much less than ``triangulate``.

Accuracy bounds are regression bounds with margin (measured 2026-12-12 on
procedural:8, seed 0: jitter 12.5 mm against triangulate's 31.8 mm, MPJPE
8.0 cm against 8.3 cm).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from egograph.eval.baselines import BASELINES, _common
from egograph.eval.baselines import filtered as fl
from egograph.eval.baselines import triangulate as tr
from egograph.eval.metrics import evaluate
from egograph.sim.profile import load_profile
from egograph.sim.simulate import load_motion, simulate

MOTION = "procedural:8"
DT_NS = 33_333_333


@pytest.fixture(scope="module")
def noisy():
    return simulate(load_motion(MOTION), load_profile(None), seed=0)


@pytest.fixture(scope="module")
def rows(noisy):
    blind = _common.blind(noisy)
    est_f, est_t = fl.run(blind), tr.run(blind)
    return est_f, evaluate(noisy.truth, est_f, scene=noisy.scene), evaluate(noisy.truth, est_t, scene=noisy.scene)


def line(n: int, k: int = 2, v=(0.5, -0.2, 0.1)):
    """n frames of k points moving at constant velocity v [m/s] from (0, 0, 1)."""
    stamps = np.arange(n, dtype=np.int64) * DT_NS
    t = stamps * 1e-9
    p = np.array([0.0, 0.0, 1.0]) + t[:, None] * np.asarray(v)
    z = np.repeat(p[:, None], k, axis=1)
    R = np.broadcast_to(np.eye(3) * 0.02**2, (n, k, 3, 3)).copy()
    return stamps, z, R, np.ones((n, k), dtype=bool)


# ------------------------------------------------------------------ the filters


def test_kalman_tracks_constant_velocity_and_predicts_through_a_gap():
    stamps, z, R, measured = line(60)
    measured[30:32] = False  # 2 frames (0.067 s) without a measurement: prediction only
    truth = z.copy()
    z = np.where(measured[..., None], z, np.nan)
    out = fl.kalman_filter(stamps, z, R, measured, fl.FilteredConfig(), v_start=np.zeros((60, 3)))
    assert not out.used[30:32].any() and out.used[measured].all()
    err = np.linalg.norm(out.p_world - truth, axis=-1)
    assert err[0].max() == 0.0  # starts at the measurement
    assert err[20:30].max() < 1e-3 and err[40:].max() < 1e-3  # converged: noise-free, velocity learnt
    assert err[30:32].max() < 5e-3  # extrapolated along the learnt velocity
    np.testing.assert_allclose(out.v_world[-1], np.broadcast_to([0.5, -0.2, 0.1], (2, 3)), atol=0.02)


def test_kalman_starts_with_the_given_velocity():
    stamps, z, R, measured = line(10)
    v0 = np.broadcast_to([0.5, -0.2, 0.1], (10, 3))
    out = fl.kalman_filter(stamps, z, R, measured, v_start=v0)
    np.testing.assert_allclose(out.p_world, z, atol=1e-9)  # the model is exact from the start


def test_kalman_gates_outliers():
    stamps, z, R, measured = line(40)
    truth = z.copy()
    z[25, 0] += [0.5, 0.0, 0.0]  # a gross outlier on point 0
    out = fl.kalman_filter(stamps, z, R, measured, v_start=np.broadcast_to([0.5, -0.2, 0.1], (40, 3)))
    assert not out.used[25, 0] and out.used[25, 1]
    assert np.linalg.norm(out.p_world[25, 0] - truth[25, 0]) < 0.01


def test_kalman_deletes_a_stale_track_and_restarts():
    stamps, z, R, measured = line(60)
    measured[20:40, 0] = False  # 0.67 s > max_coast_s
    z = np.where(measured[..., None], z, np.nan)
    config = fl.FilteredConfig()
    out = fl.kalman_filter(stamps, z, R, measured, config)
    coast_frames = int(round(config.max_coast_s / (DT_NS * 1e-9)))
    assert np.isfinite(out.p_world[20 : 20 + coast_frames, 0]).all()  # predicted while coasting
    assert np.isnan(out.p_world[20 + coast_frames + 1 : 40, 0]).all()  # then deleted
    assert out.used[40, 0] and np.array_equal(out.p_world[40, 0], z[40, 0])  # restarted at the measurement
    assert np.isfinite(out.p_world[:, 1]).all()


def test_kalman_needs_increasing_stamps():
    stamps, z, R, measured = line(5)
    with pytest.raises(ValueError, match="increasing"):
        fl.kalman_filter(stamps[::-1].copy(), z, R, measured)


def test_exponential_smoothing_recursion():
    p = np.full((6, 2, 3), np.nan)  # point 1 is never seen
    p[[1, 2, 3, 5], 0] = 0.0
    p[[1, 2, 3, 5], 0, 0] = [2.0, 4.0, 0.0, 8.0]
    s = fl.exponential_smoothing(p, 0.5)
    np.testing.assert_allclose(s[1:4, 0, 0], [2.0, 3.0, 1.5])
    assert np.isnan(s[0, 0]).all() and np.isnan(s[4, 0]).all()
    assert s[5, 0, 0] == 8.0  # restarts after a gap
    assert np.isnan(s[:, 1]).all()


def test_config_is_validated():
    bad_values = ({"alpha": 0.0}, {"alpha": 1.5}, {"accel_psd_m2_s3": 0.0}, {"max_coast_s": 0.0},
                  {"smoothing_frame": "x"})
    for bad in bad_values:
        with pytest.raises(ValueError):
            fl.FilteredConfig(**bad)


# ------------------------------------------------------------------ the estimate


def test_filtered_jitters_much_less_than_triangulate(rows):
    est, row_f, row_t = rows
    assert est.method == "filtered"
    assert np.isfinite(est.keypoints).all()
    assert row_f["jitter_mm"] < 0.6 * row_t["jitter_mm"], (row_f["jitter_mm"], row_t["jitter_mm"])
    assert row_f["mpjpe_cm"] < row_t["mpjpe_cm"] + 2.0, (row_f["mpjpe_cm"], row_t["mpjpe_cm"])
    assert row_f["mpjpe_visible_cm"] < 5.0


def test_smoothing_in_the_head_frame_is_the_default(noisy):
    blind = _common.blind(noisy)
    head = fl.filter_keypoints(blind)
    world = fl.filter_keypoints(blind, fl.FilteredConfig(smoothing_frame="world"))
    np.testing.assert_array_equal(head.tracks.p_world, world.tracks.p_world)  # only step 3 differs
    assert not np.allclose(head.p_smooth, world.p_smooth, equal_nan=True)


def test_reads_no_truth_and_is_registered(noisy, rows):
    est, *_ = rows
    garbage = dataclasses.replace(noisy.truth, keypoints=noisy.truth.keypoints * 0.0)
    np.testing.assert_array_equal(fl.run(dataclasses.replace(noisy, truth=garbage)).q, est.q)
    assert BASELINES["filtered"] is fl.run


def test_a_frame_without_detections_is_a_prediction(noisy):
    t0 = 100
    streams = {}
    for n, s in noisy.keypoints.items():
        conf, vis = s.confidence.copy(), s.visible.copy()
        conf[t0], vis[t0] = 0.0, False
        streams[n] = dataclasses.replace(s, confidence=conf, visible=vis)
    f = fl.filter_keypoints(dataclasses.replace(noisy, keypoints=streams, truth=None))
    assert not f.tracks.used[t0].any()
    live = np.isfinite(f.tracks.p_world[t0 - 1]).all(-1)
    # prediction only: p_t = p_{t-1} + dt v_{t-1}
    dt = (f.problem.stamps_ns[t0] - f.problem.stamps_ns[t0 - 1]) * 1e-9
    np.testing.assert_allclose(
        f.tracks.p_world[t0, live], f.tracks.p_world[t0 - 1, live] + dt * f.tracks.v_world[t0 - 1, live], atol=1e-12
    )
    assert np.isfinite(f.p_filled[t0][f.triangulation.measured.any(axis=0)]).all()
