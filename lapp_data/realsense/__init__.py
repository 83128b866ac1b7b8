"""Intel RealSense cameras and recordings through librealsense (pyrealsense2, optional).

- ``frames``: ``RealSenseFrames``, a frame source over a live camera (``camera(serial)``) or a
  recording librealsense plays back (``recording(path)``): colour, librealsense's colour-aligned
  depth, intrinsics, timestamps and the arm's joints at capture; the two differ in one config line;
- ``depth``: ``colour_axis_depth_mm``, ``rs.align``'s depth-sensor z as millimetres along the colour
  camera's axis (the episodes' convention).

The pure reader of recordings, which needs no librealsense, is ``lapp_data.rosbag``. Importing
this package imports neither pyrealsense2 (only a started source does) nor pybullet nor torch.
"""

from lapp_data.realsense.depth import colour_axis_depth_mm
from lapp_data.realsense.frames import RealSenseError, RealSenseFrame, RealSenseFrames, import_pyrealsense2

__all__ = ["RealSenseError", "RealSenseFrame", "RealSenseFrames", "colour_axis_depth_mm", "import_pyrealsense2"]
