"""The viewer's one fixed entity tree, its timelines and its annotation classes.

Every path the viewer logs is made here. Timelines: ``frame`` (sequence,
the estimator's frame index: the position in the sorted union of the
camera and headset stamps, :func:`egograph.solvers.problem.build_problem`)
and ``time`` (duration, the frame's stamp [ns] on the recording's clock).
``<cam>``, ``<imu>`` and ``<family>`` are the rig's camera and IMU names and
the factor families (:data:`FAMILY_SERIES`)::

    /                                      AnnotationContext (static): the classes of CLASS_IDS
    /world                                 ViewCoordinates RIGHT_HAND_Z_UP (static); metres
      /world/floor                         LineStrips3D grid on the scene's ground plane (static)
      /world/scene/boxes                   Boxes3D, the scene's boxes (static)
      /world/headset                       Transform3D T_world_head per headset frame (measured;
                                           without a headset stream, the estimate's head frame),
                                           TransformAxes3D (static)
      /world/headset/<cam>                 Transform3D T_head_cam + Pinhole frustum (static;
                                           a pinhole stand-in for the fisheye: bounds, not rays)
      /world/estimate/body                 Points3D, the 24 joints [m], class "body" (skeleton lines)
      /world/estimate/capsules             Capsules3D of the body's collision capsules (optional)
      /world/estimate/feet                 Points3D, each foot's sole centre, green in contact
                                           (the contact weight inferred from the estimate)
      /world/estimate/forces               Arrows3D, a physics estimate's contact force at each sole
                                           point (FORCE_SCALE_M_PER_N: 1 mm per N)
      /world/estimate/com                  Points3D, its centre of mass and the CoM's projection on
                                           the floor
      /world/estimate/imus/<imu>           Transform3D T_world_imu of the estimate (segment point,
                                           R_world_seg R_seg_imu), TransformAxes3D (static)
      /world/estimate/imus/<imu>/measured  Transform3D: the measured orientation, heading removed,
                                           relative to the estimate's (identity = no residual)
      /world/truth/keypoints               Points3D, the 15 true keypoints, class "truth"
      /world/prior/keypoints               Points3D, the 15 keypoints of the learned prior's
                                           prediction alone, placed at the headset, class
                                           "prior" (when the factors' learned prior is enabled)
      /world/truth/feet                    Points3D, the true ankles, green in contact
    /cameras/<cam>/image                   Boxes2D, the image rectangle [px] (static)
    /cameras/<cam>/detections              Points2D, reported keypoints [px], coloured by confidence
                                           (red 0 -> green 1), class "detection"
    /cameras/<cam>/reprojections           Points2D, the estimate's keypoints projected [px]
                                           (those in front of the camera), class "reprojection"
    /cameras/<cam>/errors                  LineStrips2D, detection -> reprojection, keypoints in use
    /cameras/<cam>/outliers                Points2D at the detection: measurements the robust
                                           kernel down-weighted (weight < ViewerConfig.outlier_weight)
    /cameras/<cam>/truth_outliers          Points2D at the detection: the simulator's outlier and
                                           false-detection flags (/truth)
    /residuals/total/<family>              Scalars: cost 0.5 |r|^2 of the family per frame
    /residuals/<family>/<series>           Scalars, one column per sensor, keypoint or joint
                                           (FAMILY_SERIES; keypoints: /residuals/keypoints/<cam>/<series>)
    /residuals/physics/root_wrench         Scalars fx, fy, fz [N], mx, my, mz [N m]: a physics
                                           estimate's residual root wrench (the physics stage's
                                           residual, beside the factor families')
    /physics/torques/<joint>               Scalars x, y, z: its joint torques [N m] (segment frame)
    /physics/vertical_force_n              Scalars: the sum of its contact forces' vertical parts [N]
    /calibration/mounting_deg/<imu>        Scalars x, y, z: rotation vector of R_seg_imu [deg]
    /calibration/heading_deg               Scalars per IMU: heading offset [deg]
    /calibration/mounting_error_deg        Scalars per IMU: angle between estimated and true
                                           mounting [deg] (truth only)
    /calibration/bone_lengths_m            Scalars per bone [m]
    /calibration/bone_length_errors_m      Scalars per bone: estimate - truth [m] (truth only)
    /contacts/estimate                     Scalars left, right: contact weight in [0, 1]
    /contacts/truth                        Scalars left, right: 0 or 1 (truth only)

Residual series (``whitened`` is the norm of a factor's residual rows as the
solver sees them, robust kernel applied, so ``cost = 0.5 whitened^2``; the
others are the raw residual in the unit their name ends with). A factor of
several frames counts at its last frame (contact: t of (t-1, t)) or its
middle one (smoothness); families without frames (bone-length priors,
calibration prior) hold their one value at every frame.
"""

from __future__ import annotations

from egograph.body import skeleton as sk
from egograph.solvers import graph

FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"

