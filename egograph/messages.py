"""Sensor messages one at a time, as a live device delivers them.

A recording is a set of whole streams (:mod:`egograph.recording`); a live
estimator sees one message after another instead. These are those messages:
one headset pose, one camera's detections of one image, one IMU sample. Stamps
are int64 nanoseconds on the device clock; quaternions (w, x, y, z).

:func:`messages_from_recording` replays a recording in the order a device
would deliver it (by stamp; at equal stamps IMU samples, then the headset,
then the cameras in rig order). Truth and estimates are never replayed.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from egograph.recording import Recording


@dataclass(frozen=True)
class HeadsetMessage:
    """One headset (VSLAM) pose: ``p_world_head`` (3,) [m], ``q_world_head`` (4,) (w, x, y, z)."""

    stamp_ns: int
    p_world_head: np.ndarray
    q_world_head: np.ndarray


@dataclass(frozen=True)
class KeypointMessage:
    """One camera image's detections of the K keypoints (fields as in
    :class:`egograph.recording.KeypointStream`, one row): ``pixels`` (K, 2)
    [px], ``depth`` (K,) range [m], ``confidence`` (K,), ``visible`` (K,) bool."""

    camera: str
    stamp_ns: int
    pixels: np.ndarray
    depth: np.ndarray
    confidence: np.ndarray
    visible: np.ndarray


@dataclass(frozen=True)
class ImuMessage:
    """One IMU sample: orientation ``q_world_sensor`` (4,) (w, x, y, z), sensor
    to world, ``specific_force`` (3,) [m/s^2] and ``angular_velocity`` (3,)
    [rad/s] in the sensor frame (each None when the device does not send it)."""

    sensor: str
    stamp_ns: int
    q_world_sensor: np.ndarray
    specific_force: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None


Message = HeadsetMessage | KeypointMessage | ImuMessage

_PRIORITY = {ImuMessage: 0, HeadsetMessage: 1, KeypointMessage: 2}
"""Delivery order of messages with equal stamps."""


def messages_from_recording(rec: Recording) -> Iterator[Message]:
    """Every device message of ``rec`` in delivery order (module docstring)."""

    def headset() -> Iterator[Message]:
        h = rec.headset
        for i in range(len(h.stamps_ns)):
            yield HeadsetMessage(int(h.stamps_ns[i]), h.p_world_head[i], h.q_world_head[i])

    def camera(name: str) -> Iterator[Message]:
        kp = rec.keypoints[name]
        for i in range(len(kp.stamps_ns)):
            yield KeypointMessage(name, int(kp.stamps_ns[i]), kp.pixels[i], kp.depth[i], kp.confidence[i], kp.visible[i])

    def imu(name: str) -> Iterator[Message]:
        s = rec.imus[name]
        for i in range(len(s.stamps_ns)):
            yield ImuMessage(name, int(s.stamps_ns[i]), s.q_world_sensor[i], s.specific_force[i], s.angular_velocity[i])

    streams: list[Iterator[Message]] = [imu(n) for n in rec.imus]
    if rec.headset is not None:
        streams.append(headset())
    streams += [camera(n) for n in rec.keypoints]
    keyed = [_keyed(s, rank) for rank, s in enumerate(streams)]
    for _, message in heapq.merge(*keyed, key=lambda item: item[0]):
        yield message


def _keyed(stream: Iterator[Message], rank: int) -> Iterator[tuple[tuple[int, int, int], Message]]:
    """``stream`` with sort keys (stamp, message-type priority, stream rank)."""
    for m in stream:
        yield (m.stamp_ns, _PRIORITY[type(m)], rank), m
