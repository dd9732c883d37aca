"""Logging a recording, an estimate and its residuals to rerun.

::

    open_viewer(rig, rrd= | spawn= | connect=)  ->  ViewerLogger
        .log_static(rec)                    rig, scene, floor, annotation classes (once)
        .log_batch(rec, estimate)           every frame, columnar (send_columns), window by window
        .log_truth(problem, truth)          the truth of every frame, columnar
        .log_frame(problem, t, estimate, linearizations)
                                            one frame live: buffered, sent columnar every
                                            ViewerConfig.live_flush_frames frames / live_flush_s
        .close()                            flush; an .rrd file appears (atomically) only now

Entities and timelines: :mod:`egograph.viz.entities`. Per-frame data goes
through one path: a :class:`~egograph.viz.blocks.FrameBlock` of frames is
built (numpy only) and sent with one ``send_columns`` per entity.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import time
import urllib.parse
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr

from egograph import lie
from egograph.body import skeleton as sk
from egograph.body.model import BodyModel
from egograph.eval.metrics import match_stamps
from egograph.factors.core import Linearization
from egograph.io.atomic import atomic_output
from egograph.prior.predict import state_from_prediction, with_learned_prior
from egograph.recording import Estimate, Recording, Rig, Scene, Truth
from egograph.solvers.graph import FactorsConfig, body_batch
from egograph.solvers.problem import Problem, build_problem
from egograph.viz import entities as ent
from egograph.viz.blocks import FrameBlock, capsule_geometry, concat_rows, estimate_rows, sensor_rows, truth_rows
from egograph.viz.blueprint import default_blueprint
from egograph.viz.residuals import (
    WINDOW_FRAMES,
    check_on_frames,
    estimate_at,
    items_at,
    linearize_estimate,
    merge_items,
    residuals_at,
    stack_estimates,
)

log = logging.getLogger(__name__)

APPLICATION_ID = "egograph"


@dataclass(frozen=True)
class ViewerConfig:
    """What the viewer shows and how it logs.

    Attributes:
        factors: the factor families' configs the residuals are computed
            with (those the estimate was made with; default the smoother's).
        capsules: also log the body's collision capsules every frame.
        outlier_weight: a detection whose robust weight rho'(s)/s is below
            this is marked an outlier: the kernel counts it at less than a
            quarter by default (Cauchy of width k: beyond sqrt(3) k sigmas,
            which a Gaussian 3-vector exceeds 0.2 % of the time at k = 2.5).
        window_frames: frames linearised at once offline.
        live_flush_frames, live_flush_s: :meth:`ViewerLogger.log_frame` sends
            its buffered frames once this many frames or seconds gathered.
        live_length_tolerance_m: buffered frames whose bone lengths differ
            by at most this [m] are drawn on one body, the newest's (an
            online estimator refines its lengths a little every frame; the
            drawing is then off by at most this per bone, the residuals not
            at all).
        floor_margin_m, floor_step_m: floor grid beyond the headset's path, its cell [m].
    """

    factors: FactorsConfig = field(default_factory=FactorsConfig)
    capsules: bool = False
    outlier_weight: float = 0.25
    window_frames: int = WINDOW_FRAMES
    live_flush_frames: int = 15
    live_flush_s: float = 0.5
    live_length_tolerance_m: float = 1e-4
    floor_margin_m: float = 2.0
    floor_step_m: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.outlier_weight <= 1.0:
            raise ValueError(f"outlier_weight must be in (0, 1], got {self.outlier_weight}")
        if self.window_frames < 1 or self.live_flush_frames < 1:
            raise ValueError("window_frames and live_flush_frames must be at least 1")


def confidence_colors(confidence: np.ndarray) -> np.ndarray:
    """(M, 4) uint8 colour of detections of confidence (M,) in [0, 1]: red (0) to green (1)."""
    c = np.clip(np.asarray(confidence, dtype=float), 0.0, 1.0)[:, None]
    rgb = (1.0 - c) * np.array([230.0, 50.0, 50.0]) + c * np.array([40.0, 200.0, 70.0])
    return np.concatenate([rgb, np.full_like(c, 255.0)], axis=1).astype(np.uint8)


def contact_colors(weight: np.ndarray) -> np.ndarray:
    """(M, 4) uint8 colour of contact weights (M,) in [0, 1] (NaN: unknown): grey to green."""
    w = np.nan_to_num(np.clip(np.asarray(weight, dtype=float), 0.0, 1.0))[:, None]
    rgb = (1.0 - w) * np.array([150.0, 150.0, 150.0]) + w * np.array([40.0, 220.0, 70.0])
    return np.concatenate([rgb, np.full_like(w, 255.0)], axis=1).astype(np.uint8)


def annotation_context() -> rr.AnnotationContext:
    """The annotation classes of :data:`entities.CLASS_IDS` with their keypoint connections."""
    classes = []
    for name, cid in ent.CLASS_IDS.items():
        body = name == "body"
        names = sk.JOINTS if body else sk.KEYPOINTS
        classes.append(
            rr.ClassDescription(
                info=rr.AnnotationInfo(id=cid, label=name, color=ent.CLASS_COLORS[name]),
                keypoint_annotations=[rr.AnnotationInfo(id=i, label=n) for i, n in enumerate(names)],
                keypoint_connections=ent.BODY_CONNECTIONS if body else ent.KEYPOINT_CONNECTIONS,
            )
        )
    return rr.AnnotationContext(classes)


class ViewerLogger:
    """Logs egograph data to one rerun recording stream (module docstring).

    Args:
        stream: the rerun stream, its sinks already set (see :func:`open_viewer`).
        rig: the recording's rig (cameras and IMUs name the entities).
        config: what to show.
        closer: called by :meth:`close` with the error that ends the logging
            (None: success); it closes the sinks.
    """

    def __init__(
        self,
        stream: rr.RecordingStream,
        rig: Rig,
        config: ViewerConfig = ViewerConfig(),
        closer: Callable[[BaseException | None], None] | None = None,
    ):
        self.stream = stream
        self.rig = rig
        self.config = config
        self._named: set[str] = set()
        self._headset_measured = True
        self._buffer: list[_Pending] = []
        self._buffer_since = 0.0
        self._closer = closer

    # ---------------------------------------------------------------- static

    def log_static(self, rec: Recording) -> None:
        """The static entities: classes, view coordinates, floor, scene boxes,
        headset and IMU axes, camera frustums and image rectangles."""
        s = self.stream
        s.log("/", annotation_context(), static=True)
        s.log(ent.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        s.log(ent.FLOOR, rr.LineStrips3D(self._floor_grid(rec), radii=0.003, colors=[110, 110, 110]), static=True)
        if rec.scene.boxes:
            s.log(
                ent.SCENE_BOXES,
                rr.Boxes3D(
                    centers=[b.center for b in rec.scene.boxes],
                    half_sizes=[b.half_extents for b in rec.scene.boxes],
                    colors=[140, 110, 80],
                ),
                static=True,
            )
        self._headset_measured = rec.headset is not None
        s.log(ent.HEADSET, rr.TransformAxes3D(0.1), static=True)
        for c in self.rig.cameras:
            T = np.asarray(c.T_head_cam, dtype=float)
            s.log(ent.frustum(c.name), rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
            s.log(
                ent.frustum(c.name),
                rr.Pinhole(
                    image_from_camera=np.asarray(c.K, dtype=float),
                    resolution=[c.width, c.height],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=0.05,
                ),
                static=True,
            )
            s.log(ent.camera(c.name, "image"), rr.Boxes2D(mins=[0.0, 0.0], sizes=[c.width, c.height], colors=[90, 90, 90]), static=True)
            self._static_points(ent.camera(c.name, "detections"), "detection", 2, 4.0)
            self._static_points(ent.camera(c.name, "reprojections"), "reprojection", 2, 3.0)
            s.log(ent.camera(c.name, "errors"), rr.LineStrips2D.from_fields(colors=[[230, 60, 200]], radii=[1.0]), static=True)
            s.log(ent.camera(c.name, "outliers"), rr.Points2D.from_fields(colors=[[255, 0, 0]], radii=[9.0]), static=True)
            s.log(ent.camera(c.name, "truth_outliers"), rr.Points2D.from_fields(colors=[[255, 255, 0]], radii=[6.0]), static=True)
        for p in self.rig.imus:
            s.log(ent.imu(p.name), rr.TransformAxes3D(0.10), static=True)
            s.log(ent.imu_measured(p.name), rr.TransformAxes3D(0.06), static=True)
        body = rr.Points3D.from_fields(keypoint_ids=np.arange(sk.NUM_JOINTS), class_ids=[ent.CLASS_IDS["body"]], radii=[0.02])
        s.log(ent.BODY, body, static=True)
        self._static_points(ent.TRUTH_KEYPOINTS, "truth", 3, 0.015)
        if self.config.factors.learned_prior.enabled:
            self._static_points(ent.PRIOR_KEYPOINTS, "prior", 3, 0.012)
        s.log(ent.FEET, rr.Points3D.from_fields(radii=[0.04]), static=True)
        s.log(ent.TRUTH_FEET, rr.Points3D.from_fields(radii=[0.03]), static=True)
        self._name(ent.CONTACTS_ESTIMATE, ent.FEET_NAMES)
        self._name(ent.CONTACTS_TRUTH, ent.FEET_NAMES)
        imus = tuple(p.name for p in self.rig.imus)
        self._name(ent.HEADING, imus)
        self._name(ent.MOUNTING_ERROR, imus)
        for name in imus:
            self._name(ent.mounting(name), ("x", "y", "z"))
        self._name(ent.BONE_LENGTHS, sk.BONE_NAMES)
        self._name(ent.BONE_LENGTH_ERRORS, sk.BONE_NAMES)

    def _static_points(self, path: str, cls: str, dims: int, radius: float) -> None:
        points = rr.Points2D if dims == 2 else rr.Points3D
        self.stream.log(path, points.from_fields(class_ids=[ent.CLASS_IDS[cls]], radii=[radius]), static=True)

    def _floor_grid(self, rec: Recording) -> list[np.ndarray]:
        """Grid lines on the ground plane around the headset's path (or 3 m around the origin)."""
        n, offset = rec.scene.floor_plane()
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        if rec.headset is not None and len(rec.headset.p_world_head):
            p = rec.headset.p_world_head
            lo_u, hi_u = (p @ u).min(), (p @ u).max()
            lo_v, hi_v = (p @ v).min(), (p @ v).max()
        else:
            lo_u = lo_v = -1.0
            hi_u = hi_v = 1.0
        m, step = self.config.floor_margin_m, self.config.floor_step_m
        us = np.arange(np.floor((lo_u - m) / step), np.ceil((hi_u + m) / step) + 1) * step
        vs = np.arange(np.floor((lo_v - m) / step), np.ceil((hi_v + m) / step) + 1) * step
        o = n * offset
        lines = [np.stack([o + a * u + vs[0] * v, o + a * u + vs[-1] * v]) for a in us]
        lines += [np.stack([o + us[0] * u + b * v, o + us[-1] * u + b * v]) for b in vs]
        return lines

    def _name(self, path: str, labels: Sequence[str]) -> None:
        if path not in self._named:
            self.stream.log(path, rr.SeriesLines(names=list(labels)), static=True)
            self._named.add(path)

    # ---------------------------------------------------------------- offline

    def log_batch(self, rec: Recording, estimate: Estimate | None = None) -> int:
        """Every frame of ``rec`` (its measurements, its truth) and, with an
        estimate on its frames, the estimate and every factor's residuals,
        window by window; returns the number of frames. The residuals come
        from the recording without its truth, as the estimator saw it."""
        start = time.perf_counter()
        problem = with_learned_prior(build_problem(dataclasses.replace(rec, truth=None, estimate=None)), self.config.factors.learned_prior)
        T = problem.num_frames
        if estimate is None:
            for a in range(0, T, self.config.window_frames):
                frames = np.arange(a, min(a + self.config.window_frames, T))
                self.send_block(FrameBlock(frames, problem.stamps_ns[frames], sensor_rows(problem, frames)))
        else:
            for frames, lins, weights in linearize_estimate(problem, estimate, self.config.factors, self.config.window_frames):
                self.send_block(self._block(problem, frames, estimate_at(estimate, frames), lins, weights, rec.truth))
        if rec.truth is not None:
            self.log_truth(problem, rec.truth)
        if problem.pose_prior is not None:
            self.log_prior(problem)
        if estimate is not None and estimate.dynamics is not None:
            self.log_dynamics(problem, estimate, rec.scene)
        log.info("logged %d frames in %.1f s", T, time.perf_counter() - start)
        return T

    def log_dynamics(self, problem: Problem, estimate: Estimate, scene: Scene) -> None:
        """A physics estimate's contact forces (arrows at the sole points),
        centre of mass and its floor projection, residual root wrench and
        joint torques, at its frames that are ``problem``'s."""
        d = estimate.dynamics
        frames, rows = match_stamps(problem.stamps_ns, estimate.stamps_ns)
        idx = self._index(frames, problem.stamps_ns[frames])
        F, P = len(frames), d.contact_points.shape[1]
        arrows = rr.Arrows3D.columns(origins=d.contact_points[rows].reshape(-1, 3),
                                     vectors=(d.contact_forces[rows] * ent.FORCE_SCALE_M_PER_N).reshape(-1, 3))  # fmt: skip
        self.stream.send_columns(ent.FORCES, indexes=idx, columns=arrows.partition(np.full(F, P)))
        n, offset = scene.floor_plane()
        com = d.com[rows]
        ground = com - ((com @ n) - offset)[:, None] * n
        cols = rr.Points3D.columns(positions=np.stack([com, ground], axis=1).reshape(-1, 3))
        self.stream.send_columns(ent.COM, indexes=idx, columns=cols.partition(np.full(F, 2)))
        self._scalars(ent.ROOT_WRENCH, idx, d.root_wrench[rows], ent.WRENCH_NAMES)
        self._scalars(ent.VERTICAL_FORCE, idx, (d.contact_forces[rows] @ n).sum(axis=1)[:, None], ("vertical",))
        torques = d.joint_torques[rows].reshape(F, sk.NUM_BONES, 3)
        for j, joint in enumerate(sk.JOINTS[1:]):
            self._scalars(ent.torque(joint), idx, torques[:, j], ("x", "y", "z"))

    def log_truth(self, problem: Problem, truth: Truth) -> None:
        """The truth on every frame of ``problem``: keypoints, feet and contacts, outlier flags."""
        T = problem.num_frames
        for a in range(0, T, self.config.window_frames):
            frames = np.arange(a, min(a + self.config.window_frames, T))
            sensors = sensor_rows(problem, frames)
            self._send_truth(frames, problem.stamps_ns[frames], sensors, truth_rows(problem, frames, truth))

    def log_prior(self, problem: Problem) -> None:
        """The learned prior's prediction alone on every frame of ``problem``
        (:func:`~egograph.prior.predict.state_from_prediction`): its keypoints."""
        state = state_from_prediction(problem, problem.pose_prior, self.config.factors.headset)
        keypoints = body_batch(state).kin.keypoints()
        for a in range(0, problem.num_frames, self.config.window_frames):
            frames = np.arange(a, min(a + self.config.window_frames, problem.num_frames))
            shown = np.ones((len(frames), keypoints.shape[1]), dtype=bool)
            self._points(ent.PRIOR_KEYPOINTS, self._index(frames, problem.stamps_ns[frames]), keypoints[frames], shown, 3, keypoints=True)

    def _block(
        self,
        problem: Problem,
        frames: np.ndarray,
        estimate: Estimate | None,
        lins: Sequence[Linearization],
        weights: np.ndarray | None,
        truth: Truth | None,
    ) -> FrameBlock:
        sensors = sensor_rows(problem, frames)
        est = res = None
        if estimate is not None:
            est = estimate_rows(problem, estimate, sensors, self.config.factors, truth, self.config.capsules)
        if lins:
            res = residuals_at(lins, frames, problem.rig, self.config.factors)
        return FrameBlock(frames, problem.stamps_ns[frames], sensors, est, res, weights)

    # ---------------------------------------------------------------- live

    def log_frame(
        self,
        problem: Problem,
        frame: int,
        estimate: Estimate | None = None,
        linearizations: Sequence[Linearization] = (),
        contact_weights: np.ndarray | None = None,
        truth: Truth | None = None,
    ) -> None:
        """One frame, live.

        Args:
            problem: the measurements (frame indices are ``problem``'s).
            frame: the frame to log.
            estimate: the estimate of that frame alone (one stamp, equal to
                ``problem.stamps_ns[frame]``), or None.
            linearizations: factors linearised at the current estimate whose
                frames are ``problem``'s (e.g. the fixed-lag window's); those
                counted at ``frame`` are shown.
            contact_weights: (2,) the estimator's contact weights at ``frame``.
            truth: for the mounting and bone-length errors (never the estimator's).

        Here only the frame's items are copied out of ``linearizations``
        (no Jacobians kept); the frame is buffered, and the buffer is turned
        into one block, vectorised, and sent every ``config.live_flush_frames``
        frames or ``config.live_flush_s`` seconds, whichever first (and
        whenever the next frame cannot join it: another problem, a frame not
        after the last, different families present); :meth:`flush` sends at
        once. A frame may be logged again later (e.g. once it leaves a
        fixed-lag window): the viewer shows the last one sent.
        """
        frame = int(frame)
        if estimate is not None:
            check_on_frames(problem, estimate, np.array([frame]))
        weights = None if contact_weights is None else np.asarray(contact_weights, dtype=float).reshape(1, 2)
        # only cheap copies here; the work is done per buffer, vectorised, in flush()
        pending = _Pending(problem, frame, estimate, items_at(linearizations, frame), weights, truth)
        if self._buffer and not self._buffer[-1].joins(pending):
            self.flush()
        if not self._buffer:
            self._buffer_since = time.perf_counter()
        self._buffer.append(pending)
        if len(self._buffer) >= self.config.live_flush_frames or time.perf_counter() - self._buffer_since >= self.config.live_flush_s:
            self.flush()

    def flush(self) -> None:
        """Send the frames buffered by :meth:`log_frame`, as one block."""
        if not self._buffer:
            return
        pending, self._buffer = self._buffer, []
        first = pending[0]
        problem = first.problem
        frames = np.array([p.frame for p in pending], dtype=np.int64)
        est = res = weights = None
        if first.estimate is not None:
            est = concat_rows([
                estimate_rows(
                    problem,
                    stack_estimates([p.estimate for p in run]),
                    sensor_rows(problem, np.array([p.frame for p in run])),
                    self.config.factors,
                    first.truth,
                    self.config.capsules,
                )
                for run in self._length_runs(pending)
            ])
        if first.items:
            res = residuals_at(merge_items([i for p in pending for i in p.items]), frames, problem.rig, self.config.factors)
        if first.weights is not None:
            weights = np.concatenate([p.weights for p in pending])
        self.send_block(FrameBlock(frames, problem.stamps_ns[frames], sensor_rows(problem, frames), est, res, weights))

    def _length_runs(self, pending: list[_Pending]) -> list[list[_Pending]]:
        """Consecutive frames whose bone lengths stay within live_length_tolerance_m of the run's first."""
        runs = [[pending[0]]]
        for p in pending[1:]:
            if np.max(np.abs(p.estimate.bone_lengths - runs[-1][0].estimate.bone_lengths)) > self.config.live_length_tolerance_m:
                runs.append([])
            runs[-1].append(p)
        return runs

    # ---------------------------------------------------------------- sending a block

    def _index(self, frames: np.ndarray, stamps_ns: np.ndarray) -> list[rr.TimeColumn]:
        return [
            rr.TimeColumn(ent.FRAME_TIMELINE, sequence=np.asarray(frames, dtype=np.int64)),
            rr.TimeColumn(ent.TIME_TIMELINE, duration=np.asarray(stamps_ns, dtype=np.int64).astype("timedelta64[ns]")),
        ]

    def _scalars(self, path: str, index, values: np.ndarray, labels: Sequence[str]) -> None:
        self._name(path, labels)
        self.stream.send_columns(path, indexes=index, columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)))

    def _points(
        self,
        path: str,
        index,
        positions: np.ndarray,
        mask: np.ndarray,
        dims: int,
        keypoints: bool = False,
        colors: np.ndarray | None = None,
    ) -> None:
        """Per-frame point sets: ``positions`` (F, P, d) where ``mask`` (F, P)
        (an empty set where none, which clears the frame); ``keypoints``: with
        their index as keypoint id; ``colors`` (M, 4), one per point shown."""
        archetype = rr.Points2D if dims == 2 else rr.Points3D
        extra = {} if colors is None else {"colors": colors}
        if keypoints:
            extra["keypoint_ids"] = np.nonzero(mask)[1]
        cols = archetype.columns(positions=positions[mask], **extra)
        self.stream.send_columns(path, indexes=index, columns=cols.partition(mask.sum(axis=1)))

    def _transforms(self, path: str, frames, stamps, T: np.ndarray) -> None:
        ok = np.all(np.isfinite(T[:, :3, :]), axis=(1, 2))
        if np.any(ok):
            self.stream.send_columns(
                path,
                indexes=self._index(frames[ok], stamps[ok]),
                columns=rr.Transform3D.columns(translation=T[ok, :3, 3], quaternion=_xyzw(T[ok, :3, :3])),
            )

    def send_block(self, block: FrameBlock) -> None:
        """Send every per-frame entity of ``block`` (one send_columns each)."""
        frames, stamps = block.frames, block.stamps_ns
        idx = self._index(frames, stamps)
        sensors, est, res = block.sensors, block.estimate, block.residuals
        if self._headset_measured:
            self._transforms(ent.HEADSET, frames, stamps, sensors.T_world_head)
        elif est is not None:
            self._transforms(ent.HEADSET, frames, stamps, est.T_world_head)
        for cam, px in sensors.pixels.items():
            detected = np.all(np.isfinite(px), axis=-1)
            colors = confidence_colors(sensors.confidence[cam][detected])
            self._points(ent.camera(cam, "detections"), idx, px, detected, 2, keypoints=True, colors=colors)
            if est is not None:
                rep = est.reprojections[cam]
                shown = np.all(np.isfinite(rep), axis=-1)
                self._points(ent.camera(cam, "reprojections"), idx, rep, shown, 2, keypoints=True)
                linked = detected & shown
                if res is not None and cam in res.cameras:
                    linked &= np.isfinite(res.cameras[cam].weight)
                strips = np.stack([px[linked], rep[linked]], axis=1)
                cols = rr.LineStrips2D.columns(strips=strips.astype(np.float32))
                self.stream.send_columns(ent.camera(cam, "errors"), indexes=idx, columns=cols.partition(linked.sum(axis=1)))
            if res is not None and cam in res.cameras:
                with np.errstate(invalid="ignore"):
                    outlier = detected & (res.cameras[cam].weight < self.config.outlier_weight)
                self._points(ent.camera(cam, "outliers"), idx, px, outlier, 2, keypoints=True)
        if est is not None:
            self._send_estimate(block, idx)
        if block.contact_weights is not None:
            self._scalars(ent.CONTACTS_ESTIMATE, idx, block.contact_weights, ent.FEET_NAMES)
            if est is not None:
                colors = contact_colors(block.contact_weights.reshape(-1))
                self._points(ent.FEET, idx, est.p_world_sole, np.ones((len(frames), 2), dtype=bool), 3, colors=colors)
        if res is not None:
            for family, cost in res.costs.items():
                self._scalars(ent.total(family), idx, cost[:, None], (family,))
            for series in res.series:
                self._scalars(series.path, idx, series.values, series.labels)

    def _send_estimate(self, block: FrameBlock, idx) -> None:
        est, frames, stamps = block.estimate, block.frames, block.stamps_ns
        F = len(frames)
        cols = rr.Points3D.columns(positions=est.p_world_joint.reshape(-1, 3))
        self.stream.send_columns(ent.BODY, indexes=idx, columns=cols.partition(np.full(F, sk.NUM_JOINTS)))
        if est.capsule_T is not None:
            if ent.CAPSULES not in self._named:  # the capsules' shape, from the first estimate sent
                lengths, radii = capsule_geometry(BodyModel.template().with_bone_lengths(est.bone_lengths[0]))
                fields = rr.Capsules3D.from_fields(lengths=lengths, radii=radii, colors=[[70, 130, 230, 90]])
                self.stream.log(ent.CAPSULES, fields, static=True)
                self._named.add(ent.CAPSULES)
            C = est.capsule_T.shape[1]
            q = _xyzw(est.capsule_T[..., :3, :3].reshape(-1, 3, 3))
            cols = rr.Capsules3D.columns(translations=est.capsule_T[..., :3, 3].reshape(-1, 3), quaternions=q)
            self.stream.send_columns(ent.CAPSULES, indexes=idx, columns=cols.partition(np.full(F, C)))
        for name, T in est.T_world_imu.items():
            self._transforms(ent.imu(name), frames, stamps, T)
        for name, R in est.R_imu_measured.items():
            self._transforms(ent.imu_measured(name), frames, stamps, lie.make_pose(R, np.zeros((F, 3))))
        for name, rotvec in est.mounting_deg.items():
            self._scalars(ent.mounting(name), idx, rotvec, ("x", "y", "z"))
        imus = tuple(p.name for p in self.rig.imus)
        self._scalars(ent.HEADING, idx, est.heading_deg, imus)
        self._scalars(ent.BONE_LENGTHS, idx, est.bone_lengths, sk.BONE_NAMES)
        if est.mounting_error_deg is not None:
            self._scalars(ent.MOUNTING_ERROR, idx, est.mounting_error_deg, imus)
        if est.bone_length_errors is not None:
            self._scalars(ent.BONE_LENGTH_ERRORS, idx, est.bone_length_errors, sk.BONE_NAMES)

    def _send_truth(self, frames, stamps, sensors, truth) -> None:
        idx = self._index(frames, stamps)
        known = np.all(np.isfinite(truth.keypoints), axis=-1)
        self._points(ent.TRUTH_KEYPOINTS, idx, truth.keypoints, known, 3, keypoints=True)
        ankles = np.all(np.isfinite(truth.ankles), axis=-1)
        self._points(ent.TRUTH_FEET, idx, truth.ankles, ankles, 3, colors=contact_colors(truth.contacts[ankles]))
        if np.isfinite(truth.contacts).any():
            self._scalars(ent.CONTACTS_TRUTH, idx, truth.contacts, ent.FEET_NAMES)
        for cam, flags in truth.outliers.items():
            px = sensors.pixels.get(cam)
            if px is not None:
                shown = flags & np.all(np.isfinite(px), axis=-1)
                self._points(ent.camera(cam, "truth_outliers"), idx, px, shown, 2, keypoints=True)

    # ---------------------------------------------------------------- closing

    def close(self, error: BaseException | None = None) -> None:
        """Flush and close the sinks (an .rrd file is committed unless ``error``)."""
        if error is None:
            self.flush()
        closer, self._closer = self._closer, None
        if closer is not None:
            closer(error)

    def __enter__(self) -> "ViewerLogger":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(exc)


