"""2D keypoint detections as common detectors write them, mapped onto
egograph's 15 keypoints (:data:`egograph.body.skeleton.KEYPOINTS`).

COCO-17 keypoints JSON (mmpose, rtmlib, ultralytics and the COCO results format)
    Either a results list ``[{"image_id", "keypoints": [x1, y1, s1, ... x17,
    y17, s17], "score", "keypoint_scores"?}, ...]`` or a dataset file
    ``{"images": [{"id", ...}], "annotations": [...same entries...]}``. Frames
    are the distinct image ids in ascending order (a dataset file's images
    without an annotation are frames with no detection). The third value of
    each keypoint is its score in [0, 1], unless ``keypoint_scores`` is given;
    in a dataset file whose third values are COCO's visibility flags {0, 1, 2}
    (some value 2, none fractional), 2 reads as confidence 1, 1 (labelled but
    occluded) as 0.5 and 0 as not reported.
OpenPose BODY_25 per-frame JSON
    A directory of ``*_keypoints.json`` files, one per frame in the order of
    the number in their names (``video_000000000042_keypoints.json``), each
    ``{"people": [{"pose_keypoints_2d": [x0, y0, c0, ... x24, y24, c24]}]}``.

Several people in one image: the one with the largest summed keypoint score
is the wearer (an egocentric camera sees its wearer's body closest and
largest); the others are dropped, counted in the log. A keypoint with score 0
or at pixel (0, 0) (OpenPose's "not found") is not reported: NaN pixel,
confidence 0, not visible.

Mapping (the tables below): the 12 limb keypoints. Neck, pelvis and head
are not reported: COCO-17 has no such points, and OpenPose's ``Neck`` and
``MidHip`` are the midpoints of the shoulders and of the hips (how BODY_25's
training labels define them), which lie 4.2 and 2.2 cm from egograph's neck
and pelvis joints on the shared Bandai skeletons (7.1 and 8.0 cm on the
template body): a bias the estimator would take for truth. The face points
(nose, eyes, ears) are not used either: the downward-looking cameras never
see the wearer's face.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph.body import skeleton as sk
from egograph.io.importers import ImportFileError

log = logging.getLogger(__name__)

COCO17 = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
"""COCO-17 keypoint order."""

OPENPOSE25 = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
    "MidHip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle",
    "REye", "LEye", "REar", "LEar", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
)
"""OpenPose BODY_25 keypoint order."""

COCO17_TO_EGOGRAPH = {
    "l_shoulder": "left_shoulder", "r_shoulder": "right_shoulder",
    "l_elbow": "left_elbow", "r_elbow": "right_elbow",
    "l_wrist": "left_wrist", "r_wrist": "right_wrist",
    "l_hip": "left_hip", "r_hip": "right_hip",
    "l_knee": "left_knee", "r_knee": "right_knee",
    "l_ankle": "left_ankle", "r_ankle": "right_ankle",
}
"""egograph keypoint -> COCO-17 keypoint; head, neck and pelvis have none."""

OPENPOSE25_TO_EGOGRAPH = {
    "l_shoulder": "LShoulder", "r_shoulder": "RShoulder",
    "l_elbow": "LElbow", "r_elbow": "RElbow",
    "l_wrist": "LWrist", "r_wrist": "RWrist",
    "l_hip": "LHip", "r_hip": "RHip",
    "l_knee": "LKnee", "r_knee": "RKnee",
    "l_ankle": "LAnkle", "r_ankle": "RAnkle",
}
"""egograph keypoint -> OpenPose BODY_25 keypoint; head, neck and pelvis have none."""



@dataclass(frozen=True)
class Detections:
    """One camera's detections per frame, on egograph's 15 keypoints.

    Attributes:
        pixels: (F, 15, 2) [px], NaN where not reported.
        confidence: (F, 15) in [0, 1], 0 where not reported.
    """

    pixels: np.ndarray
    confidence: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.pixels.shape[0])


def _table(source_names: tuple[str, ...], mapping: dict[str, str]) -> np.ndarray:
    """(15,) index of each egograph keypoint in the source's order, -1 for none."""
    index = {n: i for i, n in enumerate(source_names)}
    return np.array([index[mapping[k]] if k in mapping else -1 for k in sk.KEYPOINTS])


