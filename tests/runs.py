"""Scripted run directories for tests and examples (no tracker needed).

:func:`make_scripted_run` builds the default mannequin scene with the bundled box and a short motion:
the mannequin stands still and carries the box on its forearms and palms (arms forward, palms up),
lifting the arms from 15 degrees below horizontal to 5 degrees above; the box rests on the arms
(placed ``gap`` above the highest arm vertex under its footprint) and moves rigidly with them.
Contact groups are the forearms and hands (labels 1). :func:`break_run` writes the broken variants
the physics check must catch.

Use from tests as ``make_scripted_run(tmp_path / "run", hull_cache=hull_cache)``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.conventions import mat_to_quat
from anchorhoi_sim.export.mjcf import MAX_SETTLE
from anchorhoi_sim.model.joints import JOINT_SPECS, matrix_to_euler
from anchorhoi_sim.motion import Motion, load_motion, motion_from_qpos, save_motion
from anchorhoi_sim.outputs import MANIFEST_NAME, list_files

BOX_HALF = np.array([0.225, 0.16, 0.14])
CONTACT_GROUPS = ("left_elbow", "right_elbow", "left_wrist", "right_wrist")
#: Twist of the arm about its own axis, split between shoulder and elbow (radians).
SHOULDER_TWIST = np.deg2rad(95.0)
ELBOW_TWIST = np.deg2rad(85.0)
MIRROR = np.diag([1.0, -1.0, 1.0])


def _ry(a: float) -> NDArray[np.float64]:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> NDArray[np.float64]:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _set_joint(model: mujoco.MjModel, qpos: NDArray[np.float64], joint: str, R: NDArray[np.float64]) -> None:
    """Write the hinge angles of ``joint`` realising local rotation ``R``."""
    order = JOINT_SPECS[joint].order
    angles = matrix_to_euler(order, R)
    for axis, a in zip(order, angles):
        qpos[model.joint(f"{joint}_{axis}").qposadr[0]] = a


def arm_pose(model: mujoco.MjModel, rest_qpos: NDArray[np.float64], pitch: float) -> NDArray[np.float64]:
    """Human qpos with both arms forward, palms up, pitched down by ``pitch`` radians."""
    q = rest_qpos.copy()
    left = _ry(pitch) @ _rz(-np.pi / 2) @ _ry(SHOULDER_TWIST)
    _set_joint(model, q, "left_shoulder", left)
    _set_joint(model, q, "right_shoulder", MIRROR @ left @ MIRROR)
    _set_joint(model, q, "left_elbow", _ry(ELBOW_TWIST))
    _set_joint(model, q, "right_elbow", _ry(ELBOW_TWIST))
    return q


def _arm_vertices(model: mujoco.MjModel, data: mujoco.MjData) -> NDArray[np.float64]:
    pts = []
    for body in ("left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_shoulder", "right_shoulder"):
        g = model.geom(f"{body}_vis").id
        mid = model.geom_dataid[g]
        v = model.mesh_vert[model.mesh_vertadr[mid]:model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
        pts.append(data.geom_xpos[g] + v @ data.geom_xmat[g].reshape(3, 3).T)
    return np.concatenate(pts)


def box_on_arms(model: mujoco.MjModel, data: mujoco.MjData, pitch: float, gap: float
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Box centre and w,x,y,z quaternion resting ``gap`` m above the arms (kinematics in ``data``)."""
    hands = 0.5 * (data.xpos[model.body("left_wrist").id] + data.xpos[model.body("right_wrist").id])
    R = _ry(pitch)
    c0 = hands + R @ np.array([0.02, 0.0, 0.0])
    local = (_arm_vertices(model, data) - c0) @ R
    under = (np.abs(local[:, 0]) <= BOX_HALF[0]) & (np.abs(local[:, 1]) <= BOX_HALF[1])
    top = local[under, 2].max()
    centre = c0 + R @ np.array([0.0, 0.0, top + BOX_HALF[2] + gap])
    return centre, mat_to_quat(R)


