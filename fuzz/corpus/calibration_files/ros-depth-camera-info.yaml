image_width: 640
image_height: 480
camera_name: depth_A00366A20113045A
camera_matrix:
  rows: 3
  cols: 3
  data: [584.5562937173986, 0, 309.5404663898194, 0, 587.1284658819864, 256.4476371687653, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.1017904262471076, 0.2120032853970034, 0.001671001633404855, -0.001378962604342352, 0]
