"""Writes this directory's example device files from a simulated recording.

    .venv/bin/python tests/io/data/import_example/make_example.py

The files are what a real rig's tools write (README "Importing a real rig"):
the egovip profile simulated on the procedural motion (seed 0), its first 3 s,
written as COCO-17 detections per camera with stamp files, a Kalibr
camchain, a TUM head trajectory in a y-up tracker world with its device
frame camera-like (x right, y down, z forward), and four IMU CSVs in four
dialects (named header; Xsens export; no header, x-first quaternion, ms and
deg/s; g units), all on clocks other than the cameras'. A second rig file
reads a few frames of the same data as OpenPose BODY_25, OpenCV fisheye
YAML and an Aria MPS trajectory, a third the IMUs and the reference from an
Xsens MVNX suit file (1 s). ``tests/io/test_import.py`` regenerates the
recording and compares the import with it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from egograph import lie
from egograph.io.importers.keypoint_files import COCO17, COCO17_TO_EGOGRAPH, OPENPOSE25, OPENPOSE25_TO_EGOGRAPH
from egograph.body import skeleton as sk

HERE = Path(__file__).parent
SEED = 0
DURATION_S = 8.0
"""The procedural motion's shortest."""
KEEP_S = 3.0
"""The example keeps the streams' first seconds (small files)."""
CAMERA_EPOCH_S = 1766500000.0
"""The cameras' clock reads this at the recording's first frame."""
HEADSET_CLOCK_OFFSET_S = -0.25
"""TUM: the tracker's clock minus the cameras' [s] (both on the epoch; given in the rig file)."""
ARIA_CLOCK_S = 100.0
"""Aria: its device clock (since boot) at the recording's first frame [s]."""
IMU_CLOCK_S = 12.5
"""The IMUs' clocks (since power-on) at the first frame [s], but the first
IMU's, which is on the cameras' epoch clock."""
R_TRACKER_WORLD = lie.rot_x(-np.pi / 2)
"""egograph's z-up world in the tracker's y-up world."""
p_TRACKER_WORLD = np.array([0.3, 1.2, -0.4])
R_HEAD_DEVICE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""The tracked device frame (x right, y down, z forward) in egograph's head frame."""
p_HEAD_DEVICE = np.array([0.02, 0.0, 0.03])
T_HEAD_KALIBR_IMU = lie.make_pose(lie.rot_z(0.1) @ lie.rot_y(-0.2), np.array([0.05, 0.0, 0.01]))
"""Kalibr's IMU in the head frame."""
OPENPOSE_FRAMES = 6
MVNX_FRAMES = 30
"""The suit file's frames (1 s at the cameras' 30 Hz)."""
MVNX_SENSORS = {"l_wrist": "LeftForeArm", "r_wrist": "RightForeArm", "l_ankle": "LeftLowerLeg", "r_ankle": "RightLowerLeg"}


def simulated():
    from egograph.sim.procedural import procedural_motion
    from egograph.sim.profile import load_profile
    from egograph.sim.simulate import simulate

    rec = simulate(procedural_motion(duration_s=DURATION_S), load_profile(None), seed=SEED)
    keep = KEEP_S * 1e9

    def first(stream):
        m = stream.stamps_ns < keep
        return dataclasses.replace(stream, **{
            f.name: getattr(stream, f.name)[m] for f in dataclasses.fields(stream)
            if isinstance(getattr(stream, f.name), np.ndarray)})

    return dataclasses.replace(
        rec, headset=first(rec.headset), keypoints={n: first(s) for n, s in rec.keypoints.items()},
        imus={n: first(s) for n, s in rec.imus.items()})


def _seconds(stamps_ns: np.ndarray, epoch_s: float) -> list[str]:
    return [f"{epoch_s + t * 1e-9:.6f}" for t in stamps_ns]


def _people(kp, k: int, names: tuple[str, ...], table: dict[str, str]) -> list[float]:
    values = np.zeros((len(names), 3))
    for ego, src in table.items():
        j = sk.KEYPOINTS.index(ego)
        if kp.visible[k, j] and np.all(np.isfinite(kp.pixels[k, j])):
            values[names.index(src)] = [*np.round(kp.pixels[k, j], 2), round(float(kp.confidence[k, j]), 3)]
    return values.reshape(-1).tolist()


