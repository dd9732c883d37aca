"""Typed streams of a recording: what a device reports, what egograph
estimates, and ground truth kept apart.

Everything here is a plain frozen dataclass of numpy arrays with documented
shapes, units and frames. Stamps are int64 nanoseconds on the recording's
clock; frame indices are positions in these arrays, never computed from
floats. Quaternions are (w, x, y, z). World frame: x, y horizontal, z up,
metres, floor at z = 0 unless the scene says otherwise.

Readers (:mod:`egograph.io`) build these; solvers consume them; nothing here
does I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SCHEMA_VERSION = 1
"""Version of the recording schema (MCAP channels and these types)."""

# Visibility classes of a keypoint in one camera (truth and evaluation).
VISIBLE, OCCLUDED, OUTSIDE = 0, 1, 2
VISIBILITY_NAMES = ("visible", "occluded", "outside")


@dataclass(frozen=True)
class FisheyeCamera:
    """One OpenCV-fisheye camera of the rig, nominal calibration.

    Attributes:
        name: camera id ("left", "right").
        width, height: image size [px].
        K: (3, 3) intrinsic matrix [px].
        D: (4,) fisheye distortion k1..k4.
        T_head_cam: (4, 4) camera pose in the head frame; the camera's optical
            frame is OpenCV's (x right, y down, z along the optical axis).
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    T_head_cam: np.ndarray


@dataclass(frozen=True)
class ImuPlacement:
    """Nominal placement of an IMU, as the device reports it.

    Attributes:
        name: sensor id ("l_wrist").
        segment: body segment it is strapped to (see body.skeleton.SEGMENTS).
        along: position along the segment's long axis, 0 at the proximal joint
            and 1 at the distal joint.
    """

    name: str
    segment: str
    along: float


@dataclass(frozen=True)
class Rig:
    """Nominal device calibration: cameras in the head frame and IMU placement."""

    cameras: tuple[FisheyeCamera, ...]
    imus: tuple[ImuPlacement, ...]
    keypoint_names: tuple[str, ...]

    def camera(self, name: str) -> FisheyeCamera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"rig has no camera {name!r} (has {[c.name for c in self.cameras]})")


@dataclass(frozen=True)
class HeadsetStream:
    """Head pose from the headset's tracker (VSLAM).

    Attributes:
        stamps_ns: (N,) int64.
        p_world_head: (N, 3) head-frame origin [m] in the world.
        q_world_head: (N, 4) head orientation (w, x, y, z), head to world.
    """

    stamps_ns: np.ndarray
    p_world_head: np.ndarray
    q_world_head: np.ndarray


@dataclass(frozen=True)
class KeypointStream:
    """2D keypoint detections of one camera, K keypoints per frame.

    Attributes:
        camera: camera name in the rig.
        stamps_ns: (N,) int64.
        pixels: (N, K, 2) detected pixel (u, v) [px]; NaN where not reported.
        depth: (N, K) distance [m] from the camera centre to the keypoint
            (range along the ray, the natural depth of a fisheye); NaN where
            not reported.
        confidence: (N, K) detector confidence in [0, 1]; 0 where not reported.
        visible: (N, K) bool, the detector's own visible flag.
    """

    camera: str
    stamps_ns: np.ndarray
    pixels: np.ndarray
    depth: np.ndarray
    confidence: np.ndarray
    visible: np.ndarray


