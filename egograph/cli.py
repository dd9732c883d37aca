"""The ``egograph`` command line: simulate, import, retarget, inspect,
smooth, evaluate, demo.

Estimation never sees truth: ``smooth`` hands the smoother a copy of the
recording with its ``/truth`` removed and uses the truth only afterwards, to
print the accuracy against it (and to copy it into the output file).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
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


# ---------------------------------------------------------------- commands


def cmd_simulate(args: argparse.Namespace) -> int:
    from egograph.io.mcap import write_recording
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import load_motion, simulate

    motion = load_motion(args.motion)
    profile = load_profile(args.profile, variant=args.variant)
    rec = simulate(motion, profile, seed=args.seed)
    write_recording(args.out, rec)
    print(f"wrote {args.out}: {_describe(rec)}")
    return 0


def cmd_import_gaittoolbox(args: argparse.Namespace) -> int:
    from egograph.io.gaittoolbox import load_gaittoolbox
    from egograph.io.mcap import write_recording

    rec = load_gaittoolbox(args.directory, trial=args.trial)
    write_recording(args.out, rec)
    print(f"wrote {args.out}: {_describe(rec)}")
    return 0


def cmd_retarget(args: argparse.Namespace) -> int:
    from egograph.io.bvh import read_bvh, write_bvh
    from egograph.io.retarget import motion_from_body, retarget

    motion = read_bvh(args.motion, units=args.units, up=args.up)
    rt = retarget(motion)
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
    from egograph.io.mcap import read_recording, write_recording

    rec = read_recording(args.recording, include_estimate=False)
    est, report, seconds = _smooth(rec, args.iterations, progress=not args.no_progress)
    write_recording(args.out, dataclasses.replace(rec, estimate=est))
    outputs = [str(args.out)]
    if args.bvh is not None:
        _write_estimate_bvh(args.bvh, est, Path(args.recording).stem)
        outputs.append(str(args.bvh))
    print(f"{args.recording} -> {', '.join(outputs)}: {_solve_summary(est, report, seconds)}")
    if rec.truth is not None:
        metrics = evaluate(rec.truth, est, scene=rec.scene)
        print("accuracy against the recording's own truth (not used by the smoother):")
        print(_metrics_table(metrics))
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from egograph.eval.metrics import evaluate
    from egograph.io.atomic import atomic_output
    from egograph.io.mcap import read_recording

    est_rec = read_recording(args.estimate, include_truth=False)
    if est_rec.estimate is None:
        raise CliError(f"{args.estimate} holds no /estimate (write one with 'egograph smooth')")
    truth_rec = read_recording(args.truth, include_estimate=False)
    if truth_rec.truth is None:
        raise CliError(f"{args.truth} holds no /truth to evaluate against")
    metrics = evaluate(truth_rec.truth, est_rec.estimate, scene=truth_rec.scene)
    print(f"{args.estimate} ({metrics['method']}) against the truth of {args.truth}, {metrics['num_frames']} frames:")
    print(_metrics_table(metrics))
    if args.json is not None:
        with atomic_output(args.json, "w") as f:
            json.dump(_json_safe(metrics), f, indent=2, allow_nan=False)
            f.write("\n")
        print(f"all {len(metrics)} metrics -> {args.json}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from egograph.eval.metrics import evaluate
    from egograph.io.bvh import read_bvh, write_bvh
    from egograph.io.mcap import read_recording, write_recording
    from egograph.sim.procedural import procedural_motion
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import simulate

    out = Path(args.out)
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
    metrics = evaluate(back.truth, est, scene=back.scene)
    print("accuracy against the simulator's truth (not used by the smoother):")
    print(_metrics_table(metrics, frames_per_s=len(est.stamps_ns) / seconds))
    return 0


# ---------------------------------------------------------------- estimation


def _smooth(rec, iterations: int | None, progress: bool):
    """Run the batch smoother on ``rec`` with its truth and estimate removed.

    Returns (Estimate, SolveReport, wall seconds of the whole smoothing:
    problem building, initialisation and optimisation).
    """
    from egograph.solvers.batch import BatchConfig, smooth

    config = BatchConfig(progress=progress)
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
            f"{_fmt(m.get('imu_offset_5s_deg'))} at 5 s, {_fmt(m.get('imu_offset_end_deg'))} at the end",
        ),
        (
            "ground penetration",
            f"NGP<0mm {_fmt(m.get('ngp_0mm_pct'), ' %', 1)} of frames, NGP<5mm {_fmt(m.get('ngp_5mm_pct'), ' %', 1)}, "
            f"AGP {_fmt(m.get('agp_mm'), ' mm')}",
        ),
        ("foot skate [mm/frame]", _fmt(m.get("foot_skate_mm_per_frame"))),
        ("bone length error [cm]", _fmt(m.get("bone_length_cm"))),
    ]
    if frames_per_s is not None:
        rows.append(("speed", f"{frames_per_s:.1f} frames/s"))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"  {name:<{width}}  {value}" for name, value in rows)


def _json_safe(metrics: dict) -> dict:
    """Metrics with non-finite floats as None (JSON has no NaN)."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, (float, np.floating)):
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

DEMO_DURATION_S = 10.0
"""Default length [s] of the demo's procedural motion."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="egograph", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="simulate the egocentric device on a motion")
    p.add_argument("motion", help='a BVH file or "procedural"')
    p.add_argument("--profile", default=None, help="sensor profile YAML (default: packaged egovip)")
    p.add_argument("--variant", default=None, help='profile variant, e.g. "egovip8"')
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, type=Path, help="output MCAP")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("import-gaittoolbox", help="import the real Xsens + Vicon trial")
    p.add_argument("directory", type=Path)
    p.add_argument("--trial", default="S02-Trial-Walk-1")
    p.add_argument("--out", required=True, type=Path)
    p.set_defaults(func=cmd_import_gaittoolbox)

    p = sub.add_parser("retarget", help="retarget a BVH skeleton onto egograph's body, write BVH")
    p.add_argument("motion", type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--units", default="auto", help="auto, m, cm, mm or inch")
    p.add_argument("--up", default="y", help="the file's up axis, y or z")
    p.set_defaults(func=cmd_retarget)

    p = sub.add_parser("info", help="summarise a recording")
    p.add_argument("recording", type=Path)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("smooth", help="offline smoothing of a whole recording (batch factor graph)")
    p.add_argument("recording", type=Path, help="input MCAP (its truth, if any, is not used)")
    p.add_argument("--out", required=True, type=Path, help="output MCAP: the input's streams plus the estimate")
    p.add_argument("--bvh", type=Path, default=None, help="also write the estimated motion as BVH")
    p.add_argument("--iterations", type=int, default=None, help="LM iterations at most (default: BatchConfig's)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_smooth)

    p = sub.add_parser("eval", help="evaluate an estimate against a recording's truth")
    p.add_argument("estimate", type=Path, help="MCAP with an /estimate")
    p.add_argument("--truth", required=True, type=Path, help="MCAP with the /truth")
    p.add_argument("--json", type=Path, default=None, help="write every metric as JSON")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("demo", help="procedural motion -> simulated device -> smoothed estimate, with accuracy")
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--duration", type=float, default=DEMO_DURATION_S, help="motion length [s]")
    p.add_argument("--iterations", type=int, default=None, help="LM iterations at most (default: BatchConfig's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return args.func(args)
    except (CliError, ValueError, KeyError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        if args.verbose:
            raise
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"egograph {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
