"""MJCF keyframes (format ``mjcf-keyframes``): one ``<key>`` per frame, usable with ``<include>``.

The file is a complete MJCF fragment ``<mujoco><keyframe><key name="frame_00000" time=... qpos=...
qvel=.../>...</keyframe></mujoco>``. Put it next to ``scene.xml`` and load both, e.g. with a
wrapper ``<mujoco><include file="scene.xml"/><include file="keyframes.xml"/></mujoco>`` (the
wrapper's directory must be the scene directory). Keys hold qpos (MuJoCo order; quaternions
w,x,y,z; metres/radians) and qvel (finite differences), and ``time`` = frame / fps seconds.
Numbers are written with 17 significant digits (exact round trip).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.export.common import ExportData, write_file_atomic

SUFFIXES = (".xml",)
KEY_PREFIX = "frame_"


def _vec(v: np.ndarray) -> str:
    return " ".join(f"{x:.17g}" for x in v)


def keyframes_xml(data: ExportData) -> str:
    """The keyframe file text."""
    lines = ["<!-- anchorhoi-sim motion keyframes: qpos/qvel of scene.xml, one key per frame.",
             f"     fps={data.fps:.17g}; quaternions w,x,y,z; SI units. Include after scene.xml:",
             '     <mujoco><include file="scene.xml"/><include file="keyframes.xml"/></mujoco> -->',
             '<mujoco model="anchorhoi_keyframes">', "  <keyframe>"]
    for t in range(len(data.qpos)):
        lines.append(f'    <key name="{KEY_PREFIX}{t:05d}" time="{t / data.fps:.17g}" qpos="{_vec(data.qpos[t])}" '
                     f'qvel="{_vec(data.qvel[t])}"/>')
    lines += ["  </keyframe>", "</mujoco>", ""]
    return "\n".join(lines)


def write(data: ExportData, out: Path) -> Path:
    text = keyframes_xml(data)
    return write_file_atomic(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def read(path: str | Path) -> dict[str, np.ndarray]:
    """``names`` (T,), ``time`` (T,), ``qpos`` (T, nq), ``qvel`` (T, nv) of a keyframe file."""
    p = Path(path)
    try:
        root = ET.parse(p).getroot()
    except (ET.ParseError, OSError) as exc:
        raise InputError(p, f"not a readable XML file ({exc})") from None
    keys = root.findall("./keyframe/key")
    if not keys:
        raise InputError(p, "holds no <keyframe><key> elements")
    try:
        return {"names": np.array([k.get("name", "") for k in keys]),
                "time": np.array([float(k.get("time", "0")) for k in keys]),
                "qpos": np.array([[float(x) for x in k.get("qpos", "").split()] for k in keys]),
                "qvel": np.array([[float(x) for x in k.get("qvel", "").split()] for k in keys])}
    except ValueError as exc:
        raise InputError(p, f"bad key values ({exc})") from None