def _to_egograph(people: list[np.ndarray], table: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The wearer among ``people`` ((J, 3) arrays of x, y, score) on egograph's
    keypoints: (15, 2) pixels, (15,) confidence, and how many were dropped."""
    pixels = np.full((len(sk.KEYPOINTS), 2), np.nan)
    confidence = np.zeros(len(sk.KEYPOINTS))
    if not people:
        return pixels, confidence, 0
    wearer = max(people, key=lambda p: float(np.nansum(p[:, 2])))
    mapped = table >= 0
    src = wearer[table[mapped]]
    found = np.isfinite(src).all(axis=1) & (src[:, 2] > 0) & ~((src[:, 0] == 0) & (src[:, 1] == 0))
    rows = np.flatnonzero(mapped)[found]
    pixels[rows] = src[found, :2]
    confidence[rows] = src[found, 2]
    return pixels, confidence, len(people) - 1


def _keypoint_array(path: Path, where: str, values: object, num: int) -> np.ndarray:
    """(num, 3) x, y, score from a flat list of 3 * num numbers."""
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ImportFileError(f"{path}: {where}: keypoints must be numbers") from None
    if a.shape != (3 * num,):
        raise ImportFileError(f"{path}: {where}: expected {3 * num} numbers (x, y, score for {num} keypoints), "
                              f"got shape {a.shape}")
    a = a.reshape(num, 3)
    if np.any(a[:, 2] < 0) or np.any(a[:, 2] > 2):
        raise ImportFileError(f"{path}: {where}: scores must lie in [0, 1] (or COCO flags 0, 1, 2)")
    return a


def _read_json(path: Path) -> object:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ImportFileError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ImportFileError(f"{path}: not valid JSON ({exc})") from None


def _coco_entries(path: Path, root: object) -> tuple[list[int], list[dict]]:
    """Frame image ids (ascending) and the annotation entries of a COCO file."""
    if isinstance(root, dict) and "annotations" in root:
        images = root.get("images", [])
        entries = root["annotations"]
        ids = {int(im["id"]) for im in images if isinstance(im, dict) and "id" in im}
    elif isinstance(root, list):
        entries, ids = root, set()
    else:
        raise ImportFileError(f"{path}: expected a COCO results list or a dataset with 'annotations'")
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or "image_id" not in e or "keypoints" not in e:
            raise ImportFileError(f"{path}: entry {i}: needs 'image_id' and 'keypoints'")
        ids.add(int(e["image_id"]))
    if not ids:
        raise ImportFileError(f"{path}: no images and no detections")
    return sorted(ids), entries


def read_coco17(path: str | Path) -> Detections:
    """Detections of one camera from a COCO-17 keypoints JSON file (module docstring)."""
    path = Path(path)
    ids, entries = _coco_entries(path, _read_json(path))
    frame_of = {image_id: k for k, image_id in enumerate(ids)}
    arrays = []
    for i, e in enumerate(entries):
        a = _keypoint_array(path, f"entry {i}", e["keypoints"], len(COCO17))
        if "keypoint_scores" in e:
            try:
                scores = np.asarray(e["keypoint_scores"], dtype=float)
            except (TypeError, ValueError):
                scores = np.array([np.nan])
            if scores.shape != (len(COCO17),) or np.any(~(scores >= 0) | (scores > 1)):
                raise ImportFileError(f"{path}: entry {i}: keypoint_scores must be {len(COCO17)} numbers in [0, 1]")
            a[:, 2] = scores
        arrays.append(a)
    scores = np.concatenate([a[:, 2] for a in arrays]) if arrays else np.zeros(0)
    flags = scores.size > 0 and np.all(np.isin(scores, (0.0, 1.0, 2.0))) and np.any(scores == 2.0)
    if flags:
        for a in arrays:
            a[:, 2] = np.select([a[:, 2] == 2.0, a[:, 2] == 1.0], [1.0, 0.5], 0.0)
        log.info("%s: third keypoint values read as COCO visibility flags (2 -> 1, 1 -> 0.5)", path)
    elif scores.size and scores.max() > 1.0:
        raise ImportFileError(f"{path}: keypoint scores above 1 that are not COCO visibility flags")
    people: list[list[np.ndarray]] = [[] for _ in ids]
    for e, a in zip(entries, arrays):
        people[frame_of[int(e["image_id"])]].append(a)
    return _assemble(path, people, _table(COCO17, COCO17_TO_EGOGRAPH))


_OPENPOSE_NUMBER = re.compile(r"(\d+)_keypoints\.json$")


def read_openpose25(directory: str | Path) -> Detections:
    """Detections of one camera from a directory of OpenPose BODY_25 per-frame JSON files."""
    directory = Path(directory)
    if not directory.is_dir():
        raise ImportFileError(f"{directory}: expected a directory of OpenPose *_keypoints.json files")
    numbered = []
    for f in directory.glob("*_keypoints.json"):
        m = _OPENPOSE_NUMBER.search(f.name)
        if m is None:
            raise ImportFileError(f"{f}: name has no frame number before _keypoints.json")
        numbered.append((int(m.group(1)), f))
    if not numbered:
        raise ImportFileError(f"{directory}: no *_keypoints.json files")
    numbered.sort()
    numbers = [n for n, _ in numbered]
    if len(set(numbers)) != len(numbers):
        raise ImportFileError(f"{directory}: two files share one frame number")
    people: list[list[np.ndarray]] = []
    for _, f in numbered:
        root = _read_json(f)
        if not isinstance(root, dict) or not isinstance(root.get("people"), list):
            raise ImportFileError(f"{f}: expected {{'people': [...]}}")
        people.append([
            _keypoint_array(f, f"people[{i}]", p.get("pose_keypoints_2d") if isinstance(p, dict) else None,
                            len(OPENPOSE25))
            for i, p in enumerate(root["people"])
        ])
    if any(np.any(a[:, 2] > 1.0) for frame in people for a in frame):
        raise ImportFileError(f"{directory}: OpenPose confidences must lie in [0, 1]")
    return _assemble(directory, people, _table(OPENPOSE25, OPENPOSE25_TO_EGOGRAPH))


def _assemble(source: Path, people: list[list[np.ndarray]], table: np.ndarray) -> Detections:
    frames = [_to_egograph(p, table) for p in people]
    dropped = sum(d for _, _, d in frames)
    if dropped:
        log.info("%s: %d other people dropped (kept the highest-scoring person per frame)", source, dropped)
    det = Detections(np.stack([f[0] for f in frames]), np.stack([f[1] for f in frames]))
    if not np.any(det.confidence > 0):
        log.warning("%s: no keypoint detected in any of its %d frames", source, det.num_frames)
    return det


READERS = {"coco17": read_coco17, "openpose25": read_openpose25}
"""Keypoint format (the rig file's ``keypoints.format``) -> its reader."""
