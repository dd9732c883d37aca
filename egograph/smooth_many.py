"""Many recordings smoothed at once: each in its own task, on a local
process pool or on Ray (``egograph smooth DIR_OR_GLOB --out-dir OUT``).

Every recording is one task running :func:`smooth_file` (the same function
on either executor): read, smooth offline, write ``OUT/<stem>.mcap``
atomically (the input's streams plus ``/estimate``, as ``egograph smooth``
writes). A task that fails is reported with its error while the others go
on; an output that already exists is skipped (a re-run resumes: outputs are
only ever complete files, :mod:`egograph.io.atomic`); ``OUT/summary.json``
lists every recording's status, frames, seconds and error.

Executors. ``local``: forked processes, one task each (``jobs`` at once,
default one per core). ``ray``: one Ray task per recording with one CPU
each, on a local Ray instance started for the run (``address`` None) or on
the cluster at ``address``, whose nodes need egograph installed and the
recordings' paths readable. Each task solves its recording's windows in its
own process (parallelism is across recordings: a task spawning per-core
window workers beside the other tasks would oversubscribe the cores).
"""

from __future__ import annotations

import glob
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from tqdm import tqdm

log = logging.getLogger(__name__)

EXECUTORS = ("local", "ray")
SUMMARY_NAME = "summary.json"


class SmoothManyError(ValueError):
    """A request to smooth many recordings that cannot be run (no recordings,
    two with one output name, an output over an input)."""


@dataclass(frozen=True)
class SmoothJob:
    """One recording to smooth: input and output MCAP paths, the solver's
    settings and the reader's (``egograph smooth``'s options of the same names)."""

    recording: str
    output: str
    iterations: int | None = None
    linear_solver: str = "banded"
    lenient: bool = False
    max_head_distance_m: float | None = None
    learned_prior: bool = True


def find_recordings(spec: str) -> list[Path]:
    """The MCAP files ``spec`` names: a directory (its ``*.mcap``, not
    recursive) or a glob pattern (``data/**/*.mcap`` recursive), sorted."""
    path = Path(spec)
    if path.is_dir():
        found = sorted(path.glob("*.mcap"))
    elif glob.has_magic(spec):
        found = sorted(Path(p) for p in glob.glob(spec, recursive=True) if p.endswith(".mcap"))
    else:
        raise SmoothManyError(f"{spec}: neither a directory nor a glob pattern of recordings")
    found = [p for p in found if p.is_file()]
    if not found:
        raise SmoothManyError(f"{spec}: no .mcap recordings")
    return found


def plan(recordings: list[Path], out_dir: Path, **settings) -> list[SmoothJob]:
    """One job per recording, its output ``out_dir/<stem>.mcap``; refuses two
    inputs with one stem and an output that is an input."""
    stems: dict[str, Path] = {}
    for r in recordings:
        if r.stem in stems:
            raise SmoothManyError(f"{stems[r.stem]} and {r} would both write {out_dir / (r.stem + '.mcap')}; "
                                  "rename one or smooth them apart")
        stems[r.stem] = r
    resolved = {r.resolve() for r in recordings}
    jobs = []
    for r in recordings:
        out = out_dir / f"{r.stem}.mcap"
        if out.resolve() in resolved:
            raise SmoothManyError(f"--out-dir {out_dir}: the output {out} would be the input itself; "
                                  "choose another directory")
        jobs.append(SmoothJob(str(r), str(out), **settings))
    return jobs


