%YAML:1.0
---
image_width: 640
image_height: 480
K: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 229.000000, 0.000000, 320.000000, 0.000000, 229.000000, 240.000000, 0.000000, 0.000000, 1.000000 ]
D: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ 0.000000, 0.000000, 0.000000, 0.000000 ]
