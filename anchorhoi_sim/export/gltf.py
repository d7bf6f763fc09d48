"""Animated glTF 2.0 binary (format ``gltf``, ``.glb``) for graphics tools (Blender, three.js, ...).

Scene graph: a root node ``world`` whose rotation takes the MuJoCo Z-up world into glTF's Y-up
(``R_YUP_FROM_ZUP``: the human then faces glTF +Z), with one child node per rigid part: every human
body (its skin piece, in the body frame) and the object (its full visual mesh, object frame).
One animation, ``motion``, drives each child's ``translation`` (m) and ``rotation`` (quaternion
x,y,z,w, glTF order) with the bodies' world poses in the Z-up world, sampled at frame / fps seconds
with LINEAR interpolation. All binary data is little-endian float32 / uint32.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, mat_to_quat, quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.export.common import write_file_atomic
from anchorhoi_sim.physics.surfaces import human_pieces, object_surface, trajectory

SUFFIXES = (".glb",)
_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
HUMAN_RGBA = [0.82, 0.68, 0.58, 1.0]
OBJECT_RGBA = [0.55, 0.6, 0.7, 1.0]


class _Builder:
    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, acc_type: str, component: int, target: int | None = None,
            minmax: bool = False) -> int:
        data = np.ascontiguousarray(array, dtype=np.float32 if component == _FLOAT else np.uint32)
        while len(self.blob) % 4:
            self.blob.append(0)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": data.nbytes}
        if target is not None:
            view["target"] = target
        self.blob.extend(data.tobytes())
        self.views.append(view)
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc_type]
        acc = {"bufferView": len(self.views) - 1, "componentType": component, "count": int(data.size // width),
               "type": acc_type}
        if minmax:
            flat = data.reshape(-1, width)
            acc["min"] = [float(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) for x in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def gltf_document(run) -> tuple[dict, bytes]:
    """The glTF JSON and binary chunk for ``run``."""
    model, motion = run.model, run.motion
    traj = trajectory(model, motion.qpos, motion.fps)
    T = traj.num_frames
    parts = [(model.body(p.body).name, p, HUMAN_RGBA) for p in human_pieces(model, run.human_bodies)]
    obj = object_surface(model)
    parts.append(("object", obj, OBJECT_RGBA))
    b = _Builder()
    times = b.add(np.arange(T) / motion.fps, "SCALAR", _FLOAT, minmax=True)
    materials = [{"name": "human", "pbrMetallicRoughness": {"baseColorFactor": HUMAN_RGBA, "metallicFactor": 0.0}},
                 {"name": "object", "pbrMetallicRoughness": {"baseColorFactor": OBJECT_RGBA, "metallicFactor": 0.0}}]
    meshes, nodes, samplers, channels = [], [], [], []
    for name, piece, rgba in parts:
        pos = b.add(piece.vertices, "VEC3", _FLOAT, _ARRAY_BUFFER, minmax=True)
        idx = b.add(piece.faces.reshape(-1), "SCALAR", _UINT, _ELEMENT_ARRAY_BUFFER)
        meshes.append({"name": name, "primitives": [{"attributes": {"POSITION": pos}, "indices": idx,
                                                    "material": 1 if name == "object" else 0}]})
        tr = traj.xpos[:, piece.body]
        rot = quat_wxyz_to_xyzw(mat_to_quat(traj.xmat[:, piece.body]))
        node = len(nodes) + 1
        nodes.append({"name": name, "mesh": len(meshes) - 1, "translation": [float(x) for x in tr[0]],
                      "rotation": [float(x) for x in rot[0]]})
        for path, values, kind in (("translation", tr, "VEC3"), ("rotation", rot, "VEC4")):
            samplers.append({"input": times, "output": b.add(values, kind, _FLOAT), "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})
    world_rot = quat_wxyz_to_xyzw(mat_to_quat(R_YUP_FROM_ZUP))
    doc = {
        "asset": {"version": "2.0", "generator": "anchorhoi-sim",
                  "extras": {"fps": motion.fps, "frames": T, "units": "m",
                             "convention": "node 'world' rotates Z-up into Y-up; children animated in the Z-up world"}},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "world", "rotation": [float(x) for x in world_rot], "children": list(range(1, len(nodes) + 1))}]
                 + nodes,
        "meshes": meshes, "materials": materials,
        "animations": [{"name": "motion", "samplers": samplers, "channels": channels}],
        "buffers": [{"byteLength": len(b.blob)}], "bufferViews": b.views, "accessors": b.accessors,
    }
    return doc, bytes(b.blob)


def glb_bytes(doc: dict, blob: bytes) -> bytes:
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    blob = blob + b"\x00" * (-len(blob) % 4)
    total = 12 + 8 + len(js) + 8 + len(blob)
    return (struct.pack("<III", 0x46546C67, 2, total) + struct.pack("<II", len(js), 0x4E4F534A) + js
            + struct.pack("<II", len(blob), 0x004E4942) + blob)


def write(run, out: Path) -> Path:
    doc, blob = gltf_document(run)
    data = glb_bytes(doc, blob)
    return write_file_atomic(out, lambda tmp: tmp.write_bytes(data))


def _accessor(doc: dict, blob: bytes, i: int) -> np.ndarray:
    acc = doc["accessors"][i]
    view = doc["bufferViews"][acc["bufferView"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc["type"]]
    dtype = np.float32 if acc["componentType"] == _FLOAT else np.uint32
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    arr = np.frombuffer(blob, dtype=dtype, count=acc["count"] * width, offset=start)
    return arr.reshape(-1, width) if width > 1 else arr


def read(path: str | Path) -> dict[str, object]:
    """``times`` (T,), per node name: ``translation`` (T, 3), ``rotation`` (T, 4) w,x,y,z, ``vertices``,
    ``faces``; and the ``world`` rotation (w,x,y,z)."""
    p = Path(path)
    raw = p.read_bytes()
    if len(raw) < 20 or raw[:4] != b"glTF":
        raise InputError(p, "not a binary glTF (.glb) file")
    jlen, = struct.unpack_from("<I", raw, 12)
    doc = json.loads(raw[20:20 + jlen])
    blen, = struct.unpack_from("<I", raw, 20 + jlen)
    blob = raw[28 + jlen:28 + jlen + blen]
    anim = doc["animations"][0]
    nodes: dict[str, dict] = {}
    times = None
    for ch in anim["channels"]:
        node = doc["nodes"][ch["target"]["node"]]
        s = anim["samplers"][ch["sampler"]]
        times = _accessor(doc, blob, s["input"]).astype(float)
        vals = _accessor(doc, blob, s["output"]).astype(float)
        entry = nodes.setdefault(node["name"], {})
        entry[ch["target"]["path"]] = quat_xyzw_to_wxyz(vals) if ch["target"]["path"] == "rotation" else vals
        prim = doc["meshes"][node["mesh"]]["primitives"][0]
        entry["vertices"] = _accessor(doc, blob, prim["attributes"]["POSITION"]).astype(float)
        entry["faces"] = _accessor(doc, blob, prim["indices"]).astype(np.int64).reshape(-1, 3)
    world = quat_xyzw_to_wxyz(np.array(doc["nodes"][0]["rotation"], float))
    return {"times": times, "nodes": nodes, "world_rotation": world, "extras": doc["asset"].get("extras", {})}
