"""The benchmark (``../shared/bench/README.md``): every method on the same
simulated recordings of real mocap, evaluated side by side.

::

    clip x seed (x sweep level) --simulate--> recording --strip truth--> method --> Estimate
                                                  '---------------- truth ----------> evaluate --> row

One task is one (clip, profile, seed, sweep level, method): it simulates the
recording (deterministic per seed, cheap), runs the method on the device
streams only, evaluates against the truth and returns one JSON row with
every metric of the protocol plus the method's speed: wall seconds,
frames per second, the fixed-lag latency median/p99 where it applies and the
task's peak resident memory. Tasks run in worker processes forked from the
runner (modules imported once), one job per process
(``maxtasksperchild=1``) so that ``peak_rss_mb`` is that job's own (it
includes the pages inherited from the runner, about 250 MB of imports).

The streamed methods (:data:`STREAMED`: the causal and the fixed-lag
smoothed outputs of the streaming estimator) of one recording are one job:
one stream gives both rows. These jobs run after all others, one at a time,
so that the per-frame update latency is measured with the machine otherwise
idle, as on the device, not beside another worker: measured on 6 clips
streamed alone, median 27 ms, and 36-50 ms in runs where the other core ran
another worker.

Robustness sweeps (rows with ``sweep`` and ``sweep_value`` set) change one
profile parameter at a time: the outlier rate (0 to 20 %), the pixel noise
(1 to 8 px) and the IMU mounting offset (0 to 30 deg, every IMU exactly that
far from its nominal mounting), on a subset of the clips.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import resource
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from egograph.workers import available_cores, fork_pool

log = logging.getLogger(__name__)

OURS = ("egograph-batch", "egograph-fixedlag", "egograph-fixedlag-smoothed")
BASELINE_METHODS = ("triangulate", "filtered", "kmeans-calib", "pd-physics")
METHODS = BASELINE_METHODS + OURS
"""Methods ``egograph bench`` runs by default, in table order."""
REFERENCE_METHODS = ("egograph-batch-gtsam",)
"""Methods run only when named in ``--methods``: ``egograph-batch`` with
GTSAM's elimination as its linear solver (the reference of the compiled
banded Cholesky: same estimate, its speed side by side)."""
PHYSICS_METHODS = ("egograph-physics", "egograph-fixedlag-physics")
"""Methods run only when named in ``--methods``: ``egograph-batch``'s
estimate through the physics stage (solvers/physics.py; slow: about one
frame per second per core here), and the causal per-frame stage behind the
stream (solvers/physics_causal.py, on the stream's causal frames as they
come; it shares the stream of ``egograph-fixedlag``)."""
STREAMED_NOPRIOR = ("egograph-fixedlag-noprior", "egograph-fixedlag-smoothed-noprior")
PRIOR_METHODS = ("learned-prior", "egograph-batch-noprior") + STREAMED_NOPRIOR
"""Methods run only when named in ``--methods``: the learned prior's
prediction alone (egograph/prior: joint rotations from the measurements'
last second, placed at the headset), and ``egograph-batch`` and the stream
without its factor family (``learned_prior``, on by default): its ablation."""
KNOWN_METHODS = METHODS + REFERENCE_METHODS + PHYSICS_METHODS + PRIOR_METHODS


SWEEPS: dict[str, tuple[float, ...]] = {
    "outlier_rate": (0.0, 0.05, 0.10, 0.20),
    "pixel_sigma": (1.0, 2.0, 4.0, 8.0),
    "mounting_offset_deg": (0.0, 10.0, 20.0, 30.0),
}
"""Robustness sweeps: profile parameter -> levels."""

SWEEP_METHODS = ("filtered", "kmeans-calib", "egograph-batch")

STREAMED = ("egograph-fixedlag", "egograph-fixedlag-smoothed")
"""Methods read from one run of the streaming estimator: each frame's
estimate when it is newest (causal), and as it leaves the 1 s window."""
STREAMED_PHYSICS = ("egograph-fixedlag-physics",)
EVERY_STREAMED = STREAMED + STREAMED_NOPRIOR + STREAMED_PHYSICS
"""Every method read from a stream (one stream per recording and prior setting)."""

REAL_DATASETS: dict[str, str] = {"gaittoolbox": "imu/gaittoolbox-s02-walk"}
"""Real recordings of ``egograph bench --real NAME``: name -> folder under the shared data folder."""


class BenchError(ValueError):
    """A benchmark request that cannot be run (unknown method, no clips)."""


@dataclass(frozen=True)
class BenchTask:
    """One run: a method on one simulated recording.

    Attributes:
        clip: BVH path; profile: profile YAML path (None: the packaged egovip);
        variant: profile variant (e.g. "egovip8") or None; seed: simulation seed;
        method: method name; sweep: (parameter, value) of a robustness sweep or None;
        depth: whether the methods get the detections' depth (False: a rig
        whose detector gives 2D keypoints only, as the importer's formats).
    """

    clip: Path
    profile: Path | None
    variant: str | None
    seed: int
    method: str
    sweep: tuple[str, float] | None = None
    depth: bool = True


def motion_type(clip: Path) -> str:
    """The motion type of a clip from its file name ("dataset-1_walk_normal_001" -> "walk")."""
    parts = clip.stem.split("_")
    return parts[1] if len(parts) >= 3 else clip.stem


def swept_profile(profile, sweep: tuple[str, float] | None):
    """``profile`` with one sweep parameter set."""
    if sweep is None:
        return profile
    name, value = sweep
    if name in ("outlier_rate", "pixel_sigma"):
        return dataclasses.replace(profile, detections=dataclasses.replace(profile.detections, **{name: float(value)}))
    if name == "mounting_offset_deg":
        return dataclasses.replace(profile, imus=dataclasses.replace(profile.imus, mounting_offset_deg=(float(value), float(value))))
    raise BenchError(f"unknown sweep {name!r} (known: {sorted(SWEEPS)})")


def run_method(method: str, rec) -> tuple[object, dict]:
    """``method``'s estimate of ``rec`` (whose truth is already removed) and
    its method-specific speed fields; the streamed methods are :func:`run_stream`'s."""
    if rec.truth is not None:
        raise BenchError("a method must never see the truth")
    if method in ("egograph-batch", "egograph-batch-gtsam", "egograph-batch-noprior"):
        from egograph.solvers.batch import BatchConfig, smooth
        from egograph.solvers.graph import enable_learned_prior

        config = BatchConfig(progress=False, linear_solver="gtsam" if method == "egograph-batch-gtsam" else "banded")
        config = enable_learned_prior(config, method != "egograph-batch-noprior")
        est, _ = smooth(rec, config)
        return est, {}
    if method == "learned-prior":
        from egograph.prior.predict import prior_estimate

        return prior_estimate(rec), {}
    if method == "egograph-physics":
        from egograph.solvers.batch import BatchConfig, smooth
        from egograph.solvers.physics import PhysicsConfig, apply_physics, physics_summary

        kinematic, _ = smooth(rec, BatchConfig(progress=False))
        res = apply_physics(kinematic, rec.scene, PhysicsConfig(progress=False))
        return res.estimate, physics_summary(res)
    from egograph.eval.baselines import BASELINES

    if method not in BASELINES:
        raise BenchError(f"unknown method {method!r}")
    return BASELINES[method](rec), {}


