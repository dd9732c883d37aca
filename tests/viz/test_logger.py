"""The .rrd read back with rerun's own reader: the fixed entity tree, the
reprojection residual equal to the factor's, the simulator's outliers
flagged, live frames logged as the batch logs them, atomic files."""

import numpy as np
import pytest

from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.factors.core import BodyBatch
from egograph.factors.keypoints import KeypointConfig, linearize_keypoints
from egograph.viz import ViewerConfig, open_viewer
from egograph.viz import entities as ent
from egograph.viz.residuals import estimate_at, estimate_body, linearize_estimate, residuals_at

from viz.conftest import FACTORS
from viz.rrd_reader import read_rrd

FRAMES = (3, 117, 230)


def expected_entities(rig) -> set[str]:
    cams = [c.name for c in rig.cameras]
    imus = [p.name for p in rig.imus]
    paths = {
        "/", ent.WORLD, ent.FLOOR, ent.HEADSET, ent.BODY, ent.FEET, ent.TRUTH_KEYPOINTS, ent.TRUTH_FEET, ent.PRIOR_KEYPOINTS,
        ent.HEADING, ent.MOUNTING_ERROR, ent.BONE_LENGTHS, ent.BONE_LENGTH_ERRORS, ent.CONTACTS_ESTIMATE, ent.CONTACTS_TRUTH,
    }
    paths |= {ent.frustum(c) for c in cams} | {ent.camera(c, layer) for c in cams for layer in ent.CAMERA_LAYERS}
    paths |= {ent.imu(i) for i in imus} | {ent.imu_measured(i) for i in imus} | {ent.mounting(i) for i in imus}
    paths |= {ent.total(f) for f in ent.FAMILY_SERIES}
    paths |= {p for f in ent.FAMILY_SERIES for p in ent.family_series_paths(f, tuple(cams))}
    return paths


def test_the_entity_tree_is_the_documented_one(entities, recording):
    logged = set(entities) - {"/__properties"}
    assert logged == expected_entities(recording.rig)  # procedural scenes have no boxes
    n = len(recording.truth.stamps_ns)
    assert len(entities[ent.BODY].rows["positions"]) == n
    assert all(len(p) == sk.NUM_JOINTS for p in entities[ent.BODY].rows["positions"].values())
    assert entities[ent.BODY].static["class_ids"] == [ent.CLASS_IDS["body"]]
    assert "image_from_camera" in entities[ent.frustum("left")].static
    names = entities[ent.residual_series("keypoints", "pixel_px", "left")].static["names"]
    assert names == list(sk.KEYPOINTS)
    # both timelines: the frame index and the stamp
    assert entities[ent.HEADSET].time[10] == int(recording.headset.stamps_ns[10])


def test_the_reprojection_residual_is_the_factors(entities, problem, estimate):
    body = estimate_body(estimate)
    for cam in problem.cameras:
        name = cam.camera.name
        pixel = entities[ent.residual_series("keypoints", "pixel_px", name)]
        det = entities[ent.camera(name, "detections")]
        rep = entities[ent.camera(name, "reprojections")]
        for t in FRAMES:
            batch = BodyBatch(body, *BodyModel.from_q(estimate.q[[t]]))
            lin = linearize_keypoints(
                batch, np.array([t]), cam.pixels[[t]], cam.depth[[t]], cam.confidence[[t]], cam.visible[[t]], cam.camera, KeypointConfig()
            )
            raw_px = np.linalg.norm(lin.raw[0, :, :2], axis=-1)  # NaN where unused
            np.testing.assert_allclose(np.array(pixel.at("scalars", t), dtype=float), raw_px, rtol=1e-9, equal_nan=True)
            used = np.nonzero(lin.meta["used"][0])[0]
            assert len(used) >= 5
            detected = dict(zip(det.at("keypoint_ids", t), det.at("positions", t)))
            reprojected = dict(zip(rep.at("keypoint_ids", t), rep.at("positions", t)))
            for k in used:  # the 2D points differ by the factor's raw residual (float32 positions)
                np.testing.assert_allclose(np.subtract(reprojected[k], detected[k]), lin.raw[0, k, :2], atol=2e-3)


