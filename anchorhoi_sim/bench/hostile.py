"""Hostile inputs, generated: every command given one bad input file (or target) at a time.

:func:`make_kit` writes a small set of valid inputs (scene, run, camera, keypoints, contacts, static
HOI, configs); :func:`generate_cases` derives cases from it, each a command line whose one input is
replaced by a hostile one (a FIFO, ``/dev/zero``, a directory, a truncated or oversized file, bytes
that are not UTF-8, 200,000 nested brackets, integer literals of thousands of digits, and every
numeric field of the camera, static HOI, contacts and settings set to ``null``, ``true``, a string,
1e308, NaN or a 400-digit integer...). :func:`run_case` runs one in this process through
:func:`anchorhoi_sim.cli.main` and :func:`check_outcome` says what was wrong with the outcome: the
promise is exit status 2, exactly one line on stderr naming the problem, no traceback and nothing
written. ``tests/test_hostile_inputs.py`` runs them all; ``examples/hostile_inputs.py`` replays them
and prints the counts.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import traceback
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Values every numeric field of a JSON input is replaced by, as JSON text (one case each).
HOSTILE_VALUES: dict[str, str] = {
    "null": "null", "true": "true", "string": '"1.0"', "1e308": "1e308", "NaN": "NaN", "int400": "9" * 400,
}
_SENTINEL = "__HOSTILE_VALUE__"


@dataclass(frozen=True)
class Kit:
    """Valid inputs (absolute paths) that hostile cases vary one at a time."""

    root: Path
    scene: Path
    run: Path
    camera: Path
    keypoints: Path
    contacts: Path
    static_hoi: Path
    mesh: Path
    smplx_params: Path

    def tree(self) -> dict[str, tuple[int, int]]:
        """``{relative path: (size, mtime_ns)}`` of every file of the kit (to prove nothing was written)."""
        return {str(p.relative_to(self.root)): (p.lstat().st_size, p.lstat().st_mtime_ns)
                for p in sorted(self.root.rglob("*")) if p.is_file() or p.is_symlink()}


def make_kit(root: str | Path, cache_dir: str | Path | None = None, frames: int = 4) -> Kit:
    """Write the valid inputs under ``root``: the mannequin with the bundled box, a ``frames``-frame run
    of its static pose, the keypoints of that run through a camera, its contact pairs, a static HOI."""
    import mujoco

    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.bench.render import render_keypoints, write_keypoints
    from anchorhoi_sim.compose.inputs import static_hoi_to_dict
    from anchorhoi_sim.contacts import extract_contacts, scene_object_mesh
    from anchorhoi_sim.demo import bundled_object
    from anchorhoi_sim.keypoints.camera import look_at_camera, write_camera
    from anchorhoi_sim.model.scene import write_scene
    from anchorhoi_sim.motion import motion_from_qpos, save_motion
    from anchorhoi_sim.objects import load_object
    from anchorhoi_sim.outputs import staged_directory

    root = Path(os.path.abspath(root))
    root.mkdir(parents=True, exist_ok=True)
    mesh = root / "box.obj"
    shutil.copyfile(bundled_object("box"), mesh)
    avatar = mannequin()
    write_scene(avatar, load_object(mesh, cache_dir=cache_dir), root / "scene")
    model = mujoco.MjModel.from_xml_path(str(root / "scene" / "scene.xml"))
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "static")
    qpos = np.tile(model.key_qpos[key], (frames, 1))
    cam = look_at_camera([3.0, -2.2, 1.4], [0.3, 0.0, 0.75], width=640, height=480, focal=500.0)
    write_camera(cam, root / "camera.json")
    seq, _ = render_keypoints(model, qpos, cam, drop_rate=0.0, noise_px=0.0)
    write_keypoints(seq, root / "keypoints")
    cs = extract_contacts(model, qpos[0], avatar, scene_object_mesh(root / "scene"), interaction=None,
                          regions=["left_hand", "right_hand"], sigma=0.2)
    from anchorhoi_sim.contacts import contacts_to_dict

    doc = contacts_to_dict(cs)
    doc["pairs"] = [{"body": b, "region": r, "human_point": [0.03, 0.0, 0.0], "human_normal": [1.0, 0.0, 0.0],
                     "object_point": [0.0, 0.1 * s, 0.05], "object_normal": [-1.0, 0.0, 0.0], "distance": 0.01,
                     "signed_gap": 0.01, "object_index": i, "human_vertex": 100 + i, "frame": 0}
                    for i, (b, r, s) in enumerate((("left_wrist", "left_hand", 1.0),
                                                   ("right_wrist", "right_hand", -1.0)))] + doc["pairs"]
    (root / "contacts.json").write_text(json.dumps(doc, indent=1))
    with staged_directory(root / "run", kind="run") as stage:
        save_motion(motion_from_qpos(model, qpos, 30.0, (), np.zeros((frames, 0), np.uint8)), stage / "motion.npz")
        shutil.copytree(root / "scene", stage / "scene")
    data = mujoco.MjData(model)
    data.qpos[:] = qpos[0]
    mujoco.mj_kinematics(model, data)
    from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES

    joints = {n: data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)].tolist()
              for n in BODY_JOINT_NAMES if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) >= 0}
    ob = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    (root / "static_hoi.json").write_text(json.dumps(static_hoi_to_dict(joints, (data.xpos[ob], data.xquat[ob]))))
    (root / "smplx_params.json").write_text(json.dumps({"global_orient": [0.0] * 3, "body_pose": [0.0] * 63,
                                                        "transl": [0.0] * 3}))
    return Kit(root, root / "scene", root / "run", root / "camera.json", root / "keypoints", root / "contacts.json",
               root / "static_hoi.json", mesh, root / "smplx_params.json")


# --------------------------------------------------------------------------- hostile files

Maker = Callable[[Path], Path]
"""Writes a hostile input into the (empty) case directory and returns its path."""


def _text(name: str, data: bytes | str) -> Maker:
    def make(d: Path) -> Path:
        p = d / name
        p.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
        return p
    return make


def _fifo(name: str) -> Maker:
    def make(d: Path) -> Path:
        p = d / name
        os.mkfifo(p)
        return p
    return make


def _link(name: str, target: str) -> Maker:
    def make(d: Path) -> Path:
        p = d / name
        os.symlink(target, p)
        return p
    return make


def _loop(name: str) -> Maker:
    def make(d: Path) -> Path:
        p = d / name
        os.symlink(p, p)
        return p
    return make


def _directory(name: str) -> Maker:
    def make(d: Path) -> Path:
        p = d / name
        p.mkdir()
        (p / "inside.txt").write_text("a directory where a file belongs\n")
        return p
    return make


def _missing(name: str) -> Maker:
    return lambda d: d / name


def _sparse(name: str, size: int) -> Maker:
    def make(d: Path) -> Path:
        p = d / name
        with open(p, "wb") as fh:
            fh.truncate(size)
        return p
    return make


def file_hostiles(name: str, valid: bytes, json_like: bool, cap: int, empty_object: bool = True) -> dict[str, Maker]:
    """Hostile versions of one input file named ``name`` whose valid content is ``valid`` (``empty_object``:
    ``{}`` is hostile too, i.e. the file has required keys)."""
    out: dict[str, Maker] = {
        "missing": _missing(name), "directory": _directory(name), "fifo": _fifo(name),
        "dev_zero": _link(name, "/dev/zero"), "dev_null": _link(name, "/dev/null"), "symlink_loop": _loop(name),
        "empty": _text(name, b""), "truncated": _text(name, valid[: max(1, len(valid) // 2)]),
        "garbage": _text(name, bytes(range(256)) * 4), "oversized": _sparse(name, cap + 1),
    }
    if json_like:
        out.update({
            "not_utf8": _text(name, b'{"K": "\xff\xfe\xfa"}'),
            "nested_200k": _text(name, "[" * 200_000 + "]" * 200_000),
            "nested_objects": _text(name, '{"a":' * 100_000 + "1" + "}" * 100_000),
            "int_5000_digits": _text(name, "9" * 5000),
            "int_in_list": _text(name, "[" + "9" * 5000 + "]"),
            "top_null": _text(name, "null"), "top_list": _text(name, "[1, 2, 3]"), "top_string": _text(name, '"x"'),
            "top_number": _text(name, "1e999"), "top_nan": _text(name, "NaN"),
            "bom": _text(name, b"\xef\xbb\xbf" + valid), "trailing_garbage": _text(name, valid + b"\x00garbage"),
        })
        if empty_object:
            out["empty_object"] = _text(name, "{}")
    return out


def numeric_leaves(doc: object, path: tuple = ()) -> Iterator[tuple]:
    """Paths (tuples of keys / indices) of the float values of a JSON document."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from numeric_leaves(v, path + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from numeric_leaves(v, path + (i,))
    elif isinstance(doc, float):
        yield path


