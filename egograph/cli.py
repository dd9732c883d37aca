"""The ``egograph`` command line: simulate, import, retarget, inspect, demo."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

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


def cmd_demo(args: argparse.Namespace) -> int:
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
    return 0


# ---------------------------------------------------------------- summaries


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

    p = sub.add_parser("demo", help="procedural motion -> simulated device -> recording, with a summary")
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--duration", type=float, default=10.0, help="motion length [s]")
    p.add_argument("--seed", type=int, default=0)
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
