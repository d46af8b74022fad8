# The Tello's camera at 960x720 (ROS camera_info layout), the calibration many public Tello projects use.
# With it the horizontal field of view is about 55 degrees (not the advertised 82.6).
image_width: 960
image_height: 720
camera_name: tello
camera_matrix:
  rows: 3
  cols: 3
  data: [921.170702, 0.0, 459.904354, 0.0, 919.018377, 351.238301, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.033458, 0.105152, 0.001256, -0.006647, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [921.170702, 0.0, 459.904354, 0.0, 0.0, 919.018377, 351.238301, 0.0, 0.0, 0.0, 1.0, 0.0]
# tellonav: how the camera sits on the body (x forward, y left, z up). The thesis measured the tilt.
body_T_cam:
  translation_m: [0.045, 0.0, 0.01]
  tilt_down_deg: 10.5
