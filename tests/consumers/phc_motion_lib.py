"""Load a ``phc`` export the way PHC's and SMPLSim's motion libraries do, with their libraries (torch,
joblib, scipy): run in an interpreter that has them (``tests/test_trainer_formats.py`` starts it).

Usage: ``python phc_motion_lib.py MOTION.pkl SKELETON.json OUT.json``. SKELETON.json gives the
skeleton PHC would build for the humanoid (``local_translation`` per MuJoCo-order body, Z-up, and
``template_offsets``: the same in SMPL's Y-up template frame, row 0 = the body model's pelvis J0) and
the ``yaw`` of the heading randomisation; OUT.json receives what the loaders computed.

Access patterns (read in the consumers' code, not copied):
- ZhengyiLuo/PHC phc/utils/motion_lib_smpl.py, ``MotionLibSMPL.load_motion_with_skeleton``: the key is
  ``path.split("/")[-1].split(".")[0]``; ``curr_file['root_trans_offset'].clone()[start:end]``;
  ``to_torch(curr_file['pose_aa'][start:end])``; ``pose_quat_global[start:end]`` with
  ``B, J, N = pose_quat_global.shape``; the heading randomisation (scipy ``Rotation`` on ``pose_aa``'s
  root and ``pose_quat_global``, ``torch.matmul(trans, torch.from_numpy(R.T))``); then poselib's
  ``SkeletonState.from_rotation_and_root_translation(tree, pose_quat_global, trans, is_local=False)``
  (global -> local by the tree's parents, forward kinematics with the tree's local translations).
- ZhengyiLuo/PHC phc/utils/motion_lib_base.py, ``MotionLibBase.load_data`` (file mode:
  ``joblib.load(motion_file)``, keys and values) and ``load_motions`` (``curr_file.get("fps", 30)``,
  ``pose_aa.reshape(-1, num_joints * 3)`` when ``"beta"`` is in the entry).
- ZhengyiLuo/SMPLSim smpl_sim/smpllib/motion_lib_smpl.py, ``MotionLibSMPL.load_motion_with_skeleton``
  (``to_torch(curr_file['trans']).float().clone()``, ``pose_aa`` (T, 72) -> (T, 24, 3)) and
  smpl_sim/smpllib/torch_smpl_humanoid_batch.py, ``Humanoid_Batch.fk_batch`` (``count_offset``:
  ``trans + offsets[0]``; SMPL-order rotations reordered to MuJoCo order; world rotation =
  parent's @ local, position = parent's rotation @ offset + parent's position).
"""

from __future__ import annotations

import json
import sys

import joblib
import numpy as np
import torch
from scipy.spatial.transform import Rotation as sRot

PARENTS = [-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 12, 11, 14, 15, 16, 17, 11, 19, 20, 21, 22]
SMPL_ORDER = ["Pelvis", "L_Hip", "R_Hip", "Torso", "L_Knee", "R_Knee", "Spine", "L_Ankle", "R_Ankle", "Chest",
              "L_Toe", "R_Toe", "Neck", "L_Thorax", "R_Thorax", "Head", "L_Shoulder", "R_Shoulder", "L_Elbow",
              "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand"]
MUJOCO_ORDER = ["Pelvis", "L_Hip", "L_Knee", "L_Ankle", "L_Toe", "R_Hip", "R_Knee", "R_Ankle", "R_Toe", "Torso",
                "Spine", "Chest", "Neck", "Head", "L_Thorax", "L_Shoulder", "L_Elbow", "L_Wrist", "L_Hand",
                "R_Thorax", "R_Shoulder", "R_Elbow", "R_Wrist", "R_Hand"]


def quat_mul(a, b):  # x,y,z,w (IsaacGym / poselib order)
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1)


def quat_inv(q):
    return torch.cat([-q[..., :3], q[..., 3:]], -1)


def quat_rotate(q, v):
    return quat_mul(quat_mul(q, torch.cat([v, torch.zeros_like(v[..., :1])], -1)), quat_inv(q))[..., :3]