def write_detections(rec) -> None:
    for name, kp in rec.keypoints.items():
        results = [
            {"image_id": 1000 + k, "category_id": 1, "keypoints": _people(kp, k, COCO17, COCO17_TO_EGOGRAPH),
             "score": 0.9}
            for k in range(len(kp.stamps_ns))
        ]
        (HERE / f"{name}_coco.json").write_text(json.dumps(results, separators=(",", ":")))
        (HERE / f"{name}_stamps.txt").write_text("\n".join(_seconds(kp.stamps_ns, CAMERA_EPOCH_S)) + "\n")
        folder = HERE / f"{name}_openpose"
        folder.mkdir(exist_ok=True)
        for k in range(OPENPOSE_FRAMES):
            people = [{"person_id": [-1], "pose_keypoints_2d": _people(kp, k, OPENPOSE25, OPENPOSE25_TO_EGOGRAPH)}]
            (folder / f"{name}_{k:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": people}))


def _matrix(T: np.ndarray) -> str:
    return "[" + ", ".join("[" + ", ".join(f"{v:.12f}" for v in row) + "]" for row in T) + "]"


def write_calibration(rec) -> None:
    lines = []
    previous = None
    for i, c in enumerate(rec.rig.cameras):
        T_cam_imu = lie.invert_pose(c.T_head_cam) @ T_HEAD_KALIBR_IMU
        K = c.K
        lines += [
            f"cam{i}:",
            "  camera_model: pinhole",
            "  distortion_model: equidistant",
            f"  distortion_coeffs: [{', '.join(f'{d:.6f}' for d in c.D)}]",
            f"  intrinsics: [{K[0, 0]:.4f}, {K[1, 1]:.4f}, {K[0, 2]:.4f}, {K[1, 2]:.4f}]",
            f"  resolution: [{c.width}, {c.height}]",
            f"  rostopic: /cam{i}/image_raw",
            f"  T_cam_imu: {_matrix(T_cam_imu)}",
            "  timeshift_cam_imu: 0.0",
        ]
        if previous is not None:
            lines.append(f"  T_cn_cnm1: {_matrix(lie.invert_pose(c.T_head_cam) @ previous.T_head_cam)}")
        previous = c
        (HERE / f"{c.name}_opencv.yaml").write_text(
            "%YAML:1.0\n---\n"
            f"image_width: {c.width}\nimage_height: {c.height}\n"
            "K: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            f"   data: [ {', '.join(f'{v:.6f}' for v in K.reshape(-1))} ]\n"
            "D: !!opencv-matrix\n   rows: 4\n   cols: 1\n   dt: d\n"
            f"   data: [ {', '.join(f'{v:.6f}' for v in c.D)} ]\n"
        )
    (HERE / "camchain.yaml").write_text("\n".join(lines) + "\n")