def run_stream(rec, learned_prior: bool = True, physics: bool = False) -> tuple[dict[str, object], dict[str, dict], float]:
    """One 1 s-lag stream of ``rec`` (truth removed): method -> estimate for
    each of :data:`STREAMED` (without ``learned_prior``: of
    :data:`STREAMED_NOPRIOR`, the family left out; with ``physics``: also
    :data:`STREAMED_PHYSICS`, the causal physics stage stepped on each
    causal frame as it comes), method -> its speed fields (the stream's
    latency; the physics stage's step times beside it), and the wall
    seconds the physics stage took (to leave out of the stream's own)."""
    if rec.truth is not None:
        raise BenchError("a method must never see the truth")
    from egograph.solvers.fixed_lag import FixedLagConfig
    from egograph.solvers.graph import enable_learned_prior
    from egograph.solvers.physics import physics_summary
    from egograph.solvers.physics_causal import CausalPhysicsConfig, StreamPhysics
    from egograph.solvers.replay import stream_recording

    config = enable_learned_prior(FixedLagConfig(lag_s=1.0), learned_prior)
    follower = StreamPhysics(rec.scene, rec.keypoints, CausalPhysicsConfig(progress=False)) if physics else None
    causal, smoothed, stats = stream_recording(rec, config, on_output=follower)
    speed = {
        "latency_median_ms": stats.latency_ms["median"],
        "latency_p99_ms": stats.latency_ms["p99"],
        "latency_max_ms": stats.latency_ms["max"],
        "recoveries": stats.recoveries,
    }
    names = STREAMED if learned_prior else STREAMED_NOPRIOR
    estimates = dict(zip(names, (causal, smoothed)))
    speeds = {name: speed for name in names}
    physics_s = 0.0
    if follower is not None:
        res = follower.result(causal)
        estimates[STREAMED_PHYSICS[0]] = res.estimate
        speeds[STREAMED_PHYSICS[0]] = {**speed, **physics_summary(res)}
        physics_s = float(res.frame_seconds.sum())
    return estimates, speeds, physics_s


