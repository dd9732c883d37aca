import numpy as np
import pytest
import yaml

from conftest import PROFILE, require
from egograph import lie
from egograph.body import geometry as geo
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel

SEG = sk.SEGMENT_INDEX
rng = np.random.default_rng(7)


# ------------------------------------------------------------------ axes and capsules


@pytest.mark.parametrize("height", [1.5, 1.75, 1.9])
def test_body_scale_and_end_axes(height):
    offsets = sk.template_offsets(height)
    s = height / sk.TEMPLATE_HEIGHT
    assert geo.body_scale(offsets) == pytest.approx(s)
    axes = geo.segment_axes(offsets)
    for seg, child in sk.PRIMARY_CHILD.items():
        np.testing.assert_array_equal(axes[seg], offsets[child])
    assert np.linalg.norm(axes[SEG["head"]]) == pytest.approx(sk.HEAD_TOP_ABOVE_HEAD_JOINT * s)
    assert axes[SEG["l_toes"]][2] == 0 and axes[SEG["l_toes"]][0] > 0
    assert axes[SEG["r_fingers"]][2] < 0


def test_capsule_radii_defaults_match_the_profile():
    profile = yaml.safe_load(require(PROFILE).read_text())
    for group, radius in profile["detections"]["capsule_radius"].items():
        assert geo.DEFAULT_CAPSULE_RADII[group] == radius


def test_body_capsules():
    body = BodyModel.template()
    caps = geo.body_capsules(body, {"thigh": 0.1})
    assert [c.segment for c in caps] == [SEG[n] for n in geo.CAPSULE_SEGMENTS]
    radius = {sk.SEGMENTS[c.segment]: c.radius for c in caps}
    assert radius["l_thigh"] == 0.1 and radius["pelvis"] == 0.15 and radius["r_hand"] == 0.04
    axes = geo.segment_axes(body.offsets)
    for c in caps:  # endpoints on the long axis, within the segment
        for p in (c.p0, c.p1):
            assert np.linalg.norm(np.cross(p, axes[c.segment])) < 1e-12
            assert -1e-12 <= p @ axes[c.segment] / (axes[c.segment] @ axes[c.segment]) <= 1 + 1e-12
    chest = caps[list(geo.CAPSULE_SEGMENTS).index("upper_chest")]
    top = chest.p1 + chest.radius * axes[chest.segment] / np.linalg.norm(axes[chest.segment])
    np.testing.assert_allclose(top, body.offsets[sk.JOINT_INDEX["neck"]])  # cap ends at the neck
    head = caps[list(geo.CAPSULE_SEGMENTS).index("head")]
    np.testing.assert_allclose(head.p0, head.p1)  # 0.2 m head, 0.1 m radius: a sphere on the axis
    with pytest.raises(ValueError, match="unknown"):
        geo.body_capsules(body, {"tail": 0.1})
    with pytest.raises(AttributeError):
        chest.radius = 1.0  # frozen
    with pytest.raises(ValueError):
        chest.p0[0] = 1.0  # read-only


def test_world_capsules_follow_kinematics():
    body = BodyModel.template()
    caps = geo.body_capsules(body)
    n = 3
    T = lie.make_pose(lie.so3_exp(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)))
    R_local = lie.so3_exp(rng.normal(size=(n, sk.NUM_BONES, 3)) * 0.5)
    kin = body.forward_kinematics(T, R_local)
    a, b, radii = geo.world_capsules(caps, kin)
    assert a.shape == b.shape == (n, len(caps), 3)
    for k, c in enumerate(caps):
        R, o = kin.R_world_seg[:, c.segment], kin.p_world_joint[:, c.segment]
        np.testing.assert_allclose(a[:, k], o + R @ c.p0)
        np.testing.assert_allclose(b[:, k], o + R @ c.p1)
        assert radii[k] == c.radius


def test_adjacent_exclusion():
    caps = geo.body_capsules(BodyModel.template())
    ex = geo.adjacent_exclusion(caps, sk.KEYPOINT_JOINTS)
    assert ex.shape == (len(sk.KEYPOINTS), len(caps))
    names = list(geo.CAPSULE_SEGMENTS)
    excluded = {kp: {names[c] for c in np.flatnonzero(ex[i])} for i, kp in enumerate(sk.KEYPOINTS)}
    assert excluded["l_elbow"] == {"l_upper_arm", "l_forearm"}
    assert excluded["r_knee"] == {"r_thigh", "r_shank"}
    assert excluded["l_hip"] == {"pelvis", "l_thigh"}
    assert excluded["l_ankle"] == {"l_shank"}
    assert excluded["head"] == {"head"}


