"""Anchor keypoints: OpenCV cameras, OpenPose 2D keypoint JSON, and keypoint <-> avatar-site mapping.

- :mod:`.camera`: :class:`PinholeCamera`, ``camera.json`` I/O and validation, projection, and
  conversion to a calibrated MuJoCo ``<camera>``.
- :mod:`.openpose`: :class:`KeypointSequence` and OpenPose per-frame JSON I/O with person tracking.
- :mod:`.mapping`: OpenPose formats (COCO18, BODY25) and their avatar sites.
"""

from anchorhoi_sim.keypoints.camera import (
    PinholeCamera,
    add_mujoco_camera,
    mujoco_camera_params,
    read_camera,
    validate,
    write_camera,
)
from anchorhoi_sim.keypoints.mapping import (
    SiteDef,
    coco18_from_body25,
    keypoint_names,
    site_definitions,
    site_names,
    site_rest_position,
)
from anchorhoi_sim.keypoints.openpose import KeypointSequence, read_openpose_dir, write_openpose_dir

__all__ = [
    "PinholeCamera", "read_camera", "write_camera", "validate", "mujoco_camera_params",
    "add_mujoco_camera", "KeypointSequence", "read_openpose_dir", "write_openpose_dir",
    "SiteDef", "keypoint_names", "site_names", "site_definitions", "site_rest_position",
    "coco18_from_body25",
]
