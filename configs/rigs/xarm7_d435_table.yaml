# The default real rig: an xArm7 on a 12 mm mounting plate at the back edge of a 1.2 x 1.6 m table,
# a RealSense D435 on a tripod 1.55 m in front of the robot and 0.35 m to its left, 1 m above the
# table and looking down about 30 deg at the workspace (1.5 m away: the arm at home and every
# object placement in view), and the six YCB objects of the paper's real-robot scenes (their twins:
# lapp_sim/catalog/ycb.py). Read by lapp_sim.rig (the schema and its conventions are there);
# python -m pipelines.sim_render --split twin --rig configs/rigs/xarm7_d435_table.yaml ...
robot: xarm7
table:
  size: [1.2, 1.6, 0.04]     # m: x (away from the robot), y, thickness
  centre: [0.40, 0.0]        # the top surface's centre in the robot base frame (m)
  height: -0.012             # the top surface's z in the base frame: the base stands on a 12 mm plate
camera:
  # the D435's colour stream at 640 x 480 as librealsense reports it (OpenCV convention, pixel 0's
  # centre at 0; librealsense reports zero distortion coefficients for this stream)
  intrinsics: {width: 640, height: 480, fx: 615.2, fy: 615.4, cx: 321.3, cy: 238.6}
  # rendered at half size (the same field of view): ~307 px per radian, as the 224 x 224 sim camera's
  # 292, so the RGB-D model's 1.5 cm cells get as many depth readings as in sim frames
  render_size: [320, 240]
  pose:
    # camera-to-base of camera_color_optical_frame (x right, y down, z forward), as an eye-on-base
    # hand-eye calibration writes it: p_base = R p_camera + t; quaternion in ROS order (x, y, z, w)
    translation: [1.548, 0.352, 0.997]
    rotation: [-0.53002, -0.68835, 0.39553, 0.29801]
objects: [spam, cheez-it, pringles, windex, mustard, bleach]