def _flagged(entity, frames) -> set[tuple[int, int]]:
    return {(t, int(k)) for t in frames for k in entity.rows["keypoint_ids"].get(t, [])}


def test_the_simulators_outliers_are_the_ones_flagged(entities, recording):
    n = len(recording.truth.stamps_ns)
    for cam, flags in recording.truth.outliers.items():
        injected = {(int(t), int(k)) for t, k in np.argwhere(flags)}
        assert len(injected) > 50
        assert _flagged(entities[ent.camera(cam, "truth_outliers")], range(n)) == injected
        flagged = _flagged(entities[ent.camera(cam, "outliers")], range(n))
        hits = len(flagged & injected)
        assert hits >= 0.97 * len(injected), f"{cam}: {hits} of {len(injected)} injected outliers flagged"
        assert hits >= 0.97 * len(flagged), f"{cam}: {len(flagged) - hits} of {len(flagged)} flagged are not outliers"


def test_totals_and_calibration(entities, recording, problem, estimate):
    n = len(recording.truth.stamps_ns)
    frames, lins, _ = next(linearize_estimate(problem, estimate))
    costs = residuals_at(lins, frames, problem.rig).costs
    for family, cost in costs.items():  # every family's cost at every frame, as the factors give it
        logged = np.array([entities[ent.total(family)].at("scalars", t)[0] for t in range(n)])
        np.testing.assert_allclose(logged, cost, rtol=1e-12, equal_nan=True, err_msg=family)
    assert np.isfinite(costs["keypoints"]).all() and np.nanmax(costs["keypoints"]) > 0
    for t in FRAMES:  # the truth's calibration: no mounting error, no bone length error
        assert np.allclose(entities[ent.MOUNTING_ERROR].at("scalars", t), 0.0, atol=1e-4)
        assert np.allclose(entities[ent.BONE_LENGTH_ERRORS].at("scalars", t), 0.0)
        np.testing.assert_allclose(entities[ent.BONE_LENGTHS].at("scalars", t), estimate.bone_lengths)
    weights = np.array([entities[ent.CONTACTS_ESTIMATE].at("scalars", t) for t in range(n)])
    truth = recording.truth.contacts
    assert np.mean((weights > 0.5) == truth) > 0.7  # the estimate's inferred contacts mostly agree with the truth's


def test_live_frames_are_logged_as_the_batch_logs_them(tmp_path, entities, recording, problem, estimate):
    frames, lins, weights = next(linearize_estimate(problem, estimate))
    live = tmp_path / "live.rrd"
    sent = range(40, 64)
    with open_viewer(recording.rig, live, config=ViewerConfig(live_flush_frames=7)) as viewer:
        viewer.log_static(recording)
        for t in sent:
            viewer.log_frame(problem, t, estimate_at(estimate, [t]), lins, weights[t], truth=recording.truth)
    back = read_rrd(live)
    paths = [
        (ent.BODY, "positions"),
        (ent.camera("left", "detections"), "positions"),
        (ent.camera("right", "reprojections"), "positions"),
        (ent.camera("left", "errors"), "strips"),
        (ent.imu("l_wrist"), "translation"),
        (ent.residual_series("keypoints", "whitened", "left"), "scalars"),
        (ent.residual_series("smoothness", "joints_deg_s"), "scalars"),
        (ent.total("contact"), "scalars"),
        (ent.total("bone_length_prior"), "scalars"),
        (ent.MOUNTING_ERROR, "scalars"),
        (ent.CONTACTS_ESTIMATE, "scalars"),
    ]
    for path, component in paths:
        got = back[path].rows[component]
        assert sorted(got) == list(sent), path
        for t in sent:
            batch = np.array(entities[path].at(component, t), dtype=float)
            np.testing.assert_allclose(np.array(got[t], dtype=float), batch, equal_nan=True, err_msg=path)


def test_an_rrd_is_written_whole_or_not_at_all(tmp_path, recording):
    path = tmp_path / "view.rrd"
    with pytest.raises(RuntimeError, match="stop"):
        with open_viewer(recording.rig, path) as viewer:
            viewer.log_static(recording)
            raise RuntimeError("stop")
    assert not path.exists() and not list(tmp_path.iterdir())


