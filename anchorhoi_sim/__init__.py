"""anchorhoi_sim: the physics-aware motion stage of AnchorHOI.

Data flow (one way): avatar + object mesh -> ``build_scene`` (MuJoCo MJCF bundle) -> ``compose_hoi``
(static HOI as frame 0) -> ``extract_contacts`` (anchor contact pairs) -> ``track_motion`` (keypoints ->
motion) -> ``check`` (physics report) -> ``export_motion`` / ``render_video``; the CLI ``anchorhoi-sim``
runs the same stages on files. The Python API is :mod:`anchorhoi_sim.api`, re-exported here.

Importing the package has no side effects and loads nothing heavy: the names below are imported on
first use (MuJoCo, warp and trimesh load then), and the OpenGL backend is chosen only when rendering
starts (:func:`anchorhoi_sim.viewer.replay.make_renderer`).

Conventions live in :mod:`anchorhoi_sim.conventions`: SI units, Z-up world, w,x,y,z quaternions,
OpenCV pinhole cameras, SMPL-X joint names.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Public name -> the module that defines it (imported on first attribute access).
_EXPORTS: dict[str, str] = {
    # pipeline
    "build_scene": "anchorhoi_sim.api.scene",
    "compose_hoi": "anchorhoi_sim.api.scene",
    "extract_contacts": "anchorhoi_sim.api.scene",
    "track_motion": "anchorhoi_sim.api.run",
    "check": "anchorhoi_sim.api.run",
    "export_motion": "anchorhoi_sim.api.run",
    "export_formats": "anchorhoi_sim.api.run",
    "render_video": "anchorhoi_sim.api.run",
    "demo_inputs": "anchorhoi_sim.api.demo",
    # results
    "Scene": "anchorhoi_sim.api.scene",
    "ComposedHOI": "anchorhoi_sim.api.scene",
    "ContactSet": "anchorhoi_sim.contacts",
    "ContactPair": "anchorhoi_sim.contacts",
    "TrackResult": "anchorhoi_sim.api.run",
    "Report": "anchorhoi_sim.api.run",
    "Motion": "anchorhoi_sim.motion",
    "DemoInputs": "anchorhoi_sim.api.demo",
    # inputs
    "load_object": "anchorhoi_sim.objects.load",
    "ObjectAsset": "anchorhoi_sim.objects.load",
    "mannequin": "anchorhoi_sim.avatar.mannequin",
    "smplx_avatar": "anchorhoi_sim.avatar.smplx",
    "RiggedAvatar": "anchorhoi_sim.avatar.rig",
    "read_camera": "anchorhoi_sim.keypoints.camera",
    "write_camera": "anchorhoi_sim.keypoints.camera",
    "look_at_camera": "anchorhoi_sim.keypoints.camera",
    "PinholeCamera": "anchorhoi_sim.keypoints.camera",
    "read_openpose_dir": "anchorhoi_sim.keypoints.openpose",
    "write_openpose_dir": "anchorhoi_sim.keypoints.openpose",
    "KeypointSequence": "anchorhoi_sim.keypoints.openpose",
    "read_static_hoi": "anchorhoi_sim.compose.inputs",
    "static_hoi_from_dict": "anchorhoi_sim.compose.inputs",
    "StaticHOI": "anchorhoi_sim.compose.inputs",
    "read_smplx_params": "anchorhoi_sim.compose.inputs",
    "SMPLXParams": "anchorhoi_sim.compose.inputs",
    "Thresholds": "anchorhoi_sim.physics.config",
    "InputError": "anchorhoi_sim.errors",
}

__all__ = ["__version__", *_EXPORTS]

if TYPE_CHECKING:  # explicit re-exports for type checkers and IDEs; at run time see __getattr__
    from anchorhoi_sim.api.demo import DemoInputs as DemoInputs, demo_inputs as demo_inputs
    from anchorhoi_sim.api.run import (Report as Report, TrackResult as TrackResult, check as check,
                                       export_formats as export_formats, export_motion as export_motion,
                                       render_video as render_video, track_motion as track_motion)
    from anchorhoi_sim.api.scene import (ComposedHOI as ComposedHOI, Scene as Scene, build_scene as build_scene,
                                         compose_hoi as compose_hoi, extract_contacts as extract_contacts)
    from anchorhoi_sim.avatar.mannequin import mannequin as mannequin
    from anchorhoi_sim.avatar.rig import RiggedAvatar as RiggedAvatar
    from anchorhoi_sim.avatar.smplx import smplx_avatar as smplx_avatar
    from anchorhoi_sim.compose.inputs import (SMPLXParams as SMPLXParams, StaticHOI as StaticHOI,
                                              read_smplx_params as read_smplx_params,
                                              read_static_hoi as read_static_hoi,
                                              static_hoi_from_dict as static_hoi_from_dict)
    from anchorhoi_sim.contacts import ContactPair as ContactPair, ContactSet as ContactSet
    from anchorhoi_sim.errors import InputError as InputError
    from anchorhoi_sim.keypoints.camera import (PinholeCamera as PinholeCamera, look_at_camera as look_at_camera,
                                                read_camera as read_camera, write_camera as write_camera)
    from anchorhoi_sim.keypoints.openpose import (KeypointSequence as KeypointSequence,
                                                  read_openpose_dir as read_openpose_dir,
                                                  write_openpose_dir as write_openpose_dir)
    from anchorhoi_sim.motion import Motion as Motion
    from anchorhoi_sim.objects.load import ObjectAsset as ObjectAsset, load_object as load_object
    from anchorhoi_sim.physics.config import Thresholds as Thresholds


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'anchorhoi_sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value          # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
