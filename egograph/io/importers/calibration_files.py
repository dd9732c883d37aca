"""Camera calibration files of a real rig, read into egograph's fisheye
camera model (:mod:`egograph.camera`: OpenCV fisheye, equidistant k1..k4).

Kalibr camchain YAML (``kalibr_calibrate_cameras`` / ``kalibr_calibrate_imu_camera``)
    One entry per camera (``cam0``, ``cam1``, ...): ``camera_model: pinhole``
    with ``distortion_model: equidistant`` (Kalibr's name for the OpenCV
    fisheye model; other models are refused: egograph cannot project them),
    ``intrinsics: [fu, fv, pu, pv]``, ``distortion_coeffs: [k1, k2, k3, k4]``,
    ``resolution: [width, height]``, and its extrinsics: ``T_cam_imu`` (the
    camera-IMU calibration: maps points from the IMU frame to the camera's)
    or, for ``cam1`` onwards, ``T_cn_cnm1`` (from the previous camera's frame
    to this one's). The camera in the head frame is then
    ``T_head_cam = T_head_imu @ inv(T_cam_imu)``, or ``T_head_cam(n-1) @
    inv(T_cn_cnm1)``, with ``T_head_imu`` (Kalibr's IMU in egograph's head
    frame) from the rig file; without any ``T_cam_imu`` the first camera's
    pose in the head frame must be given instead.
OpenCV fisheye YAML (``cv::FileStorage``, as ``cv2.fisheye.calibrate`` users save it)
    ``K`` (3 x 3) and ``D`` (4 numbers) as ``!!opencv-matrix`` or plain
    lists, and the image size as ``image_width``/``image_height``,
    ``width``/``height`` or ``image_size: [w, h]``. It holds no extrinsics:
    the rig file gives each camera's ``T_head_cam``.

All poses are 4 x 4 rigid transforms; a matrix that is not one (rotation part
off orthonormal by more than 1e-6, last row not [0 0 0 1]) is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from egograph import camera as cam
from egograph import lie
from egograph.io.importers import ImportFileError
from egograph.recording import FisheyeCamera
from egograph.yaml_config import load_yaml

RIGID_TOLERANCE = 1e-6
"""Largest accepted |R^T R - I| entry of a pose read from a file (Kalibr
writes 16 significant digits; a hand-typed pose rounded to 6 decimals passes)."""

_KALIBR_MODELS = (("pinhole", "equidistant"),)


@dataclass(frozen=True)
class Intrinsics:
    """One camera's intrinsic calibration: size [px], K (3, 3) [px], D (4,)."""

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray


