%YAML:1.0
---
rigcal_format_version: 1
rigcal_model: "brown5"
image_width: 1024
image_height: 768
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1577., 0., 511.5, 0.,
      1577., 383.5, 0., 0.,
      1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.10000000000000001, 0., 0., 0.,
      0. ]
avg_reprojection_error: 0.050000000000000003
rigcal_created: "2026-12-12T06:46:15Z"
rigcal_checksum: "crc32:e611932b"
