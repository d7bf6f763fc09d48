#!/usr/bin/env bash
# Compose frame 0 three ways and extract contact keypoints, on synthetic inputs that need no data:
#
#   1. make inputs: a 1.68 m mannequin holding the bundled box between its palms, seen by 4 cameras
#      (camera.json + OpenPose dirs with 2 px noise), its 3D joints (static_hoi.json) and the same
#      pose as SMPL-X parameters (smplx_params.npz);
#   2. compose --static-hoi   -> scene_hoi/       (IK on the 3D joints, object at the given pose)
#   3. contacts               -> contacts.json    (hand/box contact keypoint pairs of scene_hoi)
#   4. compose --views        -> scene_views/     (robust multi-view fit with scale; object placed
#                                                  from contacts.json)
#   5. compose --smplx-params -> scene_smplx/     (SMPL-X pose -> hinge angles, object pose given)
#
# Usage: examples/compose_example.sh [WORK_DIR]      (default ./anchors_example; removed first)
# Environment: PYTHON (default python), ANCHORHOI_SIM (default anchorhoi-sim).
set -euo pipefail

WORK="${1:-anchors_example}"
PY="${PYTHON:-python}"
CLI="${ANCHORHOI_SIM:-anchorhoi-sim}"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
rm -rf "$WORK"
mkdir -p "$WORK"

echo "== 1. synthetic inputs in $WORK"
"$PY" - "$WORK" <<'EOF'
import json, sys
from pathlib import Path

import mujoco
import numpy as np

from anchorhoi_sim import compose as C
from anchorhoi_sim.avatar.mannequin import mannequin
from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES
from anchorhoi_sim.contacts import posed_human_surface
from anchorhoi_sim.conventions import R_YUP_FROM_ZUP, R_ZUP_FROM_YUP, mat_to_axis_angle, quat_to_mat
from anchorhoi_sim.demo import bundled_object
from anchorhoi_sim.keypoints.camera import PinholeCamera, write_camera
from anchorhoi_sim.keypoints.mapping import keypoint_names
from anchorhoi_sim.keypoints.openpose import KeypointSequence, write_openpose_dir
from anchorhoi_sim.model.human import contact_region_vertices
from anchorhoi_sim.model.joints import JOINT_SPECS, euler_to_matrix
from anchorhoi_sim.objects import load_object

work = Path(sys.argv[1])
avatar = mannequin(1.68)
box = load_object(bundled_object("box"), density=500.0)
model = C.build_scene_model(avatar, box)
q = model.key_qpos[0].copy()
pose = {"left_shoulder_x": np.pi / 2, "left_shoulder_z": -np.pi / 2, "right_shoulder_x": -np.pi / 2,
        "right_shoulder_z": np.pi / 2, "spine1_y": 0.15, "neck_y": -0.1, "left_hip_y": -0.1, "right_knee_y": 0.2}
for name, v in pose.items():
    q[model.jnt_qposadr[model.joint(name).id]] = v
yaw = 0.5
q[3:7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
d = mujoco.MjData(model)
d.qpos[:] = q
mujoco.mj_kinematics(model, d)
verts, _ = posed_human_surface(model, d, avatar)
reg = contact_region_vertices(avatar)
center = 0.5 * (verts[reg["left_hand"]].mean(0) + verts[reg["right_hand"]].mean(0))
obj_pos, obj_quat = center + quat_to_mat(q[3:7])[:, 0] * 0.03, q[3:7].copy()
q[-7:] = np.concatenate([obj_pos, obj_quat])

joints = {n: p.tolist() for n, p in zip(avatar.joint_names, C.body_positions(model, q, avatar.joint_names))}
obj = {"position": obj_pos.tolist(), "quaternion_wxyz": obj_quat.tolist()}
(work / "static_hoi.json").write_text(json.dumps({"human": {"joints3d": joints}, "object": obj,
                                                  "world_up": "z"}, indent=1))
(work / "object_pose.txt").write_text(",".join(repr(float(v)) for v in np.concatenate([obj_pos, obj_quat])))

target = np.array([0.0, 0.0, 1.0])
cams = []
for i, a in enumerate(np.deg2rad([20.0, 110.0, 200.0, 290.0])):
    c = target + [3.5 * np.cos(a), 3.5 * np.sin(a), 0.3]
    z = (target - c) / np.linalg.norm(target - c)
    x = np.cross(z, [0.0, 0.0, 1.0]); x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    cam = PinholeCamera(np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]]), np.zeros(5), R, -R @ c, 1280, 720,
                        extras={"world_up": "z"})
    write_camera(cam, work / f"camera{i}.json")
    cams.append(cam)
rng = np.random.default_rng(0)
uv = C.project_keypoints(model, q, cams, "COCO18")
names = keypoint_names("COCO18")
for i in range(len(cams)):
    conf = np.where(rng.random(len(names)) < 0.10, 0.0, 0.9)
    xy = np.where(conf[:, None] > 0, uv[i] + rng.normal(0, 2.0, uv[i].shape), 0.0)
    write_openpose_dir(KeypointSequence("COCO18", names, xy[None], conf[None], ("frame_000000000000",)),
                       work / f"view{i}")

C_ = R_ZUP_FROM_YUP
body = []
for name in BODY_JOINT_NAMES[1:]:
    order = JOINT_SPECS[name].order
    ang = [q[model.jnt_qposadr[model.joint(f"{name}_{a}").id]] for a in order]
    body.append(mat_to_axis_angle(C_.T @ euler_to_matrix(order, np.array(ang)) @ C_))
np.savez(work / "smplx_params.npz", global_orient=mat_to_axis_angle(C_.T @ quat_to_mat(q[3:7]) @ C_),
         body_pose=np.array(body).reshape(63), transl=C_.T @ (q[:3] - avatar.joints[0]), betas=np.zeros(10))
print(f"   4 cameras, 4 OpenPose views, static_hoi.json, smplx_params.npz (true height {avatar.height:.3f} m)")
EOF

BOX="$("$PY" -c 'from anchorhoi_sim.demo import bundled_object; print(bundled_object("box"))')"

echo "== 2. compose from the static HOI's 3D joints"
"$CLI" compose --static-hoi "$WORK/static_hoi.json" --object "$BOX" --object-density 500 --out "$WORK/scene_hoi"

echo "== 3. contact keypoints of the composed static HOI"
"$CLI" contacts --scene "$WORK/scene_hoi" --interaction hold --out "$WORK/contacts.json"

echo "== 4. compose from 4 views (scale fitted), object placed from the contacts"
"$CLI" compose --views "$WORK"/view{0,1,2,3} --cameras "$WORK"/camera{0,1,2,3}.json \
    --contacts "$WORK/contacts.json" --object "$BOX" --object-density 500 --out "$WORK/scene_views"

echo "== 5. compose from SMPL-X parameters (pose transferred onto the 1.68 m mannequin)"
"$CLI" compose --smplx-params "$WORK/smplx_params.npz" --avatar mannequin:height=1.68 \
    --object-pose "$(cat "$WORK/object_pose.txt")" --object "$BOX" --object-density 500 --out "$WORK/scene_smplx"

echo "== done: load any of them with  python -m mujoco.viewer --mjcf $WORK/scene_views/scene.xml"