def scripted_qpos(model: mujoco.MjModel, rest_qpos: NDArray[np.float64], frames: int = 45,
                  gap: float = 0.001) -> NDArray[np.float64]:
    """(frames, nq) qpos: smooth arm lift carrying the box (see the module docstring)."""
    data = mujoco.MjData(model)
    s = 0.5 - 0.5 * np.cos(np.pi * np.linspace(0.0, 1.0, frames))     # ease in/out, 0 -> 1
    pitch = np.deg2rad(15.0) + s * np.deg2rad(-20.0)
    nh = len(rest_qpos)
    out = np.zeros((frames, model.nq))
    for t in range(frames):
        q = np.zeros(model.nq)
        q[:nh] = arm_pose(model, rest_qpos, float(pitch[t]))
        q[nh + 3] = 1.0
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos, quat = box_on_arms(model, data, float(pitch[t]), gap)
        q[nh:nh + 3], q[nh + 3:nh + 7] = pos, quat
        out[t] = q
    return out


def save_run(run_dir: Path, model: mujoco.MjModel, qpos: NDArray[np.float64], fps: float,
             contact_names: tuple[str, ...] = CONTACT_GROUPS, labels: NDArray[np.uint8] | None = None) -> Motion:
    """Fill and save ``run_dir/motion.npz`` for ``qpos`` (run_dir/scene must exist)."""
    if labels is None:
        labels = np.ones((len(qpos), len(contact_names)), np.uint8)
    motion = motion_from_qpos(model, qpos, fps, contact_names, labels)
    save_motion(motion, run_dir / "motion.npz")
    return motion


def make_scripted_run(run_dir: str | Path, *, hull_cache: Path | None = None, frames: int = 45, fps: float = 30.0,
                      object_mass: float = 2.0, gap: float = 0.001) -> Path:
    """Build ``run_dir/scene`` and ``run_dir/motion.npz`` (the clean scripted carry); returns ``run_dir``."""
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.demo import bundled_object
    from anchorhoi_sim.model.human import build_human_spec
    from anchorhoi_sim.model.scene import write_scene
    from anchorhoi_sim.objects import load_object

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=False)
    avatar = mannequin()
    asset = load_object(bundled_object("box"), mass=object_mass, cache_dir=hull_cache)
    write_scene(avatar, asset, run_dir / "scene")
    model = mujoco.MjModel.from_xml_path(str(run_dir / "scene" / "scene.xml"))
    rest = build_human_spec(avatar).rest_qpos
    save_run(run_dir, model, scripted_qpos(model, rest, frames, gap), fps)
    (run_dir / MANIFEST_NAME).write_text(json.dumps({"kind": "run", "writer": "anchorhoi-sim", "id": "tests-runs-py",
                                                     "origin": "tests/runs.py", "files": list_files(run_dir)}) + "\n")
    return run_dir


BREAKS = ("object_into_body", "feet_into_floor", "object_teleport")


