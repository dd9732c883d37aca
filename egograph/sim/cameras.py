"""What the downward fisheye cameras see: visibility classes and detections.

::

    p_world_kp --T_cam_world--> p_cam_kp --cv2.fisheye--> uv   (all frames, one call)
        |                                                  |
        +-- segment camera -> keypoint vs body capsules    +-- in image?
                             |                              |
                        OCCLUDED <------ inside, hit ------+----> VISIBLE
                                                      outside / behind -> OUTSIDE

Image bounds: OpenCV pixel centres are integers, so the image spans
``[-0.5, width - 0.5] x [-0.5, height - 0.5]`` [px]; a projection inside it
(in front of the camera, within the model's valid angle) is *inside*.

Occlusion: the open segment from the camera centre to the keypoint hits a
body capsule (placed on the mocap skeleton's own joints, the profile's radii:
torso, head, upper arms, forearms, thighs, shanks; hands do not occlude)
other than the two segments adjacent to the keypoint's joint
(:func:`egograph.body.geometry.adjacent_exclusion`). Torso keypoints
(``DetectionProfile.torso_keypoints``) are labelled VISIBLE whenever inside,
even if occluded: the profile's rule, recorded as such in the truth too.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from egograph import camera as cam
from egograph import lie
from egograph.body import geometry
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel, Kinematics
from egograph.recording import OCCLUDED, OUTSIDE, VISIBLE, FisheyeCamera
from egograph.sim.profile import CalibrationErrorProfile, DetectionProfile

PIXEL_CENTRE_MARGIN = 0.5
"""The image extends half a pixel beyond the outermost pixel centres [px]."""


@dataclass(frozen=True)
class Occluders:
    """Body capsules in the world for every frame.

    Attributes:
        a, b: (T, C, 3) capsule axis endpoints [m], world.
        radii: (C,) [m].
        exclude: (K, C) bool, capsule c never occludes keypoint k.
    """

    a: np.ndarray
    b: np.ndarray
    radii: np.ndarray
    exclude: np.ndarray


@dataclass(frozen=True)
class CameraView:
    """Keypoints as one camera sees them, all frames (truth geometry).

    Attributes:
        uv: (T, K, 2) true projection [px], NaN where not in front.
        in_front: (T, K) bool, in front and within the valid angle.
        range_m: (T, K) distance [m] from the camera centre.
        visibility: (T, K) int8 class (VISIBLE, OCCLUDED, OUTSIDE).
    """

    uv: np.ndarray
    in_front: np.ndarray
    range_m: np.ndarray
    visibility: np.ndarray


@dataclass(frozen=True)
class Detections:
    """One camera's simulated detector output and its truth flags, (T, K) each."""

    pixels: np.ndarray
    depth: np.ndarray
    confidence: np.ndarray
    visible: np.ndarray
    outlier: np.ndarray
    frame_reported: np.ndarray
    """(T,) the frames the camera reported at all; the (T, K) arrays cover every frame."""


def body_occluders(
    body: BodyModel, kin: Kinematics, radii: dict[str, float], keypoint_joints: np.ndarray
) -> Occluders:
    """Capsules of the radius groups in ``radii`` on ``body`` posed by ``kin``.

    ``body`` and ``kin`` are the skeleton-exact body of retargeting and its
    canonical frames, so the capsules lie on the mocap skeleton's joints.
    """
    capsules = tuple(
        c for c in geometry.body_capsules(body, radii)
        if geometry.CAPSULE_SEGMENTS[sk.SEGMENTS[c.segment]][0] in radii
    )
    a, b, r = geometry.world_capsules(capsules, kin)
    return Occluders(a, b, r, geometry.adjacent_exclusion(capsules, keypoint_joints))


def true_camera(rng: np.random.Generator, nominal: FisheyeCamera, error: CalibrationErrorProfile) -> FisheyeCamera:
    """The camera as it really is, ``error`` away from its ``nominal``
    calibration: centre moved N(0, translation_sigma) per axis, rotated by
    N(0, rotation_sigma_deg) about a random axis of its own frame, fx and fy
    scaled by 1 + N(0, focal_sigma_rel), cx and cy moved N(0,
    principal_point_sigma). The nominal camera itself when ``error`` is none."""
    if error == CalibrationErrorProfile():
        return nominal
    axis = rng.normal(size=3)
    R = lie.so3_exp(axis / np.linalg.norm(axis) * rng.normal(0.0, np.radians(error.rotation_sigma_deg)))
    T = nominal.T_head_cam.copy()
    T[:3, :3] = T[:3, :3] @ R
    T[:3, 3] += rng.normal(0.0, error.translation_sigma, 3)
    K = nominal.K.copy()
    K[[0, 1], [0, 1]] *= 1.0 + rng.normal(0.0, error.focal_sigma_rel, 2)
    K[[0, 1], [2, 2]] += rng.normal(0.0, error.principal_point_sigma, 2)
    return dataclasses.replace(nominal, K=K, T_head_cam=T)


