%YAML:1.0
---
calibration_time: "Sun 13 Dec 2026"
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.2161910696979987e+02, 0., 3.1755491910920682e+02, 0.,
       5.2132946256749767e+02, 2.4019331678541088e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 1.8524e-01, -6.0102e-01, -1.1e-03, 2.2e-04, 5.0e-01 ]
avg_reprojection_error: 2.4e-01