def test_rest_keypoints_lie_only_in_adjacent_capsules_except_torso():
    body = BodyModel.template()
    caps = geo.body_capsules(body)
    a, b, radii = (np.stack([c.p0 for c in caps]), np.stack([c.p1 for c in caps]), np.array([c.radius for c in caps]))
    p = body.rest_joint_positions()
    a, b = a + p[[c.segment for c in caps]], b + p[[c.segment for c in caps]]
    kp = p[sk.KEYPOINT_JOINTS]
    inside = geo.point_capsule_signed_distance(kp[:, None], a[None], b[None], radii) < -1e-9
    inside &= ~geo.adjacent_exclusion(caps, sk.KEYPOINT_JOINTS)
    offenders = {sk.KEYPOINTS[i] for i in np.flatnonzero(inside.any(axis=1))}
    assert offenders <= {"pelvis"}  # inside the lower spine's capsule; a torso keypoint, labelled visible anyway


# ------------------------------------------------------------------ feet


@pytest.mark.parametrize("height", [1.6, 1.75, 1.85])
def test_foot_soles_touch_the_floor_in_the_rest_pose(height):
    body = BodyModel.template(height)
    left, right = geo.foot_geometry(body)
    root = geo.rest_pose_root_height(body)
    p = body.rest_joint_positions() + np.array([0, 0, root])
    for foot, side in ((left, 1), (right, -1)):
        assert sk.SEGMENTS[foot.segment] == ("l_foot" if side > 0 else "r_foot")
        assert foot.sole_points.shape == (4, 3)
        world = p[foot.segment] + foot.sole_points  # foot frame is world-aligned at rest
        np.testing.assert_allclose(world[:, 2], 0.0, atol=1e-12)
        heel, medial, lateral, toe = foot.sole_points
        ball = body.offsets[sk.JOINT_INDEX[sk.SEGMENTS[foot.segment][:2] + "foot"]]
        assert heel[0] < 0 < medial[0] == lateral[0] < toe[0]
        assert side * lateral[1] > side * medial[1]  # medial towards the body's midline
        assert p[foot.segment][2] + ball[2] > 0  # the ball joint is above the floor
        lo, hi = foot.box_center - foot.box_half_extents, foot.box_center + foot.box_half_extents
        for q in np.vstack([foot.sole_points, np.zeros(3)]):
            assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
        length = toe[0] - heel[0]
        assert 0.13 < length / height < 0.16
    if height == sk.TEMPLATE_HEIGHT:
        assert root == pytest.approx(sk.TEMPLATE_PELVIS_HEIGHT)
        assert body.height == pytest.approx(sk.TEMPLATE_HEIGHT, abs=0.005)


# ------------------------------------------------------------------ point-capsule distance


SAMPLES = 1001


def _brute_segment_capsule_distance(o, t, a, b, r, samples=SAMPLES):
    """Min signed distance over points sampled along o-t (open: ends nudged in)."""
    s = np.linspace(1e-9, 1 - 1e-9, samples)
    pts = o[..., None, :] + s[:, None] * (t - o)[..., None, :]
    return geo.point_capsule_signed_distance(pts, a[..., None, :], b[..., None, :], np.asarray(r)[..., None]).min(axis=-1)


def test_point_capsule_signed_distance_cases():
    a, b = np.array([0.0, 0, 0]), np.array([0.0, 0, 1])
    pts = np.array([[0.3, 0, 0.5], [0, 0, 0.5], [0, 0, 1.5], [0, 0.4, -0.3], [0.1, 0, 1.0]])
    expected = np.array([0.1, -0.2, 0.3, 0.3, -0.1])
    np.testing.assert_allclose(geo.point_capsule_signed_distance(pts, a, b, 0.2), expected, atol=1e-15)
    # sphere
    np.testing.assert_allclose(geo.point_capsule_signed_distance(pts, a, a, 0.2), np.linalg.norm(pts, axis=-1) - 0.2)
    # broadcasting: (N, 1, 3) points against (C, 3) capsules with (C,) radii
    A, B, R = rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), rng.uniform(0.1, 0.3, 4)
    P = rng.normal(size=(6, 1, 3))
    d = geo.point_capsule_signed_distance(P, A, B, R)
    assert d.shape == (6, 4)
    s = np.linspace(0, 1, 20001)
    axis_pts = A[:, None] + s[:, None] * (B - A)[:, None]  # (4, S, 3)
    brute = np.linalg.norm(P[:, :, None] - axis_pts[None], axis=-1).min(axis=-1) - R
    np.testing.assert_allclose(d, brute, atol=1e-4)


# ------------------------------------------------------------------ ray tests


def _random_scene(n, p, c):
    origins = rng.uniform(-1, 1, size=(n, 3))
    targets = rng.uniform(-1, 1, size=(n, p, 3))
    a = rng.uniform(-1, 1, size=(n, c, 3))
    b = a + rng.normal(size=(n, c, 3)) * 0.5
    b[:, 0] = a[:, 0]  # spheres
    b[:, 1] = a[:, 1] + (targets[:, 0] - origins) * 0.3  # parallel to ray 0
    radii = rng.uniform(0.05, 0.4, size=c)
    return origins, targets, a, b, radii


