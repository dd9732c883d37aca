"""A recording replayed through the streaming estimator, as a live device would
feed it: causal and fixed-lag smoothed estimates, per-frame latency, peak memory.

::

    Recording --messages_from_recording--> FixedLagEstimator.push --> StreamOutput per frame
        --> causal Estimate (each frame when newest), smoothed Estimate (each frame leaving the window), StreamStats
"""

from __future__ import annotations

import logging
import resource
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np
from tqdm import tqdm

from egograph import lie
from egograph.body.model import BodyModel
from egograph.messages import Message, messages_from_recording
from egograph.recording import Estimate, Recording, Rig
from egograph.solvers.fixed_lag import FixedLagConfig, FixedLagEstimator, FrameEstimate, StreamOutput
from egograph.solvers.problem import ProblemError, check_anchored

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StreamStats:
    """What a replay measured.

    Attributes:
        frames: frames output; skipped: frames not solved (real time, behind);
        recoveries: smoother restarts; dropped_messages: by reason.
        latency_ms: update latency of the solved frames (median, p99, max) [ms].
        relinearisations: their mean relinearisations per frame
            (:attr:`StreamOutput.relinearisations`).
        wall_s: wall time of the whole replay [s]; peak_rss_mb: peak resident memory [MB].
    """

    frames: int
    skipped: int
    recoveries: int
    dropped_messages: dict[str, int]
    latency_ms: dict[str, float]
    wall_s: float
    peak_rss_mb: float
    relinearisations: float = 0.0


def estimate_from_frames(frames: list[FrameEstimate], rig: Rig, method: str) -> Estimate:
    """An :class:`Estimate` (per-frame calibrations) from frame estimates."""
    if not frames:
        raise ValueError("no frames to make an estimate of")
    frames = sorted(frames, key=lambda f: f.frame)
    q = BodyModel.to_q(np.stack([f.T_world_pelvis for f in frames]), np.stack([f.R_local for f in frames]))
    R_mount = np.stack([f.R_seg_imu for f in frames])  # (N, I, 3, 3)
    heading = np.stack([f.heading for f in frames])  # (N, I)
    clock = np.stack([f.clock_offset_s for f in frames])  # (N, I)
    return Estimate(
        method=method,
        stamps_ns=np.array([f.stamp_ns for f in frames], dtype=np.int64),
        q=q,
        keypoints=np.stack([f.keypoints for f in frames]),
        bone_lengths=frames[-1].bone_lengths.copy(),
        imu_mountings={p.name: lie.matrix_to_quat(R_mount[:, i]) for i, p in enumerate(rig.imus)},
        imu_heading_offsets={p.name: heading[:, i].copy() for i, p in enumerate(rig.imus)},
        imu_clock_offsets={p.name: clock[:, i].copy() for i, p in enumerate(rig.imus)},
    )


def check_streamable(rec: Recording) -> None:
    """Raise ProblemError before the first message where ``rec`` cannot be
    streamed: nothing places the body in the world
    (:func:`~egograph.solvers.problem.check_anchored`), or no camera or
    headset stamps to make frames of (an IMU-only recording: smooth it offline)."""
    check_anchored(rec)
    stamps = [*(k.stamps_ns for k in rec.keypoints.values()), *(() if rec.headset is None else (rec.headset.stamps_ns,))]
    if not any(len(s) for s in stamps):
        raise ProblemError(
            "the stream's frames are the camera and headset stamps, and this recording has none (IMU only): "
            "estimate it offline with 'egograph smooth'"
        )