def break_run(src: str | Path, dst: str | Path, kind: str) -> Path:
    """Copy run ``src`` (scripted or tracked) to ``dst`` with one deliberate error:

    * ``object_into_body``: the object shifted 5 cm vertically toward the human's pelvis, every frame
      (down into the arms carrying a box, up into the thighs sitting on a chair);
    * ``feet_into_floor``: the whole interaction (human and object) lowered 3 cm, so the feet are 3 cm
      in the floor and nothing else changes;
    * ``object_teleport``: the object jumps 20 cm up at the middle frame only.
    """
    src, dst = Path(src), Path(dst)
    shutil.copytree(src, dst)
    motion = load_motion(src / "motion.npz")
    model = mujoco.MjModel.from_xml_path(str(dst / "scene" / "scene.xml"))
    q = motion.qpos.copy()
    obj = model.joint("object_root").qposadr[0]
    root = model.joint("root").qposadr[0]
    if kind == "object_into_body":
        pelvis_z = motion.body_pos[:, motion.body_names.index("pelvis"), 2]
        q[:, obj + 2] += 0.05 * np.sign(pelvis_z - motion.object_pos[:, 2])
    elif kind == "feet_into_floor":
        q[:, root + 2] -= 0.03
        q[:, obj + 2] -= 0.03
    elif kind == "object_teleport":
        q[len(q) // 2, obj + 2] += 0.20
    else:
        raise ValueError(f"unknown break {kind!r}; one of {BREAKS}")
    (dst / "motion.npz").unlink()
    save_run(dst, model, q, motion.fps, motion.contact_names, motion.contact_labels)
    return dst


MALFORMED = ("missing_motion", "truncated_npz", "missing_scene", "broken_scene", "qpos_width")


def malformed_run(src: str | Path, dst: str | Path, case: str) -> Path:
    """Copy run ``src`` to ``dst`` and damage it:

    * ``missing_motion``: no motion.npz;
    * ``truncated_npz``: motion.npz cut to half its bytes;
    * ``missing_scene``: no scene/ directory;
    * ``broken_scene``: scene.xml refers to a mesh file that is not there;
    * ``qpos_width``: motion.npz whose qpos has one column fewer than the scene's nq.
    """
    src, dst = Path(src), Path(dst)
    shutil.copytree(src, dst)
    motion_file = dst / "motion.npz"
    if case == "missing_motion":
        motion_file.unlink()
    elif case == "truncated_npz":
        data = motion_file.read_bytes()
        motion_file.write_bytes(data[: len(data) // 2])
    elif case == "missing_scene":
        shutil.rmtree(dst / "scene")
    elif case == "broken_scene":
        (dst / "scene" / "assets" / "object_visual.obj").unlink()
    elif case == "qpos_width":
        m = load_motion(motion_file)
        arrays = dict(np.load(motion_file, allow_pickle=False))
        arrays["qpos"] = m.qpos[:, :-1]
        motion_file.unlink()
        with open(motion_file, "wb") as fh:
            np.savez(fh, **arrays)
    else:
        raise ValueError(f"unknown case {case!r}; one of {MALFORMED}")
    return dst


def tree_state(root: str | Path) -> dict[str, tuple[int, int]]:
    """``{relative path: (size, mtime_ns)}`` of every file under ``root`` (to prove nothing was written)."""
    root = Path(root)
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


def add_contacts(run_dir: str | Path, frame: int = 0) -> Path:
    """Write ``run_dir/contacts.json``: anchor pairs (:mod:`anchorhoi_sim.contacts`, interaction "carry")
    extracted at ``frame`` of the run's motion (the mannequin and the scene's object mesh)."""
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.contacts import extract_contacts, scene_object_mesh, write_contacts

    run_dir = Path(run_dir)
    model = mujoco.MjModel.from_xml_path(str(run_dir / "scene" / "scene.xml"))
    motion = load_motion(run_dir / "motion.npz")
    cs = extract_contacts(model, motion.qpos[frame], mannequin(), scene_object_mesh(run_dir / "scene"),
                          interaction=None, regions=["left_hand", "right_hand"], sigma=0.03)
    return write_contacts(cs, run_dir / "contacts.json")


def read_video(path) -> list[np.ndarray]:
    """Every frame (BGR) of the video at ``path``; fails the test if it cannot be opened."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened(), f"cannot open {path}"
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    return frames


def assert_keys_follow_motion(model: mujoco.MjModel, key_qpos: NDArray[np.float64], motion_qpos: NDArray[np.float64],
                              settle: float = MAX_SETTLE) -> None:
    """``mjcf-keyframes`` keys ``(..., nq)`` against the tracked ``motion_qpos``: the hinge angles exactly
    (17 digits); the free bodies' (root, object) positions and quaternions within ``settle`` (m, unit
    quaternion entries), where a key that is a static equilibrium carries where they came to rest."""
    free = [c for j in range(model.njnt) if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE)
            for c in range(model.jnt_qposadr[j], model.jnt_qposadr[j] + 7)]
    hinges = [c for c in range(model.nq) if c not in free]
    np.testing.assert_allclose(key_qpos[..., hinges], motion_qpos[..., hinges], atol=1e-12)
    np.testing.assert_allclose(key_qpos[..., free], motion_qpos[..., free], atol=settle)
