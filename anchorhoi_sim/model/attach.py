"""Attaching ``human.xml`` / ``object.xml`` into another model, keeping their root poses.

Both files are ordinary Menagerie-style models: a top-level body (``pelvis``, ``object``) carrying a
``<freejoint>`` (no default class), so they load alone, are included by ``scene.xml`` and attach with
``MjSpec.attach`` directly::

    arena = mujoco.MjSpec()
    arena.attach(mujoco.MjSpec.from_file("scene/human.xml"), prefix="h1_", frame=arena.worldbody.add_frame())

(the attached ``h1_pelvis`` stays a top-level body, its free joint ``h1_root`` keeps its qpos).

dm_control's ``attach`` puts every attached model inside an attachment-frame *body*, and MuJoCo only
allows a free joint in a top-level body, so a free-moving entity gets its free joint on the frame
(dm_control's ``Arena.add_free_entity``). :func:`attach_free` does that and moves the root body's pose
onto the frame, so the frame's free joint has the same qpos as the model's own root joint: the pelvis
position and orientation of a motion's qpos (or a keyframe) apply unchanged.
"""

from __future__ import annotations

from typing import Any


def _free_root_body(model: Any) -> Any:
    """The one top-level body of an ``mjcf.RootElement`` that carries a free joint."""
    found = [b for b in model.worldbody.body
             if getattr(b, "freejoint", None) is not None or any(j.type == "free" for j in b.joint)]
    if len(found) != 1:
        raise ValueError(f"model {model.model!r} has {len(found)} top-level bodies with a free joint; expected 1")
    return found[0]


def attach_free(parent: Any, model: Any) -> Any:
    """Attach the dm_control ``mjcf.RootElement`` ``model`` (e.g. ``mjcf.from_path("scene/human.xml")``) under
    ``parent`` (a ``RootElement``, ``worldbody``, body or site) as a free-moving entity.

    The root body's free joint is removed and a free joint is added to the attachment frame, which takes
    the root body's ``pos``/``quat`` (the body then sits at the frame's origin), so the new joint's qpos
    equals the removed one's (position m, quaternion w,x,y,z). Returns the attachment frame; its free
    joint is ``frame.freejoint`` (dm_control names it after the frame, e.g. ``"human/"``).
    """
    body = _free_root_body(model)
    if getattr(body, "freejoint", None) is not None:
        body.freejoint.remove()
    for joint in [j for j in body.joint if j.type == "free"]:
        joint.remove()
    pos, quat = body.pos, body.quat
    frame = parent.attach(model)
    if pos is not None:
        frame.pos = pos
    if quat is not None:
        frame.quat = quat
    body.pos = None
    body.quat = None
    frame.add("freejoint")
    return frame
