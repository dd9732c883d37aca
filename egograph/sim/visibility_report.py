"""Per-keypoint visibility over mocap clips, as a Markdown table.

Run ``python -m egograph.sim.visibility_report [--data DIR] [--profile P]``;
by default it reads every ``.bvh`` in ``../shared/data/mocap/bandai-namco``
beside the repository and the packaged egovip profile. Visibility classes
are geometry (truth), so the seed does not change them.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph.motion import Motion
from egograph.recording import VISIBILITY_NAMES, VISIBLE
from egograph.sim.profile import SensorProfile, load_profile
from egograph.sim.simulate import load_motion, simulate

DEFAULT_DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "mocap" / "bandai-namco"


@dataclass(frozen=True)
class VisibilityShares:
    """Share of frames of each visibility class, pooled over clips.

    Attributes:
        keypoints: (K,) names.
        per_camera: camera -> (K, 3) share of each class (VISIBLE, OCCLUDED, OUTSIDE).
        pooled: (K, 3) the same over all cameras together.
        visible_in_any: (K,) share of frames where some camera sees the keypoint.
        clips, frames: how many clips and camera frames went in.
    """

    keypoints: tuple[str, ...]
    per_camera: dict[str, np.ndarray]
    pooled: np.ndarray
    visible_in_any: np.ndarray
    clips: int
    frames: int


def visibility_shares(motions: Iterable[Motion], profile: SensorProfile, seed: int = 0) -> VisibilityShares:
    """Simulate each motion and pool its truth visibility classes."""
    counts = {c.name: np.zeros((len(profile.keypoints), len(VISIBILITY_NAMES))) for c in profile.cameras}
    any_visible = np.zeros(len(profile.keypoints))
    clips = frames = 0
    for motion in motions:
        vis = simulate(motion, profile, seed).truth.visibility
        for name, v in vis.items():
            counts[name] += (v[..., None] == np.arange(len(VISIBILITY_NAMES))).sum(axis=0)
        any_visible += np.any(np.stack([v == VISIBLE for v in vis.values()]), axis=0).sum(axis=0)
        clips += 1
        frames += motion.num_frames
    if frames == 0:
        raise ValueError("no motions to report on")
    pooled = sum(counts.values()) / (frames * len(counts))
    return VisibilityShares(
        keypoints=profile.keypoints,
        per_camera={k: v / frames for k, v in counts.items()},
        pooled=pooled,
        visible_in_any=any_visible / frames,
        clips=clips,
        frames=frames,
    )


def format_table(shares: VisibilityShares, profile_name: str) -> str:
    """Markdown table of ``shares`` (percentages)."""
    cams = list(shares.per_camera)
    head = ["keypoint", *VISIBILITY_NAMES, "visible in any camera",
            *(f"{c}: {'/'.join(n[:3] for n in VISIBILITY_NAMES)}" for c in cams)]
    lines = [
        f"Visibility per keypoint, profile {profile_name}, {shares.clips} clips, {shares.frames} frames "
        f"x {len(cams)} cameras (% of camera frames; both cameras pooled).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for k, name in enumerate(shares.keypoints):
        cells = [name, *(f"{100 * x:.0f}" for x in shares.pooled[k]), f"{100 * shares.visible_in_any[k]:.0f}"]
        cells += ["/".join(f"{100 * x:.0f}" for x in shares.per_camera[c][k]) for c in cams]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder of .bvh clips")
    parser.add_argument("--profile", default=None, help="profile YAML or packaged name (default egovip)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    clips = sorted(args.data.glob("*.bvh"))
    if not clips:
        parser.error(f"no .bvh clips in {args.data}")
    profile = load_profile(args.profile)
    shares = visibility_shares((load_motion(str(c)) for c in clips), profile, args.seed)
    print(format_table(shares, profile.name))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