def image_bounds(camera: FisheyeCamera) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (2,) pixel bounds [px] of the image (module docstring)."""
    lo = np.full(2, -PIXEL_CENTRE_MARGIN)
    hi = np.array([camera.width, camera.height], dtype=float) - PIXEL_CENTRE_MARGIN
    return lo, hi


def view_keypoints(
    camera: FisheyeCamera,
    T_world_head: np.ndarray,
    p_world_kp: np.ndarray,
    occluders: Occluders,
    always_visible: np.ndarray,
) -> CameraView:
    """Project (T, K, 3) world keypoints into ``camera`` on the head poses
    (T, 4, 4) and classify them; ``always_visible`` (K,) marks torso keypoints."""
    T_world_cam = T_world_head @ camera.T_head_cam
    R, t = T_world_cam[:, :3, :3], T_world_cam[:, :3, 3]
    p_cam = np.einsum("tji,tkj->tki", R, p_world_kp - t[:, None])
    uv, in_front = cam.project_opencv(camera.K, camera.D, p_cam)
    lo, hi = image_bounds(camera)
    with np.errstate(invalid="ignore"):
        inside = in_front & np.all((uv >= lo) & (uv <= hi), axis=-1)
    hit = geometry.ray_hits_capsules(t, p_world_kp, occluders.a, occluders.b, occluders.radii, occluders.exclude)
    visibility = np.full(inside.shape, OUTSIDE, dtype=np.int8)
    visibility[inside] = VISIBLE
    visibility[inside & hit & ~always_visible] = OCCLUDED
    return CameraView(uv, in_front, np.linalg.norm(p_cam, axis=-1), visibility)


def detect(
    rng: np.random.Generator, view: CameraView, camera: FisheyeCamera, model: DetectionProfile, frame_time_s: float
) -> Detections:
    """Simulate the detector on one camera's view (the profile's ``detections``).

    * VISIBLE: true pixel + N(0, pixel_sigma) per axis, depth = range +
      N(0, max(depth_sigma_rel * range, depth_sigma_min)), confidence
      U(confidence_visible), flagged visible; with probability outlier_rate
      instead a pixel uniform over the image and a depth U(outlier_depth_range)
      (confidence as a visible one: the detector does not know).
    * OCCLUDED or OUTSIDE but in front of the camera: with probability
      false_visible_rate reported anyway, at the true projection moved
      false_visible_error_px in a uniformly random direction and clipped to
      the image, depth as a visible one, confidence U(false_visible_confidence),
      flagged visible.
    * otherwise not reported: NaN pixel and depth, confidence 0, not visible.
    * a noisy depth at or below zero is not reported (NaN), as a range
      sensor reports none behind its lens; the pixel stays.

    Noisy pixels of visible keypoints near the border are not clipped, so
    the pixel noise stays unbiased. The realistic detector's terms
    (:class:`~egograph.sim.profile.DetectionProfile`): the unit pixel and
    depth noise Student-t with ``pixel_noise_dof`` (times
    ``sqrt((dof - 2) / dof)``, unit variance) and AR(1) in time,
    ``e_t = a e_{t-1} + sqrt(1 - a^2) w_t`` with ``a = exp(-frame_time_s /
    noise_correlation_s)``; a share ``confidence_overlap`` of false
    detections with a true one's confidence; a share ``frame_drop_rate`` of
    frames not reported at all (``Detections.frame_reported``).

    Every random draw is made for all (T, K) entries in a fixed order, so
    the stream depends only on ``rng`` and the shapes.
    """
    shape = view.visibility.shape
    lo, hi = image_bounds(camera)
    pixel_noise = _unit_noise(rng, shape + (2,), model, frame_time_s) * model.pixel_sigma
    depth_noise = _unit_noise(rng, shape, model, frame_time_s)
    confidence = rng.uniform(*model.confidence_visible, shape)
    outlier_draw = rng.random(shape)
    outlier_uv = rng.uniform(lo, hi, shape + (2,))
    outlier_depth = rng.uniform(*model.outlier_depth_range, shape)
    false_draw = rng.random(shape)
    direction = rng.uniform(0.0, 2.0 * np.pi, shape)
    false_confidence = rng.uniform(*model.false_visible_confidence, shape)

    visible = view.visibility == VISIBLE
    outlier = visible & (outlier_draw < model.outlier_rate)
    false_visible = ~visible & view.in_front & (false_draw < model.false_visible_rate)
    reported = visible | false_visible

    sigma = np.maximum(model.depth_sigma_rel * view.range_m, model.depth_sigma_min)
    depth = view.range_m + sigma * depth_noise
    offset = model.false_visible_error_px * np.stack([np.cos(direction), np.sin(direction)], axis=-1)
    pixels = np.where(false_visible[..., None], np.clip(view.uv + offset, lo, hi), view.uv + pixel_noise)
    pixels = np.where(outlier[..., None], outlier_uv, pixels)
    depth = np.where(outlier, outlier_depth, depth)
    # drawn after the others, so a profile without them simulates as before
    overlap = rng.random(shape) < model.confidence_overlap
    confidence = np.where(false_visible & ~overlap, false_confidence, confidence)
    frame_reported = rng.random(shape[0]) >= model.frame_drop_rate

    pixels[~reported] = np.nan
    depth[~reported | ~(depth > 0)] = np.nan  # a range sensor reports no range at or behind its lens
    confidence[~reported] = 0.0
    return Detections(pixels, depth, confidence, reported, outlier | false_visible, frame_reported)


def _unit_noise(rng: np.random.Generator, shape: tuple[int, ...], model: DetectionProfile, frame_time_s: float) -> np.ndarray:
    """Unit-variance noise over frames (axis 0): Gaussian, or Student-t with
    ``model.pixel_noise_dof``, AR(1) in time when ``model.noise_correlation_s``
    is set (:func:`detect`)."""
    if model.pixel_noise_dof is None:
        w = rng.normal(0.0, 1.0, shape)
    else:
        dof = model.pixel_noise_dof
        w = rng.standard_t(dof, shape) * np.sqrt((dof - 2.0) / dof)
    if model.noise_correlation_s > 0:
        a = np.exp(-frame_time_s / model.noise_correlation_s)
        w[1:] *= np.sqrt(1.0 - a * a)  # w[0] unscaled: the first frame is stationary already
        for t in range(1, len(w)):  # a loop, not scipy.signal.lfilter: that import costs every worker 24 MB
            w[t] += a * w[t - 1]
    return w