@dataclass(frozen=True)
class ImuStream:
    """Samples of one IMU, in its own sensor frame.

    Attributes:
        name: sensor id, as in the rig's placement.
        stamps_ns: (N,) int64.
        q_world_sensor: (N, 4) orientation (w, x, y, z), sensor to world, as
            the sensor's fusion reports it (with its heading error).
        specific_force: (N, 3) [m/s^2], gravity included (at rest: +9.81 up).
        angular_velocity: (N, 3) [rad/s].
    """

    name: str
    stamps_ns: np.ndarray
    q_world_sensor: np.ndarray
    specific_force: np.ndarray
    angular_velocity: np.ndarray


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the scene: centre and half extents [m], world frame."""

    center: np.ndarray
    half_extents: np.ndarray


BOX_CAPTURE_M = 0.05
"""Depth [m] below a box's top face within which a point over the box still
stands on it (:meth:`Scene.support_offsets`); deeper, it is beside the box:
deep enough for an estimate's foot a few centimetres into the top, shallow
enough that a foot on the floor next to the box is not lifted onto it
(docs/decisions.md "Scene boxes as supports")."""


@dataclass(frozen=True)
class Scene:
    """Known scene: ground plane ``normal . p = offset`` [m] and boxes.

    The boxes are axis-aligned in the world, so their top faces are level
    only on a floor whose normal is the world's z: a scene with boxes needs
    that floor (:meth:`support_offsets` stands points on the top faces)."""

    ground_normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    ground_offset: float = 0.0
    boxes: tuple[Box, ...] = ()

    def __post_init__(self) -> None:
        if self.boxes:
            n = np.asarray(self.ground_normal, dtype=float)
            norm = float(np.linalg.norm(n))
            if not (norm > 0 and np.allclose(n / norm, [0.0, 0.0, 1.0], atol=1e-6)):
                raise ValueError(f"a scene with boxes needs the floor's normal along the world's z (the boxes are axis-aligned), got {n}")

    def floor_plane(self) -> tuple[np.ndarray, float]:
        """The floor as a unit normal (3,) and offset [m]: ``n . p = offset``."""
        n = np.asarray(self.ground_normal, dtype=float)
        norm = float(np.linalg.norm(n))
        if not norm > 0:
            raise ValueError(f"ground normal must be non-zero, got {n}")
        return n / norm, float(self.ground_offset) / norm

    def support_offsets(self, p_world: np.ndarray) -> np.ndarray:
        """(...) offset [m] along the floor's unit normal of the surface that
        supports each world point (..., 3): the top face of the highest box
        whose footprint holds the point and which the point is above or at
        most :data:`BOX_CAPTURE_M` below, else the floor.

        A point deeper in a box counts as beside it, on the floor: only the
        top faces are supports, not the sides (a foot that stands on a box
        is held on its top; one that pushes into it from the side is not
        stopped). The offsets are piecewise constant in the point, so a
        height's Jacobian is the floor's normal everywhere."""
        p = np.asarray(p_world, dtype=float)
        _, floor = self.floor_plane()
        out = np.full(p.shape[:-1], floor)
        for box in self.boxes:
            c, e = np.asarray(box.center, dtype=float), np.asarray(box.half_extents, dtype=float)
            top = c[2] + e[2]
            inside = (np.abs(p[..., 0] - c[0]) <= e[0]) & (np.abs(p[..., 1] - c[1]) <= e[1])
            out = np.where(inside & (p[..., 2] >= top - BOX_CAPTURE_M) & (top > out), top, out)
        return out

    def sole_support_offsets(self, p_world_sole: np.ndarray) -> np.ndarray:
        """(..., F, P) support offsets [m] of feet's sole points (..., F, P, 3):
        each foot stands on the support under its sole's centre (the mean
        of its P points; :meth:`support_offsets`), all its points on that
        one surface. Per foot rather than per point, because a foot
        straddling a box's edge belongs to one surface: per point, the toes
        of a first guess's foot that reached over the edge of the step-up
        motion's box hooked onto its top (docs/decisions.md "Scene boxes as
        supports")."""
        p = np.asarray(p_world_sole, dtype=float)
        return np.broadcast_to(self.support_offsets(p.mean(axis=-2))[..., None], p.shape[:-1])

    def sole_support_heights(self, p_world_sole: np.ndarray) -> np.ndarray:
        """(..., F, P) signed heights [m] of feet's sole points (..., F, P, 3)
        above the surface each foot stands on (:meth:`sole_support_offsets`)."""
        n, _ = self.floor_plane()
        p = np.asarray(p_world_sole, dtype=float)
        return p @ n - self.sole_support_offsets(p)

    def support_heights(self, p_world: np.ndarray) -> np.ndarray:
        """(...) signed height [m] of world points (..., 3) above the
        surface that supports each (:meth:`support_offsets`)."""
        n, _ = self.floor_plane()
        p = np.asarray(p_world, dtype=float)
        return p @ n - self.support_offsets(p)