def rigid_pose(value: object, where: str) -> np.ndarray:
    """A (4, 4) rigid transform from nested lists, or ImportFileError naming ``where``."""
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ImportFileError(f"{where}: expected a 4 x 4 matrix of numbers") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ImportFileError(f"{where}: expected a finite 4 x 4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if (np.abs(R.T @ R - np.eye(3)).max() > RIGID_TOLERANCE or np.linalg.det(R) < 0
            or not np.allclose(T[3], [0, 0, 0, 1])):
        raise ImportFileError(f"{where}: not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
    return lie.make_pose(lie.project_to_rotation(R), T[:3, 3])


def _checked_intrinsics(where: str, width: float, height: float, K: np.ndarray, D: np.ndarray) -> Intrinsics:
    if not (width == int(width) and height == int(height) and width > 0 and height > 0):
        raise ImportFileError(f"{where}: image size must be two positive whole numbers, got {width} x {height}")
    try:
        cam.max_valid_angle(D)
        cam.project(K, D, np.array([0.0, 0.0, 1.0]))
    except ValueError as exc:
        raise ImportFileError(f"{where}: {exc}") from None
    if not np.all(np.isfinite(K)) or not np.all(np.isfinite(D)):
        raise ImportFileError(f"{where}: K and D must be finite")
    return Intrinsics(int(width), int(height), K, D)


def _numbers(value: object, n: int, where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ImportFileError(f"{where}: expected {n} numbers, got {value!r}") from None
    if a.size != n:
        raise ImportFileError(f"{where}: expected {n} numbers, got {a.size}")
    return a


def read_kalibr_camchain(path: str | Path) -> tuple[dict[str, Intrinsics], dict[str, dict[str, np.ndarray]]]:
    """A Kalibr camchain's cameras, in file order.

    Returns:
        intrinsics: camera id ("cam0") -> :class:`Intrinsics`.
        extrinsics: camera id -> the poses it gives, ``{"T_cam_imu": (4, 4),
        "T_cn_cnm1": (4, 4)}`` (each only where present).
    """
    path = Path(path)
    root = load_yaml(path, ImportFileError)
    if not isinstance(root, dict) or not root:
        raise ImportFileError(f"{path}: expected a Kalibr camchain (cam0: ..., cam1: ...)")
    intrinsics: dict[str, Intrinsics] = {}
    extrinsics: dict[str, dict[str, np.ndarray]] = {}
    for name, entry in root.items():
        where = f"{path}: {name}"
        if not isinstance(entry, dict):
            raise ImportFileError(f"{where}: expected a mapping")
        model = (entry.get("camera_model"), entry.get("distortion_model"))
        if model not in _KALIBR_MODELS:
            raise ImportFileError(f"{where}: camera_model/distortion_model {model[0]}/{model[1]} is not supported; "
                                  "egograph's camera model is pinhole/equidistant (OpenCV fisheye)")
        for key in ("intrinsics", "distortion_coeffs", "resolution"):
            if key not in entry:
                raise ImportFileError(f"{where}: missing {key}")
        fu, fv, pu, pv = _numbers(entry["intrinsics"], 4, f"{where}: intrinsics")
        D = _numbers(entry["distortion_coeffs"], 4, f"{where}: distortion_coeffs")
        w, h = _numbers(entry["resolution"], 2, f"{where}: resolution")
        intrinsics[name] = _checked_intrinsics(where, w, h, cam.intrinsic_matrix(fu, fv, pu, pv), D)
        extrinsics[name] = {k: rigid_pose(entry[k], f"{where}: {k}") for k in ("T_cam_imu", "T_cn_cnm1") if k in entry}
    return intrinsics, extrinsics


def kalibr_cameras(
    path: str | Path,
    names: dict[str, str],
    T_head_imu: np.ndarray | None,
    T_head_first_cam: np.ndarray | None = None,
) -> tuple[FisheyeCamera, ...]:
    """The rig's cameras from a Kalibr camchain (module docstring).

    Args:
        names: egograph camera name -> Kalibr camera id ("left": "cam0").
        T_head_imu: Kalibr's IMU frame in the head frame (used with ``T_cam_imu``).
        T_head_first_cam: the first camera in the head frame, for a camchain
            without ``T_cam_imu`` (cameras-only calibration).
    """
    path = Path(path)
    intrinsics, extrinsics = read_kalibr_camchain(path)
    order = list(intrinsics)
    for ego, kal in names.items():
        if kal not in intrinsics:
            raise ImportFileError(f"{path}: no camera {kal!r} (for {ego!r}); it has {order}")
    T_head: dict[str, np.ndarray] = {}
    for i, kal in enumerate(order):
        ext = extrinsics[kal]
        if "T_cam_imu" in ext and T_head_imu is not None:
            T_head[kal] = T_head_imu @ lie.invert_pose(ext["T_cam_imu"])
        elif i > 0 and "T_cn_cnm1" in ext and order[i - 1] in T_head:
            T_head[kal] = T_head[order[i - 1]] @ lie.invert_pose(ext["T_cn_cnm1"])
        elif i == 0 and T_head_first_cam is not None:
            T_head[kal] = T_head_first_cam
    missing = [ego for ego, kal in names.items() if kal not in T_head]
    if missing:
        raise ImportFileError(
            f"{path}: cannot place camera(s) {missing} in the head frame: give calibration.T_head_imu "
            "(with T_cam_imu in the camchain) or calibration.T_head_first_cam (with T_cn_cnm1)"
        )
    return tuple(
        FisheyeCamera(ego, intrinsics[kal].width, intrinsics[kal].height, intrinsics[kal].K, intrinsics[kal].D,
                      T_head[kal])
        for ego, kal in names.items()
    )


def read_opencv_fisheye(path: str | Path) -> Intrinsics:
    """One camera's intrinsics from an OpenCV fisheye YAML (module docstring)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise ImportFileError(f"{path}: no such file")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_YAML)
    except cv2.error as exc:
        raise ImportFileError(f"{path}: OpenCV cannot read it ({exc.err})") from None
    try:
        def node(*keys: str):
            for k in keys:
                n = fs.getNode(k)
                if not n.empty():
                    return n
            return None

        def array(n) -> np.ndarray:
            if n.isSeq():
                return np.array([n.at(i).real() for i in range(n.size())])
            m = n.mat()
            if m is None:
                raise ImportFileError(f"{path}: {n.name()}: expected a matrix or a list of numbers")
            return np.asarray(m, dtype=float).reshape(-1)

        nK, nD = node("K", "camera_matrix"), node("D", "distortion_coefficients")
        if nK is None or nD is None:
            raise ImportFileError(f"{path}: needs K (or camera_matrix) and D (or distortion_coefficients)")
        K = _numbers(array(nK), 9, f"{path}: K").reshape(3, 3)
        D = _numbers(array(nD), 4, f"{path}: D (fisheye k1..k4)")
        size = node("image_size")
        if size is not None:
            w, h = _numbers(array(size), 2, f"{path}: image_size")
        else:
            nw, nh = node("image_width", "width"), node("image_height", "height")
            if nw is None or nh is None:
                raise ImportFileError(f"{path}: needs the image size (image_width/image_height, width/height or image_size)")
            w, h = nw.real(), nh.real()
    finally:
        fs.release()
    return _checked_intrinsics(str(path), w, h, K, D)
