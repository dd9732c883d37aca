"""The ``kmeans-calib`` baseline: online IMU offset calibration by k-means
over the IMU orientations (dissertation table 5.2, k = 200) and the lower
bones' orientations from the IMUs (eq. 5.16); everything else from ``filtered``.

::

    filtered keypoints (elbow, wrist | knee, ankle) --bone visible?--> d_t  (unit, world)
    IMU sample at frame t -----------------------------------------> R_world_sensor(t)
        (R_world_sensor, d) --online k-means, k = 200 (k-d tree)--> cluster means
        --least squares over the clusters--> heading h, bone axis b in the sensor --> R_seg_imu
    eq. 5.16:  R_world_bone(t) = Rz(-h) R_world_sensor(t) R_seg_imu^T  --> forearm / shank
    filtered configuration with those bones --FK--> Estimate

Measurement model (:mod:`egograph.factors.imu_orientation`, the simulator's
too): ``R_world_sensor = Rz(h) R_world_seg R_seg_imu`` with ``h`` [rad] the
heading error the sensor's fusion leaves about gravity (world z) and
``R_seg_imu`` the mounting. The bone's long axis ``a`` (its rest direction
in the segment frame) is seen by the cameras as ``d = R_world_seg a``, so

    Rz(h) d = R_world_sensor b,    b = R_seg_imu^T a   (the bone axis in the sensor frame).

Algorithm, for each IMU on a segment whose two end joints are keypoints
(forearm: elbow-wrist, shank: knee-ankle; also upper arm and thigh on the
eight-IMU rig), frame by frame in time order (causal):

1. **Sample.** At a frame with an IMU sample (nearest within half an IMU
   period) where the bone is visible, i.e. both end keypoints were detected
   and accepted by ``filtered``'s Kalman filter in that frame, and the
   filtered bone length is within ``length_tolerance`` of the body's, form
   the pair (``R_world_sensor``, ``d``): the measured orientation and the
   unit bone direction from the filtered keypoints.
2. **Online k-means, k = 200**, on the IMU orientation, embedded as the
   9 entries of ``R_world_sensor`` (chordal embedding: Euclidean distance
   ``2 sqrt(2) sin(angle / 2)``, monotone in the geodesic angle, with no
   quaternion double cover or rotation-vector wrap-around). The nearest
   centroid is found with a k-d tree (``scipy.spatial.cKDTree``, rebuilt
   after each change). While fewer than k clusters exist, every sample
   opens one. Once there are k, a sample closer to its nearest centroid
   than the two closest centroids are to each other joins that cluster
   (MacQueen's update: running means of ``R_world_sensor`` and of ``d``,
   the centroid moves by ``1/n`` of the difference); otherwise the two
   closest clusters merge (count-weighted means) and the sample opens a new
   one. The clusters thus cover the orientations visited, each counted
   once however long the body stayed there.
3. **Solve** (every ``solve_every`` new samples, once ``min_clusters``
   clusters exist) over the cluster representatives (the running mean of
   ``R_world_sensor`` projected onto SO(3), the running mean of ``d``
   normalised), each weighted equally (a pose-diverse, balanced set)::

       max_{h, |b| = 1}  sum_i w_i (Rz(h) d_i) . (R_i b)

   (least squares ``sum_i w_i |Rz(h) d_i - R_i b|^2`` for unit vectors; a
   Wahba problem with one rotation about z and one unknown direction). For
   fixed ``h`` the optimum is ``b = unit(sum_i w_i R_i^T Rz(h) d_i)``; for
   fixed ``b`` it is ``h = atan2(S, C)`` with ``C = sum w (u_x d_x + u_y
   d_y)``, ``S = sum w (u_y d_x - u_x d_y)``, ``u_i = R_i b``. The ascent
   alternates the two from the best heading of the solvers' initial grid
   (:data:`egograph.solvers.initialise.HEADING_GRID`), inside iteratively
   reweighted rounds with Cauchy weights ``w_i = 1 / (1 + (e_i / c)^2)``
   on the angle ``e_i`` between ``Rz(h) d_i`` and ``R_i b``.
4. **Twist.** Directions fix ``b`` (2 dof) and ``h`` (1 dof), not the
   mounting's twist about the bone. The nominal mounting (identity) keeps
   its twist: ``R_seg_imu`` is the smallest rotation taking ``b`` onto ``a``
   (the rotation nearest to identity with ``R_seg_imu b = a``).
5. **Accept** the mounting when the bone axis's standard error, and the
   heading when the heading's, is below ``max_std_deg``: marginal standard
   errors (so each accounts for the other's uncertainty) from the
   Gauss-Newton information of step 3 and the residual spread (floored at
   ``sigma_floor_deg``). A near-vertical bone (a standing shank) fixes its
   axis long before its heading. Until its first acceptance each is the
   nominal one (identity, heading 0), afterwards the latest accepted one.
   ``max_std_deg`` = 20 deg was chosen on the tuning clips (2.5 / 5 / 10 /
   20 / 40 deg, with ``cauchy_deg`` 5 / 10 / 20, which changed nothing;
   ``docs/decisions.md`` "The baselines' configuration"): an early
   calibration beats the nominal one it replaces.
6. **Eq. 5.16.** At every frame with an IMU sample,
   ``R_world_bone = Rz(-h) R_world_sensor R_seg_imu^T`` with the
   calibration in force for the segments in ``orientation_segments``
   (forearms, shanks); the joint at the bone's start gets
   ``R_local = R_world_parent^T R_world_bone`` with the parent from
   ``filtered``, children keep their local rotations. Frames without a
   sample keep ``filtered``'s bone (``nominal_before_calibration=False``:
   also frames before the first acceptance). The keypoints are the forward
   kinematics of the result.

The estimate carries the calibration of every frame, ``(N, 4)`` mountings
(w, x, y, z) and ``(N,)`` headings per IMU with a stream, as it evolved.

Degradations (logged): IMU samples with a non-finite or non-unit quaternion
are dropped; an IMU on a segment without two end keypoints keeps the
nominal calibration. A recording without any IMU stream raises
:class:`._common.BaselineError`.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from egograph import lie
from egograph.body import skeleton as sk
from egograph.eval.baselines import _common
from egograph.eval.baselines.filtered import FilteredConfig, FilteredKeypoints, filter_keypoints
from egograph.factors.imu_orientation import placement_segment
from egograph.recording import Estimate, ImuStream, Recording
from egograph.solvers.alignment import orientation_measurements
from egograph.solvers.initialise import HEADING_GRID

log = logging.getLogger(__name__)

METHOD = "kmeans-calib"

Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class KmeansCalibConfig:
    """Attributes:
    filtered: the visual part (``filtered``'s keypoints and configuration).
    k: number of clusters of the online k-means (table 5.2: 200).
    min_clusters: fewest clusters before a calibration is solved.
    solve_every: new samples of an IMU between two solves.
    cauchy_deg: width [deg] of the Cauchy weights of the solve.
    irls_rounds: reweighting rounds; alternations: ascent steps per round.
    max_std_deg: largest standard error [deg] of the heading, and of the bone
        axis, at which the solution's heading, and mounting, is accepted.
    sigma_floor_deg: floor [deg] of the residual spread in those errors
        (the k-means means are smoother than single samples).
    length_tolerance: a visible bone whose filtered length differs from the
        body's by more than this fraction is not sampled.
    orientation_segments: segments whose orientation comes from eq. 5.16.
    """

    filtered: FilteredConfig = FilteredConfig()
    k: int = 200
    min_clusters: int = 10
    solve_every: int = 1
    cauchy_deg: float = 10.0
    irls_rounds: int = 3
    alternations: int = 20
    max_std_deg: float = 20.0
    sigma_floor_deg: float = 3.0
    length_tolerance: float = 0.3
    orientation_segments: tuple[str, ...] = ("l_forearm", "r_forearm", "l_shank", "r_shank")
    nominal_before_calibration: bool = True
    """Eq. 5.16 with the nominal calibration until one is accepted (else ``filtered``'s bone)."""

    def __post_init__(self) -> None:
        if self.k < 2 or self.min_clusters < 3 or self.solve_every < 1:
            raise ValueError("KmeansCalibConfig: need k >= 2, min_clusters >= 3, solve_every >= 1")
        if self.irls_rounds < 1 or self.alternations < 1:
            raise ValueError("KmeansCalibConfig: irls_rounds and alternations must be >= 1")
        positive = (self.cauchy_deg, self.max_std_deg, self.length_tolerance)
        if not (all(v > 0 for v in positive) and self.sigma_floor_deg >= 0):
            raise ValueError("KmeansCalibConfig: cauchy_deg, max_std_deg, length_tolerance > 0, sigma_floor_deg >= 0")
        unknown = [s for s in self.orientation_segments if s not in sk.SEGMENT_INDEX]
        if unknown:
            raise ValueError(f"KmeansCalibConfig: unknown segments {unknown}")


# --------------------------------------------------------------------------
# online k-means (step 2)
# --------------------------------------------------------------------------


class OnlineKMeans:
    """Online k-means of (R_world_sensor, d) pairs on the chordal embedding of
    the rotation (step 2 of the module docstring).

    Attributes:
        k: most clusters kept.
        counts: (n,) samples in each cluster.
        mean_R: (n, 3, 3) running mean of the rotations (not projected).
        mean_d: (n, 3) running mean of the unit directions (not normalised).
    """

    def __init__(self, k: int):
        if k < 2:
            raise ValueError("OnlineKMeans needs k >= 2")
        self.k = int(k)
        self._count = np.zeros(self.k)
        self._R = np.zeros((self.k, 9))
        self._d = np.zeros((self.k, 3))
        self._n = 0
        self._tree: cKDTree | None = None
        self.merges = 0

    def __len__(self) -> int:
        return self._n

    @property
    def counts(self) -> np.ndarray:
        return self._count[: self._n].copy()

    @property
    def mean_R(self) -> np.ndarray:
        return self._R[: self._n].reshape(-1, 3, 3).copy()

    @property
    def mean_d(self) -> np.ndarray:
        return self._d[: self._n].copy()

    def _rebuild(self) -> None:
        self._tree = cKDTree(self._R[: self._n])

    def add(self, R_world_sensor: np.ndarray, d: np.ndarray) -> int:
        """Add one sample; returns the index of the cluster it went to."""
        x = np.asarray(R_world_sensor, dtype=float).reshape(9)
        d = np.asarray(d, dtype=float)
        if self._n < self.k:
            i = self._n
            self._count[i], self._R[i], self._d[i] = 1.0, x, d
            self._n += 1
            self._rebuild()
            return i
        dist, i = self._tree.query(x)
        pair_dist, pair_idx = self._tree.query(self._R, k=2)  # each centroid's nearest other one
        a = int(np.argmin(pair_dist[:, 1]))
        if dist <= pair_dist[a, 1]:
            i = int(i)
            self._count[i] += 1.0
            self._R[i] += (x - self._R[i]) / self._count[i]
            self._d[i] += (d - self._d[i]) / self._count[i]
        else:
            b = int(pair_idx[a, 1])
            na, nb = self._count[a], self._count[b]
            self._R[a] = (na * self._R[a] + nb * self._R[b]) / (na + nb)
            self._d[a] = (na * self._d[a] + nb * self._d[b]) / (na + nb)
            self._count[a] = na + nb
            i = b
            self._count[i], self._R[i], self._d[i] = 1.0, x, d
            self.merges += 1
        self._rebuild()
        return i

    def representatives(self) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3, 3) cluster rotations (means projected onto SO(3)) and (n, 3)
        unit directions (means normalised), the clusters used in step 3."""
        R = lie.project_to_rotation(self.mean_R)
        d = self.mean_d
        return R, d / np.linalg.norm(d, axis=-1, keepdims=True)


# --------------------------------------------------------------------------
# calibration from directions (steps 3-5)
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    """One IMU's calibration solved from clusters.

    Attributes:
        R_seg_imu: (3, 3) mounting with the nominal twist (step 4).
        heading_rad: heading error h [rad] of the sensor's fusion.
        b_sensor: (3,) unit bone axis in the sensor frame.
        heading_std_deg, axis_std_deg: standard errors [deg] (step 5).
        rms_deg: weighted RMS angle [deg] of the residuals.
        num_clusters: representatives used.
    """

    R_seg_imu: np.ndarray
    heading_rad: float
    b_sensor: np.ndarray
    heading_std_deg: float
    axis_std_deg: float
    rms_deg: float
    num_clusters: int


def _rz(h: float, d: np.ndarray) -> np.ndarray:
    """(n, 3) ``Rz(h) d_i`` (a rotation by h [rad] about world z) of (n, 3) vectors."""
    c, s = np.cos(h), np.sin(h)
    return np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=-1)


def _best_axis(R: np.ndarray, d_rot: np.ndarray, w: np.ndarray) -> np.ndarray:
    """unit(sum_i w_i R_i^T (Rz(h) d_i)) for (..., n, 3) rotated directions."""
    s = np.einsum("nji,...nj->...i", R, d_rot * w[..., None])
    return s / np.linalg.norm(s, axis=-1, keepdims=True)


def _best_heading(R: np.ndarray, d: np.ndarray, b: np.ndarray, w: np.ndarray) -> float:
    u = R @ b  # (n, 3)
    C = np.sum(w * (u[:, 0] * d[:, 0] + u[:, 1] * d[:, 1]))
    S = np.sum(w * (u[:, 1] * d[:, 0] - u[:, 0] * d[:, 1]))
    return float(np.arctan2(S, C))


def _perpendicular_basis(b: np.ndarray) -> np.ndarray:
    """(2, 3) unit vectors orthogonal to ``b`` and to each other."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(b[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(b, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(b, e1)])


def solve_calibration(
    R_world_sensor: np.ndarray, d_world: np.ndarray, a_seg: np.ndarray, config: KmeansCalibConfig = KmeansCalibConfig()
) -> Calibration:
    """Heading and mounting from pairs (steps 3-5 of the module docstring).

    Args:
        R_world_sensor: (n, 3, 3) measured sensor orientations (sensor to world).
        d_world: (n, 3) unit bone directions, world.
        a_seg: (3,) the bone's long axis in its segment frame.
    """
    R = np.asarray(R_world_sensor, dtype=float)
    d = np.asarray(d_world, dtype=float)
    n = len(d)
    if n < 3:
        raise ValueError(f"solve_calibration needs at least 3 pairs, got {n}")
    a = np.asarray(a_seg, dtype=float) / np.linalg.norm(a_seg)
    w = np.ones(n)
    # start: the best heading of the grid, each with its best axis
    d_grid = np.einsum("hij,nj->hni", lie.rot_z(HEADING_GRID), d)  # (H, n, 3)
    b_grid = _best_axis(R, d_grid, np.broadcast_to(w, (len(HEADING_GRID), n)))
    score = np.einsum("hni,hni->h", d_grid, np.einsum("nij,hj->hni", R, b_grid))
    h = float(HEADING_GRID[int(np.argmax(score))])
    b = b_grid[int(np.argmax(score))]
    c = np.deg2rad(config.cauchy_deg)
    for _ in range(config.irls_rounds):
        for _ in range(config.alternations):
            b = _best_axis(R, _rz(h, d), w)
            h_new = _best_heading(R, d, b, w)
            step = abs(np.angle(np.exp(1j * (h_new - h))))
            h = h_new
            if step < 1e-9:
                break
        b = _best_axis(R, _rz(h, d), w)
        err = _angles(R, d, b, h)
        w = 1.0 / (1.0 + (err / c) ** 2)
    err = _angles(R, d, b, h)
    rms = float(np.sqrt(np.sum(w * err**2) / np.sum(w)))
    heading_std, axis_std = _standard_errors(R, d, b, h, w, max(rms, np.deg2rad(config.sigma_floor_deg)))
    return Calibration(
        R_seg_imu=lie.minimal_rotation(b, a),
        heading_rad=float(np.angle(np.exp(1j * h))),
        b_sensor=b,
        heading_std_deg=float(np.rad2deg(heading_std)),
        axis_std_deg=float(np.rad2deg(axis_std)),
        rms_deg=float(np.rad2deg(rms)),
        num_clusters=n,
    )


def _angles(R: np.ndarray, d: np.ndarray, b: np.ndarray, h: float) -> np.ndarray:
    """(n,) angle [rad] between Rz(h) d_i and R_i b."""
    v = _rz(h, d)
    u = R @ b
    return np.arctan2(np.linalg.norm(np.cross(v, u), axis=-1), np.sum(v * u, axis=-1))


def _standard_errors(
    R: np.ndarray, d: np.ndarray, b: np.ndarray, h: float, w: np.ndarray, sigma_rad: float
) -> tuple[float, float]:
    """Standard errors [rad] of the heading and (the worse direction of) the
    axis: ``sigma^2 H^-1`` with ``H = sum_i w_i J_i^T J_i`` the Gauss-Newton
    information of ``r_i = Rz(h) d_i - R_i b`` in ``(h, two tangent angles of b)``;
    infinite where ``H`` is singular (the heading unobservable: the bone
    never left the vertical, or a single pose)."""
    v = _rz(h, d)
    E = _perpendicular_basis(b)  # (2, 3)
    J = np.concatenate([np.cross(Z, v)[:, :, None], -np.einsum("nij,kj->nik", R, E)], axis=2)  # (n, 3, 3)
    H = np.einsum("n,nij,nik->jk", w, J, J)
    try:
        cov = sigma_rad**2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.inf, np.inf
    if not np.all(np.isfinite(cov)) or cov[0, 0] <= 0:
        return np.inf, np.inf
    eig = np.linalg.eigvalsh(cov[1:, 1:])
    if eig.min() < 0:
        return np.inf, np.inf
    return float(np.sqrt(cov[0, 0])), float(np.sqrt(eig.max()))


# --------------------------------------------------------------------------
# the baseline
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuTrack:
    """One IMU's calibration over the frames.

    Attributes:
        name: sensor name; segment: segment index.
        frames: (F,) frames with a sample; R_world_sensor: (F, 3, 3) the samples.
        R_seg_imu: (T, 3, 3) mounting in force at each frame; heading_rad: (T,).
        mounting_calibrated, heading_calibrated: (T,) bool, an accepted
            mounting, heading, is in force (else the nominal one).
        sampled: (T,) bool, the frame gave a k-means sample.
        kmeans: the clusters at the end.
    """

    name: str
    segment: int
    frames: np.ndarray
    R_world_sensor: np.ndarray
    R_seg_imu: np.ndarray
    heading_rad: np.ndarray
    mounting_calibrated: np.ndarray
    heading_calibrated: np.ndarray
    sampled: np.ndarray
    kmeans: OnlineKMeans | None


def _valid_stream(stream: ImuStream) -> ImuStream | None:
    """``stream`` without samples whose quaternion is non-finite or not of
    unit norm (logged); None when nothing is left."""
    q = np.asarray(stream.q_world_sensor, dtype=float)
    norm = np.linalg.norm(q, axis=-1)
    ok = np.all(np.isfinite(q), axis=-1) & (np.abs(norm - 1.0) <= lie.UNIT_QUATERNION_TOLERANCE)
    if ok.all():
        return stream
    log.warning(
        "IMU %s: dropping %d of %d samples with a NaN or non-unit quaternion", stream.name, int((~ok).sum()), len(ok)
    )
    if not ok.any():
        return None
    return dataclasses.replace(
        stream,
        stamps_ns=stream.stamps_ns[ok],
        q_world_sensor=q[ok],
        specific_force=np.asarray(stream.specific_force)[ok],
        angular_velocity=np.asarray(stream.angular_velocity)[ok],
    )


def _bone_keypoints(segment: int) -> tuple[int, int] | None:
    """Keypoint columns of the segment's start joint and its primary child, if both are keypoints."""
    child = sk.PRIMARY_CHILD.get(segment)
    names = list(sk.KEYPOINTS)
    if child is None or sk.JOINTS[segment] not in names or sk.JOINTS[child] not in names:
        return None
    return names.index(sk.JOINTS[segment]), names.index(sk.JOINTS[child])


def calibrate_imu(
    f: FilteredKeypoints, name: str, segment: int, stream: ImuStream, config: KmeansCalibConfig
) -> ImuTrack:
    """Steps 1-5 of the module docstring for one IMU, frame by frame."""
    problem = f.problem
    n = problem.num_frames
    frames, samples = orientation_measurements(problem.stamps_ns, stream, None if len(stream.stamps_ns) > 1 else 0)
    R_meas = samples.R_world_sensor  # the nearest sample, as EgoVIP takes it
    R_mount = np.tile(np.eye(3), (n, 1, 1))
    heading = np.zeros(n)
    mount_ok = np.zeros(n, dtype=bool)
    heading_ok = np.zeros(n, dtype=bool)
    sampled = np.zeros(n, dtype=bool)
    ends = _bone_keypoints(segment)
    if ends is None:
        log.warning("IMU %s: segment %s has no two end keypoints: nominal calibration kept", name, sk.SEGMENTS[segment])
        return ImuTrack(name, segment, frames, R_meas, R_mount, heading, mount_ok, heading_ok, sampled, None)
    ka, kb = ends
    a = f.body.bone_directions[sk.PRIMARY_CHILD[segment] - 1]
    length = float(f.body.bone_lengths[sk.PRIMARY_CHILD[segment] - 1])
    bone = f.p_smooth[:, kb] - f.p_smooth[:, ka]
    bone_len = np.linalg.norm(bone, axis=-1)
    plausible = np.abs(bone_len - length) <= config.length_tolerance * length
    visible = f.tracks.used[:, ka] & f.tracks.used[:, kb] & plausible
    kmeans = OnlineKMeans(config.k)
    sample_at = np.full(n, -1)
    sample_at[frames] = np.arange(len(frames))
    R_cur, h_cur, R_ok, h_ok = np.eye(3), 0.0, False, False
    since_solve = 0
    solves = accepted_R = accepted_h = 0
    first: dict[str, int] = {}
    for t in range(n):
        i = sample_at[t]
        if i >= 0 and visible[t]:
            kmeans.add(R_meas[i], bone[t] / bone_len[t])
            sampled[t] = True
            since_solve += 1
            if len(kmeans) >= config.min_clusters and since_solve >= config.solve_every:
                since_solve = 0
                R_rep, d_rep = kmeans.representatives()
                sol = solve_calibration(R_rep, d_rep, a, config)
                solves += 1
                if sol.axis_std_deg <= config.max_std_deg:
                    R_cur, R_ok = sol.R_seg_imu, True
                    accepted_R += 1
                    first.setdefault("mounting", t)
                if sol.heading_std_deg <= config.max_std_deg:
                    h_cur, h_ok = sol.heading_rad, True
                    accepted_h += 1
                    first.setdefault("heading", t)
        R_mount[t], heading[t], mount_ok[t], heading_ok[t] = R_cur, h_cur, R_ok, h_ok

    def when(what: str) -> str:
        if what not in first:
            return "never"
        return f"first at {(problem.stamps_ns[first[what]] - problem.stamps_ns[0]) * 1e-9:.1f} s"

    log.log(
        logging.INFO if first else logging.WARNING,
        "IMU %s: %d samples in %d clusters (%d merges), %d solves; mounting accepted %d times (%s), "
        "%.1f deg from nominal at the end; heading accepted %d times (%s), %.1f deg at the end",
        name, int(sampled.sum()), len(kmeans), kmeans.merges, solves, accepted_R, when("mounting"),
        np.rad2deg(lie.rotation_angle(R_mount[-1])), accepted_h, when("heading"), np.rad2deg(heading[-1]),
    )
    return ImuTrack(name, segment, frames, R_meas, R_mount, heading, mount_ok, heading_ok, sampled, kmeans)


def imu_tracks(rec: Recording, f: FilteredKeypoints, config: KmeansCalibConfig) -> list[ImuTrack]:
    """Calibrate every IMU of the rig that has a stream (reads no truth).

    Raises:
        _common.BaselineError: the recording has no usable IMU stream.
    """
    rec = _common.blind(rec)
    tracks = []
    for placement in rec.rig.imus:
        stream = rec.imus.get(placement.name)
        if stream is None:
            log.warning("IMU %s is in the rig but has no stream: unused", placement.name)
            continue
        stream = _valid_stream(stream)
        if stream is None:
            log.warning("IMU %s has no valid sample: unused", placement.name)
            continue
        tracks.append(calibrate_imu(f, placement.name, placement_segment(placement), stream, config))
    if not tracks:
        raise _common.BaselineError(
            f"kmeans-calib needs IMU streams: the rig lists {[p.name for p in rec.rig.imus]}, "
            f"the recording has {sorted(rec.imus)} (none usable)"
        )
    return tracks


def compose(
    f: FilteredKeypoints, tracks: list[ImuTrack], segments: tuple[str, ...], nominal_before_calibration: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """``filtered``'s configuration with the bones of ``segments`` turned to
    eq. 5.16 where their IMU has a sample (and, unless
    ``nominal_before_calibration``, an accepted calibration) (step 6).

    Returns (T, 4, 4) root poses and (T, 23, 3, 3) joint rotations.
    """
    T_root = f.fit.T_world_pelvis
    R_local = f.fit.R_local.copy()
    wanted = {sk.SEGMENT_INDEX[s] for s in segments}
    todo = sorted((tr for tr in tracks if tr.segment in wanted), key=lambda tr: tr.segment)
    for tr in todo:  # parents before children (a segment's index exceeds its ancestors')
        calibrated = tr.mounting_calibrated | tr.heading_calibrated
        ok = np.ones(len(tr.frames), dtype=bool) if nominal_before_calibration else calibrated[tr.frames]
        fr = tr.frames[ok]
        if len(fr) == 0:
            continue
        R_bone = lie.rot_z(-tr.heading_rad[fr]) @ tr.R_world_sensor[ok] @ np.swapaxes(tr.R_seg_imu[fr], -1, -2)
        kin = f.body.forward_kinematics(T_root[fr], R_local[fr])
        parent = sk.PARENTS[tr.segment]
        R_local[fr, tr.segment - 1] = np.swapaxes(kin.R_world_seg[:, parent], -1, -2) @ R_bone
    return T_root, R_local


def run(rec: Recording, config: KmeansCalibConfig = KmeansCalibConfig()) -> Estimate:
    """The ``kmeans-calib`` estimate of a recording (module docstring); reads no truth."""
    rec = _common.blind(rec)
    if not rec.imus or not rec.rig.imus:
        raise _common.BaselineError("kmeans-calib needs IMUs: the recording has no IMU stream or its rig none")
    f = filter_keypoints(rec, config.filtered)
    tracks = imu_tracks(rec, f, config)
    T_root, R_local = compose(f, tracks, config.orientation_segments, config.nominal_before_calibration)
    mountings = {tr.name: lie.matrix_to_quat(tr.R_seg_imu) for tr in tracks}
    headings = {tr.name: tr.heading_rad.copy() for tr in tracks}
    return _common.make_estimate(METHOD, f.problem, f.body, T_root, R_local, mountings, headings)
