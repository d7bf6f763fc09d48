"""MJCF text of an ``MjSpec`` that other tools read: free joints as ``<freejoint>``.

``MjSpec.to_xml`` writes a free joint as ``<joint type="free" class="main"/>``. The explicit
``class="main"`` breaks tools that namespace default classes (dm_control's ``attach`` looks up
``human/main``), and without it the joint would inherit the body's ``childclass`` (hinge armature,
damping, limits). ``<freejoint>`` is MuJoCo's element for exactly this: a free joint that takes no
defaults, so the compiled model is the same and every MJCF reader accepts it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco

#: Attributes ``<freejoint>`` accepts (MJCF reference); the rest of a class-"main" free joint is default.
FREEJOINT_ATTRIBUTES = ("name", "group", "align")


def free_joints_as_freejoint(root: ET.Element) -> int:
    """Rewrite every ``<joint type="free">`` under ``root`` as ``<freejoint>`` in place; returns how many."""
    n = 0
    for joint in root.iter("joint"):
        if joint.get("type") != "free":
            continue
        kept = {k: joint.get(k) for k in FREEJOINT_ATTRIBUTES if joint.get(k) is not None}
        joint.tag = "freejoint"
        joint.attrib.clear()
        joint.attrib.update(kept)
        n += 1
    return n


def spec_xml(spec: mujoco.MjSpec) -> str:
    """The MJCF text of ``spec`` with free joints written as ``<freejoint>``."""
    root = ET.fromstring(spec.to_xml())
    free_joints_as_freejoint(root)
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def write_spec(spec: mujoco.MjSpec, path: str | Path) -> Path:
    """Write :func:`spec_xml` of ``spec`` to ``path`` (UTF-8); returns the path."""
    p = Path(path)
    p.write_text(spec_xml(spec), encoding="utf-8")
    return p