def test_segment_capsule_distance_against_sampling():
    o, t, a, b, r = _random_scene(200, 4, 5)
    exact = np.sqrt(geo._segment_segment_sq_distance(o[:, None, None], t[:, :, None], a[:, None], b[:, None]))
    brute = _brute_segment_capsule_distance(o[:, None, None], t[:, :, None], a[:, None], b[:, None], r)
    step = np.linalg.norm(t - o[:, None], axis=-1)[..., None] / (SAMPLES - 1)
    assert np.all(brute + r >= exact - 1e-12)  # sampled points are never closer than the exact minimum
    assert np.all(brute + r <= exact + step)  # and the samples get within one step of it


def test_ray_hits_capsules_against_sampling():
    n, p, c = 200, 5, 6
    o, t, a, b, r = _random_scene(n, p, c)
    exclude = rng.random((p, c)) < 0.2
    hits = geo.ray_hits_capsules(o, t, a, b, r, exclude)
    assert hits.shape == (n, p) and hits.dtype == bool
    brute_d = _brute_segment_capsule_distance(o[:, None, None], t[:, :, None], a[:, None], b[:, None], r)  # (n, p, c)
    step = np.linalg.norm(t - o[:, None], axis=-1)[..., None] / (SAMPLES - 1)
    clear = np.all((np.abs(brute_d) > step) | exclude, axis=-1)  # no capsule within sampling error of the surface
    brute_hits = np.any((brute_d < 0) & ~exclude, axis=-1)
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(hits[clear], brute_hits[clear])
    assert 0.1 < brute_hits.mean() < 0.9  # the scene is neither empty nor full
    # no exclusion = all false mask; leading axes beyond one
    np.testing.assert_array_equal(
        geo.ray_hits_capsules(o, t, a, b, r), geo.ray_hits_capsules(o, t, a, b, r, np.zeros((p, c), bool))
    )
    two = geo.ray_hits_capsules(o.reshape(10, 20, 3), t.reshape(10, 20, p, 3), a.reshape(10, 20, c, 3),
                                b.reshape(10, 20, c, 3), r, exclude)
    np.testing.assert_array_equal(two.reshape(n, p), hits)


def _hit(o, t, a, b, r, exclude=None):
    return bool(geo.ray_hits_capsules(np.array(o, float), np.array([t], float), np.array([a], float),
                                      np.array([b], float), np.array([r]), exclude)[0])


@pytest.mark.parametrize("a, b", [((0, 0, 0), (0, 0, 1)), ((0, 0, 0.5), (0, 0, 0.5))], ids=["capsule", "sphere"])
def test_ray_edge_cases(a, b):
    r, eps = 0.2, 1e-9
    z = 0.5
    # tangent to the cylinder / sphere: grazing does not hit, a hair inside does
    assert not _hit((-1, r, z), (1, r, z), a, b, r)
    assert _hit((-1, r - eps, z), (1, r - eps, z), a, b, r)
    assert not _hit((-1, r + eps, z), (1, r + eps, z), a, b, r)
    # target inside the capsule: hit unless excluded; stops short: no hit
    assert _hit((-1, 0, z), (0.05, 0, z), a, b, r)
    assert not _hit((-1, 0, z), (0.05, 0, z), a, b, r, exclude=np.array([[True]]))
    assert not _hit((-1, 0, z), (-r - eps, 0, z), a, b, r)
    # along the axis, from outside through the cap
    assert _hit((0, 0, 3), (0, 0, -3), a, b, r)
    assert not _hit((0, 0, 3), (0, 0, b[2] + r + eps), a, b, r)
    assert _hit((0, 0, 3), (0, 0, b[2] + r - eps), a, b, r)
    # a zero-length ray (origin == target) hits only the capsules containing it
    assert _hit((0.1, 0, z), (0.1, 0, z), a, b, r)
    assert not _hit((0.3, 0, z), (0.3, 0, z), a, b, r)


def test_ray_tangent_to_hemispherical_cap():
    r, eps = 0.25, 1e-9  # 1 + r and r * r are exact in binary
    a, b = (0, 0, 0), (0, 0, 1)
    # passes above the top cap, tangent to it at its pole
    assert not _hit((-1, 0, 1 + r), (1, 0, 1 + r), a, b, r)
    assert _hit((-1, 0, 1 + r - eps), (1, 0, 1 + r - eps), a, b, r)
    # oblique tangent to the cap sphere, outside the cylinder's slab
    d = np.array([1.0, 0, 1.0]) / np.sqrt(2)
    n = np.array([-1.0, 0, 1.0]) / np.sqrt(2)
    c = np.array(b, float)
    for offset, expected in ((r + eps, False), (r - eps, True)):
        p = c + offset * n
        assert _hit(p - d, p + d, a, b, r) is expected