def skeleton_state_global(tree_t, pose_quat_global, trans):
    """poselib's from_rotation_and_root_translation(is_local=False): local rotations by the tree's
    parents, then global translations by forward kinematics over the tree's local translations."""
    local = pose_quat_global.clone()
    for j, p in enumerate(PARENTS):
        if p >= 0:
            local[:, j] = quat_mul(quat_inv(pose_quat_global[:, p]), pose_quat_global[:, j])
    rot, pos = [], []
    for j, p in enumerate(PARENTS):
        if p < 0:
            rot.append(local[:, j])
            pos.append(trans)
        else:
            rot.append(quat_mul(rot[p], local[:, j]))
            pos.append(pos[p] + quat_rotate(rot[p], tree_t[j].expand(len(trans), 3)))
    return torch.stack(pos, 1), torch.stack(rot, 1)


def main(pkl: str, skeleton: str, out: str) -> None:
    sk = json.load(open(skeleton))
    result = {}
    # MotionLibBase.load_data, file mode
    data_load = joblib.load(pkl)
    result["keys"] = list(data_load.keys())
    # MotionLibSMPL.load_motion_with_skeleton, directory mode (one file per motion, keyed by its stem)
    key = pkl.split("/")[-1].split(".")[0]
    curr_file = joblib.load(pkl)[key]
    result["types"] = {k: type(v).__name__ for k, v in curr_file.items()}
    result["dtypes"] = {k: str(v.dtype) for k, v in curr_file.items() if hasattr(v, "dtype")}
    seq_len = curr_file["root_trans_offset"].shape[0]
    start, end = 2, seq_len - 1
    trans = curr_file["root_trans_offset"].clone()[start:end]
    pose_aa = torch.tensor(curr_file["pose_aa"][start:end])
    pose_quat_global = curr_file["pose_quat_global"][start:end]
    B, J, N = pose_quat_global.shape
    random_heading_rot = sRot.from_euler("xyz", [0.0, 0.0, sk["yaw"]])
    pose_aa[:, :3] = torch.tensor((random_heading_rot * sRot.from_rotvec(pose_aa[:, :3])).as_rotvec())
    pose_quat_global = (random_heading_rot * sRot.from_quat(pose_quat_global.reshape(-1, 4))).as_quat().reshape(B, J, N)
    trans = torch.matmul(trans, torch.from_numpy(random_heading_rot.as_matrix().T))
    tree_t = torch.tensor(sk["local_translation"], dtype=torch.float64)
    gpos, grot = skeleton_state_global(tree_t, torch.from_numpy(pose_quat_global), trans)
    result["phc"] = {"start": start, "end": end, "fps": curr_file.get("fps", 30),
                     "global_translation": gpos.tolist(), "global_rotation": grot.tolist(),
                     "motion_aa": np.asarray(curr_file["pose_aa"]).reshape(-1, J * 3).shape}
    # SMPLSim: MotionLibSMPL.load_motion_with_skeleton + Humanoid_Batch.fk_batch(count_offset=True)
    trans = torch.tensor(curr_file["trans"] if "trans" in curr_file else curr_file["trans_orig"]).float().clone()
    pose_aa = torch.tensor(curr_file["pose_aa"]).float().clone()
    assert pose_aa.shape[1] == 72
    pose_aa = pose_aa.reshape(-1, 24, 3)
    offsets = torch.tensor(sk["template_offsets"], dtype=torch.float32)          # MuJoCo order
    mats = torch.from_numpy(sRot.from_rotvec(pose_aa.reshape(-1, 3).numpy()).as_matrix()).float().reshape(-1, 24, 3, 3)
    smpl_2_mujoco = [SMPL_ORDER.index(n) for n in MUJOCO_ORDER]
    ordered = mats[:, smpl_2_mujoco]
    root = trans + offsets[0:1]
    wpos, wrot = [], []
    for i, p in enumerate(PARENTS):
        if p < 0:
            wpos.append(root)
            wrot.append(ordered[:, 0])
        else:
            wpos.append(torch.matmul(wrot[p], offsets[i][:, None]).squeeze(-1) + wpos[p])
            wrot.append(torch.matmul(wrot[p], ordered[:, i]))
    result["smplsim"] = {"global_translation": torch.stack(wpos, 1).tolist(),
                         "global_rotation_mat": torch.stack(wrot, 1).tolist()}
    json.dump(result, open(out, "w"))


if __name__ == "__main__":
    main(*sys.argv[1:4])