def stream_recording(
    rec: Recording,
    config: FixedLagConfig = FixedLagConfig(),
    realtime: bool = False,
    progress: bool = False,
    on_output=None,
) -> tuple[Estimate, Estimate, StreamStats]:
    """Replay ``rec``'s device messages (never its truth) through a
    :class:`FixedLagEstimator`.

    Returns the causal estimate (each frame as output when it was newest),
    the fixed-lag smoothed one (each frame as it left the window), and the
    replay's statistics. ``realtime`` replays at the recording's own clock:
    a frame whose message comes in later than one frame interval behind
    schedule is skipped (:meth:`FixedLagEstimator.push`) rather than letting
    the estimator fall further behind. ``on_output(StreamOutput, estimator)``
    is called after every frame (e.g. the live viewer).
    """
    device = replace(rec, truth=None, estimate=None)
    check_streamable(device)
    est = FixedLagEstimator(device.rig, None, config, device.scene)
    causal: list[FrameEstimate] = []
    smoothed: list[FrameEstimate] = []
    latencies: list[float] = []
    relinearisations: list[int] = []
    period_s = _frame_period_s(device)

    def take(out: StreamOutput) -> None:
        causal.append(out.newest)
        smoothed.extend(out.finalised)
        if not out.newest.predicted:
            latencies.append(out.latency_s)
            relinearisations.append(out.relinearisations)
        if on_output is not None:
            on_output(out, est)

    total = sum(len(k.stamps_ns) for k in device.keypoints.values()) + sum(len(i.stamps_ns) for i in device.imus.values())
    total += 0 if device.headset is None else len(device.headset.stamps_ns)
    t0_stamp = None
    wall0 = time.perf_counter()
    bar = tqdm(total=total, desc="streaming", unit="msg", disable=not progress, leave=False)
    for message in messages_from_recording(device):
        skip = False
        if realtime:
            t0_stamp = message.stamp_ns if t0_stamp is None else t0_stamp
            due = wall0 + (message.stamp_ns - t0_stamp) * 1e-9
            behind = time.perf_counter() - due
            if behind < 0:
                time.sleep(-behind)
            skip = behind > period_s
        out = est.push(message, skip=skip)
        bar.update(1)
        if out is not None:
            take(out)
    bar.close()
    for item in est.finish():
        if isinstance(item, StreamOutput):
            take(item)
        else:
            smoothed.append(item)
    stats = StreamStats(
        frames=len(causal),
        skipped=est.skipped,
        recoveries=est.recoveries,
        dropped_messages=dict(vars(est.dropped_messages)),
        latency_ms=latency_summary(latencies),
        wall_s=time.perf_counter() - wall0,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        relinearisations=float(np.mean(relinearisations)) if relinearisations else 0.0,
    )
    log.info(
        "streamed %d frames in %.1f s: latency median %.1f ms, p99 %.1f ms, max %.1f ms, %.2f relinearisations per frame; "
        "%d skipped, %d recoveries",
        stats.frames, stats.wall_s, stats.latency_ms["median"], stats.latency_ms["p99"], stats.latency_ms["max"],
        stats.relinearisations, stats.skipped, stats.recoveries,
    )
    solved = [f for f in smoothed if not f.predicted] or smoothed
    return (
        estimate_from_frames(causal, device.rig, "egograph-fixedlag"),
        estimate_from_frames(solved, device.rig, "egograph-fixedlag-smoothed"),
        stats,
    )


def latency_summary(latencies_s: list[float]) -> dict[str, float]:
    """Median, p99 and max [ms] of update latencies [s] (NaN when none)."""
    lat = np.asarray(latencies_s, dtype=float) * 1e3
    if not lat.size:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max())}


# --------------------------------------------------------------------------
# a long stream: recordings looped end to end
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class SoakStats:
    """What a long looped stream measured.

    Attributes:
        stream_s: stream time covered [s]; frames: frames output;
        passes: recordings streamed (each loop of each one counts);
        recoveries, skipped, dropped_messages: as :class:`StreamStats`.
        latency_ms: update latency of the solved frames (median, p99, max) [ms].
        relinearisations: their mean relinearisations per frame
            (:attr:`StreamOutput.relinearisations`).
        rss_mb: (stream time [s], resident memory [MB]) sampled along the way.
        rss_growth_mb: resident memory at the end less that after the first
            recording's pass (the warm-up: imports, caches, first window).
        wall_s: wall time [s].
    """

    stream_s: float
    frames: int
    passes: int
    recoveries: int
    skipped: int
    dropped_messages: dict[str, int]
    latency_ms: dict[str, float]
    rss_mb: list[tuple[float, float]]
    rss_growth_mb: float
    wall_s: float