@dataclass(frozen=True)
class Truth:
    """Ground truth, from the mocap or optical reference; never read by estimators.

    Attributes:
        stamps_ns: (N,) int64: camera-rate frames, or the reference system's
            own rate for recordings without cameras.
        keypoints: (N, K, 3) [m], world; NaN for keypoints the reference
            does not observe.
        segment_names: names of the segments in ``q_world_segment``.
        q_world_segment: (N, S, 4) segment orientations (w, x, y, z), in the
            body model's segment-frame convention (see io.retarget).
        bone_lengths: (23,) [m] of the truth skeleton as egograph's bones, or None.
        imu_mountings: sensor name -> (4,) true R_segment_sensor (w, x, y, z).
        imu_heading_offsets: sensor name -> (M,) heading error [rad] at each
            IMU sample of that sensor.
        imu_clock_offsets: sensor name -> (M,) each sample's stamp minus the
            true time it was taken at [s] (the IMU clock's offset and drift).
        visibility: camera name -> (N, K) int8 class (VISIBLE, OCCLUDED, OUTSIDE).
        outliers: camera name -> (N, K) bool, detection replaced by an outlier
            or reported although invisible.
        contacts: (N, 2) bool, left and right foot in contact (simulated:
            sole within 2 cm of the floor and slower than 0.1 m/s; real data:
            the reference's own flags, whose meaning its importer documents).
        p_world_head: (N, 3) true head-frame origin [m]; q_world_head (N, 4).
        imu_world_alignment: sensor name -> (4,) rotation (w, x, y, z) from
            that sensor's own world frame to the truth world frame, where the
            reference system knows it (real recordings).
        headset_clock_offset_s: the headset's stamps minus true time [s]
            (constant), where known.
    """

    stamps_ns: np.ndarray
    keypoints: np.ndarray
    segment_names: tuple[str, ...] = ()
    q_world_segment: np.ndarray | None = None
    bone_lengths: np.ndarray | None = None
    imu_mountings: dict[str, np.ndarray] = field(default_factory=dict)
    imu_heading_offsets: dict[str, np.ndarray] = field(default_factory=dict)
    visibility: dict[str, np.ndarray] = field(default_factory=dict)
    outliers: dict[str, np.ndarray] = field(default_factory=dict)
    contacts: np.ndarray | None = None
    p_world_head: np.ndarray | None = None
    q_world_head: np.ndarray | None = None
    imu_world_alignment: dict[str, np.ndarray] = field(default_factory=dict)
    imu_clock_offsets: dict[str, np.ndarray] = field(default_factory=dict)
    headset_clock_offset_s: float | None = None


@dataclass(frozen=True)
class Dynamics:
    """What a physics stage adds to an estimate, at its N frames.

    Attributes:
        contact_points: (N, P, 3) the points that may push on the floor [m], world.
        contact_forces: (N, P, 3) the force at each [N], world.
        com: (N, 3) the body's centre of mass [m], world.
        root_wrench: (N, 6) the residual root wrench no contact explains
            (force [N], then moment [N m], in the root's frame); NaN rows
            where a frame has no dynamics (the ends, gaps).
        joint_torques: (N, 69) joint torques [N m], 23 joints x 3, each in
            its segment's frame; NaN where unknown.
    """

    contact_points: np.ndarray
    contact_forces: np.ndarray
    com: np.ndarray
    root_wrench: np.ndarray
    joint_torques: np.ndarray


