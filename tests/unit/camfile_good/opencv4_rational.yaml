%YAML 1.2
---
calibration_time: "Sat Dec 12 06:50:00 2026"
image_width: 1280
image_height: 960
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 901.25, 0.5, 640.125, 0., 902.5, 480.25, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 8
   cols: 1
   dt: d
   data: [ -0.34999999999999998, 0.12, 0.0001, -0.00020000000000000001,
       -0.014999999999999999, 0.01, 0.002, -0.00029999999999999997 ]
avg_reprojection_error: 0.1234
