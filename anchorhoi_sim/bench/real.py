"""Score the tracker on a real capture directory (``camera.json``, ``keypoints/``, ``object.obj``,
``static_hoi.json``, ``gt.npz`` with ``joints`` (T, 22, 3) m by ``joint_names``, ``obj_pos`` (T, 3),
optionally ``obj_quat_wxyz`` (T, 4)).

Frame 0 is composed from the static HOI's 3D joints (object at its given pose), contacts are
extracted from it (``interaction="carry"``); when frame 0 has no contact pairs (hands away from the
object), contact pairs are taken from the first frame of a contact-free track where a hand comes
within ``touch_tol`` of the object surface, else the sequence is tracked without contacts (noted).
``touch_tol`` is 1 cm, a touch: with 3 cm the pairs came from the hand still closing in on the box
(frame 13 on half of the rounding-level draws of ``examples/real_sensitivity.py``), and the box was
50.9-64.2 mm off on those draws. With 5 mm the file as given skipped frames 18-23, where the palm's
pair is 6.5 mm apart and the hand's collision shape 5-7 mm from the box, and took its pair from frame
24, after the lift had begun (the box was 60.1 mm off; 28.5 mm with 1 cm; over the 10 draws 37.2-60.1,
median 45.4, against 28.5-49.5, median 43.8).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import mujoco
import numpy as np

from anchorhoi_sim.bench.workdir import work_directory
from anchorhoi_sim.errors import InputError

#: Default capture, relative to the repository (present on developer machines only).
DEFAULT_REAL = Path(__file__).resolve().parents[2].parent / "shared" / "real" / "plasticbox_000"


def _first_touch_pairs(model, qpos, avatar, mesh, touch_tol: float):
    """(frame, ContactSet) of the first frame whose contact extraction finds pairs and whose hands are
    within ``touch_tol`` (m) of the object hulls (``mj_geomDistance``), else ``(None, None)``."""
    from anchorhoi_sim.contacts import extract_contacts

    d = mujoco.MjData(model)
    hands = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{b}_col") for b in ("left_wrist", "right_wrist")]
    hulls = [g for g in range(model.ngeom) if model.geom(g).name.startswith("object_hull_")]
    ft = np.zeros(6)
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        near = min(mujoco.mj_geomDistance(model, d, h, o, 0.5, ft) for h in hands if h >= 0 for o in hulls)
        if near <= touch_tol:
            cs = extract_contacts(model, q, avatar, mesh, interaction="carry")
            if cs.pairs:
                return t, cs
    return None, None


def bench_real(real_dir: str | Path = DEFAULT_REAL, *, workdir: str | Path | None = None, cache_dir=None,
               iterations: int = 25, touch_tol: float = 0.01, progress: bool = True) -> dict:
    """Track the capture and score it; returns a metrics row (mm) with notes (``wrist_abs``: mean world
    position error of the wrists, not root-aligned: what carries an object that is never observed;
    ``compose_mm``: mean joint error of the avatar composed to the static HOI's joints). ``workdir``:
    where the scene and runs go (kept); default a temporary directory, removed."""
    from anchorhoi_sim.bench.report import body_positions, pose_errors, rotation_error_deg
    from anchorhoi_sim.compose import compose_static_hoi, read_static_hoi
    from anchorhoi_sim.contacts import write_contacts
    from anchorhoi_sim.keypoints.camera import read_camera
    from anchorhoi_sim.objects import load_object
    from anchorhoi_sim.track.run import run_track

    real = Path(real_dir)
    for f in ("camera.json", "static_hoi.json", "object.obj", "gt.npz", "keypoints"):
        if not (real / f).exists():
            raise InputError(real, f"is not a real capture directory (no {f})")
    with work_directory(workdir, "bench_real_") as tmp:
        notes = []
        cam = read_camera(real / "camera.json")
        hoi = read_static_hoi(real / "static_hoi.json")
        asset = load_object(real / "object.obj", cache_dir=cache_dir)
        scene = tmp / "scene"
        comp, cs = compose_static_hoi(hoi, asset, scene, interaction="carry", camera=cam, overwrite=True)
        if "raised_mm" in comp.metrics:
            notes.append(f"frame 0 raised {comp.metrics['raised_mm']:.1f} mm out of the floor (in the frame-0 fit)")
        model = mujoco.MjModel.from_xml_path(str(scene / "scene.xml"))
        gt = np.load(real / "gt.npz")
        t0 = time.perf_counter()
        contacts, free = None, None
        if cs.pairs:
            write_contacts(cs, tmp / "contacts.json", overwrite=True)
            contacts = tmp / "contacts.json"
            notes.append(f"{len(cs.pairs)} contact pairs at frame 0")
        else:
            free = run_track(scene, real / "keypoints", real / "camera.json", tmp / "run_free", iterations=iterations,
                             overwrite=True, progress=progress)
            t_touch, cs_t = _first_touch_pairs(model, free.qpos, comp.avatar, asset.mesh, touch_tol)
            if cs_t is None:
                notes.append("no contact pairs at frame 0 and no hand within "
                             f"{1000 * touch_tol:.0f} mm of the object: tracked without contacts")
            else:
                write_contacts(cs_t, tmp / "contacts.json", overwrite=True)
                contacts = tmp / "contacts.json"
                notes.append(f"no contact pairs at frame 0; {len(cs_t.pairs)} pairs from frame {t_touch} "
                             "(first hand touch of the contact-free track)")
        if contacts is not None:
            result = run_track(scene, real / "keypoints", real / "camera.json", tmp / "run", contacts=contacts,
                               iterations=iterations, overwrite=True, progress=progress)
        else:
            result = free
        wall = time.perf_counter() - t0
        names = [str(n) for n in gt["joint_names"]]
        bodies = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in names]
        T = min(len(result.qpos), len(gt["joints"]))
        P, O, Q = body_positions(model, result.qpos[:T], bodies)
        G = np.asarray(gt["joints"][:T], float)
        pel = names.index("pelvis")
        order = [pel] + [i for i in range(len(names)) if i != pel]   # pose_errors aligns on column 0
        mp, pa = pose_errors(P[:, order], G[:, order])
        obj_err = 1000 * float(np.linalg.norm(O - np.asarray(gt["obj_pos"][:T], float), axis=1).mean())
        obj_rot = (float(rotation_error_deg(Q, np.asarray(gt["obj_quat_wxyz"][:T], float)).mean())
                   if "obj_quat_wxyz" in gt else float("nan"))
        wrists = [names.index(n) for n in ("left_wrist", "right_wrist") if n in names]
        wrist_abs = 1000 * float(np.linalg.norm(P[:, wrists] - G[:, wrists], axis=2).mean()) if wrists else float("nan")
        (tmp / "notes.json").write_text(json.dumps(notes))
        return {"scenario": f"real:{real.name}", "frames": T, "mpjpe": mp, "pa_mpjpe": pa, "obj_pos": obj_err,
                "obj_rot": obj_rot,
                "wrist_abs": wrist_abs, "compose_mm": float(comp.metrics.get("joint_error_mm_mean", float("nan"))),
                "seconds": wall, "fps": T / wall, "notes": "; ".join(notes),
                "labels_engaged": float(result.labels.mean()) if result.labels.size else float("nan")}
