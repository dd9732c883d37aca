# the same device, a few frames, as OpenPose + OpenCV + Aria MPS files
keypoints:
  format: openpose25
  cameras:
    left: {file: left_openpose, fps: 30, start_s: 1766500000.0}
    right: {file: right_openpose, fps: 30, start_s: 1766500000.0}
calibration:
  format: opencv
  cameras:
    left: {file: left_opencv.yaml, T_head_cam: [[0.173648177667, -0.925416578398, 0.336824088833, 0.020000000000], [-0.984807753012, -0.163175911167, 0.059391174614, 0.070000000000], [0.000000000000, -0.342020143326, -0.939692620786, -0.020000000000], [0.000000000000, 0.000000000000, 0.000000000000, 1.000000000000]]}
    right: {file: right_opencv.yaml, T_head_cam: [[-0.173648177667, -0.925416578398, 0.336824088833, 0.020000000000], [-0.984807753012, 0.163175911167, -0.059391174614, -0.070000000000], [0.000000000000, -0.342020143326, -0.939692620786, -0.020000000000], [0.000000000000, 0.000000000000, 0.000000000000, 1.000000000000]]}
headset:
  format: aria
  file: closed_loop_trajectory.csv
  T_device_head: [[0.000000000000, -1.000000000000, 0.000000000000, -0.000000000000], [0.000000000000, 0.000000000000, -1.000000000000, 0.030000000000], [1.000000000000, 0.000000000000, 0.000000000000, -0.020000000000], [0.000000000000, 0.000000000000, 0.000000000000, 1.000000000000]]
  clock_offset_s: -1766499900.00
floor: {head_height_m: 1.5614}
imus:
  l_wrist: {file: l_wrist.csv, segment: l_forearm, along: 0.90, clock_offset_s: 0.00}
  r_wrist: {file: r_wrist.csv, segment: r_forearm, along: 0.90, clock_offset_s: -1766499987.50}
  l_ankle: {file: l_ankle.csv, segment: l_shank, along: 0.90, clock_offset_s: -1766499987.50, time_unit: ms, gyro_unit: deg/s,
           columns: [t, qx, qy, qz, qw, ax, ay, az, gx, gy, gz]}
  r_ankle: {file: r_ankle.csv, segment: r_shank, along: 0.90, clock_offset_s: -1766499987.50, acc_unit: g}
