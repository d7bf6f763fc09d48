"""Print the acceptance numbers of contact keypoints and compose (frame 0), with timings.

    python examples/anchors_numbers.py

1. Multi-view: a 1.68 m mannequin in a known pose seen by 4 cameras (2 px noise, 10% of keypoints
   dropped) is composed from a 1.75 m start: MPJPE of the 22 joints and the recovered height.
2. Real static HOI (../shared/real/plasticbox_000, skipped when absent): joint error after the IK +
   penetration refit, and the deepest human-object penetration.
3. Contacts: a sitting pose on a box seat, hands holding a box, and the human 10 cm away.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from anchorhoi_sim import compose as C  # noqa: E402
from anchorhoi_sim import contacts as K  # noqa: E402
from anchorhoi_sim.avatar.mannequin import mannequin  # noqa: E402
from anchorhoi_sim.demo import bundled_object  # noqa: E402
from anchorhoi_sim.keypoints.camera import look_at_camera  # noqa: E402
from anchorhoi_sim.keypoints.mapping import keypoint_names  # noqa: E402
from anchorhoi_sim.keypoints.openpose import KeypointSequence  # noqa: E402
from anchorhoi_sim.model.human import contact_region_vertices  # noqa: E402
from anchorhoi_sim.objects import load_object  # noqa: E402

REAL = Path(__file__).resolve().parents[2] / "shared" / "real" / "plasticbox_000"
FAR = (np.array([2.0, 1.5, 0.14]), np.array([1.0, 0.0, 0.0, 0.0]))
POSE = {"left_hip_y": -0.5, "right_hip_y": 0.2, "left_knee_y": 0.7, "right_knee_y": 0.3, "left_hip_x": 0.15,
        "spine1_y": 0.2, "spine2_y": 0.1, "spine1_z": 0.15, "neck_z": 0.3, "head_y": 0.2,
        "left_shoulder_x": -0.8, "left_shoulder_z": -0.6, "left_elbow_z": -1.0,
        "right_shoulder_x": 0.9, "right_shoulder_z": 0.4, "right_elbow_z": 0.3}


def posed(model, values, root=(0.2, -0.1), yaw=0.4):
    q = model.key_qpos[0].copy()
    for name, v in values.items():
        q[model.jnt_qposadr[model.joint(name).id]] = v
    q[3:7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    q[0:2] = root
    return q


def multiview(cache: Path) -> None:
    box = load_object(bundled_object("box"), density=500.0, cache_dir=cache)
    truth = mannequin(1.68)
    model = C.build_scene_model(truth, box, FAR)
    q = posed(model, POSE)
    target = np.array([0.2, -0.1, 1.0])
    cams = [look_at_camera(target + [3.5 * np.cos(a), 3.5 * np.sin(a), 0.3], target)
            for a in np.deg2rad([0.0, 90.0, 180.0, 270.0]) + 0.3]
    uv = C.project_keypoints(model, q, cams, "COCO18")
    rng = np.random.default_rng(0)
    names = keypoint_names("COCO18")
    views = []
    for v in range(4):
        conf = np.where(rng.random(len(names)) < 0.10, 0.0, 0.9)
        views.append(KeypointSequence("COCO18", names, (uv[v] + rng.normal(0, 2.0, uv[v].shape))[None],
                                      conf[None], ("frame_0",)))
    t0 = time.perf_counter()
    res = C.compose_from_views(views, cams, box, avatar=mannequin(1.75), object_pose=FAR)
    dt = time.perf_counter() - t0
    fitted = C.build_scene_model(res.avatar, box, res.object_pose)
    err = np.linalg.norm(C.body_positions(fitted, res.qpos, truth.joint_names)
                         - C.body_positions(model, q, truth.joint_names), axis=1)
    print("multi-view (4 views, 2 px noise, 10% dropped, true height 1.680 m, start 1.75 m):")
    print(f"  MPJPE {1000 * err.mean():.1f} mm (max {1000 * err.max():.1f} mm at {truth.joint_names[err.argmax()]})"
          f"   [acceptance < 25 mm]")
    print(f"  height {res.height:.4f} m, error {100 * (res.height / truth.height - 1):+.2f} %   [acceptance within 2 %]")
    print(f"  reprojection {res.metrics['reprojection_px_mean']:.2f} px mean, {res.metrics['iterations']} LM "
          f"iterations, {res.metrics['observed_keypoints']} observations, {dt:.2f} s")


def real(cache: Path) -> None:
    if not (REAL / "static_hoi.json").is_file():
        print("real static HOI: skipped (../shared/real/plasticbox_000 is absent)")
        return
    hoi = C.read_static_hoi(REAL / "static_hoi.json")
    t0 = time.perf_counter()
    asset = load_object(REAL / "object.obj", cache_dir=cache)
    t1 = time.perf_counter()
    res = C.compose_from_joints(hoi.joints3d, asset, object_pose=hoi.object_pose)
    t2 = time.perf_counter()
    model = C.build_scene_model(res.avatar, asset, res.object_pose)
    pen_obj, pen_floor = C.penetration_depths(model, res.qpos, res.avatar.joint_names)
    m = res.metrics
    print("real static HOI (plasticbox_000, 3D joints -> IK + penetration refit):")
    print(f"  joint error {m['joint_error_mm_mean']:.1f} mm mean, {m['joint_error_mm_max']:.1f} mm max   "
          f"[acceptance < 15 mm]")
    print(f"  penetration {1000 * pen_obj:.1f} mm into the object (before the refit "
          f"{m['penetration_before_mm']['object']:.1f} mm), {1000 * pen_floor:.1f} mm into the floor   "
          f"[acceptance <= 5 mm]")
    print(f"  avatar height {res.height:.3f} m; object load {t1 - t0:.2f} s, compose {t2 - t1:.2f} s")


def contact_cases(cache: Path, tmp: Path) -> None:
    avatar = mannequin(1.75)
    seat_path = tmp / "seat.obj"
    trimesh.creation.box((0.45, 0.5, 0.40)).export(seat_path)
    seat = load_object(seat_path, density=300.0, cache_dir=cache)
    model = C.build_scene_model(avatar, seat)
    q = model.key_qpos[0].copy()
    for name, v in {"left_hip_y": -np.pi / 2, "right_hip_y": -np.pi / 2,
                    "left_knee_y": np.pi / 2, "right_knee_y": np.pi / 2}.items():
        q[model.jnt_qposadr[model.joint(name).id]] = v
    q[2] = 0.62
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    verts, _ = K.posed_human_surface(model, d, avatar)
    reg = contact_region_vertices(avatar)
    top = verts[np.concatenate([reg["buttocks"], reg["thighs"]]), 2].min() + 0.003
    q[-7:] = [0.10, 0.0, top - 0.20, 1, 0, 0, 0]
    t0 = time.perf_counter()
    cs = K.extract_contacts(model, q, avatar, seat.mesh, interaction="sit")
    dt = time.perf_counter() - t0
    on_top = sum(abs(p.object_point[2] - 0.2) < 1e-9 for p in cs.pairs)
    print(f"contacts (sigma {K.DEFAULT_SIGMA} m, tau_d {K.DEFAULT_TAU_D} -> d < "
          f"{100 * K.max_contact_distance():.2f} cm, tau_n {K.DEFAULT_TAU_N}, N_o {K.DEFAULT_NUM_OBJECT_POINTS}):")
    print(f"  sitting on a box seat: {len(cs.pairs)} pairs, regions {sorted({p.region for p in cs.pairs})}, "
          f"{on_top}/{len(cs.pairs)} on the seat's top face, {dt:.2f} s")
    far = q.copy()
    far[2] += 0.10
    n_far = len(K.extract_contacts(model, far, avatar, seat.mesh, interaction="sit").pairs)
    print(f"  the same, human 10 cm above the seat: {n_far} pairs")
    box = load_object(bundled_object("box"), density=500.0, cache_dir=cache)
    model = C.build_scene_model(avatar, box)
    q = model.key_qpos[0].copy()
    for name, v in {"left_shoulder_x": np.pi / 2, "left_shoulder_z": -np.pi / 2,
                    "right_shoulder_x": -np.pi / 2, "right_shoulder_z": np.pi / 2}.items():
        q[model.jnt_qposadr[model.joint(name).id]] = v
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    verts, _ = K.posed_human_surface(model, d, avatar)
    lh, rh = verts[reg["left_hand"]], verts[reg["right_hand"]]
    gap = lh[:, 1].min() - rh[:, 1].max()
    q[-7:] = [0.5 * (lh[:, 0].mean() + rh[:, 0].mean()) + 0.03, 0.5 * (lh[:, 1].min() + rh[:, 1].max()),
              0.5 * (lh[:, 2].mean() + rh[:, 2].mean()), 1, 0, 0, 0]
    mesh = box.mesh.copy()
    mesh.apply_scale((gap + 0.002) / 0.32)
    every = tuple(K.load_contact_table()["regions"])
    cs = K.extract_contacts(model, q, avatar, mesh, interaction=None, regions=every)
    bodies = {b: sum(p.body == b for p in cs.pairs) for b in cs.bodies}
    print(f"  holding a box, every region a candidate: {len(cs.pairs)} pairs on {bodies}")
    n_h = np.array([d.xmat[model.body(p.body).id].reshape(3, 3) @ p.human_normal for p in cs.pairs])
    n_o = np.array([p.object_normal for p in cs.pairs])
    print(f"  their normal test 1 + n_o.n_h: max {np.max(1 + np.einsum('ij,ij->i', n_o, n_h)):.3f} "
          f"(< tau_n {K.DEFAULT_TAU_N}); the seed's printed test 1 - n_o.n_h would keep "
          f"{int(K.seed_printed_normal_test(n_o, n_h).sum())} of them")


def main() -> int:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "hulls"
        cache.mkdir()
        multiview(cache)
        real(cache)
        contact_cases(cache, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
