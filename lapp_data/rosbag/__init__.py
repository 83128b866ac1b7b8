"""Colour and depth frames, camera intrinsics and joint states from ROS 1 and ROS 2 bags, via ``rosbags``.

Real episodes are RealSense recordings. Supported layouts:

- ROS 1 ``.bag`` as the RealSense Viewer records it: ``/device_0/sensor_1/Color_0/image/data``
  (``sensor_msgs/Image``) with ``/device_0/sensor_1/Color_0/info/camera_info``; depth, if
  recorded, is the depth sensor's own stream ``/device_0/sensor_0/Depth_0/image/data``
  (``mono16``, librealsense's name for Z16) with its ``info/camera_info``, the sensor's
  ``option/Depth Units/value`` (``std_msgs/Float32``, metres per unit) and each stream's
  extrinsic ``<stream>/tf/<group>`` (``geometry_msgs/Transform``: from the group's reference
  stream to this stream, as librealsense's ``ros_writer`` writes it);
- ROS 1 ``.bag`` as realsense-ros records it: ``/camera/color/image_raw`` (or
  ``.../image_raw/compressed``) with ``/camera/color/camera_info``; depth, if recorded, is
  ``/camera/aligned_depth_to_color/image_raw`` (already in the colour camera) with its
  ``camera_info``;
- ROS 2 bag folders (``metadata.yaml`` plus sqlite3 or MCAP storage) with ``sensor_msgs/Image``
  or ``sensor_msgs/CompressedImage``, ``sensor_msgs/CameraInfo`` and ``sensor_msgs/JointState``;
  realsense-ros 4 puts its topics under the node's namespace (``/camera/camera/...``);
- librealsense ``.db3`` recordings (the current SDK's ``rs.recorder``, the Viewer, ``rs-record``:
  one ROS 2 sqlite3 file without ``metadata.yaml``, read by ``db3``): the Viewer's layout with
  colour ``.../image/data/compressed`` (PNG/JPEG) or raw ``.../image/data``, depth
  ``.../image/data/compressedDepth`` (a 16-bit PNG behind a 12-byte header) or raw Z16
  (``mono16``), intrinsics from ``.../image/camera_info``, and options, extrinsics and device
  info as ``std_msgs/String`` (``librealsense``).

One job per module:

- ``reader``: opening a bag (``RosbagSource``) and iterating its messages;
- ``db3``: the sqlite3 reader of ``.db3`` recordings; ``librealsense``: their text topics;
- ``layouts``: which topics hold the colour, camera-info and depth streams of a RealSense recording;
- ``codecs``: decoding one message (image, depth, camera info, joint names) into numbers;
- ``errors``: ``BagError``.

Message types are taken from the definitions stored in the bag (ROS 1 always has them; ROS 2
bags that lack them fall back to the ROS 2 Humble definitions, which are the same for these
four messages). Only the topics that are read are deserialised, so an unrelated topic of an
unknown or vendor type (RealSense's ``realsense_msgs``) never stops the ingest.

Every failure is a ``BagError`` whose message starts with the bag's file name and names the
topic, message and field, e.g. ``scene_03.bag: /camera/color/image_raw frame 4: encoding:
unsupported 'yuv422'``. A truncated or corrupt bag raises it too, never a bare rosbags or
struct error.
"""

from lapp_data.rosbag.codecs import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    IMAGE_TYPES,
    JOINT_STATE,
    RAW_ENCODINGS,
    ColourFrame,
    DepthFrame,
    JointStateRecord,
    compressed_image,
    decode_depth_image,
    encode_raw_image,
    header_stamp_ns,
    joint_order,
)
from lapp_data.rosbag.db3 import DB3_SUFFIX, is_db3_recording
from lapp_data.rosbag.errors import BagError
from lapp_data.rosbag.layouts import ALIGNED_DEPTH, DepthStream
from lapp_data.rosbag.reader import RosbagSource, is_ros2_bag

__all__ = [
    "ALIGNED_DEPTH", "CAMERA_INFO", "COMPRESSED_IMAGE", "DB3_SUFFIX", "IMAGE", "IMAGE_TYPES", "JOINT_STATE",
    "RAW_ENCODINGS",
    "BagError", "ColourFrame", "DepthFrame", "DepthStream", "JointStateRecord", "RosbagSource", "compressed_image",
    "decode_depth_image", "encode_raw_image", "header_stamp_ns", "is_db3_recording", "is_ros2_bag", "joint_order",
]
