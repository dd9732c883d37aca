"""The ``egograph`` command line: simulate, import, retarget, inspect,
smooth, evaluate, view, demo.

Estimation never sees truth: ``smooth`` hands the smoother a copy of the
recording with its ``/truth`` removed and uses the truth only afterwards, to
print the accuracy against it (and to copy it into the output file).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import glob
import json
import logging
import math
import os
import signal
import sys
import time
from pathlib import Path

# One BLAS thread unless the user says otherwise, set before numpy loads
# OpenBLAS: the solvers' many small batched products (240 x (200, 75)
# J^T J) gain nothing from OpenBLAS's threads on the 2-core project machine
# (0.19 s vs 0.15 s for ten, idle) and run 20x slower with them as soon as
# another process holds a core (3.2 s vs 0.15 s; the smoother 42 s vs 4.6 s).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

log = logging.getLogger("egograph.cli")


class CliError(Exception):
    """An error to report to the user in one line, without a traceback."""


def _check_paths(inputs: list[Path | None], outputs: dict[str, Path | None], force: bool | None = None) -> None:
    """Before any work: every output can be written (:func:`egograph.io.atomic.check_output`),
    none is one of the inputs (by inode: another name or a link of it is caught) and no two
    outputs are one file. ``force``: the command has ``--force`` and it is given, which
    lets ``--out`` replace the input recording (the new file carries what it did not read)."""
    from egograph.io.atomic import OutputError, check_output

    existing = [p for p in inputs if p is not None and p.exists()]
    taken: list[tuple[str, Path]] = []
    for flag, out in outputs.items():
        if out is None:
            continue
        try:
            check_output(out)
        except OutputError as exc:
            raise CliError(f"{flag} {exc}") from None
        for source in existing:
            if not _same_file(out, source):
                continue
            if force and flag == "--out":
                log.warning("--out %s is the input %s: replacing it (--force)", out, source)
                continue
            hint = "; or pass --force to replace the input" if force is not None and flag == "--out" else ""
            raise CliError(f"{flag} {out} is the input file {source} itself: choose another path{hint}")
        for other_flag, other in taken:
            if _same_file(out, other) and not _is_null_device(out):
                raise CliError(f"{flag} and {other_flag} are the same file {out}")
        taken.append((flag, out))


def _check_memory(need_bytes: float, job: str) -> None:
    """CliError when ``job`` would need more memory than the machine has available now."""
    available = _available_memory_bytes()
    if available is not None and need_bytes > available:
        raise CliError(f"{job} would need about {need_bytes / 1e9:.1f} GB of memory, "
                       f"{available / 1e9:.1f} GB are available; use a shorter motion")


def _available_memory_bytes() -> float | None:
    """MemAvailable of /proc/meminfo [bytes], None where there is none."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _same_file(a: Path, b: Path) -> bool:
    """One file by inode when both exist, else by resolved path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def _is_null_device(path: Path) -> bool:
    return os.path.realpath(path) == os.path.realpath(os.devnull)


# ---------------------------------------------------------------- commands


def cmd_simulate(args: argparse.Namespace) -> int:
    from egograph.io.mcap import write_recording
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import estimated_peak_bytes, load_motion, simulate

    _check_paths([Path(args.motion)], {"--out": args.out})
    motion = load_motion(args.motion, units=args.units, up=args.up)
    profile = load_profile(args.profile, variant=args.variant)
    _check_memory(estimated_peak_bytes(motion.duration_s, profile), f"simulating {motion.duration_s:.0f} s of motion")
    rec = simulate(motion, profile, seed=args.seed)
    write_recording(args.out, rec)
    print(f"wrote {args.out}: {_describe(rec)}")
    return 0


def cmd_import_gaittoolbox(args: argparse.Namespace) -> int:
    from egograph.io.gaittoolbox import load_gaittoolbox
    from egograph.io.mcap import write_recording

    _check_paths([], {"--out": args.out})
    rec = load_gaittoolbox(args.directory, trial=args.trial)
    write_recording(args.out, rec)
    print(f"wrote {args.out}: {_describe(rec)}")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from egograph.io.importers.rig_file import import_recording
    from egograph.io.mcap import write_recording

    _check_paths([args.rig], {"--out": args.out})
    columns = tuple(c.strip() for c in args.imu_columns.split(",")) if args.imu_columns else None
    rec = import_recording(args.rig, imu_columns=columns)
    _check_paths([args.rig, *map(Path, rec.meta["source_files"].split(";"))], {"--out": args.out})
    write_recording(args.out, rec)
    print(f"wrote {args.out}: {_describe(rec)}")
    return 0


def cmd_retarget(args: argparse.Namespace) -> int:
    from egograph.io.bvh import read_bvh, write_bvh
    from egograph.io.joint_mapping import bvh_skeleton, format_joint_map, load_joint_map, mapped_family
    from egograph.io.retarget import motion_from_body, retarget
    from egograph.io.skeletons import family_by_name

    if args.out is None and not args.show_map:
        raise CliError("--out is required (or --show-map alone, to print the joint map)")
    _check_paths([args.motion, args.joint_map], {"--out": args.out})
    family = None
    if args.joint_map is not None:  # checked against the file's skeleton before its motion is read
        family = mapped_family(bvh_skeleton(args.motion), load_joint_map(args.joint_map), source=str(args.joint_map))
    motion = read_bvh(args.motion, units=args.units, up=args.up, family=family.name if family else None)
    family = family or family_by_name(motion.family)
    if args.show_map:
        print(format_joint_map(family, motion.joint_names))
        if args.out is None:
            return 0
    rt = retarget(motion, family)
    write_bvh(args.out, motion_from_body(rt.body, rt.T_world_pelvis, rt.R_local, motion.frame_time_s, motion.name))
    kin = rt.body.forward_kinematics(rt.T_world_pelvis, rt.R_local)
    err_mm = 1e3 * np.max(np.linalg.norm(kin.keypoints() - rt.keypoints, axis=-1))
    print(
        f"{motion.name} ({rt.family}, {motion.num_frames} frames at {motion.fps:.1f} Hz) -> {args.out}: "
        f"max keypoint error {err_mm:.4f} mm, height {rt.body.height:.2f} m"
    )
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from egograph.io.mcap import read_recording

    rec = read_recording(args.recording)
    print(f"{args.recording}: {_describe(rec)}")
    if rec.truth is not None and rec.truth.visibility:
        print(_visibility_table(rec))
    return 0


def cmd_smooth(args: argparse.Namespace) -> int:
    from egograph.eval.metrics import evaluate
    from egograph.io.mcap import write_recording

    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be at least 1, got {args.workers}")
    many = Path(args.recording).is_dir() or glob.has_magic(str(args.recording))
    if many != (args.out_dir is not None) or (args.out is None) == (args.out_dir is None):
        raise CliError("give one recording with --out, or a directory or glob of recordings with --out-dir")
    if many:
        return _smooth_many(args)
    if args.executor != "local" or args.address is not None:
        raise CliError("--executor and --address are for many recordings (a directory or glob with --out-dir)")
    from egograph.io.exports import export_paths, parse_export_formats, write_exports

    try:
        formats = parse_export_formats(args.export) if args.export else ()
    except ValueError as exc:
        raise CliError(f"--export: {exc}") from None
    exports = export_paths(args.out.with_suffix(""), formats)
    _check_paths([args.recording], {"--out": args.out, "--bvh": args.bvh, "--rrd": args.rrd,
                                    **{f"--export {name}": path for name, path in exports.items()}}, force=args.force)
    rec, _ = _read_input(args, lenient=args.lenient)
    est, report, seconds = _smooth(
        rec, args.iterations, progress=not args.no_progress, linear_solver=args.linear_solver, workers=args.workers or 0,
        learned_prior=args.learned_prior,
    )
    summary = _solve_summary(est, report, seconds)
    if args.physics:
        from egograph.solvers.physics import PhysicsConfig, apply_physics, physics_summary

        start = time.perf_counter()
        res = apply_physics(est, rec.scene, PhysicsConfig(progress=not args.no_progress))
        figures = physics_summary(res)
        est = res.estimate
        summary += (f"; then the physics stage ({len(res.windows)} windows, {time.perf_counter() - start:.1f} s): residual root "
                    f"wrench RMS {figures['root_residual_rms_pct_bw']:.3g} % of body weight, friction ratio at most "
                    f"{figures['friction_ratio_max']:.3f}")  # fmt: skip
    write_recording(args.out, dataclasses.replace(rec, estimate=est))
    outputs = [str(args.out)]
    if args.bvh is not None:
        _write_estimate_bvh(args.bvh, est, Path(args.recording).stem)
        outputs.append(str(args.bvh))
    if formats:
        outputs += [str(p) for p in write_exports(est, args.out.with_suffix(""), formats,
                                                  keypoint_names=rec.rig.keypoint_names)]
    if args.rrd is not None:
        from egograph.viz import write_rrd

        write_rrd(args.rrd, rec, est)
        outputs.append(str(args.rrd))
    print(f"{args.recording} -> {', '.join(outputs)}: {summary}")
    if rec.truth is not None:
        metrics = evaluate(rec.truth, est, scene=rec.scene, rig=rec.rig)
        print("accuracy against the recording's own truth (not used by the smoother):")
        print(_metrics_table(metrics))
    return 0


def _smooth_many(args: argparse.Namespace) -> int:
    from egograph import smooth_many as sm

    for flag in ("bvh", "rrd", "export"):
        if getattr(args, flag) is not None:
            raise CliError(f"--{flag} is for one recording; many recordings write their MCAP estimates only")
    if args.physics:
        raise CliError("--physics is for one recording (run 'egograph physics' on each estimate)")
    if args.force:
        raise CliError("--force is for one recording; many recordings never write over an input")
    if args.address is not None and args.executor != "ray":
        raise CliError("--address joins a Ray cluster: give --executor ray")
    if args.iterations is not None and args.iterations < 1:
        raise CliError(f"--iterations must be at least 1, got {args.iterations}")
    _check_paths([], {"--out-dir summary": args.out_dir / sm.SUMMARY_NAME})
    try:
        jobs = sm.plan(sm.find_recordings(str(args.recording)), args.out_dir, iterations=args.iterations,
                       linear_solver=args.linear_solver, lenient=args.lenient,
                       max_head_distance_m=args.max_head_distance, learned_prior=args.learned_prior)
        summary = sm.smooth_many(jobs, args.out_dir, executor=args.executor, workers=args.workers,
                                 address=args.address, progress=not args.no_progress)
    except sm.SmoothManyError as exc:
        raise CliError(str(exc)) from None
    for row in summary["rows"]:
        if row["status"] == "failed":
            print(f"failed: {row['recording']}: {row['error']}")
    print(f"{len(jobs)} recordings -> {args.out_dir}: {summary['done']} smoothed, {summary['skipped']} skipped "
          f"(already there), {summary['failed']} failed, in {summary['wall_s']:.1f} s on {args.executor}; "
          f"summary -> {args.out_dir / sm.SUMMARY_NAME}")
    return 1 if summary["failed"] else 0


def cmd_soak(args: argparse.Namespace) -> int:
    from egograph.eval.bench import clips_in
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import load_motion, simulate
    from egograph.solvers.fixed_lag import FixedLagConfig
    from egograph.solvers.replay import soak

    for flag, value in (("--hours", args.hours), ("--sample-every", args.sample_every), ("--lag", args.lag)):
        if not (math.isfinite(value) and value > 0):  # 0 h would report NaN latencies
            raise CliError(f"{flag} must be a positive, finite number, got {value:g}")
    if args.limit is not None and args.limit < 1:
        raise CliError(f"--limit must be at least 1, got {args.limit}")
    if not args.motions.is_dir():
        raise CliError(f"--motions {args.motions} is not a directory")
    _check_paths([], {"--stats": args.stats})
    clips = clips_in(args.motions)[: args.limit]
    if not clips:
        raise CliError(f"no BVH clips in {args.motions}")
    profile = load_profile(args.profile)
    recordings = [simulate(load_motion(str(c)), profile, seed=args.seed) for c in clips]
    config = FixedLagConfig(lag_s=args.lag, backend=args.backend)
    stats = soak(recordings, args.hours * 3600.0, config, sample_every_s=args.sample_every, progress=not args.no_progress)
    if args.stats is not None:
        _write_json(args.stats, _json_safe(dataclasses.asdict(stats)))
    lat = stats.latency_ms
    peak = max(mb for _, mb in stats.rss_mb)
    print(
        f"soak: {stats.stream_s / 3600:.2f} h of stream ({len(clips)} clips looped, {stats.passes} passes, "
        f"{stats.frames} frames) in {stats.wall_s / 60:.1f} min; latency median {lat['median']:.1f} ms, "
        f"p99 {lat['p99']:.1f} ms, max {lat['max']:.1f} ms; memory {stats.rss_mb[0][1]:.0f} MB at the start, "
        f"{stats.rss_growth_mb:+.1f} MB after the first pass, peak {peak:.0f} MB; "
        f"{stats.recoveries} recoveries, {stats.skipped} frames skipped"
        + (f"; stats in {args.stats}" if args.stats is not None else "")
    )
    return 0


def cmd_stream(args: argparse.Namespace) -> int:
    from egograph.eval.metrics import evaluate
    from egograph.io.mcap import write_recording
    from egograph.solvers.fixed_lag import FixedLagConfig
    from egograph.solvers.graph import enable_learned_prior
    from egograph.solvers.physics import physics_summary
    from egograph.solvers.physics_causal import StreamPhysics
    from egograph.solvers.replay import stream_recording

    _check_paths([args.recording], {"--out": args.out, "--rrd": args.rrd, "--stats": args.stats}, force=args.force)
    rec, read = _read_input(args, lenient=not args.strict)
    config = enable_learned_prior(FixedLagConfig(lag_s=args.lag, backend=args.backend), args.learned_prior)
    live = args.rrd is not None or args.spawn or args.connect is not None
    physics = StreamPhysics(rec.scene, rec.keypoints) if args.physics else None
    with contextlib.ExitStack() as stack:
        viewer = stack.enter_context(_live_viewer(rec, args)) if live else None
        followers = [f for f in (viewer, physics) if f is not None]

        def on_output(out, estimator) -> None:
            for follow in followers:
                follow(out, estimator)

        causal, smoothed, stats = stream_recording(
            rec, config, realtime=args.realtime, progress=not args.no_progress, on_output=on_output if followers else None
        )
    physical = physics.result(causal) if physics is not None else None
    write_recording(args.out, dataclasses.replace(rec, estimate=causal if physical is None else physical.estimate))
    outputs = [str(args.out)] + ([str(args.rrd)] if args.rrd is not None else [])
    if args.stats is not None:
        extra = {} if physical is None else {"physics": physics_summary(physical)}
        _write_json(args.stats, _json_safe({**dataclasses.asdict(stats), "unreadable_messages": read.dropped, **extra}))
        outputs.append(str(args.stats))
    lat = stats.latency_ms
    print(
        f"{args.recording} -> {', '.join(outputs)}: {stats.frames} frames in {stats.wall_s:.1f} s "
        f"({'real time' if args.realtime else 'as fast as possible'}, {config.backend}, lag {config.lag_s:g} s); "
        f"latency median {lat['median']:.1f} ms, p99 {lat['p99']:.1f} ms, max {lat['max']:.1f} ms; "
        f"peak memory {stats.peak_rss_mb:.0f} MB; {stats.skipped} frames skipped, {stats.recoveries} recoveries; "
        f"{read.messages_dropped} unreadable and {sum(stats.dropped_messages.values())} invalid messages dropped"
    )
    if physical is not None:
        summary = physics_summary(physical)
        print(f"causal physics behind the stream: step median {summary['physics_step_median_ms']:.1f} ms, "
              f"p99 {summary['physics_step_p99_ms']:.1f} ms (apart from the estimator's latency); residual root wrench RMS "
              f"{summary['root_residual_rms_pct_bw']:.3g} % of body weight; {summary['restarts']} restarts")  # fmt: skip
    if rec.truth is not None:
        print("accuracy of the causal estimate against the recording's own truth (not used by the estimator):")
        print(_metrics_table(evaluate(rec.truth, causal, scene=rec.scene, rig=rec.rig)))
        if physical is not None:
            print("accuracy of the causal physics stage's estimate:")
            print(_metrics_table(evaluate(rec.truth, physical.estimate, scene=rec.scene, rig=rec.rig)))
        smoothed_mpjpe = evaluate(rec.truth, smoothed, scene=rec.scene)["mpjpe_cm"]
        print(f"  (the fixed-lag smoothed estimate, each frame as it left the window: MPJPE {_fmt(smoothed_mpjpe, ' cm')})")
    return 0


@contextlib.contextmanager
def _live_viewer(rec, args: argparse.Namespace):
    """A callback that logs each streamed frame to the viewer, live (the
    truth, when present, goes to the viewer only, never to the estimator)."""
    from egograph.solvers.problem import build_problem
    from egograph.solvers.replay import estimate_from_frames
    from egograph.viz import ViewerConfig, open_viewer

    problem = build_problem(dataclasses.replace(rec, truth=None, estimate=None))
    # the streaming estimate's bone lengths change a little every frame: a
    # block of frames is drawn with its newest lengths when they differ by at
    # most 5 mm, so the block is built in one vectorised pass (residuals stay exact)
    config = ViewerConfig(live_length_tolerance_m=0.005)
    with open_viewer(
        rec.rig, args.rrd, spawn=args.spawn, connect=args.connect is not None, url=args.connect or None,
        config=config, recording_name=Path(args.recording).stem,
    ) as viewer:
        viewer.log_static(rec)
        if rec.truth is not None:
            viewer.log_truth(problem, rec.truth)

        spent = {"viewer_s": 0.0, "update_s": 0.0}

        def on_output(out, estimator) -> None:
            start = time.perf_counter()
            newest = out.newest
            if newest.frame >= problem.num_frames or problem.stamps_ns[newest.frame] != newest.stamp_ns:
                return  # a frame the offline problem does not have (never for a replayed recording)
            lins = [] if newest.predicted else estimator.last_linearizations
            viewer.log_frame(problem, newest.frame, estimate_from_frames([newest], rec.rig, "egograph-fixedlag"),
                             lins, truth=rec.truth)
            spent["viewer_s"] += time.perf_counter() - start
            spent["update_s"] += out.latency_s

        yield on_output
        if spent["update_s"] > 0:
            print(f"live viewer logging: {100 * spent['viewer_s'] / spent['update_s']:.1f} % of the estimator's update time "
                  f"({spent['viewer_s']:.2f} s against {spent['update_s']:.2f} s)")


def cmd_bench(args: argparse.Namespace) -> int:
    from egograph.eval import bench
    from egograph.eval.split import select
    from egograph.io.atomic import atomic_output
    from egograph.workers import available_cores

    if args.motions is None and args.real is None:
        raise CliError("give --motions (the simulated benchmark) and/or --real gaittoolbox (the real IMU trial)")
    _check_paths([], {"--out": args.out, "its summary": args.out.with_suffix(".md")})
    start = time.perf_counter()
    rows: list[dict] = []
    if args.motions is not None:
        if not args.motions.is_dir():
            raise CliError(f"--motions {args.motions} is not a directory")
        methods = bench.parse_list(args.methods) or list(bench.METHODS)
        seeds = bench.parse_list(args.seeds, int) or [0, 1, 2]
        clips = bench.clips_in(args.motions)
        if args.split != "all":
            chosen = set(select([c.stem for c in clips], args.split))
            clips = [c for c in clips if c.stem in chosen]
            if not clips:
                raise CliError(f"--motions {args.motions} holds no clip of the {args.split} split (egograph/eval/split.py)")
        if args.limit is not None:
            clips = clips[: args.limit]
        try:
            tasks = bench.bench_tasks(clips, args.profile, seeds, methods, args.variant, sweep_clips=args.sweep_clips,
                                      depth=not args.no_depth)
        except bench.BenchError as exc:
            raise CliError(str(exc)) from None
        print(f"bench: {len(clips)} clips x {len(seeds)} seeds x {len(methods)} methods"
              f" + {len(tasks) - len(clips) * len(seeds) * len(methods)} sweep runs on {args.jobs or available_cores()} processes")
        rows += bench.run_bench(tasks, jobs=args.jobs, progress=not args.no_progress)
    if args.real is not None:
        # --methods picks among the real methods only when no simulated benchmark runs beside it
        real_methods = bench.parse_list(args.methods) if args.motions is None else None
        print(f"bench: real IMU trial {args.real} from {args.data}")
        try:
            rows += bench.run_real(args.real, args.data, real_methods)
        except bench.BenchError as exc:
            raise CliError(str(exc)) from None
    _write_json(args.out, [_json_safe(r) for r in rows], indent=1)
    table = bench.summary_markdown(rows)
    md = args.out.with_suffix(".md")
    with atomic_output(md, "w") as f:
        f.write(table)
    print(table)
    print(f"{len(rows)} rows -> {args.out}, summary -> {md} ({time.perf_counter() - start:.0f} s)")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from egograph.eval import bench

    _check_paths([args.results], {"--readme": args.readme})
    try:
        rows = json.loads(args.results.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CliError(f"{args.results} is not a JSON file of bench rows ({exc})") from None
    try:
        bench.check_rows(rows)
    except bench.BenchError as exc:
        raise CliError(f"{args.results}: {exc}") from None
    if args.readme is not None:
        try:
            bench.update_readme(args.readme, rows, str(args.results))
        except bench.BenchError as exc:
            raise CliError(str(exc)) from None
        print(f"{args.readme}: results section regenerated from {args.results}")
    else:
        print(bench.summary_markdown(rows))
    return 0


def cmd_train_prior(args: argparse.Namespace) -> int:
    from egograph.io.atomic import atomic_output
    from egograph.prior.network import write_weights
    from egograph.prior.training import TrainingConfig, clips_in, train
    from egograph.sim.profile import load_profile

    if not Path(args.motions).is_dir():
        raise CliError(f"--motions {args.motions} is not a directory of .bvh / .bvh.gz clips")
    _check_paths([args.motions, args.profile, *clips_in(args.motions)], {"--out": args.out, "--report": args.report})
    given = {k: getattr(args, k) for k in ("epochs", "reps", "seed", "workers") if getattr(args, k) is not None}
    try:
        config = TrainingConfig(progress=not args.no_progress, **given)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    checkpoint, report = train(Path(args.motions), load_profile(args.profile), config)
    with atomic_output(args.out, "wb") as f:
        write_weights(f, checkpoint)
    if args.report is not None:
        _write_json(args.report, report)
    cal = report["calibration"]
    print(f"{args.motions} -> {args.out}: {report['training_frames']} training frames, {report['seconds'] / 60:.1f} min; "
          f"validation: mean angle {cal['angle_deg']:.1f} deg, within 1/2 sigma {cal['within_1sigma_pct']:.0f}/"
          f"{cal['within_2sigma_pct']:.0f} %")  # fmt: skip
    return 0


def cmd_physics(args: argparse.Namespace) -> int:
    from egograph.eval.metrics import evaluate
    from egograph.io.mcap import read_recording, write_recording
    from egograph.solvers.physics import PhysicsConfig, apply_physics, physics_summary
    from egograph.solvers.physics_causal import CausalPhysicsConfig, apply_causal_physics

    _check_paths([args.recording], {"--out": args.out, "--report": args.report})
    windowed = [k for k in ("window", "advance") if getattr(args, k) is not None]
    if args.causal and windowed:
        raise CliError(f"--{windowed[0]} is the window stage's; --causal runs one QP per frame")
    try:
        given = {k: getattr(args, k) for k in ("window", "advance", "friction") if getattr(args, k) is not None}
        config = (CausalPhysicsConfig if args.causal else PhysicsConfig)(progress=not args.no_progress, **given)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    rec = read_recording(args.recording)
    if rec.estimate is None:
        raise CliError(f"{args.recording} holds no /estimate (write one with 'egograph smooth')")
    start = time.perf_counter()
    try:
        if args.causal:
            res = apply_causal_physics(rec.estimate, rec.scene, config, keypoints=rec.keypoints)
        else:
            res = apply_physics(rec.estimate, rec.scene, config)
    except ValueError as exc:
        raise CliError(f"{args.recording}: {exc}") from None
    seconds = time.perf_counter() - start
    write_recording(args.out, dataclasses.replace(rec, estimate=res.estimate))
    summary = physics_summary(res)
    outputs = [str(args.out)]
    if args.report is not None:
        _write_json(args.report, _json_safe({**summary, **res.per_frame()}))
        outputs.append(str(args.report))
    n = len(res.estimate.stamps_ns)
    how = (f"one QP per frame (median {summary['physics_step_median_ms']:.1f} ms, p99 {summary['physics_step_p99_ms']:.1f} ms, "
           f"{summary['restarts']} restarts)" if args.causal else f"{len(res.windows)} windows")  # fmt: skip
    print(f"{args.recording} -> {', '.join(outputs)}: {n} frames, {how}, {seconds:.1f} s "
          f"({n / seconds:.2f} frames/s); residual root wrench RMS {summary['root_residual_rms_pct_bw']:.3g} % of body "
          f"weight, friction ratio at most {summary['friction_ratio_max']:.3f}")
    if rec.truth is not None:
        print("accuracy against the recording's own truth (not used by the physics stage):")
        print(_metrics_table(evaluate(rec.truth, res.estimate, scene=rec.scene, rig=rec.rig)))
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from egograph.eval.metrics import evaluate
    from egograph.io.mcap import read_recording

    _check_paths([args.estimate, args.truth], {"--json": args.json})
    est_rec = read_recording(args.estimate, include_truth=False)
    if est_rec.estimate is None:
        raise CliError(f"{args.estimate} holds no /estimate (write one with 'egograph smooth')")
    truth_rec = read_recording(args.truth, include_estimate=False)
    if truth_rec.truth is None:
        raise CliError(f"{args.truth} holds no /truth to evaluate against")
    metrics = evaluate(truth_rec.truth, est_rec.estimate, scene=truth_rec.scene, rig=truth_rec.rig)
    print(f"{args.estimate} ({metrics['method']}) against the truth of {args.truth}, {metrics['num_frames']} frames:")
    print(_metrics_table(metrics))
    if args.json is not None:
        _write_json(args.json, _json_safe(metrics))
        print(f"all {len(metrics)} metrics -> {args.json}")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from egograph.io.mcap import read_estimate, read_recording
    from egograph.solvers.graph import enable_learned_prior
    from egograph.viz import ViewerConfig, open_viewer

    _check_paths([args.recording, args.estimate], {"--rrd": args.rrd})
    rec = read_recording(args.recording)
    estimate = read_estimate(args.estimate) if args.estimate is not None else rec.estimate
    config = enable_learned_prior(ViewerConfig(capsules=args.capsules), args.learned_prior)
    start = time.perf_counter()
    connect = args.connect is not None
    with open_viewer(
        rec.rig, args.rrd, spawn=args.spawn, connect=connect, url=args.connect or None, config=config,
        recording_name=Path(args.recording).stem,
    ) as viewer:
        viewer.log_static(rec)
        frames = viewer.log_batch(rec, estimate)
    target = args.rrd if args.rrd is not None else ("the spawned viewer" if args.spawn else "the viewer")
    what = f"estimate {estimate.method} and its residuals" if estimate is not None else "no estimate"
    print(f"{args.recording} -> {target}: {frames} frames, {what}, in {time.perf_counter() - start:.1f} s")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from egograph.eval.metrics import evaluate
    from egograph.io.bvh import read_bvh, write_bvh
    from egograph.io.mcap import read_recording, write_recording
    from egograph.sim.procedural import procedural_motion
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import simulate

    out = Path(args.out)
    names = ("motion.bvh", "recording.mcap", "estimate.mcap", "estimate.bvh")
    _check_paths([], {f"--out {out}: {name}": out / name for name in names})
    out.mkdir(parents=True, exist_ok=True)
    motion = procedural_motion(duration_s=args.duration)
    bvh_path = out / "motion.bvh"
    write_bvh(bvh_path, motion)
    motion = read_bvh(bvh_path)
    rec = simulate(motion, load_profile(None), seed=args.seed)
    rec_path = out / "recording.mcap"
    write_recording(rec_path, rec)
    back = read_recording(rec_path)
    print(f"procedural motion: {motion.num_frames} frames, {motion.duration_s:.1f} s -> {bvh_path}")
    print(f"simulated egovip device (seed {args.seed}) -> {rec_path}: {_describe(back)}")
    print(_visibility_table(back))

    est, report, seconds = _smooth(back, args.iterations, progress=not args.no_progress)
    est_path, est_bvh = out / "estimate.mcap", out / "estimate.bvh"
    write_recording(est_path, dataclasses.replace(back, estimate=est))
    _write_estimate_bvh(est_bvh, est, "estimate")
    print(f"smoothed -> {est_path}, {est_bvh}: {_solve_summary(est, report, seconds)}")
    metrics = evaluate(back.truth, est, scene=back.scene, rig=back.rig)
    print("accuracy against the simulator's truth (not used by the smoother):")
    print(_metrics_table(metrics, frames_per_s=len(est.stamps_ns) / seconds))
    print("(the procedural motion moves egograph's own template body, so the body model fits it exactly and these "
          "figures flatter the estimator; on real mocap of other bodies see the README's Results)")
    return 0


# ---------------------------------------------------------------- estimation


def _read_input(args: argparse.Namespace, lenient: bool):
    """``args.recording`` as the solvers take it (its estimate left out), and the ReadReport.

    The truth is read where it is readable: no solve reads it, so a damaged
    truth is left out with a warning (and carried over as it is) rather than
    stopping the job. ``lenient``: bad device messages are dropped and
    counted (logged on stderr) rather than refusing the file.
    """
    from egograph.io.mcap import MAX_HEAD_DISTANCE_M, read_recording_and_report

    return read_recording_and_report(
        args.recording,
        include_estimate=False,
        lenient=lenient,
        truth_errors="warn",
        max_head_distance_m=MAX_HEAD_DISTANCE_M if args.max_head_distance is None else args.max_head_distance,
    )


def _smooth(rec, iterations: int | None, progress: bool, linear_solver: str = "banded", workers: int = 0, learned_prior: bool = True):
    """Run the batch smoother on ``rec`` with its truth and estimate removed
    (``workers`` processes for a recording in windows, 0: one per core;
    ``learned_prior``: with the learned prior's factors, the default).

    Returns (Estimate, SolveReport, wall seconds of the whole smoothing:
    problem building, initialisation and optimisation).
    """
    from egograph.solvers.batch import BatchConfig, smooth
    from egograph.solvers.graph import enable_learned_prior

    config = enable_learned_prior(BatchConfig(progress=progress, linear_solver=linear_solver, workers=workers), learned_prior)
    if iterations is not None:
        if iterations < 1:
            raise CliError(f"--iterations must be at least 1, got {iterations}")
        config = dataclasses.replace(config, max_iterations=iterations)
    blind = dataclasses.replace(rec, truth=None, estimate=None)  # the estimator never sees truth
    start = time.perf_counter()
    est, report = smooth(blind, config)
    return est, report, time.perf_counter() - start


def _write_estimate_bvh(path: Path, est, name: str) -> None:
    from egograph.body.model import BodyModel
    from egograph.io.bvh import write_bvh
    from egograph.io.retarget import motion_from_body

    stamps = np.asarray(est.stamps_ns, dtype=np.int64)
    if len(stamps) < 2:
        raise CliError("the estimate has fewer than 2 frames: no BVH frame time")
    # BVH has one frame time: the median camera period (gaps are not kept)
    frame_time_s = float(np.median(np.diff(stamps))) * 1e-9
    body = BodyModel.template().with_bone_lengths(est.bone_lengths)
    write_bvh(path, motion_from_body(body, *BodyModel.from_q(est.q), frame_time_s, name))


# ---------------------------------------------------------------- summaries


def _solve_summary(est, report, seconds: float) -> str:
    """One line: frames, iterations, time, frames/s, the top 3 final family costs."""
    frames = len(est.stamps_ns)
    top = sorted(report.family_costs.items(), key=lambda kv: -kv[1])[:3]
    families = ", ".join(f"{name} {cost:.4g}" for name, cost in top)
    return (
        f"{frames} frames, {report.iterations} iterations in {seconds:.1f} s ({frames / seconds:.1f} frames/s), "
        f"cost {report.cost_initial:.4g} -> {report.cost_final:.4g} ({families})"
    )


def _fmt(v, unit: str = "", digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}f}{unit}"


def _metrics_table(m: dict, frames_per_s: float | None = None) -> str:
    """The main metrics of :func:`egograph.eval.metrics.evaluate` as a compact table."""
    clocks = f"{_fmt(m.get('imu_clock_end_ms'))} at the end"
    if m.get("imu_clock_determined_share") is not None:
        clocks += (f"; {_fmt(m.get('imu_clock_determined_end_ms'))} over the offsets the recording determined "
                   f"({100 * m['imu_clock_determined_share']:.0f} % of them)")  # fmt: skip
    rows = [
        (
            "MPJPE [cm]",
            f"total {_fmt(m.get('mpjpe_cm'))}, visible {_fmt(m.get('mpjpe_visible_cm'))}, "
            f"occluded {_fmt(m.get('mpjpe_occluded_cm'))}, outside {_fmt(m.get('mpjpe_outside_cm'))}",
        ),
        (
            "bone orientation [deg]",
            f"{_fmt(m.get('orientation_deg'))} (IMU bones {_fmt(m.get('orientation_imu_deg'))}), "
            f"direction {_fmt(m.get('direction_deg'))}",
        ),
        ("jitter [mm]", f"{_fmt(m.get('jitter_mm'))} (truth's {_fmt(m.get('jitter_truth_mm'))})"),
        (
            "IMU mounting error [deg]",
            f"{_fmt(m.get('imu_offset_5s_deg'))} at 5 s, {_fmt(m.get('imu_offset_end_deg'))} at the end "
            f"(swing of the limb axis {_fmt(m.get('imu_offset_swing_end_deg'))}, "
            f"twist about it {_fmt(m.get('imu_offset_twist_end_deg'))})",
        ),
        ("IMU clock offset error [ms]", clocks),
        ("headset clock offset error [ms]", f"{_fmt(m.get('headset_clock_end_ms'))} at the end"),
        (
            "ground penetration",
            f"NGP<0mm {_fmt(m.get('ngp_0mm_pct'), ' %', 1)} of frames, NGP<5mm {_fmt(m.get('ngp_5mm_pct'), ' %', 1)}, "
            f"AGP {_fmt(m.get('agp_mm'), ' mm')}",
        ),
        ("foot skate [mm/frame]", _fmt(m.get("foot_skate_mm_per_frame"))),
        (
            "feet in contact",
            f"lowest sole point {_fmt(m.get('sole_height_contact_mm'), ' mm')} above its support (floor or box) "
            f"(95th percentile {_fmt(m.get('sole_height_contact_p95_mm'), ' mm')}), contacts found: "
            f"precision {_fmt(m.get('contact_precision_pct'), ' %', 1)}, recall {_fmt(m.get('contact_recall_pct'), ' %', 1)}",
        ),
        ("bone length error [cm]", _fmt(m.get("bone_length_cm"))),
    ]
    if frames_per_s is not None:
        rows.append(("speed", f"{frames_per_s:.1f} frames/s"))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"  {name:<{width}}  {value}" for name, value in rows)


def _write_json(path: Path, data, indent: int = 2) -> None:
    """Write JSON-safe ``data`` to ``path`` atomically (strict JSON, newline at the end)."""
    from egograph.io.atomic import atomic_output

    with atomic_output(path, "w") as f:
        json.dump(data, f, indent=indent, allow_nan=False)
        f.write("\n")


def _json_safe(metrics: dict) -> dict:
    """Metrics (nested dicts too, arrays as nested lists) with non-finite floats as None (JSON has no NaN)."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, dict):
            v = _json_safe(v)
        elif isinstance(v, np.ndarray):
            v = np.where(np.isfinite(v), v, None).tolist() if v.dtype.kind == "f" else v.tolist()
        elif isinstance(v, (float, np.floating)):
            v = float(v) if math.isfinite(v) else None
        elif isinstance(v, np.integer):
            v = int(v)
        out[k] = v
    return out


def _describe(rec) -> str:
    parts = []
    if rec.headset is not None:
        parts.append(f"headset {len(rec.headset.stamps_ns)} poses")
    for name, kp in rec.keypoints.items():
        reported = np.mean(kp.visible) * 100 if kp.visible.size else 0.0
        parts.append(f"camera {name} {len(kp.stamps_ns)} frames ({reported:.0f}% keypoints reported)")
    for name, imu in rec.imus.items():
        parts.append(f"imu {name} {len(imu.stamps_ns)} samples")
    if rec.scene.boxes:
        parts.append(f"scene {len(rec.scene.boxes)} box(es) to stand on")
    if rec.truth is not None:
        parts.append("truth")
    if rec.estimate is not None:
        parts.append(f"estimate ({rec.estimate.method})")
    return ", ".join(parts)


def _visibility_table(rec) -> str:
    """Share of frames [%] in each true visibility class, per keypoint and camera."""
    from egograph.recording import VISIBILITY_NAMES

    vis = rec.truth.visibility
    columns = [(cam, c) for cam in vis for c in range(len(VISIBILITY_NAMES))]
    lines = [f"{'keypoint':<12}" + "".join(f"{cam + '/' + VISIBILITY_NAMES[c]:>16}" for cam, c in columns)]
    for k, name in enumerate(rec.rig.keypoint_names):
        lines.append(f"{name:<12}" + "".join(f"{100 * np.mean(vis[cam][:, k] == c):>15.0f}%" for cam, c in columns))
    return "\n".join(lines)


# ---------------------------------------------------------------- parser

LINEAR_SOLVERS = ("banded", "gtsam")
"""``smooth --linear-solver`` choices: :data:`egograph.solvers.batch.LINEAR_SOLVERS`
(repeated here so that building the parser imports no solver)."""
DEMO_DURATION_S = 10.0
"""Default length [s] of the demo's procedural motion."""


SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
"""The shared real data beside the repository (``egograph bench --data`` default)."""


def _add_viewer_sinks(p: argparse.ArgumentParser, required: bool) -> None:
    """The viewer's sinks, one at most (``required``: exactly one): an .rrd file, a spawned or a running viewer."""
    sink = p.add_mutually_exclusive_group(required=required)
    sink.add_argument("--rrd", type=Path, default=None, help="log to the viewer into an .rrd file")
    sink.add_argument("--spawn", action="store_true", help="log to a newly spawned viewer")
    sink.add_argument("--connect", nargs="?", const="", default=None, metavar="URL", help="log to a running viewer")


def _add_input_options(p: argparse.ArgumentParser) -> None:
    """What ``smooth`` and ``stream`` share about their input and output recordings."""
    p.add_argument("--max-head-distance", type=float, default=None, metavar="M",
                   help="refuse (lenient: drop) headset poses farther than M metres from the recording's "
                        "median head position (default: egograph.io.mcap.MAX_HEAD_DISTANCE_M, 1000)")
    p.add_argument("--force", action="store_true",
                   help="let --out replace the input recording (what egograph does not read is carried over)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="egograph", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="simulate the egocentric device on a motion")
    p.add_argument("motion", help='a BVH file, "procedural", "procedural:<seconds>" or "step-up" (onto a box and down, the box in the scene)')
    p.add_argument("--profile", default=None, help="sensor profile YAML (default: packaged egovip)")
    p.add_argument("--variant", default=None, help='profile variant, e.g. "egovip8"')
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--units", default="auto", help="a BVH motion's units: auto, m, cm, mm, inch or cmu-asf (CMU's ASF unit, inch / 0.45)")
    p.add_argument("--up", default="y", help="a BVH motion's up axis, y or z")
    p.add_argument("--out", required=True, type=Path, help="output MCAP")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("import-gaittoolbox", help="import the real Xsens + Vicon trial")
    p.add_argument("directory", type=Path)
    p.add_argument("--trial", default="S02-Trial-Walk-1")
    p.add_argument("--out", required=True, type=Path)
    p.set_defaults(func=cmd_import_gaittoolbox)

    p = sub.add_parser("import", help="assemble a recording from a real rig's files (README: Importing a real rig)")
    p.add_argument("rig", type=Path, help="the rig file (YAML) naming the detections, calibration, trajectory, IMUs")
    p.add_argument("--out", required=True, type=Path, help="output MCAP")
    p.add_argument("--imu-columns", default=None, metavar="t,qw,qx,...",
                   help="the IMU CSVs' column order where the rig file gives none and the headers do not name them "
                        "(names t qw qx qy qz ax ay az gx gy gz, _ to skip a column)")
    p.set_defaults(func=cmd_import)

    p = sub.add_parser("retarget", help="retarget a BVH skeleton onto egograph's body, write BVH")
    p.add_argument("motion", type=Path)
    p.add_argument("--out", type=Path, default=None, help="output BVH of egograph's skeleton (needed unless --show-map)")
    p.add_argument("--units", default="auto", help="auto, m, cm, mm, inch or cmu-asf (CMU's ASF unit, inch / 0.45)")
    p.add_argument("--up", default="y", help="the file's up axis, y or z")
    p.add_argument("--joint-map", type=Path, default=None, metavar="MAP.yaml",
                   help="YAML 'egograph_joint: source_joint' lines laid over the table or automatic map "
                        "(null leaves a joint to retargeting)")
    p.add_argument("--show-map", action="store_true",
                   help="print the egograph-joint -> source-joint map chosen and where it came from")
    p.set_defaults(func=cmd_retarget)

    p = sub.add_parser("info", help="summarise a recording")
    p.add_argument("recording", type=Path)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("smooth", help="offline smoothing of a whole recording (batch factor graph), or of many")
    p.add_argument("recording", type=Path,
                   help="input MCAP (its truth, if any, is not used), or a directory or glob of them (with --out-dir)")
    p.add_argument("--out", type=Path, default=None, help="output MCAP: the input's streams plus the estimate")
    p.add_argument("--out-dir", type=Path, default=None,
                   help="many recordings: the folder of their estimates (<stem>.mcap, existing ones skipped) and summary.json")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="many recordings: forked processes (default) or Ray tasks (the egograph[ray] extra)")
    p.add_argument("--address", default=None,
                   help="many recordings on Ray: the cluster to join (default: a local Ray instance for the run)")
    p.add_argument("--bvh", type=Path, default=None, help="also write the estimated motion as BVH")
    p.add_argument("--rrd", type=Path, default=None, help="also write the rerun viewer's recording (residuals included)")
    p.add_argument("--export", default=None, metavar="smpl,c3d,trc,mot",
                   help="also write the estimate beside --out as <stem>.smpl.npz (SMPL/AMASS), <stem>.c3d, "
                        "<stem>.trc and <stem>.mot (OpenSim): a comma-separated subset")
    p.add_argument("--iterations", type=int, default=None, help="LM iterations at most (default: BatchConfig's)")
    p.add_argument("--physics", action="store_true",
                   help="then the optimal-control physics stage on the estimate (as 'egograph physics'; slow: about a frame per "
                        "second): --out, --bvh, --export and --rrd get its estimate (method egograph-physics)")
    p.add_argument("--lenient", action="store_true",
                   help="drop the recording's bad messages (counted, logged) instead of refusing it")
    p.add_argument("--linear-solver", choices=LINEAR_SOLVERS, default="banded",
                   help="the damped system's solver: the compiled block-banded Cholesky (default) or GTSAM's elimination (the reference)")
    p.add_argument("--no-learned-prior", dest="learned_prior", action="store_false",
                   help="leave out the learned body prior's factors (on by default; egograph/prior; README: Learned prior)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes for a recording longer than one window, or recordings at once with --out-dir "
                        "(default: one per core; the estimate does not depend on it)")
    _add_input_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_smooth)

    p = sub.add_parser("train-prior", help="train the learned body prior on mocap clips simulated as the device sees them")
    p.add_argument("--motions", required=True, type=Path,
                   help="directory of .bvh / .bvh.gz training clips (never the benchmark's clips)")
    p.add_argument("--out", required=True, type=Path, help="output weights (an .npz file, as egograph/prior/prior.npz)")
    p.add_argument("--report", type=Path, default=None, help="also write the losses per epoch and the calibration as JSON")
    p.add_argument("--profile", type=Path, default=None, help="sensor profile YAML (default: the packaged egovip)")
    p.add_argument("--epochs", type=int, default=None, help="training epochs (default: TrainingConfig's)")
    p.add_argument("--reps", type=int, default=None, help="simulations per clip and mirroring (default 2)")
    p.add_argument("--seed", type=int, default=None, help="seed of the simulations and of torch (default 0)")
    p.add_argument("--workers", type=int, default=None, help="simulation processes (default: one per core)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train_prior)

    p = sub.add_parser("physics", help="optimal-control physics: an estimate made dynamically consistent (CasADi + IPOPT)")
    p.add_argument("recording", type=Path, help="input MCAP holding an /estimate (from 'egograph smooth')")
    p.add_argument("--out", required=True, type=Path, help="output MCAP: the input with the physically consistent estimate")
    p.add_argument("--report", type=Path, default=None,
                   help="also write the contact forces, centre of mass, residual root wrench and joint torques per frame as JSON")
    p.add_argument("--window", type=int, default=None, help="frames per window (default: PhysicsConfig's, 30)")
    p.add_argument("--advance", type=int, default=None, help="frames a window moves on by (default 15)")
    p.add_argument("--friction", type=float, default=None, help="the friction coefficient of the floor and the scene's boxes (default 0.8)")
    p.add_argument("--causal", action="store_true",
                   help="the causal per-frame stage (one QP per frame, as behind 'egograph stream --physics') instead of the windows")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_physics)

    p = sub.add_parser("stream", help="real-time fixed-lag estimation, replaying a recording message by message")
    p.add_argument("recording", type=Path, help="input MCAP (its truth, if any, is not used)")
    p.add_argument("--out", required=True, type=Path, help="output MCAP: the input's streams plus the causal estimate")
    p.add_argument("--realtime", action="store_true", help="replay at the recording's clock, skipping frames when behind")
    p.add_argument("--stats", type=Path, default=None, help="write latency, memory and drop counts as JSON")
    p.add_argument("--lag", type=float, default=1.0, help="smoother lag [s] (default 1)")
    p.add_argument("--backend", choices=["isam2", "batch"], default="isam2", help="GTSAM fixed-lag smoother")
    p.add_argument("--no-learned-prior", dest="learned_prior", action="store_false",
                   help="leave out the learned body prior's factors (on by default; egograph/prior; README: Learned prior)")
    p.add_argument("--strict", action="store_true",
                   help="refuse a recording with any bad message (default: drop them, counted in the stats)")
    p.add_argument("--physics", action="store_true",
                   help="the causal physics stage behind the stream (one QP per frame; README: Physics): --out gets its "
                        "estimate (method egograph-fixedlag-physics), its latency is reported apart")
    _add_input_options(p)
    _add_viewer_sinks(p, required=False)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_stream)

    p = sub.add_parser("soak", help="a long stream: simulated clips looped end to end through the streaming estimator")
    p.add_argument("--motions", required=True, type=Path, help="directory of BVH clips (searched recursively)")
    p.add_argument("--limit", type=int, default=None, help="only the first N clips")
    p.add_argument("--profile", type=Path, default=None, help="sensor profile YAML (default: packaged egovip)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hours", type=float, default=1.0, help="stream time to cover [h] (default 1)")
    p.add_argument("--sample-every", type=float, default=60.0, help="stream time between memory samples [s] (default 60)")
    p.add_argument("--stats", type=Path, default=None, help="write latency, memory samples and recoveries as JSON")
    p.add_argument("--lag", type=float, default=1.0, help="smoother lag [s] (default 1)")
    p.add_argument("--backend", choices=["isam2", "batch"], default="isam2", help="GTSAM fixed-lag smoother")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_soak)

    p = sub.add_parser("bench", help="the benchmark: every method on simulated recordings of real mocap, side by side")
    p.add_argument("--motions", type=Path, default=None, help="directory of BVH clips (searched recursively); needed unless --real")
    p.add_argument("--real", choices=("gaittoolbox",), default=None,
                   help="also (or, without --motions, only) the real IMU trial: lower body from pelvis + ankle IMUs against Vicon")
    p.add_argument("--data", type=Path, default=SHARED_DATA,
                   help="the shared data folder holding imu/gaittoolbox-s02-walk (default: ../shared/data beside the repository)")
    p.add_argument("--profile", type=Path, default=None, help="sensor profile YAML (default: packaged egovip)")
    p.add_argument("--variant", default=None, help='profile variant, e.g. "egovip8"')
    p.add_argument("--seeds", default="0,1,2", help="comma-separated simulation seeds (default 0,1,2)")
    p.add_argument("--methods", default=None, help="comma-separated methods (default: all but those run only when named: egograph-batch-gtsam, the batch "
                        "smoother with GTSAM's elimination; egograph-physics, the physics stage on its estimate; egograph-fixedlag-physics, "
                        "the causal physics stage behind the stream; learned-prior, the learned "
                        "prior's prediction alone; egograph-batch-noprior, egograph-fixedlag-noprior, egograph-fixedlag-smoothed-noprior, "
                        "the estimators without it)")
    p.add_argument("--sweep-clips", type=int, default=2, help="clips of the robustness sweeps (0: none; default 2)")
    p.add_argument("--split", choices=("all", "tuning", "test"), default="all",
                   help="the shared clips' tuning or test split (egograph/eval/split.py; default all)")
    p.add_argument("--limit", type=int, default=None, help="only the first N clips")
    p.add_argument("--no-depth", action="store_true",
                   help="withhold the detections' depth from every method (a 2D keypoint detector, as imported rigs have)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: every core)")
    p.add_argument("--out", required=True, type=Path, help="JSON rows; the Markdown summary goes beside it (.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("report", help="the Markdown summary of bench results, or regenerate the README's results section")
    p.add_argument("results", type=Path, help="JSON rows written by 'egograph bench'")
    p.add_argument("--readme", type=Path, default=None, help="rewrite this README's generated results section")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("eval", help="evaluate an estimate against a recording's truth")
    p.add_argument("estimate", type=Path, help="MCAP with an /estimate")
    p.add_argument("--truth", required=True, type=Path, help="MCAP with the /truth")
    p.add_argument("--json", type=Path, default=None, help="write every metric as JSON")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("view", help="the rerun viewer: body, sensors, calibration and every factor's residual")
    p.add_argument("recording", type=Path, help="MCAP recording (its own /estimate is shown unless --estimate)")
    p.add_argument("--estimate", type=Path, default=None, help="MCAP holding the estimate to show")
    _add_viewer_sinks(p, required=True)
    p.add_argument("--capsules", action="store_true", help="also show the body's capsules")
    p.add_argument("--no-learned-prior", dest="learned_prior", action="store_false",
                   help="without the learned prior's residuals and its prediction alone (for an estimate made with --no-learned-prior)")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("demo", help="procedural motion -> simulated device -> smoothed estimate, with accuracy")
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--duration", type=float, default=DEMO_DURATION_S, help="motion length [s]")
    p.add_argument("--iterations", type=int, default=None, help="LM iterations at most (default: BatchConfig's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_demo)
    return parser


class Terminated(BaseException):
    """SIGTERM, raised where the program is so that it unwinds as for Ctrl-C
    (outputs being written remove their temporaries); BaseException, so that
    no ``except Exception`` on the way swallows it."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143
"""Exit codes after Ctrl-C and SIGTERM (128 + the signal number, as shells report them)."""


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    from egograph.io.atomic import OutputError

    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return args.func(args)
    except (CliError, OutputError, ValueError, KeyError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        if args.verbose:
            raise
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"egograph {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except MemoryError as exc:  # numpy's names the allocation that failed ("Unable to allocate 218. TiB ...")
        if args.verbose:
            raise
        print(f"egograph {args.command}: error: out of memory" + (f" ({exc})" if str(exc) else ""), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"egograph {args.command}: interrupted; no output was left half-written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Terminated:
        print(f"egograph {args.command}: terminated (SIGTERM); no output was left half-written", file=sys.stderr)
        return EXIT_TERMINATED
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