def run_task(task: BenchTask) -> dict:
    """Simulate, estimate, evaluate: one JSON row (module docstring)."""
    return run_tasks([task])[0]


def run_tasks(tasks: Sequence[BenchTask]) -> list[dict]:
    """The rows of tasks on one recording (the same clip, profile, variant,
    seed and sweep level), simulated once; its streamed methods share one
    stream (:func:`run_stream`), whose wall time is each of their
    ``seconds``."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from egograph.eval.metrics import evaluate
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import load_motion, simulate

    if len({_recording_of(t) for t in tasks}) != 1:
        raise BenchError("run_tasks takes the tasks of one recording")
    task0 = tasks[0]
    profile = swept_profile(load_profile(task0.profile, variant=task0.variant), task0.sweep)
    rec = simulate(load_motion(str(task0.clip)), profile, seed=task0.seed)
    device = dataclasses.replace(rec, truth=None, estimate=None)
    if not task0.depth:
        device = without_depth(device)
    streamed: dict[bool, tuple] = {}
    rows = []
    for task in tasks:
        row = {
            "method": task.method,
            "clip": task.clip.stem,
            "motion": motion_type(task.clip),
            "profile": profile.name if task.variant is None else task.variant,
            "seed": task.seed,
            "sweep": None if task.sweep is None else task.sweep[0],
            "sweep_value": None if task.sweep is None else task.sweep[1],
            "depth": task.depth,
        }
        rows.append(row)
        start = time.perf_counter()
        try:
            if task.method in EVERY_STREAMED:
                prior = task.method not in STREAMED_NOPRIOR
                if prior not in streamed:
                    physics = prior and any(t.method in STREAMED_PHYSICS for t in tasks)
                    streamed[prior] = (*run_stream(device, prior, physics), time.perf_counter() - start)
                estimates, speeds, physics_s, seconds = streamed[prior]
                est, speed = estimates[task.method], speeds[task.method]
                seconds = seconds if task.method in STREAMED_PHYSICS else seconds - physics_s
            else:
                est, speed = run_method(task.method, device)
                seconds = time.perf_counter() - start
        except Exception as exc:  # one failed method must not lose the whole benchmark
            log.exception("%s on %s (seed %d) failed", task.method, task.clip.stem, task.seed)
            row.update(error=f"{type(exc).__name__}: {exc}")
            continue
        row.update(evaluate(rec.truth, est, scene=rec.scene, rig=rec.rig))
        row["method"] = task.method  # the protocol name, whatever the estimate calls itself
        frames = len(est.stamps_ns)
        row.update(
            seconds=seconds,
            frames_per_s=frames / seconds if seconds > 0 else None,
            peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            latency_median_ms=None,
            latency_p99_ms=None,
        )
        row.update(speed)
    return rows


def without_depth(rec):
    """``rec`` with every detection's depth withheld (NaN: not reported)."""
    import numpy as np

    return dataclasses.replace(rec, keypoints={
        n: dataclasses.replace(k, depth=np.full_like(k.depth, np.nan)) for n, k in rec.keypoints.items()})


