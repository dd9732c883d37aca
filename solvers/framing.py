"""Live messages grouped into the estimator's frames.

The estimator's frames are the stamps of the camera images and headset poses
(as offline, :mod:`egograph.solvers.problem`). Messages arrive in stamp
order; a frame is complete when the first message with a later stamp
arrives (or when the stream ends: :meth:`FrameAssembler.finish`).

IMU samples (60 Hz against 30 Hz frames) are folded into the frame that
follows them: each frame carries, per IMU, its latest sample at or before the
frame's stamp, if that is at most ``imu_max_age_ns`` old, and every sample's
specific force since the previous frame (rotated by its reported
orientation, for the accelerometer factor). One update per frame, never one
per sample.

Bad messages never stop the stream; each is dropped with a logged warning:
a message older than the last completed frame (out of order), a second
message of one sensor at one stamp (duplicate), an IMU sample older than that
IMU's last, a sensor the rig does not have, a quaternion that is not finite
or not of unit norm (within :data:`egograph.lie.UNIT_QUATERNION_TOLERANCE`),
detections whose shapes do not match the rig's keypoints, and a headset pose
that jumps implausibly from the last accepted one (implausible: further
than a head moves in the time between them,
:func:`~egograph.solvers.problem.headset_positions_agree`). The first pose is
accepted as it comes. So that a tracker that really relocalised is not
locked out, ``spike_poses + 1`` consecutive rejected poses that agree with
each other are taken as its new position (logged;
:class:`~egograph.solvers.problem.HeadsetGateConfig`): a run of up to
``spike_poses`` wild poses is a spike, a longer one a move.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from egograph import lie
from egograph.messages import HeadsetMessage, ImuMessage, KeypointMessage, Message
from egograph.recording import Rig
from egograph.solvers.problem import HeadsetGateConfig, headset_positions_agree

log = logging.getLogger(__name__)


@dataclass
class FrameMeasurements:
    """What the device reported for one frame.

    Attributes:
        stamp_ns: frame stamp.
        T_world_head: (4, 4) headset pose, or None.
        detections: camera name -> its detections at this stamp.
        R_world_sensor: IMU name -> (3, 3) orientation of its latest sample,
            omega_sensor: its gyroscope rate (3,) [rad/s] (0 if it has none
            finite) and imu_lead_s: this frame's stamp minus its stamp [s].
        specific_force: IMU name -> (stamps (n,) int64 [ns], ``R_meas f``
            (n, 3) [m/s^2]) of the samples after the previous frame's stamp
            up to this one's (those with a finite specific force).
    """

    stamp_ns: int
    T_world_head: np.ndarray | None = None
    detections: dict[str, KeypointMessage] = field(default_factory=dict)
    R_world_sensor: dict[str, np.ndarray] = field(default_factory=dict)
    omega_sensor: dict[str, np.ndarray] = field(default_factory=dict)
    imu_lead_s: dict[str, float] = field(default_factory=dict)
    specific_force: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


@dataclass
class AssemblerCounts:
    """Messages dropped, by reason."""

    out_of_order: int = 0
    duplicate: int = 0
    invalid: int = 0
    unknown_sensor: int = 0
    implausible: int = 0


class FrameAssembler:
    """Groups a time-ordered message stream into :class:`FrameMeasurements`;
    ``gate`` tells an implausible headset pose (module docstring)."""

    def __init__(self, rig: Rig, imu_max_age_ns: int = 50_000_000, gate: HeadsetGateConfig = HeadsetGateConfig()):
        self.rig = rig
        self.imu_max_age_ns = int(imu_max_age_ns)
        self.gate = gate
        self._head_last: tuple[int, np.ndarray] | None = None  # (stamp [ns], p_world_head [m])
        self._head_run: list[tuple[int, np.ndarray]] = []
        self.counts = AssemblerCounts()
        self._cameras = {c.name for c in rig.cameras}
        self._imus = {p.name for p in rig.imus}
        self._pending: FrameMeasurements | None = None
        self._last_closed_ns: int | None = None
        self._imu_last: dict[str, tuple[int, np.ndarray, np.ndarray]] = {}
        self._rateless: set[str] = set()  # IMUs already logged for a sample without a finite rate
        self._forces: dict[str, list[tuple[int, np.ndarray]]] = {}

    def push(self, message: Message) -> FrameMeasurements | None:
        """Take one message; returns the frame it completed, if any."""
        stamp = int(message.stamp_ns)
        if self._last_closed_ns is not None and stamp <= self._last_closed_ns:
            self._drop("out_of_order", message, f"stamp {stamp} ns is not after the last completed frame ({self._last_closed_ns} ns)")
            return None
        done = None
        if self._pending is not None and stamp > self._pending.stamp_ns:
            done = self._close()
        if isinstance(message, ImuMessage):
            self._take_imu(message)
        elif isinstance(message, HeadsetMessage):
            self._take_headset(message)
        elif isinstance(message, KeypointMessage):
            self._take_keypoints(message)
        else:
            raise TypeError(f"not a sensor message: {type(message).__name__}")
        return done

    def finish(self) -> FrameMeasurements | None:
        """The last frame, at the end of the stream."""
        return self._close() if self._pending is not None else None

    # ------------------------------------------------------------------

    def _frame(self, stamp: int) -> FrameMeasurements:
        if self._pending is None:
            self._pending = FrameMeasurements(stamp)
        return self._pending

    def _close(self) -> FrameMeasurements:
        frame, self._pending = self._pending, None
        for name, (stamp, R, omega) in self._imu_last.items():
            if frame.stamp_ns - stamp <= self.imu_max_age_ns:
                frame.R_world_sensor[name] = R
                frame.omega_sensor[name] = omega
                frame.imu_lead_s[name] = (frame.stamp_ns - stamp) * 1e-9
        for name, samples in self._forces.items():
            if samples:
                frame.specific_force[name] = (
                    np.array([st for st, _ in samples], dtype=np.int64), np.stack([v for _, v in samples])
                )
        self._forces = {}
        self._last_closed_ns = frame.stamp_ns
        return frame

    def _take_imu(self, m: ImuMessage) -> None:
        if m.sensor not in self._imus:
            self._drop("unknown_sensor", m, f"the rig has no IMU {m.sensor!r}")
            return
        last = self._imu_last.get(m.sensor)
        if last is not None and m.stamp_ns <= last[0]:
            self._drop("out_of_order" if m.stamp_ns < last[0] else "duplicate", m, f"not after its previous sample ({last[0]} ns)")
            return
        try:
            q = lie.check_unit_quaternions(m.q_world_sensor, f"IMU {m.sensor} q_world_sensor")
        except lie.QuaternionError as exc:
            self._drop("invalid", m, str(exc))
            return
        # a sample after the pending frame's stamp belongs to the next frame:
        # the pending frame was closed before this call took it
        R = lie.quat_to_matrix(q)
        omega = np.zeros(3) if m.angular_velocity is None else np.asarray(m.angular_velocity, dtype=float).reshape(-1)
        if omega.shape != (3,) or not np.all(np.isfinite(omega)):
            if m.sensor not in self._rateless:
                log.warning(
                    "IMU %s sample at %d ns: angular velocity %s is not a finite 3-vector; such samples are not carried "
                    "to their frame's instant (logged once per IMU)", m.sensor, m.stamp_ns, omega,
                )  # fmt: skip
                self._rateless.add(m.sensor)
            omega = np.zeros(3)
        self._imu_last[m.sensor] = (int(m.stamp_ns), R, omega)
        if m.specific_force is not None:
            f = np.asarray(m.specific_force, dtype=float)
            if f.shape == (3,) and np.all(np.isfinite(f)):
                self._forces.setdefault(m.sensor, []).append((int(m.stamp_ns), R @ f))
            else:
                log.warning("IMU %s sample at %d ns: specific force %s is not a finite 3-vector; orientation only", m.sensor, m.stamp_ns, f)

    def _take_headset(self, m: HeadsetMessage) -> None:
        try:
            q = lie.check_unit_quaternions(m.q_world_head, "headset q_world_head")
        except lie.QuaternionError as exc:
            self._drop("invalid", m, str(exc))
            return
        p = np.asarray(m.p_world_head, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            self._drop("invalid", m, f"headset position {p} is not a finite 3-vector")
            return
        frame = self._frame(int(m.stamp_ns))
        if frame.T_world_head is not None:
            self._drop("duplicate", m, "a second headset pose at this stamp")
            return
        if self._head_plausible(m, (int(m.stamp_ns), p)):
            frame.T_world_head = lie.make_pose(lie.quat_to_matrix(q), p)

    def _head_plausible(self, m: HeadsetMessage, pose: tuple[int, np.ndarray]) -> bool:
        """Whether to accept a headset position (stamp [ns], p [m]; module
        docstring); drops the message if not."""

        def agree(a, b) -> bool:
            return bool(headset_positions_agree((b[0] - a[0]) * 1e-9, a[1], b[1], self.gate))

        last = self._head_last
        if last is None or agree(last, pose):
            self._head_last, self._head_run = pose, []
            return True
        if self._head_run and not agree(self._head_run[-1], pose):
            self._head_run = []
        self._head_run.append(pose)
        with np.errstate(over="ignore", invalid="ignore"):
            dist = float(np.linalg.norm(pose[1] - last[1]))
        since = (pose[0] - last[0]) * 1e-9
        if len(self._head_run) > self.gate.spike_poses:
            log.warning(
                "headset: %d consecutive poses agree with each other but not with the last accepted one (%.3g m from "
                "it, %.2f s earlier): taken as the tracker's relocalisation, accepted from %d ns on",
                len(self._head_run), dist, since, pose[0],
            )
            self._head_last, self._head_run = pose, []
            return True
        reach = self.gate.margin_m + self.gate.max_speed_mps * since
        why = f"{dist:.3g} m from the last accepted pose {since:.3f} s earlier (a head moves up to {reach:.2f} m in that time)"
        self._drop("implausible", m, why)
        return False

    def _take_keypoints(self, m: KeypointMessage) -> None:
        if m.camera not in self._cameras:
            self._drop("unknown_sensor", m, f"the rig has no camera {m.camera!r}")
            return
        K = len(self.rig.keypoint_names)
        shapes = (np.shape(m.pixels), np.shape(m.depth), np.shape(m.confidence), np.shape(m.visible))
        if shapes != ((K, 2), (K,), (K,), (K,)):
            self._drop("invalid", m, f"detection shapes {shapes} do not match the rig's {K} keypoints")
            return
        frame = self._frame(int(m.stamp_ns))
        if m.camera in frame.detections:
            self._drop("duplicate", m, f"a second image of camera {m.camera} at this stamp")
            return
        frame.detections[m.camera] = m

    def _drop(self, reason: str, m: Message, why: str) -> None:
        setattr(self.counts, reason, getattr(self.counts, reason) + 1)
        log.warning("dropped %s message at %d ns (%s): %s", type(m).__name__, m.stamp_ns, reason.replace("_", " "), why)