UNDETERMINED_CLOCK_SIGMA_S = 0.005
"""An IMU clock offset whose marginal sigma exceeds this [s] is not
determined by its recording (logged by the estimator; left out of the
benchmark's determined-offset column): a limb that barely moves, or that
nothing times against the cameras, leaves the offset near its prior (50
ms). On the realistic benchmark the median sigma is 2.0 ms below this
threshold and 28 ms above it, few fall near it (``docs/decisions.md``
"Which IMU clocks a recording determines")."""


@dataclass(frozen=True)
class Estimate:
    """What an estimator reports, at camera-rate frames.

    Attributes:
        method: name of the method that made it.
        stamps_ns: (N,) int64.
        q: (N, 99) Pinocchio configuration of egograph's body model.
        keypoints: (N, K, 3) [m], world.
        bone_lengths: (23,) [m].
        imu_mountings: sensor name -> estimated R_segment_sensor (w, x, y, z):
            (4,) for a static calibration or (N, 4) per frame (online
            estimators, whose calibration evolves).
        imu_heading_offsets: sensor name -> (N,) heading offset [rad] per frame.
        imu_clock_offsets: sensor name -> (N,) the IMU's clock offset [s]
            (its stamps minus camera time) per frame, where estimated.
        imu_clock_sigmas: sensor name -> (N,) the marginal standard deviation
            [s] of that offset per frame, where the estimator gives it (the
            offline smoother); above :data:`UNDETERMINED_CLOCK_SIGMA_S` the
            recording did not determine the offset.
        headset_clock_offset_s: (N,) the headset's clock offset [s] (its
            stamps minus camera time) per frame, or None where not estimated.
        keypoint_sigma: (N, K) marginal standard deviation [m] of each keypoint
            position (sqrt of the mean eigenvalue), or None.
        dynamics: the physics stages' forces, centre of mass, residual and
            torques (:class:`Dynamics`), or None.
    """

    method: str
    stamps_ns: np.ndarray
    q: np.ndarray
    keypoints: np.ndarray
    bone_lengths: np.ndarray
    imu_mountings: dict[str, np.ndarray] = field(default_factory=dict)
    imu_heading_offsets: dict[str, np.ndarray] = field(default_factory=dict)
    keypoint_sigma: np.ndarray | None = None
    imu_clock_offsets: dict[str, np.ndarray] = field(default_factory=dict)
    dynamics: Dynamics | None = None
    imu_clock_sigmas: dict[str, np.ndarray] = field(default_factory=dict)
    headset_clock_offset_s: np.ndarray | None = None


@dataclass(frozen=True)
class ForeignChannel:
    """A channel of a recording file that egograph does not read (another
    tool's notes, a newer schema's channel), kept byte for byte so that a
    recording rewritten by egograph (``smooth --force``) does not lose it.

    Attributes:
        topic, message_encoding: as in the file.
        schema_name, schema_encoding, schema_data: its schema ("" / b"" for none).
        metadata: the channel record's metadata.
        log_times_ns, publish_times_ns, sequences: (N,) per message, as stored.
        data: (N,) the messages' bytes, opaque.
    """

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str]
    log_times_ns: tuple[int, ...]
    publish_times_ns: tuple[int, ...]
    sequences: tuple[int, ...]
    data: tuple[bytes, ...]


@dataclass(frozen=True)
class Recording:
    """A whole recording: rig, sensor streams, scene, and optional truth/estimate.

    ``meta`` is egograph's own metadata; ``foreign_channels`` and
    ``foreign_metadata`` (metadata record name -> its map) are what the file
    held that egograph does not know, carried over untouched when the
    recording is written again.
    """

    rig: Rig
    headset: HeadsetStream | None
    keypoints: dict[str, KeypointStream]
    imus: dict[str, ImuStream]
    scene: Scene = field(default_factory=Scene)
    truth: Truth | None = None
    estimate: Estimate | None = None
    meta: dict[str, str] = field(default_factory=dict)
    foreign_channels: tuple[ForeignChannel, ...] = ()
    foreign_metadata: dict[str, dict[str, str]] = field(default_factory=dict)