def _recording_of(task: BenchTask) -> tuple:
    return task.clip, task.profile, task.variant, task.seed, task.sweep, task.depth


def bench_tasks(
    clips: Sequence[Path],
    profile: Path | None,
    seeds: Sequence[int],
    methods: Sequence[str],
    variant: str | None = None,
    sweep_clips: int = 0,
    depth: bool = True,
) -> list[BenchTask]:
    """Every task of a benchmark run: all clips x seeds x methods, then the
    sweeps on the first ``sweep_clips`` clips (seed 0, :data:`SWEEP_METHODS`);
    ``depth`` False withholds the detections' depth from every method."""
    check_methods(methods)
    if not clips:
        raise BenchError("no motion clips (.bvh) to benchmark")
    tasks = [BenchTask(c, profile, variant, s, m, depth=depth) for c in clips for s in seeds for m in methods]
    for name, levels in SWEEPS.items():
        for c in clips[:sweep_clips]:
            for value in levels:
                tasks += [BenchTask(c, profile, variant, seeds[0], m, (name, value), depth) for m in SWEEP_METHODS]
    return tasks


def run_real(name: str, data_dir: Path, methods: Sequence[str] | None = None) -> list[dict]:
    """The real-IMU rows of dataset ``name`` found under ``data_dir`` (the
    shared data folder), one per method (default: every method of
    :data:`egograph.eval.real_imu.REAL_METHODS`); see :mod:`egograph.eval.real_imu`."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from egograph.eval import real_imu

    if name not in REAL_DATASETS:
        raise BenchError(f"unknown real dataset {name!r} (known: {', '.join(REAL_DATASETS)})")
    methods = list(methods or real_imu.REAL_METHODS)
    unknown = [m for m in methods if m not in real_imu.REAL_METHODS]
    if unknown:
        raise BenchError(f"methods {unknown} do not run on the real IMU trial (known: {', '.join(real_imu.REAL_METHODS)})")
    directory = Path(data_dir) / REAL_DATASETS[name]
    if not directory.is_dir():
        raise BenchError(f"real IMU data not found at {directory}")
    return real_imu.gaittoolbox_rows(directory, methods=methods)


def run_bench(tasks: Sequence[BenchTask], jobs: int | None = None, progress: bool = True) -> list[dict]:
    """Run ``tasks``, one job per worker process; rows in task order.

    Every task but the streamed ones is a job, run on ``jobs`` workers
    (default: every core), the offline smoother's first; then the streamed
    tasks of each recording, one job each, one at a time (module docstring)."""
    jobs = jobs or available_cores()
    alone = [[i] for i in range(len(tasks)) if tasks[i].method not in EVERY_STREAMED]
    alone.sort(key=lambda job: tasks[job[0]].method not in OURS + REFERENCE_METHODS)  # the heaviest first: the pool must not end on one
    by_recording: dict[tuple, list[int]] = {}
    for i, task in enumerate(tasks):
        if task.method in EVERY_STREAMED:
            by_recording.setdefault(_recording_of(task), []).append(i)
    rows: list[dict | None] = [None] * len(tasks)
    # fork after importing the heavy modules: each fresh worker starts in
    # milliseconds instead of re-importing GTSAM and Pinocchio
    import egograph.eval.baselines  # noqa: F401
    import egograph.solvers.batch  # noqa: F401
    import egograph.solvers.replay  # noqa: F401

    bar = tqdm(total=len(tasks), desc="bench", unit="run", disable=not progress)
    for workers, batch in ((jobs, alone), (1, list(by_recording.values()))):
        if not batch:
            continue
        with fork_pool(workers) as pool:
            for indices, job_rows in pool.imap_unordered(_job, [(job, [tasks[i] for i in job]) for job in batch]):
                for i, row in zip(indices, job_rows):
                    rows[i] = row
                bar.update(len(indices))
    bar.close()
    return [r for r in rows if r is not None]


def _job(item: tuple[list[int], list[BenchTask]]) -> tuple[list[int], list[dict]]:
    indices, tasks = item
    return indices, run_tasks(tasks)


# --------------------------------------------------------------------------
# the summary
# --------------------------------------------------------------------------

SUMMARY_COLUMNS = {
    "method": "method",
    "num_rows": "runs",
    "mpjpe_cm": "MPJPE [cm]",
    "mpjpe_visible_cm": "visible",
    "mpjpe_occluded_cm": "occluded",
    "mpjpe_outside_cm": "outside",
    "orientation_deg": "orient. [deg]",
    "orientation_imu_deg": "IMU bones",
    "direction_deg": "direction",
    "jitter_mm": "jitter [mm]",
    "jitter_truth_mm": "truth jitter",
    "agp_mm": "AGP [mm]",
    "ngp_0mm_pct": "NGP<0 [%]",
    "foot_skate_mm_per_frame": "skate [mm/fr]",
    "sole_height_contact_mm": "sole h. [mm]",
    "contact_recall_pct": "contact rec. [%]",
    "imu_offset_end_deg": "IMU offset end [deg]",
    "imu_offset_swing_end_deg": "swing",
    "imu_offset_twist_end_deg": "twist",
    "imu_clock_end_ms": "IMU clock [ms]",
    "headset_clock_end_ms": "headset clock [ms]",
    "bone_length_cm": "bone len. [cm]",
    "frames_per_s": "frames/s",
    "latency_median_ms": "lat. med [ms]",
    "latency_p99_ms": "lat. p99 [ms]",
    "peak_rss_mb": "peak MB",
}

DISSERTATION = (
    "The dissertation's own figures, for reference only (measured on its own data, not this data): "
    "EgoVIP MPJPE 3.33 cm total, 2.46 visible, 5.60 occluded, 5.50 outside; orientation 11.28 deg; "
    "jitter 4.90 mm (truth 1.24); PhysEgo jitter 1.29 mm, AGP 5.16 mm, NGP(<0 mm) 90.48 %; "
    "37 frames/s end to end."
)


ROW_KEYS = ("method", "clip", "motion", "seed")
"""Fields of every simulated row, failed or not (:func:`run_tasks`); the
summary groups and lists runs by them. A real-IMU row has ``method`` and
``dataset`` instead."""


def check_rows(rows: object) -> None:
    """Raise :class:`BenchError` unless ``rows`` is a non-empty list of bench
    rows (as :func:`run_bench` and :func:`run_real` return them): a summary
    of anything else is a table of n/a that looks like a result."""
    if not isinstance(rows, (list, tuple)):
        raise BenchError(f"expected a list of bench rows, got {_json_kind(rows)}")
    if not rows:
        raise BenchError("no bench rows (an empty list)")
    for i, row in enumerate(rows):
        problem = _row_problem(row)
        if problem is not None:
            raise BenchError(f"row {i} is not a bench row: {problem}")


def _row_problem(row: object) -> str | None:
    """What makes ``row`` no bench row, or None."""
    if not isinstance(row, dict):
        return f"expected an object, got {_json_kind(row)}"
    if row.get("dataset") is not None:
        from egograph.eval.real_imu import REAL_METHODS

        known, needed = REAL_METHODS, ("method",)
    else:
        known, needed = KNOWN_METHODS, ROW_KEYS
    missing = [k for k in needed if k not in row]
    if missing:
        return f"no {', '.join(map(repr, missing))} (it has {sorted(map(str, row))})"
    if row["method"] not in known:
        return f"unknown method {row['method']!r} (known: {', '.join(known)})"
    return None


def _json_kind(value: object) -> str:
    """The JSON name of ``value``'s type, for messages."""
    names = {dict: "a JSON object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}
    return names.get(type(value), "a number" if isinstance(value, (int, float)) else type(value).__name__)


def summary_markdown(rows: Sequence[dict], columns: dict[str, str] | None = None) -> str:
    """Markdown summary of bench rows: means over clips and seeds per method,
    per motion type, and the sweeps (module docstring).

    Raises:
        BenchError: ``rows`` are not bench rows (:func:`check_rows`).
    """
    from egograph.eval.metrics import markdown_table, summarise

    check_rows(rows)
    columns = dict(SUMMARY_COLUMNS if columns is None else columns)
    real = [r for r in rows if r.get("dataset") is not None and "error" not in r]
    rows = [r for r in rows if r.get("dataset") is None]
    main = [r for r in rows if r.get("sweep") is None and "error" not in r]
    depths = {r.get("depth", True) for r in rows}
    if len(depths) > 1:
        raise BenchError("the rows mix runs with and without the detections' depth (--no-depth): summarise them apart")
    out = [] if depths != {False} else ["Every method ran with the detections' depth withheld (`--no-depth`).", ""]
    order = {m: i for i, m in enumerate(KNOWN_METHODS)}
    if main:
        present = [k for k in columns if k in ("method", "num_rows") or any(r.get(k) is not None for r in main)]
        cols = {k: columns[k] for k in present}
        by_method = sorted(summarise(main, ("method",)), key=lambda r: order.get(r["method"], 99))
        out += ["### All clips and seeds (means)", "", markdown_table(by_method, cols)]
        motion_cols = {"motion": "motion", "method": "method", "num_rows": "runs", "mpjpe_cm": "MPJPE [cm]",
                       "orientation_deg": "orient. [deg]", "jitter_mm": "jitter [mm]"}
        by_motion = sorted(summarise(main, ("motion", "method")), key=lambda r: (r["motion"], order.get(r["method"], 99)))
        out += ["### Per motion type", "", markdown_table(by_motion, motion_cols)]
        out += _split_table(main, order)
    if real:
        from egograph.eval.real_imu import real_summary_markdown

        out += [real_summary_markdown(real)]
    sweeps = [r for r in rows if r.get("sweep") is not None and "error" not in r]
    if sweeps:
        sweep_cols = {"sweep": "parameter", "sweep_value": "value", "method": "method", "num_rows": "runs",
                      "mpjpe_cm": "MPJPE [cm]", "orientation_imu_deg": "IMU bones [deg]", "imu_offset_end_deg": "IMU offset end [deg]"}
        by_level = summarise(sweeps, ("sweep", "sweep_value", "method"), ignore=("seed",))
        out += ["### Robustness sweeps", "", markdown_table(by_level, sweep_cols)]
    physics = [r for r in main if r.get("root_residual_rms_pct_bw") is not None]
    if physics:
        by_method = sorted(summarise(physics, ("method",)), key=lambda r: order.get(r["method"], 99))
        cols = {k: v for k, v in PHYSICS_COLUMNS.items() if k in ("method", "num_rows") or any(r.get(k) is not None for r in by_method)}
        out += ["### Physics (methods with dynamics; means)", "", markdown_table(by_method, cols)]
    failed = [r for r in rows if "error" in r]
    if failed:
        out += ["### Failed runs", ""] + [f"- {r['method']} on {r['clip']} (seed {r['seed']}): {r['error']}" for r in failed] + [""]
    out += [DISSERTATION, ""]
    return "\n".join(out)


PHYSICS_COLUMNS = {"method": "method", "num_rows": "runs", "root_residual_rms_pct_bw": "residual force [% BW]",
                   "root_residual_moment_rms_pct_bwh": "residual moment [% BW x h]", "friction_ratio_max": "friction ratio max",
                   "friction_violation_pct": "over the cone [% contact frames]",
                   "quiet_standing_force_bw": "quiet-standing force [BW]", "physics_step_median_ms": "step med [ms]",
                   "physics_step_p99_ms": "step p99 [ms]", "window_seconds_median": "window [s]"}
"""The physics table's columns (``../shared/bench/README.md``'s physics metrics)."""

SPLIT_COLUMNS = {"split": "split", "method": "method", "num_rows": "runs", "mpjpe_cm": "MPJPE [cm]",
                 "mpjpe_visible_cm": "visible", "mpjpe_occluded_cm": "occluded", "mpjpe_outside_cm": "outside",
                 "orientation_deg": "orient. [deg]", "jitter_mm": "jitter [mm]", "sole_height_contact_mm": "sole h. [mm]"}


def _split_table(main: Sequence[dict], order: dict[str, int]) -> list[str]:
    """The means per tuning / test split (:mod:`egograph.eval.split`) of the
    rows whose clips are shared ones; nothing when none is."""
    from egograph.eval.metrics import markdown_table, summarise
    from egograph.eval.split import split_of

    shared = [{**r, "split": split_of(r["clip"])} for r in main if split_of(r["clip"]) is not None]
    if not shared:
        return []
    by_split = sorted(summarise(shared, ("split", "method")), key=lambda r: (r["split"] != "test", order.get(r["method"], 99)))
    cols = {k: v for k, v in SPLIT_COLUMNS.items() if k in ("split", "method", "num_rows") or any(r.get(k) is not None for r in by_split)}
    return ["### Test and tuning split (means; egograph/eval/split.py)", "", markdown_table(by_split, cols)]


README_BEGIN = "<!-- bench:begin (generated by `egograph report`; do not edit by hand) -->"
README_END = "<!-- bench:end -->"


def update_readme(readme: Path, rows: Sequence[dict], source: str) -> None:
    """Replace the README's generated results section (between the markers) with the summary of ``rows``.

    Raises:
        BenchError: ``rows`` are not bench rows (:func:`check_rows`), or the README has no markers.
    """
    from egograph.io.atomic import atomic_output

    check_rows(rows)
    text = readme.read_text()
    if README_BEGIN not in text or README_END not in text:
        raise BenchError(f"{readme} has no results section markers ({README_BEGIN!r} ... {README_END!r})")
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    body = f"{README_BEGIN}\n\nFrom `{source}`:\n\n{summary_markdown(rows)}\n{README_END}"
    with atomic_output(readme, "w") as f:
        f.write(head + body + tail)


def clips_in(directory: Path) -> list[Path]:
    """Every ``.bvh`` under ``directory`` (recursively), sorted."""
    return sorted(Path(directory).rglob("*.bvh"))


def parse_list(text: str | None, cast: Callable = str) -> list | None:
    """ "a,b,c" -> [a, b, c] (None stays None)."""
    if text is None:
        return None
    return [cast(x.strip()) for x in text.split(",") if x.strip()]


def check_methods(methods: Iterable[str]) -> None:
    """Raise :class:`BenchError` for a method this version does not know."""
    for m in methods:
        if m not in KNOWN_METHODS:
            raise BenchError(f"unknown method {m!r} (known: {', '.join(KNOWN_METHODS)})")