def device_poses(rec) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) positions and (N, 4) x-first quaternions of the device in the tracker world."""
    R = R_TRACKER_WORLD @ lie.quat_to_matrix(rec.headset.q_world_head) @ R_HEAD_DEVICE
    p = (rec.headset.p_world_head + lie.quat_to_matrix(rec.headset.q_world_head) @ p_HEAD_DEVICE) @ R_TRACKER_WORLD.T
    return p + p_TRACKER_WORLD, lie.quat_wxyz_to_xyzw(lie.matrix_to_quat(R))


def write_trajectories(rec) -> None:
    p, q = device_poses(rec)
    t = _seconds(rec.headset.stamps_ns, CAMERA_EPOCH_S + HEADSET_CLOCK_OFFSET_S)
    rows = [f"{ti} " + " ".join(f"{v:.6f}" for v in (*pi, *qi)) for ti, pi, qi in zip(t, p, q)]
    (HERE / "trajectory.tum").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(rows) + "\n")
    g = R_TRACKER_WORLD @ np.array([0.0, 0.0, -9.81])
    header = ("graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,ty_world_device,tz_world_device,"
              "qx_world_device,qy_world_device,qz_world_device,qw_world_device,gravity_x_world,gravity_y_world,"
              "gravity_z_world,quality_score")
    rows = [
        f"0,{(ti * 1e-9 + ARIA_CLOCK_S) * 1e6:.0f},0," + ",".join(f"{v:.6f}" for v in (*pi, *qi, *g)) + ",1.0"
        for ti, pi, qi in zip(rec.headset.stamps_ns[:OPENPOSE_FRAMES * 2], p, q)
    ]
    (HERE / "closed_loop_trajectory.csv").write_text(header + "\n" + "\n".join(rows) + "\n")


def write_imus(rec) -> None:
    for i, (name, s) in enumerate(rec.imus.items()):
        t = s.stamps_ns * 1e-9 + IMU_CLOCK_S
        q, a, w = s.q_world_sensor, s.specific_force, s.angular_velocity
        if i == 0:
            body = ["t_s,qw,qx,qy,qz,ax,ay,az,gx,gy,gz"]
            body += [",".join([f"{CAMERA_EPOCH_S + ti - IMU_CLOCK_S:.6f}", *(f"{v:.6f}" for v in (*qi, *ai, *wi))])
                     for ti, qi, ai, wi in zip(t, q, a, w)]
        elif i == 1:
            body = ["// Start Time: example", "// Update Rate: 60.0Hz",
                    "PacketCounter,SampleTimeFine,Quat_q0,Quat_q1,Quat_q2,Quat_q3,Acc_X,Acc_Y,Acc_Z,Gyr_X,Gyr_Y,Gyr_Z"]
            body += [",".join([str(k), f"{round(ti * 1e4):d}", *(f"{v:.6f}" for v in (*qi, *ai, *wi))])
                     for k, (ti, qi, ai, wi) in enumerate(zip(t, q, a, w))]
        elif i == 2:
            body = [",".join([f"{ti * 1e3:.3f}", *(f"{v:.6f}" for v in (*lie.quat_wxyz_to_xyzw(qi), *ai,
                                                                           *np.degrees(wi)))])
                    for ti, qi, ai, wi in zip(t, q, a, w)]
        else:
            body = ["time_s,quat_w,quat_x,quat_y,quat_z,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z"]
            body += [",".join([f"{ti:.6f}", *(f"{v:.6f}" for v in (*qi, *(ai / 9.80665), *wi))])
                     for ti, qi, ai, wi in zip(t, q, a, w)]
        (HERE / f"{name}.csv").write_text("\n".join(body) + "\n")


def write_mvnx(rec) -> None:
    """An Xsens MVNX file of the same body: the truth's segments (origins at
    their keypoints) and the four IMUs as suit sensors, at the camera frames."""
    from egograph.io.importers.mvnx import GRAVITY, KEYPOINT_SEGMENT, SEGMENT_MAP

    t = rec.truth
    mvn_to_ego = {mvn: ego for ego, mvn in SEGMENT_MAP.items()}
    segments = [KEYPOINT_SEGMENT[k] for k in sk.KEYPOINTS]
    seg_index = [t.segment_names.index(mvn_to_ego[m]) for m in segments]

    def nums(a) -> str:
        return " ".join(f"{v:.6f}" for v in np.ravel(a))

    frames = []
    for k in range(MVNX_FRAMES):
        sensors_q, sensors_a = [], []
        for name in MVNX_SENSORS:
            s = rec.imus[name]
            i = int(np.argmin(np.abs(s.stamps_ns - t.stamps_ns[k])))
            R = lie.quat_to_matrix(s.q_world_sensor[i])
            sensors_q.append(s.q_world_sensor[i])
            sensors_a.append(R @ s.specific_force[i] - [0.0, 0.0, GRAVITY])
        frames.append(
            f'  <frame time="{t.stamps_ns[k] * 1e-6:.3f}" index="{k}" type="normal">\n'
            f'   <orientation>{nums(t.q_world_segment[k, seg_index])}</orientation>\n'
            f'   <position>{nums(t.keypoints[k])}</position>\n'
            f'   <sensorFreeAcceleration>{nums(sensors_a)}</sensorFreeAcceleration>\n'
            f'   <sensorOrientation>{nums(sensors_q)}</sensorOrientation>\n  </frame>'
        )
    (HERE / "suit.mvnx").write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n<mvnx version="4" xmlns="http://www.xsens.com/mvn/mvnx">\n'
        ' <subject label="example" frameRate="30" segmentCount="15">\n  <segments>\n'
        + "".join(f'   <segment label="{m}" id="{i + 1}"/>\n' for i, m in enumerate(segments))
        + "  </segments>\n  <sensors>\n" + "".join(f'   <sensor label="{m}"/>\n' for m in MVNX_SENSORS.values())
        + '  </sensors>\n  <frames>\n  <frame time="0" type="identity"/>\n'
        + "\n".join(frames) + "\n  </frames>\n </subject>\n</mvnx>\n"
    )


def head_height(rec) -> float:
    return float(rec.headset.p_world_head[0, 2])


def write_rig_files(rec) -> None:
    T_device_head = lie.invert_pose(lie.make_pose(R_HEAD_DEVICE, p_HEAD_DEVICE))
    names = list(rec.imus)
    imu_specs = []
    dialects = [
        "{file: %s.csv, segment: %s, along: %.2f, clock_offset_s: %.2f}",
        "{file: %s.csv, segment: %s, along: %.2f, clock_offset_s: %.2f}",
        "{file: %s.csv, segment: %s, along: %.2f, clock_offset_s: %.2f, time_unit: ms, gyro_unit: deg/s,\n"
        "           columns: [t, qx, qy, qz, qw, ax, ay, az, gx, gy, gz]}",
        "{file: %s.csv, segment: %s, along: %.2f, clock_offset_s: %.2f, acc_unit: g}",
    ]
    for i, p in enumerate(rec.rig.imus):
        offset = 0.0 if i == 0 else IMU_CLOCK_S - CAMERA_EPOCH_S
        imu_specs.append(f"  {p.name}: " + dialects[i] % (names[i], p.segment, p.along, offset))

    def tail(headset_offset_s: float) -> str:
        return (
            f"  T_device_head: {_matrix(T_device_head)}\n"
            f"  clock_offset_s: {headset_offset_s:.2f}\n"
            f"floor: {{head_height_m: {head_height(rec):.4f}}}\n"
            "imus:\n" + "\n".join(imu_specs) + "\n"
        )

    cams = [c.name for c in rec.rig.cameras]
    (HERE / "rig.yaml").write_text(
        "# egograph import rig file: the example of tests/io/data/import_example\n"
        "keypoints:\n  format: coco17\n  cameras:\n"
        + "".join(f"    {c}: {{file: {c}_coco.json, stamps: {c}_stamps.txt}}\n" for c in cams)
        + "calibration:\n  format: kalibr\n  file: camchain.yaml\n"
        f"  cameras: {{{', '.join(f'{c}: cam{i}' for i, c in enumerate(cams))}}}\n"
        f"  T_head_imu: {_matrix(T_HEAD_KALIBR_IMU)}\n"
        "headset:\n  format: tum\n  file: trajectory.tum\n  gravity_world: [0, -9.81, 0]\n"
        + tail(HEADSET_CLOCK_OFFSET_S)
    )
    suit_offset = -CAMERA_EPOCH_S
    (HERE / "rig_mvnx.yaml").write_text(
        "# the same device's cameras and headset, its IMUs and the reference from an Xsens suit file\n"
        + (HERE / "rig.yaml").read_text().split("imus:")[0].split("\n", 1)[1]
        + "imus:\n" + "".join(
            f"  {p.name}: {{file: suit.mvnx, mvnx_sensor: {MVNX_SENSORS[p.name]}, segment: {p.segment}, "
            f"along: {p.along:.2f}, clock_offset_s: {suit_offset:.1f}}}\n" for p in rec.rig.imus)
        + f"truth: {{format: mvnx, file: suit.mvnx, clock_offset_s: {suit_offset:.1f}}}\n"
    )
    (HERE / "rig_openpose.yaml").write_text(
        "# the same device, a few frames, as OpenPose + OpenCV + Aria MPS files\n"
        "keypoints:\n  format: openpose25\n  cameras:\n"
        + "".join(f"    {c}: {{file: {c}_openpose, fps: 30, start_s: {CAMERA_EPOCH_S:.1f}}}\n" for c in cams)
        + "calibration:\n  format: opencv\n  cameras:\n"
        + "".join(f"    {c.name}: {{file: {c.name}_opencv.yaml, T_head_cam: {_matrix(c.T_head_cam)}}}\n"
                  for c in rec.rig.cameras)
        + "headset:\n  format: aria\n  file: closed_loop_trajectory.csv\n"
        + tail(ARIA_CLOCK_S - CAMERA_EPOCH_S)
    )


def main() -> None:
    rec = simulated()
    write_detections(rec)
    write_calibration(rec)
    write_trajectories(rec)
    write_imus(rec)
    write_mvnx(rec)
    write_rig_files(rec)


if __name__ == "__main__":
    main()