def _xyzw(R: np.ndarray) -> np.ndarray:
    """(N, 4) rerun quaternions (x, y, z, w) of rotations (N, 3, 3)."""
    return lie.quat_wxyz_to_xyzw(lie.matrix_to_quat(R))


@dataclass(frozen=True)
class _Pending:
    """A frame given to :meth:`ViewerLogger.log_frame`, not sent yet."""

    problem: Problem
    frame: int
    estimate: Estimate | None
    items: list[Linearization]
    weights: np.ndarray | None
    truth: Truth | None

    def _kinds(self) -> tuple:
        return tuple(sorted({(i.family, i.meta.get("camera")) for i in self.items}, key=str))

    def joins(self, later: "_Pending") -> bool:
        """Whether ``later`` can be sent in one block with this frame (and those before it)."""
        return (
            later.problem is self.problem
            and later.frame > self.frame
            and (later.estimate is None) == (self.estimate is None)
            and (later.weights is None) == (self.weights is None)
            and later.truth is self.truth
            and later._kinds() == self._kinds()
        )


# --------------------------------------------------------------------------
# sinks
# --------------------------------------------------------------------------


def open_viewer(
    rig: Rig,
    rrd: str | os.PathLike | None = None,
    *,
    spawn: bool = False,
    connect: bool = False,
    url: str | None = None,
    config: ViewerConfig = ViewerConfig(),
    recording_name: str | None = None,
) -> ViewerLogger:
    """A :class:`ViewerLogger` on a new rerun stream with the default
    blueprint, sending to exactly one of: an ``rrd`` file (written
    atomically: it appears complete at :meth:`ViewerLogger.close`, never
    half-written), a spawned viewer (``spawn``), or a running viewer
    (``connect``, at ``url`` or :data:`DEFAULT_URL`; ValueError when nothing
    listens there). Use it as a context manager."""
    if sum([rrd is not None, spawn, connect]) != 1:
        raise ValueError("send the viewer's data to exactly one of: an .rrd file, spawn, connect")
    stream = rr.RecordingStream(APPLICATION_ID)
    if recording_name:
        stream.send_recording_name(recording_name)
    blueprint = default_blueprint(rig)
    if rrd is None:
        if spawn:
            stream.spawn(default_blueprint=blueprint)
        else:
            _check_listening(url or DEFAULT_URL)  # rerun's connect waits for ever on no listener
            stream.connect_grpc(url, default_blueprint=blueprint)

        def close_live(error: BaseException | None) -> None:
            stream.flush()
            stream.disconnect()

        return ViewerLogger(stream, rig, config, close_live)

    # rerun's binary stream is read once, at the end: a stream read in parts
    # does not concatenate into a valid .rrd (rerun 0.41: CRC errors), so the
    # encoded recording (about the file's size) stays in memory until then
    binary = stream.binary_stream()
    stream.send_blueprint(blueprint)

    def close_file(error: BaseException | None) -> None:
        try:
            if error is None:
                stream.flush()
                data = binary.read(flush=True) or b""
                with atomic_output(Path(rrd), "wb") as f:
                    f.write(data)
        finally:
            stream.disconnect()

    return ViewerLogger(stream, rig, config, close_file)


DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
"""Where a viewer started with ``rerun`` listens."""


def _check_listening(url: str, timeout_s: float = 2.0) -> None:
    """ValueError unless something accepts TCP connections at ``url``'s host and port."""
    parts = urllib.parse.urlsplit(url)
    if not parts.hostname or parts.port is None:
        raise ValueError(f"not a rerun viewer URL (rerun+http://HOST:PORT/proxy): {url!r}")
    try:
        socket.create_connection((parts.hostname, parts.port), timeout=timeout_s).close()
    except OSError as exc:
        reason = exc.strerror or exc
        raise ValueError(f"no rerun viewer listens at {url} ({reason}); start one with 'rerun', or use --spawn or --rrd") from None


def write_rrd(
    path: str | os.PathLike, rec: Recording, estimate: Estimate | None = None, config: ViewerConfig = ViewerConfig()
) -> None:
    """Write ``rec`` (and ``estimate``, default the recording's own) to an .rrd file."""
    estimate = rec.estimate if estimate is None else estimate
    with open_viewer(rec.rig, path, config=config, recording_name=Path(path).stem) as viewer:
        viewer.log_static(rec)
        viewer.log_batch(rec, estimate)
