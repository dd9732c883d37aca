# egograph import rig file: the example of tests/io/data/import_example
keypoints:
  format: coco17
  cameras:
    left: {file: left_coco.json, stamps: left_stamps.txt}
    right: {file: right_coco.json, stamps: right_stamps.txt}
calibration:
  format: kalibr
  file: camchain.yaml
  cameras: {left: cam0, right: cam1}
  T_head_imu: [[0.975170327202, -0.099833416647, -0.197676811654, 0.050000000000], [0.097843395007, 0.995004165278, -0.019833838076, 0.000000000000], [0.198669330795, 0.000000000000, 0.980066577841, 0.010000000000], [0.000000000000, 0.000000000000, 0.000000000000, 1.000000000000]]
headset:
  format: tum
  file: trajectory.tum
  gravity_world: [0, -9.81, 0]
  T_device_head: [[0.000000000000, -1.000000000000, 0.000000000000, -0.000000000000], [0.000000000000, 0.000000000000, -1.000000000000, 0.030000000000], [1.000000000000, 0.000000000000, 0.000000000000, -0.020000000000], [0.000000000000, 0.000000000000, 0.000000000000, 1.000000000000]]
  clock_offset_s: -0.25
floor: {head_height_m: 1.5614}
imus:
  l_wrist: {file: l_wrist.csv, segment: l_forearm, along: 0.90, clock_offset_s: 0.00}
  r_wrist: {file: r_wrist.csv, segment: r_forearm, along: 0.90, clock_offset_s: -1766499987.50}
  l_ankle: {file: l_ankle.csv, segment: l_shank, along: 0.90, clock_offset_s: -1766499987.50, time_unit: ms, gyro_unit: deg/s,
           columns: [t, qx, qy, qz, qw, ax, ay, az, gx, gy, gz]}
  r_ankle: {file: r_ankle.csv, segment: r_shank, along: 0.90, clock_offset_s: -1766499987.50, acc_unit: g}