def test_exactly_one_sink(recording, tmp_path):
    with pytest.raises(ValueError, match="exactly one"):
        open_viewer(recording.rig)
    with pytest.raises(ValueError, match="exactly one"):
        open_viewer(recording.rig, tmp_path / "a.rrd", spawn=True)


def test_imu_axes_show_the_orientation_residual(entities, problem):
    angle = entities[ent.residual_series("imu_orientation", "angle_deg")]
    for imu in problem.imus:
        measured = entities[ent.imu_measured(imu.name)]
        for t in FRAMES:
            x, y, z, w = measured.at("quaternion", t)[0]
            shown = np.rad2deg(2.0 * np.arctan2(np.linalg.norm([x, y, z]), abs(w)))
            assert shown == pytest.approx(angle.at("scalars", t)[imu.index], abs=1e-3)


def test_live_frames_with_changing_bone_lengths(tmp_path, recording, problem, estimate):
    import dataclasses

    path = tmp_path / "lengths.rrd"
    sent = range(100, 112)
    rows = {}
    with open_viewer(recording.rig, path) as viewer:  # all 12 frames in one buffer, 4 runs of equal lengths
        viewer.log_static(recording)
        for t in sent:
            scale = 1.0 + 0.02 * ((t // 3) % 2)
            rows[t] = dataclasses.replace(estimate_at(estimate, [t]), bone_lengths=estimate.bone_lengths * scale)
            viewer.log_frame(problem, t, rows[t])
    body = read_rrd(path)[ent.BODY].rows["positions"]
    assert sorted(body) == list(sent)
    for t in sent:
        kin = estimate_body(rows[t]).forward_kinematics(*BodyModel.from_q(rows[t].q))
        np.testing.assert_allclose(body[t], kin.p_world_joint[0], atol=1e-5)


def test_the_default_blueprint_shows_every_series(rrd, recording):
    import rerun as rr

    reader = rr.chunk.RrdReader(rrd)
    (blueprint,) = reader.blueprints()
    origins = set()
    for chunk in reader.stream(store=blueprint):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith("space_origin"):
                origins |= {o for row in batch.column(name).to_pylist() for o in (row or [])}
    cams = tuple(c.name for c in recording.rig.cameras)
    wanted = {ent.WORLD, ent.TOTAL, *(ent.camera(c) for c in cams), *(ent.mounting(p.name) for p in recording.rig.imus)}
    wanted |= {p for f in ent.FAMILY_SERIES for p in ent.family_series_paths(f, cams)}
    assert wanted <= origins, sorted(wanted - origins)


def test_a_physics_estimate_shows_its_forces_centre_of_mass_and_torques(tmp_path, recording, estimate):
    """The causal physics stage on the truth estimate: its dynamics reach
    the viewer at the estimate's frames (arrows at the soles, 1 mm per N)."""
    from egograph.solvers.physics_causal import CausalPhysicsConfig, apply_causal_physics
    from egograph.viz import write_rrd

    phys = apply_causal_physics(estimate, recording.scene, CausalPhysicsConfig(progress=False)).estimate
    path = tmp_path / "physics.rrd"
    write_rrd(path, recording, phys, ViewerConfig(factors=FACTORS))
    logged = read_rrd(path)
    d, t = phys.dynamics, 117
    arrows = logged[ent.FORCES]
    np.testing.assert_allclose(arrows.at("origins", t), d.contact_points[t], atol=1e-5)
    np.testing.assert_allclose(arrows.at("vectors", t), d.contact_forces[t] * ent.FORCE_SCALE_M_PER_N, atol=1e-5)
    com = np.array(logged[ent.COM].at("positions", t))
    np.testing.assert_allclose(com[0], d.com[t], atol=1e-5)
    assert com[1][2] == pytest.approx(0.0, abs=1e-6) and np.allclose(com[1][:2], d.com[t, :2], atol=1e-5)
    assert logged[ent.ROOT_WRENCH].static["names"] == list(ent.WRENCH_NAMES)
    assert {ent.torque(j) for j in sk.JOINTS[1:]} <= set(logged) and ent.VERTICAL_FORCE in logged
    assert len(logged[ent.FORCES].rows["vectors"]) == len(phys.stamps_ns)
