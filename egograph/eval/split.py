"""The benchmark's fixed tuning / test split of the shared clips.

Every setting of every method (egograph's and the baselines') is chosen on
the tuning clips, or on ``../shared/data/mocap-train/``; figures are
reported on the test clips (``../shared/bench/README.md``). The tuning
clips are a third of the 21 shared Bandai-Namco clips, covering the three
kinds of motion: walking (straight, sideways, turning), arm gestures (one
hand and both), whole-body motion (a kick, a run). The split is by clip,
never by seed: a clip's seeds replay the same motion.
"""

from __future__ import annotations

TUNING_CLIPS = (
    "dataset-1_walk_normal_001",
    "dataset-1_walk-left_normal_001",
    "dataset-2_walk-turn-right_normal_001",
    "dataset-1_bye_normal_001",
    "dataset-2_raise-up-left-hand_normal_001",
    "dataset-1_kick_normal_001",
    "dataset-1_run_normal_001",
)
"""Clip names (file stems) of the tuning split."""

TEST_CLIPS = (
    "dataset-1_bow_normal_001",
    "dataset-1_call_normal_001",
    "dataset-1_dash_normal_001",
    "dataset-1_guide_normal_001",
    "dataset-1_punch_normal_001",
    "dataset-1_respond_normal_001",
    "dataset-1_walk-back_normal_001",
    "dataset-1_walk-right_normal_001",
    "dataset-2_raise-up-both-hands_normal_001",
    "dataset-2_raise-up-right-hand_normal_001",
    "dataset-2_run_normal_001",
    "dataset-2_walk-turn-left_normal_001",
    "dataset-2_walk_normal_001",
    "dataset-2_wave-both-hands_normal_001",
)
"""Clip names of the test split: the other shared clips."""

SPLITS = ("all", "tuning", "test")


def split_of(clip: str) -> str | None:
    """"tuning" or "test" for a shared clip's name (stem), None for any other clip."""
    if clip in TUNING_CLIPS:
        return "tuning"
    if clip in TEST_CLIPS:
        return "test"
    return None


def select(names: list[str], split: str) -> list[str]:
    """The clip names of ``split`` ("all": every name, shared or not).

    Raises:
        ValueError: an unknown split.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; known: {', '.join(SPLITS)}")
    return list(names) if split == "all" else [n for n in names if split_of(n) == split]