def current_rss_mb() -> float:
    """Resident memory of this process now [MB] (Linux ``/proc``; elsewhere the peak)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def looped_messages(recordings: Sequence[Recording], duration_s: float, gap_s: float = 1.0) -> Iterator[tuple[int, Message]]:
    """``(pass, message)``: the recordings' device messages one after the
    other, looped until ``duration_s`` of stream time, each pass shifted in
    time to start ``gap_s`` after the previous one ends (the body jumps
    between passes, as when a device is put on again)."""
    if not recordings:
        raise ValueError("no recordings to loop")
    offset, n = 0, 0
    while True:
        for rec in recordings:
            first = last = None
            for m in messages_from_recording(replace(rec, truth=None, estimate=None)):
                first = m.stamp_ns if first is None else first
                last = m.stamp_ns
                stamp = offset + m.stamp_ns - first
                if stamp * 1e-9 > duration_s:
                    return
                yield n, replace(m, stamp_ns=int(stamp))
            if first is None:
                raise ValueError("a recording to loop has no device messages")
            offset += last - first + int(gap_s * 1e9)
            n += 1


def soak(
    recordings: Sequence[Recording],
    duration_s: float,
    config: FixedLagConfig = FixedLagConfig(),
    sample_every_s: float = 60.0,
    progress: bool = False,
) -> SoakStats:
    """Stream ``recordings`` looped for ``duration_s`` of stream time through
    one :class:`FixedLagEstimator` (as fast as possible), keeping only
    statistics: latency, recoveries, and the resident memory every
    ``sample_every_s`` of stream time. The recordings share one rig."""
    rig = recordings[0].rig
    if any(not _same_rig(r.rig, rig) for r in recordings[1:]):
        raise ValueError("the recordings to loop must share one rig")
    est = FixedLagEstimator(rig, None, config, recordings[0].scene)
    latencies: list[float] = []
    rss: list[tuple[float, float]] = [(0.0, current_rss_mb())]
    warm: float | None = None
    frames, passes, t_stream, next_sample = 0, 0, 0.0, sample_every_s
    wall0 = time.perf_counter()
    bar = tqdm(total=int(duration_s), desc="soak", unit="s", disable=not progress)
    for n, message in looped_messages(recordings, duration_s):
        if n != passes:
            passes = n
            warm = current_rss_mb() if warm is None else warm
        out = est.push(message)
        if out is None:
            continue
        frames += 1
        if not out.newest.predicted:
            latencies.append(out.latency_s)
        t = message.stamp_ns * 1e-9
        bar.update(int(t) - int(t_stream))
        t_stream = t
        if t >= next_sample:
            rss.append((t, current_rss_mb()))
            next_sample += sample_every_s
    frames += sum(1 for item in est.finish() if isinstance(item, StreamOutput))
    bar.close()
    rss.append((t_stream, current_rss_mb()))
    stats = SoakStats(
        stream_s=t_stream,
        frames=frames,
        passes=passes + 1,
        recoveries=est.recoveries,
        skipped=est.skipped,
        dropped_messages=dict(vars(est.dropped_messages)),
        latency_ms=latency_summary(latencies),
        rss_mb=rss,
        rss_growth_mb=rss[-1][1] - (warm if warm is not None else rss[0][1]),
        wall_s=time.perf_counter() - wall0,
    )
    log.info(
        "soak: %.0f s of stream (%d passes, %d frames) in %.0f s; memory %+.1f MB after the first pass; %d recoveries",
        stats.stream_s, stats.passes, stats.frames, stats.wall_s, stats.rss_growth_mb, stats.recoveries,
    )
    return stats


def _same_rig(a: Rig, b: Rig) -> bool:
    def cams(r: Rig) -> list:
        return [(c.name, c.width, c.height, c.K.tolist(), c.D.tolist(), c.T_head_cam.tolist()) for c in r.cameras]

    return a.imus == b.imus and a.keypoint_names == b.keypoint_names and cams(a) == cams(b)


def _frame_period_s(rec: Recording) -> float:
    """Median interval [s] between camera frames (1/30 s without cameras)."""
    stamps = [kp.stamps_ns for kp in rec.keypoints.values() if len(kp.stamps_ns) > 1]
    if not stamps:
        return 1.0 / 30.0
    return float(np.median(np.diff(np.unique(np.concatenate(stamps))))) * 1e-9
