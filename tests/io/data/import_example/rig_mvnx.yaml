# the same device's cameras and headset, its IMUs and the reference from an Xsens suit file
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
  l_wrist: {file: suit.mvnx, mvnx_sensor: LeftForeArm, segment: l_forearm, along: 0.90, clock_offset_s: -1766500000.0}
  r_wrist: {file: suit.mvnx, mvnx_sensor: RightForeArm, segment: r_forearm, along: 0.90, clock_offset_s: -1766500000.0}
  l_ankle: {file: suit.mvnx, mvnx_sensor: LeftLowerLeg, segment: l_shank, along: 0.90, clock_offset_s: -1766500000.0}
  r_ankle: {file: suit.mvnx, mvnx_sensor: RightLowerLeg, segment: r_shank, along: 0.90, clock_offset_s: -1766500000.0}
truth: {format: mvnx, file: suit.mvnx, clock_offset_s: -1766500000.0}