def with_value(doc: object, path: tuple, literal: str) -> str:
    """The JSON text of ``doc`` with the value at ``path`` replaced by the JSON text ``literal``."""
    doc = json.loads(json.dumps(doc))
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = _SENTINEL
    return json.dumps(doc).replace(json.dumps(_SENTINEL), literal)


def field_hostiles(name: str, doc: object, leaves: list[tuple] | None = None) -> dict[str, Maker]:
    """One hostile file per (numeric field, hostile value) of the JSON document ``doc``."""
    out = {}
    for path in (leaves if leaves is not None else list(numeric_leaves(doc))):
        for tag, literal in HOSTILE_VALUES.items():
            out[f"{'.'.join(map(str, path))}={tag}"] = _text(name, with_value(doc, path, literal))
    return out


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def npz_hostiles(name: str, valid: bytes, cap: int) -> dict[str, Maker]:
    """Hostile ``.npz`` files: corrupt archives, bad members, pickled objects, a zip bomb header."""
    out = file_hostiles(name, valid, json_like=False, cap=cap)
    bad_crc = bytearray(valid)
    bad_crc[len(bad_crc) // 2] ^= 0xFF
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("qpos.npy", b"\x93NUMPY\x01\x00" + b"\xff" * 50)
    bomb = io.BytesIO()
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("qpos.npy", b"\x00" * (1 << 20))
    big = bytearray(bomb.getvalue())
    out.update({
        "flipped_byte": _text(name, bytes(bad_crc)),
        "bad_npy_header": _text(name, buf.getvalue()),
        "object_array": _text(name, _pickled_npz()),
        "zip_not_npz": _text(name, _zip_of({"readme.txt": b"hello"})),
        "declared_huge": _text(name, _declared_size(bytes(big), 1 << 40)),
        "scalar_arrays": _text(name, _npz_bytes(qpos=np.float64(1.0), fps=np.array("x"))),
    })
    return out


def _pickled_npz() -> bytes:
    buf = io.BytesIO()
    np.savez(buf, qpos=np.array([{"a": 1}], dtype=object), allow_pickle=True)
    return buf.getvalue()


def _zip_of(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for k, v in files.items():
            zf.writestr(k, v)
    return buf.getvalue()


def _declared_size(data: bytes, size: int) -> bytes:
    """A zip whose central directory claims ``size`` uncompressed bytes for its member (a zip bomb's look)."""
    out = bytearray(data)
    cd = out.rfind(b"PK\x01\x02")
    if cd >= 0 and size < (1 << 32):
        out[cd + 24:cd + 28] = size.to_bytes(4, "little")
    elif cd >= 0:
        out[cd + 24:cd + 28] = (0xFFFFFFFE).to_bytes(4, "little")
    return bytes(out)


# --------------------------------------------------------------------------- cases

@dataclass(frozen=True)
class Case:
    """One command line with one hostile input. ``argv(case_dir)`` writes it and returns the arguments;
    the command must write nothing under ``case_dir`` but what ``argv`` made, and leave the kit as it was."""

    name: str
    argv: Callable[[Path], list[str]]
    names_file: bool = True          # the error must name the hostile file (False: a bad option value)

    def named(self, argv: list[str], case_dir: Path) -> list[str]:
        """The paths the error must name one of: the arguments under ``case_dir``."""
        return [a for a in argv if a.startswith(str(case_dir))] if self.names_file else []


def _slot(maker: Maker, template: Callable[[str, Path], list[str]]) -> Callable[[Path], list[str]]:
    def argv(d: Path) -> list[str]:
        return template(str(maker(d)), d)
    return argv


def generate_cases(kit: Kit) -> list[Case]:
    """Every hostile case over the kit (about 1,200)."""
    from anchorhoi_sim.errors import MAX_BINARY_BYTES, MAX_JSON_BYTES
    from anchorhoi_sim.objects.reader import MAX_MESH_BYTES

    K = kit
    cases: list[Case] = []

    def add(prefix: str, makers: dict[str, Maker], template: Callable[[str, Path], list[str]]) -> None:
        cases.extend(Case(f"{prefix}/{tag}", _slot(m, template)) for tag, m in makers.items())

    def out(d: Path, name: str = "out") -> str:
        return str(d / name)

    cam_valid, cam_doc = K.camera.read_bytes(), json.loads(K.camera.read_text())
    hoi_valid, hoi_doc = K.static_hoi.read_bytes(), json.loads(K.static_hoi.read_text())
    con_valid, con_doc = K.contacts.read_bytes(), json.loads(K.contacts.read_text())
    kp_file = sorted(K.keypoints.iterdir())[0]
    kp_valid = kp_file.read_bytes()
    js = dict(json_like=True, cap=MAX_JSON_BYTES)

    # camera.json: build, track, compose --views, contacts --keypoints
    cams = {**file_hostiles("camera.json", cam_valid, **js), **field_hostiles("camera.json", cam_doc)}
    add("track --camera", cams, lambda p, d: ["track", "--scene", str(K.scene), "--keypoints", str(K.keypoints),
                                               "--camera", p, "--out", out(d)])
    add("build --camera", file_hostiles("camera.json", cam_valid, **js),
        lambda p, d: ["build", "--object", str(K.mesh), "--camera", p, "--out", out(d)])
    add("compose --cameras", file_hostiles("camera.json", cam_valid, **js),
        lambda p, d: ["compose", "--views", str(K.keypoints), "--cameras", p, "--object", str(K.mesh),
                      "--out", out(d)])
    add("contacts --camera", file_hostiles("camera.json", cam_valid, **js),
        lambda p, d: ["contacts", "--scene", str(K.scene), "--interaction", "carry", "--keypoints",
                      str(K.keypoints), "--camera", p, "--out", out(d, "c.json")])

    # static_hoi.json (compose) and --skeleton (build: the same layout)
    hoi_leaves = [p for p in numeric_leaves(hoi_doc) if p[:1] != ("units",)]
    add("compose --static-hoi", {**file_hostiles("static_hoi.json", hoi_valid, **js),
                                 **field_hostiles("static_hoi.json", hoi_doc, hoi_leaves)},
        lambda p, d: ["compose", "--static-hoi", p, "--object", str(K.mesh), "--out", out(d)])
    add("build --skeleton", file_hostiles("skeleton.json", hoi_valid, **js),
        lambda p, d: ["build", "--object", str(K.mesh), "--skeleton", p, "--out", out(d)])
    bones = json.dumps({"left_knee": 0.4, "right_knee": 0.4}).encode()
    add("build --bone-lengths", {**file_hostiles("bones.json", bones, **js, empty_object=False),
                                 **field_hostiles("bones.json", json.loads(bones))},
        lambda p, d: ["build", "--object", str(K.mesh), "--bone-lengths", p, "--out", out(d)])

    # contacts.json: track (read before the scene is compiled) and compose --contacts
    con_leaves = [p for p in numeric_leaves(con_doc) if p[:1] not in (("pairs",), ("max_distance",))
                  or (p[0] == "pairs" and p[1] < 2 and p[2] != "frame")]
    con_ints = [("pairs", 0, k) for k in ("object_index", "human_vertex", "frame")]
    add("track --contacts", {**file_hostiles("contacts.json", con_valid, **js),
                             **field_hostiles("contacts.json", con_doc, con_leaves + con_ints)},
        lambda p, d: ["track", "--scene", str(K.scene), "--keypoints", str(K.keypoints), "--camera",
                      str(K.camera), "--contacts", p, "--out", out(d)])
    add("compose --contacts", file_hostiles("contacts.json", con_valid, **js),
        lambda p, d: ["compose", "--static-hoi", str(K.static_hoi), "--object", str(K.mesh), "--contacts", p,
                      "--out", out(d)])

    # settings: track --config, check --config
    add("track --config", {**file_hostiles("track.json", b'{"solver": {"iterations": 2}}', **js, empty_object=False),
                           **field_hostiles("track.json", {"terms": {"keypoints": {"weight": 1.0}}})},
        lambda p, d: ["track", "--scene", str(K.scene), "--keypoints", str(K.keypoints), "--camera",
                      str(K.camera), "--config", p, "--out", out(d)])
    add("check --config", {**file_hostiles("thresholds.json", b"{}", **js, empty_object=False),
                           **field_hostiles("thresholds.json", {"penetration_mm": 10.0})},
        lambda p, d: ["check", str(K.run), "--config", p])

    # SMPL-X parameters (.json and .npz) for compose
    add("compose --smplx-params json", {**file_hostiles("params.json", K.smplx_params.read_bytes(), **js),
                                        **field_hostiles("params.json", json.loads(K.smplx_params.read_text()),
                                                         [("global_orient", 0), ("body_pose", 5), ("transl", 2)])},
        lambda p, d: ["compose", "--smplx-params", p, "--object", str(K.mesh), "--out", out(d)])
    params_npz = _npz_bytes(global_orient=np.zeros(3), body_pose=np.zeros(63), transl=np.zeros(3))
    add("compose --smplx-params npz", npz_hostiles("params.npz", params_npz, MAX_BINARY_BYTES),
        lambda p, d: ["compose", "--smplx-params", p, "--object", str(K.mesh), "--out", out(d)])

    # SMPL-X model files: build --avatar smplx (the model is read before the object)
    pkl_bomb = b"\x80\x02cbuiltins\nbytearray\nJ\x00\x00\x00\x7f\x85R."
    add("build --smplx-model", {**npz_hostiles("model.npz", params_npz, MAX_BINARY_BYTES),
                                "pickle_bytearray_2gb": _text("model.pkl", pkl_bomb),
                                "pickle_reconstruct_huge": _text("model.pkl", _reconstruct_bomb()),
                                "pickle_truncated": _text("model.pkl", b"\x80\x02}q\x00(X"),
                                "pickle_not_dict": _text("model.pkl", b"\x80\x02]q\x00."),
                                "pickle_os_system": _text("model.pkl", b"cos\nsystem\n(S'echo pwned'\ntR.")},
        lambda p, d: ["build", "--avatar", "smplx", "--smplx-model", p, "--object", str(K.mesh), "--out", out(d)])

    # object meshes: compose --static-hoi reads the mesh with no avatar to build first
    meshes = {**file_hostiles("object.obj", K.mesh.read_bytes(), json_like=False, cap=MAX_MESH_BYTES),
              "one_triangle": _text("object.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
              "no_faces": _text("object.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"),
              "bad_index": _text("object.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 9\nf 1 2 3\nf 1 3 4\nf 2 3 4\n"),
              "nan_vertex": _text("object.obj", "v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"),
              "huge_vertex": _text("object.obj", "v 1e308 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"),
              "wrong_suffix": _text("object.txt", K.mesh.read_bytes()),
              "ply_garbage": _text("object.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n"
                                                 b"property float x\nend_header\n\x00\x01"),
              "stl_garbage": _text("object.stl", b"\x00" * 80 + b"\xff\xff\xff\x7f" + b"\x00" * 50),
              "glb_garbage": _text("object.glb", b"glTF\x02\x00\x00\x00\xff\xff\xff\x7f" + b"\x00" * 40),
              "gltf_deep": _text("object.gltf", "[" * 200_000),
              "gltf_traversal": _text("object.gltf", json.dumps({"asset": {"version": "2.0"}, "buffers": [
                  {"uri": "../../../../etc/passwd", "byteLength": 10}], "meshes": []}))}
    add("compose --object", meshes,
        lambda p, d: ["compose", "--static-hoi", str(K.static_hoi), "--object", p, "--out", out(d)])
    add("build --object", {k: meshes[k] for k in ("missing", "fifo", "dev_zero", "directory", "oversized")},
        lambda p, d: ["build", "--object", p, "--out", out(d)])

    # keypoint directories (track, contacts --keypoints, compose --views)
    def kp_dir(tag: str, content: bytes | None) -> Maker:
        def make(d: Path) -> Path:
            kd = d / "kp"
            shutil.copytree(K.keypoints, kd)
            if content is not None:
                (kd / kp_file.name).write_bytes(content)
            else:
                (kd / kp_file.name).unlink()
                (kd / kp_file.name).mkdir()
            return kd
        return make

    kp_cases: dict[str, Maker] = {
        f"one_file_{tag}": kp_dir(tag, data) for tag, data in (
            ("not_utf8", b"\xff\xfe{}"), ("truncated", kp_valid[: len(kp_valid) // 2]), ("nested", b"[" * 200_000),
            ("int5000", ("[" + "9" * 5000 + "]").encode()), ("top_list", b"[]"), ("people_string", b'{"people": "x"}'),
            ("empty", b""), ("mixed_counts", json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 75}]}).encode()))}
    kp_cases.update({
        "path_missing": _missing("kp"), "path_fifo": _fifo("kp"), "path_dev_zero": _link("kp", "/dev/zero"),
        "empty_dir": lambda d: (d / "kp").mkdir() or d / "kp",
        "no_keypoint_files": lambda d: ((d / "kp").mkdir(), (d / "kp" / "a.txt").write_text("x"))[0] or d / "kp",
        "nobody_anywhere": _all_frames(K, lambda t: {"people": []}),
        "all_zero_confidence": _all_frames(K, lambda t: {"people": [{"pose_keypoints_2d": [0.0] * 54}]}),
        "all_outside_image": _all_frames(K, lambda t: {"people": [{"pose_keypoints_2d": [1e6, 1e6, 0.9] * 18}]}),
        "duplicate_frame_numbers": _duplicate_numbers(K),
        "frame_numbers_span_too_far": _far_numbers(K),
        "oversized_file": _oversized_keypoint_file(K, kp_file.name),
    })
    add("track --keypoints", kp_cases, lambda p, d: ["track", "--scene", str(K.scene), "--keypoints", p, "--camera",
                                                     str(K.camera), "--out", out(d)])
    add("contacts --keypoints", {k: kp_cases[k] for k in ("one_file_nested", "path_fifo", "all_zero_confidence")},
        lambda p, d: ["contacts", "--scene", str(K.scene), "--interaction", "carry", "--keypoints", p,
                      "--camera", str(K.camera), "--out", out(d, "c.json")])
    add("compose --views", {k: kp_cases[k] for k in ("one_file_nested", "path_fifo", "one_file_int5000")},
        lambda p, d: ["compose", "--views", p, "--cameras", str(K.camera), "--object", str(K.mesh), "--out", out(d)])

    # object masks (track --object-masks)
    def masks(tag: str, data: bytes | None, name: str = "frame_000000000000_mask.png") -> Maker:
        def make(d: Path) -> Path:
            md = d / "masks"
            md.mkdir()
            p = md / name
            if data is None:
                os.mkfifo(p)
            else:
                p.write_bytes(data)
            return md
        return make

    add("track --object-masks", {"garbage_png": masks("garbage", b"\x89PNG\r\n\x1a\n" + b"\x00" * 64),
                                 "empty_png": masks("empty", b""), "fifo_png": masks("fifo", None),
                                 "no_number": masks("nonum", b"x", "mask.png"),
                                 "not_a_dir": _text("masks", b"x"), "missing": _missing("masks")},
        lambda p, d: ["track", "--scene", str(K.scene), "--keypoints", str(K.keypoints), "--camera", str(K.camera),
                      "--object-masks", p, "--out", out(d)])

    # scenes (track --scene)
    def scene_with(tag: str, xml: bytes | None) -> Maker:
        def make(d: Path) -> Path:
            sd = d / "scene"
            sd.mkdir()
            if xml is None:
                os.mkfifo(sd / "scene.xml")
            else:
                (sd / "scene.xml").write_bytes(xml)
            return sd
        return make

    add("track --scene", {"garbage_xml": scene_with("garbage", b"<mujoco><worldbody><body"),
                          "empty_xml": scene_with("empty", b""), "fifo_xml": scene_with("fifo", None),
                          "include_passwd": scene_with("include", b'<mujoco><include file="/etc/passwd"/></mujoco>'),
                          "missing": _missing("scene"), "file_not_dir": _text("scene", b"x")},
        lambda p, d: ["track", "--scene", p, "--keypoints", str(K.keypoints), "--camera", str(K.camera),
                      "--out", out(d)])

    # runs (check / export / replay): a damaged motion.npz or scene, or a report.json in the way
    motion_valid = (K.run / "motion.npz").read_bytes()
    from anchorhoi_sim.motion import load_motion

    m = load_motion(K.run / "motion.npz")
    base = {f: getattr(m, f) for f in m.__dataclass_fields__}
    motion_makers = npz_hostiles("motion.npz", motion_valid, MAX_BINARY_BYTES)
    for tag, q in (("qpos_1e308", 1e308), ("qpos_nan", np.nan), ("qpos_big_angle", 1e6)):
        qq = np.array(m.qpos, float)
        qq[:, 0 if tag == "qpos_1e308" else -10] = q
        motion_makers[tag] = _text("motion.npz", _npz_bytes(**{**_arrays(base), "qpos": qq}))
    motion_makers["qpos_wrong_width"] = _text("motion.npz", _npz_bytes(**{**_arrays(base), "qpos": m.qpos[:, :-1]}))
    motion_makers["no_qpos"] = _text("motion.npz", _npz_bytes(**{k: v for k, v in _arrays(base).items() if k != "qpos"}))

    def run_with(maker: Maker) -> Maker:
        def make(d: Path) -> Path:
            rd = d / "run"
            rd.mkdir()
            os.symlink(K.run / "scene", rd / "scene")
            maker(rd)
            return rd
        return make

    run_makers = {f"motion_{k}": run_with(v) for k, v in motion_makers.items()}
    run_makers["not_a_dir"] = _text("run", b"x")
    run_makers["missing"] = _missing("run")

    def report_dir(d: Path) -> Path:
        rd = d / "run"
        rd.mkdir()
        os.symlink(K.run / "scene", rd / "scene")
        os.symlink(K.run / "motion.npz", rd / "motion.npz")
        (rd / "report.json").mkdir()
        return rd

    add("check RUN", {**run_makers, "report_json_is_a_directory": report_dir}, lambda p, d: ["check", p])
    add("export RUN", {k: run_makers[k] for k in list(run_makers)[::3]},
        lambda p, d: ["export", p, "--format", "csv", "--out", out(d, "m.csv")])
    add("replay RUN", {k: run_makers[k] for k in list(run_makers)[1::3]},
        lambda p, d: ["replay", p, "--video", out(d, "v.mp4")])

    # output targets: user files and directories are never replaced, parents that cannot hold output
    cases.extend(_target_cases(K))
    return cases


def _arrays(base: dict) -> dict:
    return {k: np.asarray(v) for k, v in base.items()}


def _reconstruct_bomb() -> bytes:
    """A pickle asking numpy's ``_reconstruct`` for a 2**40-element array."""
    return (b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n"
            b"\x8a\x06\x00\x00\x00\x00\x00\x01\x85c_codecs\nencode\nX\x01\x00\x00\x00bX\x06\x00\x00\x00latin1\x86R"
            b"\x87R.")


def _all_frames(kit: Kit, frame: Callable[[int], dict]) -> Maker:
    def make(d: Path) -> Path:
        kd = d / "kp"
        kd.mkdir()
        for t, f in enumerate(sorted(kit.keypoints.iterdir())):
            (kd / f.name).write_text(json.dumps(frame(t)))
        return kd
    return make


def _duplicate_numbers(kit: Kit) -> Maker:
    def make(d: Path) -> Path:
        kd = d / "kp"
        shutil.copytree(kit.keypoints, kd)
        first = sorted(kd.iterdir())[0]
        shutil.copyfile(first, kd / ("other_" + first.name))
        return kd
    return make


def _far_numbers(kit: Kit) -> Maker:
    def make(d: Path) -> Path:
        kd = d / "kp"
        shutil.copytree(kit.keypoints, kd)
        first = sorted(kd.iterdir())[0]
        shutil.copyfile(first, kd / "frame_999999999999_keypoints.json")
        return kd
    return make


def _oversized_keypoint_file(kit: Kit, name: str) -> Maker:
    from anchorhoi_sim.errors import MAX_JSON_BYTES

    def make(d: Path) -> Path:
        kd = d / "kp"
        shutil.copytree(kit.keypoints, kd)
        with open(kd / name, "wb") as fh:
            fh.truncate(MAX_JSON_BYTES + 1)
        return kd
    return make


def _target_cases(K: Kit) -> list[Case]:
    """``--out`` / ``--video`` targets that must be refused: what a user made, and impossible places."""
    cases = []

    def user_dir(d: Path) -> Path:
        p = d / "out"
        p.mkdir()
        (p / "thesis.tex").write_text("years of work\n")
        return p

    def fake_manifest(d: Path) -> Path:
        p = user_dir(d)
        (p / "anchorhoi_sim.json").write_text("{}")
        return p

    def forged_kind(d: Path) -> Path:                  # a real manifest of another kind
        p = d / "out"
        shutil.copytree(K.run, p, symlinks=True)
        return p

    def extra_user_file(d: Path) -> Path:              # our output plus a file of the user's
        p = forged_kind(d)
        (p / "notes.txt").write_text("mine\n")
        return p

    def user_file(name: str) -> Maker:
        def make(d: Path) -> Path:
            p = d / name
            p.write_text("user data\n")
            return p
        return make

    dir_targets = {"user_dir": user_dir, "fake_manifest": fake_manifest, "file_in_the_way": user_file("out"),
                   "parent_missing": lambda d: d / "no" / "such" / "out", "proc": lambda d: Path("/proc/hostile_out"),
                   "dev_null": lambda d: Path("/dev/null")}
    for tag, mk in dir_targets.items():
        for overwrite in ((), ("--overwrite",)):
            o = "+overwrite" if overwrite else ""
            cases.append(Case(f"build --out/{tag}{o}", _slot(mk, lambda p, d, ov=overwrite: [
                "build", "--object", str(K.mesh), "--out", p, *ov])))
            cases.append(Case(f"track --out/{tag}{o}", _slot(mk, lambda p, d, ov=overwrite: [
                "track", "--scene", str(K.scene), "--keypoints", str(K.keypoints), "--camera", str(K.camera),
                "--out", p, *ov])))
            cases.append(Case(f"export obj --out/{tag}{o}", _slot(mk, lambda p, d, ov=overwrite: [
                "export", str(K.run), "--format", "obj", "--out", p, *ov])))
            cases.append(Case(f"compose --out/{tag}{o}", _slot(mk, lambda p, d, ov=overwrite: [
                "compose", "--static-hoi", str(K.static_hoi), "--object", str(K.mesh), "--out", p, *ov])))
    for tag, mk in (("run_of_another_kind", forged_kind), ("our_run_plus_user_file", extra_user_file)):
        cases.append(Case(f"build --out/{tag}+overwrite", _slot(mk, lambda p, d: [
            "build", "--object", str(K.mesh), "--out", p, "--overwrite"])))
        cases.append(Case(f"export obj --out/{tag}+overwrite", _slot(mk, lambda p, d: [
            "export", str(K.run), "--format", "obj", "--out", p, "--overwrite"])))
    cases.append(Case("track --out/our_run_plus_user_file+overwrite", _slot(extra_user_file, lambda p, d: [
        "track", "--scene", str(K.scene), "--keypoints", str(K.keypoints), "--camera", str(K.camera), "--out", p,
        "--overwrite"])))
    files = {"user_file": "user_file", "directory": "directory", "parent_missing": "parent_missing", "proc": "proc"}
    for tag in files:
        for overwrite in ((), ("--overwrite",)):
            o = "+overwrite" if overwrite else ""
            for fmt, suffix in (("csv", ".csv"), ("npz", ".npz"), ("gltf", ".glb"), ("phc", ".pkl"),
                                ("mjcf-keyframes", ".xml"), ("intermimic", ".npz")):
                cases.append(Case(f"export {fmt} --out/{tag}{o}", _slot(_file_target(tag, "m" + suffix),
                                  lambda p, d, f=fmt, ov=overwrite: ["export", str(K.run), "--format", f, "--out", p, *ov])))
            cases.append(Case(f"replay --video/{tag}{o}", _slot(_file_target(tag, "v.mp4"), lambda p, d, ov=overwrite: [
                "replay", str(K.run), "--video", p, *ov])))
            cases.append(Case(f"contacts --out/{tag}{o}", _slot(_file_target(tag, "c.json"), lambda p, d, ov=overwrite: [
                "contacts", "--scene", str(K.scene), "--interaction", "carry", "--out", p, *ov])))
    for fmt, name in (("csv", "m.txt"), ("npz", "m.csv")):
        cases.append(Case(f"export {fmt} --out/wrong_suffix", _slot(lambda d, n=name: d / n, lambda p, d, f=fmt: [
            "export", str(K.run), "--format", f, "--out", p])))
    for flag, value in (("--num-object-points", "100000000"), ("--num-object-points", "0"), ("--sigma", "nan")):
        cases.append(Case(f"contacts {flag}={value}", lambda d, fl=flag, v=value: [
            "contacts", "--scene", str(K.scene), "--interaction", "carry", fl, v, "--out", str(d / "c.json")], False))
    for flag, value in (("--mass", "1e308"), ("--object-density", "1e308"), ("--scale", "1e308"), ("--mass", "-1"),
                        ("--max-hulls", "100000000"), ("--max-hull-vertices", "1"), ("--human-mass", "nan"),
                        ("--avatar", "mannequin:height=1e308"), ("--betas", "1,2")):
        cases.append(Case(f"build {flag}={value}", lambda d, fl=flag, v=value: [
            "build", "--object", str(K.mesh), fl, v, "--out", str(d / "out")], False))
    for flag, value in (("--fps", "1e308"), ("--fps", "0"), ("--iterations", "0"), ("--weights", "keypoints=1e999"),
                        ("--weights", "nope=1"), ("--weights", "keypoints"), ("--static-frame", "99")):
        cases.append(Case(f"track {flag}={value}", lambda d, fl=flag, v=value: [
            "track", "--scene", str(K.scene), "--keypoints", str(K.keypoints), "--camera", str(K.camera), fl, v,
            "--out", str(d / "out")], False))
    return cases


def _file_target(tag: str, name: str) -> Maker:
    def make(d: Path) -> Path:
        if tag == "user_file":
            p = d / name
            p.write_text("user data\n")
        elif tag == "directory":
            p = d / name
            p.mkdir()
        elif tag == "parent_missing":
            p = d / "no" / name
        else:
            p = Path("/proc") / name
        return p
    return make


# --------------------------------------------------------------------------- running

@dataclass(frozen=True)
class Outcome:
    code: int
    stdout: str
    stderr: str
    traceback: str | None       # the traceback text when the command raised


def run_case(argv: list[str]) -> Outcome:
    """``anchorhoi_sim.cli.main(argv)`` in this process with stdout/stderr captured."""
    from anchorhoi_sim.cli import main

    out, err = io.StringIO(), io.StringIO()
    tb = None
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 2
        except BaseException:  # noqa: BLE001 - what the promise is about
            tb = traceback.format_exc()
            code = 1
    return Outcome(int(code), out.getvalue(), err.getvalue(), tb)


def snapshot(directory: Path) -> dict[str, tuple[int, int]]:
    """``{relative path: (size, mtime_ns)}`` of everything under ``directory`` (symlinks not followed)."""
    found = {}
    for root, dirs, files in os.walk(directory):
        for name in dirs + files:
            p = Path(root) / name
            st = p.lstat()
            found[str(p.relative_to(directory))] = (st.st_size if not p.is_dir() else 0, st.st_mtime_ns)
    return found


def check_outcome(outcome: Outcome, before: dict, after: dict, named: list[str] = ()) -> list[str]:
    """What broke the promise (empty when kept): exit 2, one stderr line naming the problem (and one of
    the paths ``named``, when given), no traceback, nothing written or removed (``before``/``after``:
    :func:`snapshot` of the case directory)."""
    problems = []
    line = outcome.stderr.strip()
    if named and not any(str(n) in line or Path(n).name in line for n in named):
        problems.append(f"the error names none of {[Path(n).name for n in named]}: {line[:200]!r}")
    if outcome.traceback:
        problems.append("traceback: " + outcome.traceback.strip().splitlines()[-1])
    if outcome.code != 2:
        problems.append(f"exit status {outcome.code}")
    lines = outcome.stderr.strip().splitlines()
    if len(lines) != 1 or "error" not in (lines[0] if lines else ""):
        problems.append(f"stderr has {len(lines)} line(s): {outcome.stderr.strip()[:200]!r}")
    if "Traceback" in outcome.stderr:
        problems.append("traceback text on stderr")
    if before != after:
        added = sorted(set(after) - set(before))
        removed = sorted(set(before) - set(after))
        changed = sorted(k for k in set(before) & set(after) if before[k] != after[k] and not Path(k).name == "")
        if added or removed or [c for c in changed if not _is_dir_change(c, before, after)]:
            problems.append(f"files changed: added {added[:3]}, removed {removed[:3]}, changed {changed[:3]}")
    return problems


def _is_dir_change(key: str, before: dict, after: dict) -> bool:
    return before[key][0] == 0 and after[key][0] == 0      # a directory's mtime (read, not written)