def smooth_file(job: SmoothJob) -> dict:
    """Smooth one recording (module docstring); never raises: a failure is
    the row's ``error``. Row: recording, output, status ("done", "failed"),
    frames, seconds, frames_per_s, cost, error."""
    import dataclasses

    from egograph.io.mcap import MAX_HEAD_DISTANCE_M, read_recording_and_report, write_recording
    from egograph.solvers.batch import BatchConfig, smooth
    from egograph.solvers.graph import enable_learned_prior

    row = _row(job, "failed")
    start = time.perf_counter()
    try:
        head = MAX_HEAD_DISTANCE_M if job.max_head_distance_m is None else job.max_head_distance_m
        rec, _ = read_recording_and_report(job.recording, include_estimate=False, lenient=job.lenient,
                                           truth_errors="warn", max_head_distance_m=head)
        config = enable_learned_prior(BatchConfig(progress=False, linear_solver=job.linear_solver, workers=1), job.learned_prior)
        if job.iterations is not None:
            config = dataclasses.replace(config, max_iterations=job.iterations)
        est, report = smooth(dataclasses.replace(rec, truth=None, estimate=None), config)
        write_recording(job.output, dataclasses.replace(rec, estimate=est))
    except Exception as exc:  # one bad recording must not stop the others
        log.warning("%s failed: %s: %s", job.recording, type(exc).__name__, exc)
        row.update(error=f"{type(exc).__name__}: {exc}", seconds=time.perf_counter() - start)
        return row
    seconds = time.perf_counter() - start
    frames = len(est.stamps_ns)
    row.update(status="done", frames=frames, seconds=seconds, frames_per_s=frames / seconds, cost=report.cost_final)
    return row


def _row(job: SmoothJob, status: str) -> dict:
    return {"recording": job.recording, "output": job.output, "status": status, "frames": None,
            "seconds": None, "frames_per_s": None, "cost": None, "error": None}


def _run_local(jobs: list[SmoothJob], workers: int) -> Iterator[dict]:
    from egograph.workers import can_fork_workers, fork_pool

    if workers <= 1 or len(jobs) == 1 or not can_fork_workers():
        yield from map(smooth_file, jobs)
        return
    with fork_pool(min(workers, len(jobs))) as pool:
        yield from pool.imap_unordered(smooth_file, jobs)


def _run_ray(jobs: list[SmoothJob], workers: int, address: str | None) -> Iterator[dict]:
    try:
        import ray
    except ImportError:
        raise SmoothManyError("--executor ray needs the ray extra: pip install 'egograph[ray]'") from None
    started = not ray.is_initialized()
    if started:
        options = {"address": address} if address else {"num_cpus": workers}
        ray.init(include_dashboard=False, log_to_driver=False, **options)
    try:
        task = ray.remote(num_cpus=1)(smooth_file)
        pending = [task.remote(job) for job in jobs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def smooth_many(jobs: list[SmoothJob], out_dir: Path, *, executor: str = "local", workers: int | None = None,
                address: str | None = None, progress: bool = True) -> dict:
    """Run ``jobs`` (:func:`plan`) on ``executor``, skipping those whose
    output exists; write and return the summary (``OUT/summary.json``).

    Returns:
        {"executor", "wall_s", "done", "skipped", "failed", "rows": [...]}.
    """
    from egograph.io.atomic import atomic_output
    from egograph.workers import available_cores

    if executor not in EXECUTORS:
        raise SmoothManyError(f"unknown executor {executor!r}; known: {list(EXECUTORS)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    workers = workers or available_cores()
    todo = [j for j in jobs if not Path(j.output).exists()]
    rows = [_row(j, "skipped") for j in jobs if Path(j.output).exists()]
    if rows:
        log.info("%d of %d recordings already smoothed in %s: skipped", len(rows), len(jobs), out_dir)
    start = time.perf_counter()
    results: Iterable[dict] = _run_ray(todo, workers, address) if executor == "ray" else _run_local(todo, workers)
    with tqdm(total=len(todo), desc="recordings", unit="rec", disable=not progress) as bar:
        for row in results:
            rows.append(row)
            bar.update(1)
    order = {j.recording: i for i, j in enumerate(jobs)}
    rows.sort(key=lambda r: order[r["recording"]])
    summary = {
        "executor": executor,
        "workers": workers if address is None else None,
        "address": address,
        "wall_s": time.perf_counter() - start,
        **{s: sum(r["status"] == s for r in rows) for s in ("done", "skipped", "failed")},
        "rows": rows,
    }
    with atomic_output(out_dir / SUMMARY_NAME, "w") as f:
        json.dump(summary, f, indent=1)
    return summary