WORLD = "/world"
FLOOR = "/world/floor"
SCENE_BOXES = "/world/scene/boxes"
HEADSET = "/world/headset"
BODY = "/world/estimate/body"
CAPSULES = "/world/estimate/capsules"
FEET = "/world/estimate/feet"
TRUTH_KEYPOINTS = "/world/truth/keypoints"
PRIOR_KEYPOINTS = "/world/prior/keypoints"
TRUTH_FEET = "/world/truth/feet"
FORCES = "/world/estimate/forces"
COM = "/world/estimate/com"
ROOT_WRENCH = "/residuals/physics/root_wrench"
VERTICAL_FORCE = "/physics/vertical_force_n"
TORQUES = "/physics/torques"
FORCE_SCALE_M_PER_N = 0.001
"""Length of a contact force's arrow per newton [m]."""
WRENCH_NAMES = ("fx", "fy", "fz", "mx", "my", "mz")
CAMERAS = "/cameras"
RESIDUALS = "/residuals"
TOTAL = "/residuals/total"
CALIBRATION = "/calibration"
HEADING = "/calibration/heading_deg"
MOUNTING_ERROR = "/calibration/mounting_error_deg"
BONE_LENGTHS = "/calibration/bone_lengths_m"
BONE_LENGTH_ERRORS = "/calibration/bone_length_errors_m"
CONTACTS_ESTIMATE = "/contacts/estimate"
CONTACTS_TRUTH = "/contacts/truth"

CAMERA_LAYERS = ("image", "detections", "reprojections", "errors", "outliers", "truth_outliers")
"""The children of ``/cameras/<cam>``."""

FEET_NAMES = ("left", "right")


def frustum(camera: str) -> str:
    return f"{HEADSET}/{camera}"


def camera(camera: str, layer: str | None = None) -> str:
    """``/cameras/<camera>`` or one of its :data:`CAMERA_LAYERS`."""
    if layer is None:
        return f"{CAMERAS}/{camera}"
    if layer not in CAMERA_LAYERS:
        raise ValueError(f"unknown camera layer {layer!r}; use one of {CAMERA_LAYERS}")
    return f"{CAMERAS}/{camera}/{layer}"


def imu(name: str) -> str:
    return f"/world/estimate/imus/{name}"


def imu_measured(name: str) -> str:
    return f"{imu(name)}/measured"


def mounting(name: str) -> str:
    return f"{CALIBRATION}/mounting_deg/{name}"


def torque(joint: str) -> str:
    return f"{TORQUES}/{joint}"


def total(family: str) -> str:
    return f"{TOTAL}/{family}"


FAMILY_SERIES: dict[str, tuple[str, ...]] = {f.name: f.series for f in graph.FAMILIES}
"""The residual series of each factor family, under ``/residuals/<family>``
(per camera for keypoints), from the registry
(:attr:`egograph.solvers.graph.Family.series`). Columns: keypoints per keypoint; imu_orientation,
imu_acceleration (the error's norm, counted at the middle frame) and
calibration_prior and mounting_twist per IMU; bone_length_prior per bone; bone_symmetry per
left/right pair; joint_limits per limited joint; posture per twisted joint
(twist) and per hinge (hinge plane); floor_clearance, contact per foot
(penetration: the deepest sole point; velocity: the mean sole-point speed;
height: the soft-lowest sole height); smoothness: root rotation, root
position, then per joint (the change of velocity between the two
intervals); the rest one column. A family not in
this table gets ``whitened`` only."""


def residual_series(family: str, series: str, camera_name: str | None = None) -> str:
    """``/residuals/<family>/<series>``, or ``/residuals/keypoints/<cam>/<series>``."""
    if family == graph.KEYPOINTS.name:
        if camera_name is None:
            raise ValueError("keypoint residual series are per camera")
        return f"{RESIDUALS}/keypoints/{camera_name}/{series}"
    return f"{RESIDUALS}/{family}/{series}"


def family_series_paths(family: str, cameras: tuple[str, ...]) -> tuple[str, ...]:
    """Every series path of ``family`` for a rig with ``cameras``."""
    names = FAMILY_SERIES.get(family, ("whitened",))
    if family == graph.KEYPOINTS.name:
        return tuple(residual_series(family, s, c) for c in cameras for s in names)
    return tuple(residual_series(family, s) for s in names)


# ------------------------------------------------------------------ annotation classes

CLASS_IDS = {"body": 0, "detection": 1, "reprojection": 2, "truth": 3, "prior": 4}
"""Annotation classes: the estimate's 24-joint body, and the 15 keypoints as
detected, as reprojected from the estimate and as true."""

CLASS_COLORS = {"body": (70, 130, 230), "detection": (255, 170, 40), "reprojection": (70, 130, 230), "truth": (160, 160, 160),
                "prior": (60, 200, 120)}  # fmt: skip

BODY_CONNECTIONS: tuple[tuple[int, int], ...] = tuple((sk.PARENTS[j], j) for j in range(1, sk.NUM_JOINTS))
"""Joint index pairs (parent, child) of the body skeleton."""


def _keypoint_connections() -> tuple[tuple[int, int], ...]:
    """Keypoint index pairs: each keypoint to its nearest ancestor keypoint."""
    index = {j: k for k, j in enumerate(sk.KEYPOINT_JOINTS)}
    pairs = []
    for k, j in enumerate(sk.KEYPOINT_JOINTS):
        p = sk.PARENTS[j]
        while p >= 0 and p not in index:
            p = sk.PARENTS[p]
        if p >= 0:
            pairs.append((index[p], k))
    return tuple(pairs)


KEYPOINT_CONNECTIONS = _keypoint_connections()
"""Keypoint index pairs (in :data:`skeleton.KEYPOINTS` order) of the 15-keypoint skeleton."""
