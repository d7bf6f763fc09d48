"""Compose frame 0 (the static HOI): fit the avatar's scale, root pose and hinge angles, place the
object, remove penetration, and write the scene's ``static`` keyframe.

Three inputs, one solver:

(a) **Multi-view 2D skeletons** + their OpenCV cameras (seed eq. 1). Residual per observed keypoint
    ``k`` in view ``v``: ``sqrt(w_vk) * sigma * e / sqrt(|e|^2 + sigma^2)`` with ``e = Pi_v(p_k) - u_vk``
    (pixels), whose square is ``sigma^2 * rho_GM(|e|)`` -- the Geman–McClure robust reprojection,
    confidence-weighted. ``p_k`` are the model's ``kp_*`` sites. Observed pixels are undistorted once
    (``cv2.undistortPoints``) so the model side is the ideal pinhole with an analytic Jacobian,
    chained with ``mj_jacSite``. Initialisation: keypoints triangulated (confidence-weighted DLT) from
    every view pair, a similarity (Umeyama) fit of the torso sites gives scale, root rotation and
    translation, then a 3D site fit, then the 2D fit.
(b) **3D joints** by SMPL-X name (``static_hoi.json``): IK of the named bodies' ``xpos`` to the
    targets, with the mannequin's bone lengths taken from the skeleton.
(c) **SMPL-X parameters** (``global_orient``, ``body_pose`` axis-angle in SMPL-X's Y-up frame,
    ``transl``, ``betas``): each local rotation ``R_zup = C R_yup C^T`` (``C = R_ZUP_FROM_YUP``) is
    converted to the joint's intrinsic hinge Euler angles and clipped to the limits; then the bodies
    are pulled back toward the unclipped SMPL-X joint positions under the limits.

All fits use ``mujoco.minimize.least_squares`` (Levenberg–Marquardt with box bounds = the hinge
limits) with analytic Jacobians from ``mj_jacSite``/``mj_jac``. Parameters: scale ``s`` (case a),
root translation (m), root rotation as a rotation vector applied in the root frame (rad; its exact
right Jacobian is used), and the 63 hinge angles (rad). A pose prior ``w * q / (hi - lo)`` per hinge
keeps unobserved joints near the rest pose.

**Scale.** While scale is free, the kinematics use the base avatar and the exact identity
``p(s, t, q) = t + s * g(q)`` (all rest offsets of a uniformly scaled avatar scale by ``s``); after
the fit the avatar is rebuilt at the fitted size (the mannequin at height ``s * h``; other avatars
are scaled uniformly about their floor origin) and everything after that uses the rebuilt avatar.

**Penetration.** With the final avatar and the object in place, penetration residuals
``w_pen * (d - margin)`` for every human capsule vs object hull / floor pair closer than ``margin``
(signed distance ``d`` from ``mj_geomDistance``, derivative ``n . (J_2 - J_1)``) are added and the fit
is repeated with ``w_pen`` growing until the deepest penetration is below ``PENETRATION_TOL``.

**Object pose**: given (static HOI), or placed from contact keypoints (weighted Kabsch of the
object contact points and normals to the composed human's contact points), then pushed out of the
human along the penetration normals; else stood on the floor in front of the human.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import mujoco
import mujoco.minimize
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation
from tqdm.auto import tqdm

from anchorhoi_sim.avatar.rig import RiggedAvatar, forward_kinematics
from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES, NOMINAL_HEIGHT, SMPLX_JOINT_NAMES
from anchorhoi_sim.conventions import R_ZUP_FROM_YUP, axis_angle_to_mat, mat_to_quat, quat_normalize, quat_to_mat
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.model.joints import JOINT_SPECS, matrix_to_euler

STATIC_KEY = "static"
OBJECT_BODY = "object"
#: Geman–McClure scale of the reprojection residual, pixels.
REPROJ_SIGMA_PX = 50.0
#: Pose-prior weights (residual units per unit of q / range): pixels for 2D fits, metres for 3D fits.
PRIOR_WEIGHT_PX = 5.0
PRIOR_WEIGHT_M = 0.005
#: Geman–McClure scale (m) of the 3D site fit to triangulated keypoints (initialisation only).
TRIANGULATED_SIGMA_M = 0.10
#: Minimum keypoint confidence used.
MIN_CONFIDENCE = 0.05
#: Penetration: residual below this signed distance (m); stop when the deepest is below the tolerance.
PENETRATION_MARGIN = 0.001
PENETRATION_TOL = 0.002
#: Penetration weights: metres of joint error per metre of penetration (3D fits) and pixels per
#: metre (2D fits); multiplied by PENETRATION_GROWTH on every round (at most PENETRATION_ROUNDS).
PENETRATION_WEIGHT_M = 10.0
PENETRATION_WEIGHT_PX = 3000.0
PENETRATION_GROWTH = 4.0
PENETRATION_ROUNDS = 4
#: Pairs farther than this are not even measured (m).
DISTANCE_CUTOFF = 0.05
MAX_ITER = 200
#: Torso keypoints used to initialise the multi-view fit.
TORSO_KEYPOINTS = ("neck", "rshoulder", "lshoulder", "rhip", "lhip", "midhip")
#: Gap (m) between the human and an object placed in front of it when no pose is known.
FRONT_GAP = 0.30


# ================================================================================================
# Inputs
# ================================================================================================

@dataclass(frozen=True)
class StaticHOI:
    """``static_hoi.json``: 3D joints (m, Z-up world) by SMPL-X name and the object pose (or None)."""

    joints3d: dict[str, NDArray[np.float64]]
    object_position: NDArray[np.float64] | None
    object_quat: NDArray[np.float64] | None
    source: str = "static_hoi.json"

    @property
    def object_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        if self.object_position is None:
            return None
        return self.object_position, self.object_quat


def _finite_vector(v: object, n: int, what: str, src: str) -> NDArray[np.float64]:
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise InputError(src, f"{what} must be a list of {n} numbers")
    arr = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise InputError(src, f"{what} must be finite")
    return arr


def parse_object_pose(obj: object, src: str, what: str = "object") -> tuple[NDArray, NDArray]:
    """``{"position": [x,y,z], "quaternion_wxyz": [w,x,y,z]}`` -> (position (3,), unit quat (4,))."""
    if not isinstance(obj, dict) or "position" not in obj or "quaternion_wxyz" not in obj:
        raise InputError(src, f"{what} must hold 'position' [x, y, z] and 'quaternion_wxyz' [w, x, y, z]")
    pos = _finite_vector(obj["position"], 3, f"{what}.position", src)
    quat = _finite_vector(obj["quaternion_wxyz"], 4, f"{what}.quaternion_wxyz", src)
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > 1e-3:
        raise InputError(src, f"{what}.quaternion_wxyz must be a unit quaternion (norm {norm:.4g})")
    return pos, quat_normalize(quat)


def static_hoi_from_dict(data: object, src: str = "static_hoi.json") -> StaticHOI:
    """Validate the static-HOI dict (layout in the module docstring of :mod:`anchorhoi_sim.compose`)."""
    if not isinstance(data, dict) or not isinstance(data.get("human"), dict):
        raise InputError(src, "expected {'human': {'joints3d': {name: [x, y, z]}}, 'object': {...}}")
    up = data.get("world_up", "z")
    if up != "z":
        raise InputError(src, f"world_up must be 'z' (Z-up metres), got {up!r}; convert Y-up data first")
    joints = data["human"].get("joints3d")
    if not isinstance(joints, dict) or not joints:
        raise InputError(src, "human.joints3d must map SMPL-X joint names to [x, y, z]")
    unknown = [n for n in joints if n not in SMPLX_JOINT_NAMES]
    if unknown:
        raise InputError(src, f"unknown joint name(s) {', '.join(map(str, unknown[:5]))}; expected SMPL-X names")
    j3d = {n: _finite_vector(v, 3, f"human.joints3d.{n}", src) for n, v in joints.items()}
    body = [n for n in j3d if n in BODY_JOINT_NAMES]
    if "pelvis" not in j3d or len(body) < 6:
        raise InputError(src, f"human.joints3d needs the pelvis and at least 6 body joints (has {len(body)})")
    pos = quat = None
    if data.get("object") is not None:
        pos, quat = parse_object_pose(data["object"], src)
    return StaticHOI(j3d, pos, quat, src)


def read_static_hoi(path: str | os.PathLike[str]) -> StaticHOI:
    """Read and validate ``static_hoi.json``."""
    return static_hoi_from_dict(_read_json(path, "static HOI"), str(path))


def _read_json(path: str | os.PathLike[str], what: str) -> object:
    p = Path(path)
    if not p.is_file():
        raise InputError(p, f"{what} file not found")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(p, f"not valid JSON ({exc.__class__.__name__}: {exc})") from None


@dataclass(frozen=True)
class SMPLXParams:
    """SMPL-X body parameters of one frame (SMPL-X's Y-up model frame, radians, metres)."""

    global_orient: NDArray[np.float64]        # (3,) axis-angle
    body_pose: NDArray[np.float64]            # (21, 3) axis-angle, SMPL-X joints 1..21
    transl: NDArray[np.float64]               # (3,) metres
    betas: NDArray[np.float64] | None = None  # (n,)


def smplx_params_from_arrays(arrays: Mapping[str, object], src: str = "SMPL-X parameters") -> SMPLXParams:
    """Validate SMPL-X arrays; a leading frame axis (e.g. ``(1, 63)``) is accepted and frame 0 is used."""
    def get(key: str, size: int, required: bool = True) -> NDArray[np.float64] | None:
        if key not in arrays:
            if required:
                raise InputError(src, f"missing {key!r} (need global_orient, body_pose, transl; betas optional)")
            return None
        try:
            a = np.asarray(arrays[key], dtype=float)
        except (TypeError, ValueError):
            raise InputError(src, f"{key} is not numeric") from None
        if a.size % size or a.size == 0:
            raise InputError(src, f"{key} must hold {size} values per frame, got shape {a.shape}")
        a = a.reshape(-1, size)[0]
        if not np.all(np.isfinite(a)):
            raise InputError(src, f"{key} contains NaN or infinite values")
        return a

    betas = None
    if "betas" in arrays:
        b = np.asarray(arrays["betas"], dtype=float)
        betas = b.reshape(-1) if b.ndim <= 1 else b.reshape(b.shape[0], -1)[0]
        if not np.all(np.isfinite(betas)):
            raise InputError(src, "betas contains NaN or infinite values")
    return SMPLXParams(get("global_orient", 3), get("body_pose", 63).reshape(21, 3), get("transl", 3), betas)


def read_smplx_params(path: str | os.PathLike[str]) -> SMPLXParams:
    """Read SMPL-X parameters from ``.npz`` (keys ``global_orient``, ``body_pose``, ``transl``, ``betas``)
    or ``.json`` (same keys, nested lists)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(p, "SMPL-X parameter file not found")
    if p.suffix.lower() == ".json":
        data = _read_json(p, "SMPL-X parameter")
        if not isinstance(data, dict):
            raise InputError(p, "expected a JSON object with global_orient, body_pose, transl")
        return smplx_params_from_arrays(data, str(p))
    try:
        with np.load(p, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as exc:
        raise InputError(p, f"not a readable .npz ({' '.join(str(exc).split())})") from None
    return smplx_params_from_arrays(arrays, str(p))


# ================================================================================================
# Avatars and scene models
# ================================================================================================

def rescale_avatar(avatar: RiggedAvatar, s: float) -> RiggedAvatar:
    """``avatar`` uniformly scaled by ``s`` about its floor origin.

    The mannequin is rebuilt (at height ``s`` times its own, or with bone lengths times ``s``), so its
    mesh resolution stays consistent; any other avatar has its joints and vertices scaled.
    """
    if abs(s - 1.0) < 1e-12:
        return avatar
    if avatar.name == "mannequin":
        from anchorhoi_sim.avatar.mannequin import mannequin

        bones = avatar.source.get("bone_lengths")
        if bones:
            return mannequin(bone_lengths={k: v * s for k, v in bones.items()})
        return mannequin(height=NOMINAL_HEIGHT * float(avatar.source.get("size_factor", 1.0)) * s)
    return replace(avatar, joints=avatar.joints * s, vertices=avatar.vertices * s,
                   rest_offset=avatar.rest_offset * s, source={**avatar.source, "uniform_scale": float(s)})


def build_scene_model(avatar: RiggedAvatar, asset, object_pose=None) -> mujoco.MjModel:
    """The scene ``MjModel`` (human + object + floor) built exactly as ``write_scene`` builds it."""
    from anchorhoi_sim.model.scene import write_scene

    with tempfile.TemporaryDirectory(prefix="anchorhoi_compose_") as tmp:
        info = write_scene(avatar, asset, Path(tmp) / "scene", object_pose=object_pose)
        return mujoco.MjModel.from_xml_path(str(info.scene_xml))


# ================================================================================================
# The kinematic fitter
# ================================================================================================

def _skew(w: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def right_jacobian_so3(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(3, 3)`` right Jacobian of ``exp``: ``exp(w + dw) ~ exp(w) exp(Jr(w) dw)``."""
    th = float(np.linalg.norm(w))
    K = _skew(w)
    if th < 1e-6:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    return np.eye(3) - (1 - math.cos(th)) / th ** 2 * K + (th - math.sin(th)) / th ** 3 * K @ K


@dataclass
class _Layout:
    """Index bookkeeping of the human in a scene model."""

    body_ids: NDArray[np.int_]          # (22,) avatar joint order
    hinge_qadr: NDArray[np.int_]        # (63,)
    hinge_dadr: NDArray[np.int_]        # (63,)
    lo: NDArray[np.float64]             # (63,)
    hi: NDArray[np.float64]
    hinge_names: tuple[str, ...]
    capsule_geoms: NDArray[np.int_]       # human collision geoms (capsules / boxes)
    object_geoms: NDArray[np.int_]
    floor_geom: int


def _layout(model: mujoco.MjModel, joint_names: Sequence[str]) -> _Layout:
    body_ids = np.array([model.body(n).id for n in joint_names])
    human = set(body_ids.tolist())
    hinges = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
              and model.jnt_bodyid[j] in human]
    caps = [g for g in range(model.ngeom) if model.geom_bodyid[g] in human
            and (model.geom_contype[g] != 0 or model.geom_conaffinity[g] != 0)]
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    hulls = [g for g in range(model.ngeom) if model.geom_bodyid[g] == obj and model.geom_contype[g] != 0]
    return _Layout(body_ids, model.jnt_qposadr[hinges].copy(), model.jnt_dofadr[hinges].copy(),
                   model.jnt_range[hinges, 0].copy(), model.jnt_range[hinges, 1].copy(),
                   tuple(model.joint(j).name for j in hinges), np.array(caps), np.array(hulls),
                   mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor"))


class PoseFitter:
    """Least-squares fit of the human part of a scene model's qpos.

    Parameters ``x = [s?] + t (3) + w (3) + q (63)``: optional scale, root translation, root
    rotation vector (``R = R_ref exp(w)``), hinge angles. Residual terms are appended with the
    ``add_*`` methods and :meth:`solve` runs Levenberg–Marquardt.
    """

    def __init__(self, model: mujoco.MjModel, qpos: NDArray[np.float64], joint_names: Sequence[str],
                 fit_scale: bool = False, scale: float = 1.0) -> None:
        self.m = model
        self.d = mujoco.MjData(model)
        self.L = _layout(model, joint_names)
        self.qpos = np.asarray(qpos, dtype=float).copy()
        self.fit_scale = fit_scale
        self.R_ref = quat_to_mat(self.qpos[3:7])
        self.scale = float(scale)
        self.terms: list = []
        self.nx = (1 if fit_scale else 0) + 6 + len(self.L.hinge_qadr)
        self._jacp = np.zeros((3, model.nv))
        self._cache_key: bytes | None = None
        self._cache: tuple[NDArray, NDArray] | None = None
        self.iterations = 0

    # -- parameters ------------------------------------------------------------------------------
    @property
    def _o(self) -> int:
        return 1 if self.fit_scale else 0

    def x0(self) -> NDArray[np.float64]:
        x = np.zeros(self.nx)
        if self.fit_scale:
            x[0] = self.scale
        x[self._o:self._o + 3] = self.qpos[:3] * (self.scale if self.fit_scale else 1.0)
        x[self._o + 6:] = self.qpos[self.L.hinge_qadr]
        return x

    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        lo, hi = np.full(self.nx, -50.0), np.full(self.nx, 50.0)
        o = self._o
        if self.fit_scale:
            lo[0], hi[0] = 0.5, 1.5
        lo[o + 3:o + 6], hi[o + 3:o + 6] = -2 * np.pi, 2 * np.pi
        lo[o + 6:], hi[o + 6:] = self.L.lo, self.L.hi
        return lo, hi

    def s_of(self, x: NDArray[np.float64]) -> float:
        return float(x[0]) if self.fit_scale else 1.0

    def apply(self, x: NDArray[np.float64]) -> None:
        """Set ``data`` from ``x`` and run kinematics (positions in the base model scale)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        o, s = self._o, self.s_of(x)
        q = self.qpos.copy()
        q[:3] = x[o:o + 3] / s
        q[3:7] = mat_to_quat(self.R_ref @ Rotation.from_rotvec(x[o + 3:o + 6]).as_matrix())
        q[self.L.hinge_qadr] = x[o + 6:]
        self.d.qpos[:] = q
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_comPos(self.m, self.d)

    def qpos_of(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Full qpos for ``x`` with the root translation in world metres (scale applied)."""
        self.apply(x)
        q = self.d.qpos.copy()
        q[:3] = np.asarray(x).reshape(-1)[self._o:self._o + 3]
        return q

    def recenter(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Fold the root rotation vector into ``R_ref`` (keeps ``w`` small); returns the new ``x``."""
        x = np.asarray(x, dtype=float).reshape(-1).copy()
        o = self._o
        self.R_ref = self.R_ref @ Rotation.from_rotvec(x[o + 3:o + 6]).as_matrix()
        x[o + 3:o + 6] = 0.0
        self.qpos = self.qpos_of(x)
        if self.fit_scale:
            self.qpos[:3] = x[o:o + 3] / x[0]
            self.scale = float(x[0])
        return x

    # -- point Jacobians -------------------------------------------------------------------------
    def point(self, body: int, p_base: NDArray[np.float64], x: NDArray[np.float64], site: int | None = None
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World point ``(3,)`` (scaled) and its Jacobian ``(3, nx)`` for a point rigidly attached to
        ``body`` at base-model world position ``p_base`` (after :meth:`apply`); for a site give its id
        (``mj_jacSite``), else ``mj_jac`` at the point."""
        o, s = self._o, self.s_of(x)
        if site is not None:
            mujoco.mj_jacSite(self.m, self.d, self._jacp, None, site)
        else:
            mujoco.mj_jac(self.m, self.d, self._jacp, None, p_base, body)
        J = np.zeros((3, self.nx))
        t_base = np.asarray(x).reshape(-1)[o:o + 3] / s
        if self.fit_scale:
            J[:, 0] = p_base - t_base
        J[:, o:o + 3] = self._jacp[:, 0:3]
        J[:, o + 3:o + 6] = s * self._jacp[:, 3:6] @ right_jacobian_so3(np.asarray(x).reshape(-1)[o + 3:o + 6])
        J[:, o + 6:] = s * self._jacp[:, self.L.hinge_dadr]
        return s * p_base, J

    # -- residual terms --------------------------------------------------------------------------
    def add_point_targets(self, targets: NDArray[np.float64], weights: NDArray[np.float64], *,
                          bodies: NDArray[np.int_] | None = None, sites: NDArray[np.int_] | None = None,
                          sigma: float | None = None) -> None:
        """3D targets ``(K, 3)`` (m) for body origins (``bodies``) or sites (``sites``), weighted
        ``(K,)``; quadratic, or Geman–McClure with scale ``sigma`` (m)."""
        if (bodies is None) == (sites is None):
            raise ValueError("give either bodies or sites")
        self.terms.append(("points", bodies, sites, np.asarray(targets, float), np.sqrt(weights), sigma))

    def add_reprojection(self, site_ids: NDArray[np.int_], cameras: Sequence, uv: NDArray[np.float64],
                         weights: NDArray[np.float64], sigma_px: float = REPROJ_SIGMA_PX) -> None:
        """2D keypoints: ``uv`` ``(V, K, 2)`` undistorted pixels, ``weights`` ``(V, K)`` (0 = unused)."""
        self.terms.append(("reproj", site_ids, list(cameras), np.asarray(uv, float), np.asarray(weights, float),
                           sigma_px))

    def add_prior(self, weight: float, center: NDArray[np.float64] | None = None) -> None:
        c = np.zeros(len(self.L.hinge_qadr)) if center is None else np.asarray(center, float)
        self.terms.append(("prior", weight, c))

    def add_penetration(self, weight: float, margin: float = PENETRATION_MARGIN, floor: bool = True) -> None:
        """Residual ``weight * (d - margin)`` for each capsule / hull (and floor) pair with ``d < margin``."""
        if self.fit_scale:
            raise ValueError("penetration terms need a fixed scale (the object does not scale with the human)")
        pairs = [(int(g), int(h)) for g in self.L.capsule_geoms for h in self.L.object_geoms]
        if floor and self.L.floor_geom >= 0:
            pairs += [(int(g), self.L.floor_geom) for g in self.L.capsule_geoms]
        self.terms.append(("pen", pairs, weight, margin))

    def _eval_term(self, term, x) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        kind = term[0]
        nx = self.nx
        if kind == "points":
            _, bodies, sites, targets, sw, sigma = term
            r, J = np.zeros(3 * len(targets)), np.zeros((3 * len(targets), nx))
            for k in range(len(targets)):
                if sites is None:
                    p, Jp = self.point(int(bodies[k]), self.d.xpos[bodies[k]].copy(), x)
                else:
                    sid = int(sites[k])
                    p, Jp = self.point(int(self.m.site_bodyid[sid]), self.d.site_xpos[sid].copy(), x, site=sid)
                e = p - targets[k]
                if sigma is None:
                    r[3 * k:3 * k + 3], J[3 * k:3 * k + 3] = sw[k] * e, sw[k] * Jp
                else:
                    rr, dr = _gm_residual(e, sigma)
                    r[3 * k:3 * k + 3], J[3 * k:3 * k + 3] = sw[k] * rr, sw[k] * dr @ Jp
            return r, J
        if kind == "reproj":
            _, sites, cams, uv, w, sigma = term
            obs = np.argwhere(w > 0)
            r, J = np.zeros(2 * len(obs)), np.zeros((2 * len(obs), nx))
            pts: dict[int, tuple[NDArray, NDArray]] = {}
            for n, (v, k) in enumerate(obs):
                if k not in pts:
                    sid = int(sites[k])
                    pts[k] = self.point(int(self.m.site_bodyid[sid]), self.d.site_xpos[sid].copy(), x, site=sid)
                p, Jp = pts[k]
                cam = cams[v]
                pc = cam.R @ p + cam.t
                if pc[2] < 1e-3:
                    continue     # behind the camera: no information
                K = cam.K
                u = K[0, 0] * pc[0] / pc[2] + K[0, 1] * pc[1] / pc[2] + K[0, 2]
                vv = K[1, 1] * pc[1] / pc[2] + K[1, 2]
                z = pc[2]
                dproj = np.array([[K[0, 0] / z, K[0, 1] / z, -(K[0, 0] * pc[0] + K[0, 1] * pc[1]) / z ** 2],
                                  [0.0, K[1, 1] / z, -K[1, 1] * pc[1] / z ** 2]])
                e = np.array([u, vv]) - uv[v, k]
                rr, dr = _gm_residual(e, sigma)
                sw = math.sqrt(w[v, k])
                r[2 * n:2 * n + 2] = sw * rr
                J[2 * n:2 * n + 2] = sw * dr @ dproj @ cam.R @ Jp
            return r, J
        if kind == "prior":
            _, weight, c = term
            rng = self.L.hi - self.L.lo
            q = np.asarray(x).reshape(-1)[self._o + 6:]
            J = np.zeros((len(q), nx))
            J[:, self._o + 6:] = np.diag(weight / rng)
            return weight * (q - c) / rng, J
        if kind == "pen":
            _, pairs, weight, margin = term
            r, J = np.zeros(len(pairs)), np.zeros((len(pairs), nx))
            ft = np.zeros(6)
            for n, (g1, g2) in enumerate(pairs):
                dist = mujoco.mj_geomDistance(self.m, self.d, g1, g2, DISTANCE_CUTOFF, ft)
                if dist >= margin:
                    continue
                vec = ft[3:] - ft[:3]
                norm = float(np.linalg.norm(vec))
                r[n] = weight * (dist - margin)
                if norm < 1e-9:
                    continue
                nrm = vec / norm * (1.0 if dist >= 0 else -1.0)   # d(dist)/d(p2 - p1)
                _, Jp = self.point(int(self.m.geom_bodyid[g1]), ft[:3].copy(), x)
                J[n] = -weight * nrm @ Jp                       # the object and floor are fixed
            return r, J
        raise AssertionError(kind)

    def evaluate(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Stacked residual ``(m,)`` and Jacobian ``(m, nx)`` at ``x``."""
        x = np.asarray(x, dtype=float).reshape(-1)
        key = x.tobytes()
        if key == self._cache_key and self._cache is not None:
            return self._cache
        self.apply(x)
        parts = [self._eval_term(t, x) for t in self.terms]
        r = np.concatenate([p[0] for p in parts])
        J = np.vstack([p[1] for p in parts])
        self._cache_key, self._cache = key, (r, J)
        return r, J

    def solve(self, max_iter: int = MAX_ITER) -> NDArray[np.float64]:
        """Run LM from the current state; returns the solution ``x`` (also stored in the state)."""
        x0 = self.x0()
        lo, hi = self.bounds()
        x0 = np.clip(x0, lo, hi)
        x, trace = mujoco.minimize.least_squares(
            x0, lambda x: self.evaluate(x)[0].reshape(-1, 1), bounds=(lo, hi),
            jacobian=lambda x, r: self.evaluate(x)[1], max_iter=max_iter, verbose=0, x_scale="jac",
            xtol=1e-10, gtol=1e-10)
        self.iterations += len(trace)
        return self.recenter(np.asarray(x).reshape(-1))

    def clear_terms(self) -> None:
        self.terms = []
        self._cache_key = None


def _gm_residual(e: NDArray[np.float64], sigma: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Geman–McClure as a residual: ``r = sigma e / sqrt(|e|^2 + sigma^2)`` (``|r|^2 = sigma^2 rho``)
    and ``dr/de``."""
    s2 = float(e @ e) + sigma * sigma
    a = sigma / math.sqrt(s2)
    return a * e, a * (np.eye(len(e)) - np.outer(e, e) / s2)


# ================================================================================================
# Measurements
# ================================================================================================

def penetration_depths(model: mujoco.MjModel, qpos: NDArray[np.float64], joint_names: Sequence[str]
                       ) -> tuple[float, float]:
    """Deepest human-capsule penetration (m, >= 0) into the object hulls and into the floor."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    L = _layout(model, joint_names)
    ft = np.zeros(6)
    obj = max([0.0] + [-mujoco.mj_geomDistance(model, d, int(g), int(h), DISTANCE_CUTOFF, ft)
                       for g in L.capsule_geoms for h in L.object_geoms])
    flo = max([0.0] + [-mujoco.mj_geomDistance(model, d, int(g), L.floor_geom, DISTANCE_CUTOFF, ft)
                       for g in L.capsule_geoms]) if L.floor_geom >= 0 else 0.0
    return max(obj, 0.0), max(flo, 0.0)


def project_keypoints(model: mujoco.MjModel, qpos: NDArray[np.float64], cameras: Sequence, fmt: str = "COCO18"
                      ) -> NDArray[np.float64]:
    """Pixels ``(V, K, 2)`` of the model's ``kp_*`` sites of OpenPose format ``fmt`` at ``qpos`` seen by
    each camera (with its distortion; NaN behind a camera)."""
    from anchorhoi_sim.keypoints.mapping import keypoint_names

    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    p = d.site_xpos[_site_ids(model, keypoint_names(fmt))]
    return np.stack([cam.project(p) for cam in cameras])


def body_positions(model: mujoco.MjModel, qpos: NDArray[np.float64], names: Sequence[str]) -> NDArray[np.float64]:
    """World positions ``(J, 3)`` of the named bodies at ``qpos``."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    return np.array([d.xpos[model.body(n).id] for n in names])


# ================================================================================================
# Geometry helpers (pure)
# ================================================================================================

def umeyama(src: NDArray[np.float64], dst: NDArray[np.float64], weights: NDArray[np.float64] | None = None,
            with_scale: bool = True) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Similarity ``dst ~ s R src + t`` (weighted least squares); returns ``(s, R (3,3), t (3,))``."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    A, B = src - mu_s, dst - mu_d
    H = (A * w[:, None]).T @ B
    U, S, Vt = np.linalg.svd(H)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ D @ U.T
    s = float(np.trace(np.diag(S) @ D) / (w @ np.sum(A * A, axis=1))) if with_scale else 1.0
    return s, R, mu_d - s * R @ mu_s


def triangulate(cameras: Sequence, uv: NDArray[np.float64], conf: NDArray[np.float64]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Confidence-weighted DLT triangulation of ``uv`` ``(V, K, 2)`` undistorted pixels.

    Returns points ``(K, 3)`` (NaN where fewer than two views see the keypoint) and the mean
    confidence ``(K,)`` of the views used.
    """
    V, K = conf.shape
    X = np.full((K, 3), np.nan)
    c = np.zeros(K)
    for k in range(K):
        rows = []
        seen = [v for v in range(V) if conf[v, k] >= MIN_CONFIDENCE]
        if len(seen) < 2:
            continue
        for v in seen:
            cam = cameras[v]
            P = np.hstack([cam.R, cam.t[:, None]])
            xn = np.linalg.solve(cam.K, np.array([uv[v, k, 0], uv[v, k, 1], 1.0]))
            rows += [conf[v, k] * (xn[0] * P[2] - P[0]), conf[v, k] * (xn[1] * P[2] - P[1])]
        _, _, Vt = np.linalg.svd(np.array(rows))
        h = Vt[-1]
        if abs(h[3]) < 1e-12:
            continue
        X[k] = h[:3] / h[3]
        c[k] = float(np.mean(conf[seen, k]))
    return X, c


def undistort_pixels(camera, uv: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixels ``(N, 2)`` of ``camera`` without lens distortion (ideal pinhole with the same ``K``)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    if not np.any(camera.dist):
        return uv.copy()
    import cv2

    K = np.array(camera.K)
    skew = K[0, 1]
    K0 = K.copy()
    K0[0, 1] = 0.0
    pts = uv.copy()
    pts[:, 0] -= skew * (pts[:, 1] - K[1, 2]) / K[1, 1]
    out = cv2.undistortPoints(pts.reshape(-1, 1, 2), K0, np.asarray(camera.dist), P=K0).reshape(-1, 2)
    out[:, 0] += skew * (out[:, 1] - K[1, 2]) / K[1, 1]
    return out


# ================================================================================================
# Result
# ================================================================================================

@dataclass(frozen=True)
class ComposeResult:
    """A composed frame 0.

    Attributes:
        avatar: the fitted avatar (rebuilt at the fitted scale).
        human_qpos: ``(7 + 63,)`` root position (m), root quaternion w,x,y,z, hinge angles (rad).
        object_pose: ``(position (3,), quaternion w,x,y,z (4,))``.
        scale: fitted scale relative to the input avatar (1 when not fitted).
        metrics: fit summary (errors in px / mm, penetration in mm, iterations).
    """

    avatar: RiggedAvatar
    human_qpos: NDArray[np.float64]
    object_pose: tuple[NDArray[np.float64], NDArray[np.float64]]
    scale: float
    metrics: dict = field(default_factory=dict)

    @property
    def height(self) -> float:
        """Standing height of the fitted avatar, metres."""
        return self.avatar.height

    @property
    def qpos(self) -> NDArray[np.float64]:
        """The full scene qpos ``(77,)`` of the static keyframe."""
        return np.concatenate([self.human_qpos, self.object_pose[0], self.object_pose[1]])


# ================================================================================================
# Object placement
# ================================================================================================

def place_object_from_contacts(model: mujoco.MjModel, qpos: NDArray[np.float64], contacts
                               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Object pose from contact keypoints: Kabsch of the object contact points (and, for stability, the
    object normals against the reversed human normals) to the human contact points moved to the world
    by ``qpos`` and offset by each pair's ``signed_gap`` along the human normal."""
    pairs = contacts.pairs
    if len(pairs) < 1:
        raise InputError("contacts", "has no contact pairs; cannot place the object from it")
    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    ph, nh, po, no = [], [], [], []
    for p in pairs:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, p.body)
        if bid < 0:
            raise InputError("contacts", f"names body {p.body!r}, which the scene does not have")
        R = d.xmat[bid].reshape(3, 3)
        n = R @ p.human_normal
        # The object point sat signed_gap along the (antiparallel) normal from the human point.
        ph.append(R @ p.human_point + d.xpos[bid] + p.signed_gap * n)
        nh.append(n)
        po.append(p.object_point)
        no.append(p.object_normal)
    ph, nh, po, no = map(np.asarray, (ph, nh, po, no))
    c_h, c_o = ph.mean(0), po.mean(0)
    spread = float(np.sqrt(np.mean(np.sum((po - c_o) ** 2, axis=1))))
    lam = max(spread, 0.02) ** 2       # normals count like points at the contact patch's own scale
    H = (po - c_o).T @ (ph - c_h) + lam * no.T @ (-nh)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    t = c_h - R @ c_o
    return t, mat_to_quat(R)


def _object_pairs_penetration(model: mujoco.MjModel, d: mujoco.MjData, L: _Layout
                              ) -> tuple[float, list[NDArray[np.float64]], list[float]]:
    """Deepest penetration (m) of the object hulls into the human / floor, and the linear constraints
    ``row . delta >= rhs`` on an object translation ``delta`` that bring every close pair to the margin."""
    ft = np.zeros(6)
    deepest, rows, rhs = 0.0, [], []
    for h in L.object_geoms:
        for g in list(L.capsule_geoms) + ([L.floor_geom] if L.floor_geom >= 0 else []):
            dist = mujoco.mj_geomDistance(model, d, int(h), int(g), DISTANCE_CUTOFF, ft)
            deepest = max(deepest, -dist)
            if dist >= PENETRATION_MARGIN:
                continue
            vec = ft[3:] - ft[:3]
            nrm = float(np.linalg.norm(vec))
            if nrm < 1e-9:
                continue
            n = vec / nrm * (1.0 if dist >= 0 else -1.0)     # d(dist)/d(p_other - p_object)
            rows.append(-n)                                   # moving the object by delta: d += -n . delta
            rhs.append(PENETRATION_MARGIN - dist)
    return deepest, rows, rhs


def push_object_out(model: mujoco.MjModel, qpos: NDArray[np.float64], joint_names: Sequence[str],
                    max_rounds: int = 20) -> NDArray[np.float64]:
    """Translate the object (qpos ``[-7:-4]``) out of the human's collision geoms and the floor.

    Each round takes the least-squares translation that brings the penetrating pairs to the margin
    along their normals (at most as long as the deepest penetration) and keeps it only if the deepest
    penetration shrinks; opposing contacts (a box squeezed between two hands) stop the push and are
    left to the human refit. Returns the new qpos.
    """
    q = np.asarray(qpos, dtype=float).copy()
    d = mujoco.MjData(model)
    L = _layout(model, joint_names)

    def measure(qq):
        d.qpos[:] = qq
        mujoco.mj_kinematics(model, d)
        return _object_pairs_penetration(model, d, L)

    deepest, rows, rhs = measure(q)
    for _ in range(max_rounds):
        if not rows or deepest <= PENETRATION_TOL:
            break
        delta, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
        length = float(np.linalg.norm(delta))
        cap = max(rhs) + 1e-4
        if not np.isfinite(length) or length < 1e-6:
            break
        if length > cap:
            delta *= cap / length
        trial = q.copy()
        trial[-7:-4] += delta
        new_deepest, new_rows, new_rhs = measure(trial)
        if new_deepest >= deepest - 1e-5:
            break
        q, deepest, rows, rhs = trial, new_deepest, new_rows, new_rhs
    return q


def object_in_front(avatar: RiggedAvatar, model: mujoco.MjModel, qpos: NDArray[np.float64], asset
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Upright object standing on the floor in front of the posed human (along its facing), clear of it."""
    from anchorhoi_sim.contacts import posed_human_surface

    d = mujoco.MjData(model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(model, d)
    verts, _ = posed_human_surface(model, d, avatar)
    fwd = quat_to_mat(qpos[3:7])[:, 0]
    fwd = np.array([fwd[0], fwd[1], 0.0])
    fwd = fwd / np.linalg.norm(fwd) if np.linalg.norm(fwd) > 1e-6 else np.array([1.0, 0, 0])
    yaw = math.atan2(fwd[1], fwd[0])
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    lo, hi = asset.mesh.bounds
    root = qpos[:3]
    reach = float(np.max((verts - root) @ fwd))
    center = 0.5 * (lo + hi)
    pos = root + fwd * (reach + FRONT_GAP - lo[0]) - quat_to_mat(quat) @ np.array([0.0, center[1], 0.0])
    pos[2] = -lo[2]
    return pos, quat


# ================================================================================================
# Pipelines
# ================================================================================================

def _site_ids(model: mujoco.MjModel, names: Sequence[str]) -> NDArray[np.int_]:
    from anchorhoi_sim.keypoints.mapping import site_prefix

    ids = []
    for n in names:
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_prefix() + n)
        if sid < 0:
            raise InputError("scene", f"has no keypoint site {site_prefix() + n!r}")
        ids.append(sid)
    return np.array(ids)


def _finish(avatar: RiggedAvatar, asset, qpos_h: NDArray[np.float64], object_pose, contacts,
            add_data_terms, pen_weight: float, prior_weight: float, metrics: dict, bar,
            model: mujoco.MjModel | None = None) -> tuple:
    """Shared tail: place the object, refit with penetration. ``model`` is the scene model of
    ``avatar`` (built here when not given)."""
    if model is None:
        model = build_scene_model(avatar, asset, object_pose)
    names = avatar.joint_names
    qfull = np.concatenate([qpos_h, model.key_qpos[0][-7:]])
    if object_pose is None:
        if contacts is not None:
            pos, quat = place_object_from_contacts(model, qfull, contacts)
            metrics["object_pose_from"] = "from contacts"
            qfull[-7:] = np.concatenate([pos, quat])
            metrics["penetration_placed_mm"] = 1000 * penetration_depths(model, qfull, names)[0]
            qfull = push_object_out(model, qfull, names)
        else:
            pos, quat = object_in_front(avatar, model, qfull, asset)
            metrics["object_pose_from"] = "in front of the human"
            qfull[-7:] = np.concatenate([pos, quat])
    else:
        metrics["object_pose_from"] = "given"
    bar.update(1)
    pen_obj, pen_floor = penetration_depths(model, qfull, names)
    metrics["penetration_before_mm"] = {"object": 1000 * pen_obj, "floor": 1000 * pen_floor}
    fitter = PoseFitter(model, qfull, names)
    rounds = 0
    w = pen_weight
    while max(pen_obj, pen_floor) > PENETRATION_TOL and rounds < PENETRATION_ROUNDS:
        fitter.clear_terms()
        add_data_terms(fitter)
        fitter.add_prior(prior_weight)
        fitter.add_penetration(w)
        x = fitter.solve()
        qfull = fitter.qpos_of(x)
        pen_obj, pen_floor = penetration_depths(model, qfull, names)
        w *= PENETRATION_GROWTH
        rounds += 1
    bar.update(1)
    metrics["penetration_rounds"] = rounds
    metrics["penetration_mm"] = {"object": 1000 * pen_obj, "floor": 1000 * pen_floor}
    metrics["iterations"] = metrics.get("iterations", 0) + fitter.iterations
    return model, qfull


def compose_from_views(views: Sequence, cameras: Sequence, asset, *, avatar: RiggedAvatar | None = None,
                       fit_scale: bool = True, object_pose=None, contacts=None, frame: int = 0,
                       progress: bool = False) -> ComposeResult:
    """Case (a): fit to multi-view 2D keypoints (seed eq. 1).

    Args:
        views: one :class:`~anchorhoi_sim.keypoints.KeypointSequence` per camera (``frame`` is used).
        cameras: the matching :class:`~anchorhoi_sim.keypoints.PinholeCamera` objects.
        asset: the ``ObjectAsset``.
        avatar: the avatar to scale and pose (default: the 1.75 m mannequin).
        fit_scale: fit a uniform scale (the avatar is rebuilt at the fitted size).
        object_pose: ``(position, quaternion wxyz)``; default from ``contacts`` or in front.
    """
    from anchorhoi_sim.keypoints.mapping import keypoint_names

    if len(views) != len(cameras) or len(views) < 1:
        raise InputError("--views", f"need one camera per view (got {len(views)} views, {len(cameras)} cameras)")
    fmt = views[0].format
    if any(v.format != fmt for v in views):
        raise InputError("--views", "all views must use the same OpenPose format")
    for i, v in enumerate(views):
        if not 0 <= frame < v.xy.shape[0]:
            raise InputError(f"view {i}", f"has {v.xy.shape[0]} frames, frame {frame} requested")
    names = keypoint_names(fmt)
    uv = np.stack([undistort_pixels(c, v.xy[frame]) for v, c in zip(views, cameras)])
    conf = np.stack([np.where(v.conf[frame] >= MIN_CONFIDENCE, v.conf[frame], 0.0) for v in views])
    if avatar is None:
        from anchorhoi_sim.avatar.mannequin import mannequin

        avatar = mannequin()
    bar = tqdm(total=5, desc="compose (views)", disable=not progress, leave=False)
    metrics: dict = {"mode": "views", "views": len(views), "format": fmt,
                     "observed_keypoints": int((conf > 0).sum())}

    X, cX = triangulate(cameras, uv, conf)
    ok = np.isfinite(X[:, 0])
    if ok.sum() < 4:
        raise InputError("--views", f"only {int(ok.sum())} keypoints are seen (confidence >= {MIN_CONFIDENCE}) "
                                    "in two or more views; need at least 4")
    base = build_scene_model(avatar, asset)
    q0 = base.key_qpos[0].copy()
    sites = _site_ids(base, names)
    d0 = mujoco.MjData(base)
    d0.qpos[:] = q0
    mujoco.mj_kinematics(base, d0)
    rest = d0.site_xpos[sites] - q0[:3]
    torso = np.array([ok[i] and n in TORSO_KEYPOINTS for i, n in enumerate(names)])
    use = torso if torso.sum() >= 3 else ok
    s0, R0, t0 = umeyama(rest[use], X[use], cX[use], with_scale=fit_scale)
    s0 = float(np.clip(s0, 0.55, 1.45))
    q0[:3] = t0 / s0
    q0[3:7] = mat_to_quat(R0)
    fitter = PoseFitter(base, q0, avatar.joint_names, fit_scale=fit_scale, scale=s0)
    bar.update(1)

    # Stage 1: 3D sites to triangulated keypoints (robust), then stage 2: robust reprojection.
    fitter.add_point_targets(X[ok], cX[ok], sites=sites[ok], sigma=TRIANGULATED_SIGMA_M)
    fitter.add_prior(PRIOR_WEIGHT_M)
    fitter.solve()
    fitter.clear_terms()
    fitter.add_reprojection(sites, cameras, uv, conf)
    fitter.add_prior(PRIOR_WEIGHT_PX)
    x = fitter.solve()
    bar.update(1)
    s = fitter.s_of(x)
    q_h = fitter.qpos_of(x)[:70]
    metrics["iterations"] = fitter.iterations
    fitted = rescale_avatar(avatar, s) if fit_scale else avatar

    def data_terms(f: PoseFitter) -> None:
        f.add_reprojection(_site_ids(f.m, names), cameras, uv, conf)

    model, qfull = _finish(fitted, asset, q_h, object_pose, contacts, data_terms,
                           PENETRATION_WEIGHT_PX, PRIOR_WEIGHT_PX, metrics, bar)
    # Report the reprojection error of the final pose.
    d = mujoco.MjData(model)
    d.qpos[:] = qfull
    mujoco.mj_kinematics(model, d)
    p = d.site_xpos[_site_ids(model, names)]
    errs = [np.linalg.norm(cameras[v].project_undistorted(p[k:k + 1])[0] - uv[v, k])
            for v in range(len(views)) for k in range(len(names)) if conf[v, k] > 0]
    metrics.update(scale=s, height_m=fitted.height, reprojection_px_mean=float(np.mean(errs)),
                   reprojection_px_median=float(np.median(errs)))
    bar.update(1)
    bar.close()
    return ComposeResult(fitted, qfull[:70], (qfull[-7:-4], qfull[-4:]), s, metrics)


def compose_from_joints(joints3d: Mapping[str, ArrayLike], asset, *, object_pose=None,
                        avatar: RiggedAvatar | None = None, contacts=None, progress: bool = False) -> ComposeResult:
    """Case (b): IK of the avatar's bodies to 3D joints by SMPL-X name (m, Z-up world).

    The default avatar is the mannequin with bone lengths from ``joints3d``.
    """
    j3d = {n: np.asarray(v, dtype=float) for n, v in joints3d.items() if n in BODY_JOINT_NAMES}
    if "pelvis" not in j3d:
        raise InputError("joints3d", "needs the pelvis")
    if avatar is None:
        from anchorhoi_sim.avatar.mannequin import mannequin

        avatar = mannequin(skeleton=j3d)
    bar = tqdm(total=4, desc="compose (joints)", disable=not progress, leave=False)
    names = [n for n in avatar.joint_names if n in j3d]
    targets = np.array([j3d[n] for n in names])
    metrics: dict = {"mode": "joints3d", "joints": len(names)}
    base = build_scene_model(avatar, asset, object_pose)
    q0 = base.key_qpos[0].copy()
    rest = np.array([avatar.joints[avatar.joint_index(n)] - avatar.joints[0] for n in names])
    torso = [i for i, n in enumerate(names) if n in ("pelvis", "left_hip", "right_hip", "spine1", "spine2",
                                                     "spine3", "left_collar", "right_collar", "neck")]
    use = torso if len(torso) >= 3 else list(range(len(names)))
    _, R0, t0 = umeyama(rest[use], targets[use], with_scale=False)
    q0[:3] = t0
    q0[3:7] = mat_to_quat(R0)
    fitter = PoseFitter(base, q0, avatar.joint_names)
    bodies = np.array([base.body(n).id for n in names])
    fitter.add_point_targets(targets, np.ones(len(names)), bodies=bodies)
    fitter.add_prior(PRIOR_WEIGHT_M)
    x = fitter.solve()
    q_h = fitter.qpos_of(x)[:70]
    metrics["iterations"] = fitter.iterations
    metrics["joint_error_before_penetration_mm"] = float(
        1000 * np.mean(np.linalg.norm(body_positions(base, fitter.qpos_of(x), names) - targets, axis=1)))
    bar.update(1)

    def data_terms(f: PoseFitter) -> None:
        f.add_point_targets(targets, np.ones(len(names)), bodies=np.array([f.m.body(n).id for n in names]))

    model, qfull = _finish(avatar, asset, q_h, object_pose, contacts, data_terms,
                           PENETRATION_WEIGHT_M, PRIOR_WEIGHT_M, metrics, bar, model=base)
    err = np.linalg.norm(body_positions(model, qfull, names) - targets, axis=1)
    metrics.update(joint_error_mm_mean=float(1000 * err.mean()), joint_error_mm_max=float(1000 * err.max()),
                   height_m=avatar.height, scale=1.0)
    bar.update(1)
    bar.close()
    return ComposeResult(avatar, qfull[:70], (qfull[-7:-4], qfull[-4:]), 1.0, metrics)


def smplx_to_local_rotations(params: SMPLXParams) -> NDArray[np.float64]:
    """``(22, 3, 3)`` Z-up local rotations of the 22 body joints (root = global orientation):
    ``R_zup = C R_yup C^T``."""
    aa = np.vstack([params.global_orient[None], params.body_pose])
    C = R_ZUP_FROM_YUP
    return C @ axis_angle_to_mat(aa) @ C.T


def hinge_angles_from_rotations(local: NDArray[np.float64], joint_names: Sequence[str]
                                ) -> tuple[dict[str, float], list[str]]:
    """Hinge angles ``{hinge name: rad}`` of local rotations ``(J, 3, 3)`` (joint 0 = root, skipped),
    clipped to the limits; also the names of the hinges that were clipped."""
    angles, clipped = {}, []
    for j, name in enumerate(joint_names):
        if j == 0:
            continue
        spec = JOINT_SPECS[name]
        e = matrix_to_euler(spec.order, local[j])
        for axis, a in zip(spec.order, e):
            lo, hi = spec.range_rad(axis)
            c = float(np.clip(a, lo, hi))
            if abs(c - a) > 1e-9:
                clipped.append(f"{name}_{axis}")
            angles[f"{name}_{axis}"] = c
    return angles, clipped


def compose_from_smplx(params: SMPLXParams, asset, avatar: RiggedAvatar, *, object_pose=None, contacts=None,
                       progress: bool = False) -> ComposeResult:
    """Case (c): SMPL-X parameters -> hinge angles (clipped to limits) -> refit toward the SMPL-X joint
    positions under the limits and without penetration. ``avatar`` should be the SMPL-X avatar built
    with the same betas (any avatar with the SMPL-X skeleton works; the pose is transferred)."""
    bar = tqdm(total=4, desc="compose (SMPL-X)", disable=not progress, leave=False)
    local = smplx_to_local_rotations(params)
    angles, clipped = hinge_angles_from_rotations(local, avatar.joint_names)
    root = avatar.joints[0] + R_ZUP_FROM_YUP @ params.transl
    _, targets = forward_kinematics(avatar.parents, avatar.joints, local, root - avatar.joints[0])
    model = build_scene_model(avatar, asset, object_pose)
    q = model.key_qpos[0].copy()
    q[:3] = root
    q[3:7] = mat_to_quat(local[0])
    for name, a in angles.items():
        q[model.jnt_qposadr[model.joint(name).id]] = a
    metrics: dict = {"mode": "smplx", "clipped_hinges": clipped}
    names = list(avatar.joint_names)
    fitter = PoseFitter(model, q, names)
    bodies = np.array([model.body(n).id for n in names])
    if clipped:
        fitter.add_point_targets(targets, np.ones(len(names)), bodies=bodies)
        fitter.add_prior(PRIOR_WEIGHT_M * 0.1)
        q = fitter.qpos_of(fitter.solve())
    metrics["iterations"] = fitter.iterations
    bar.update(1)

    def data_terms(f: PoseFitter) -> None:
        f.add_point_targets(targets, np.ones(len(names)), bodies=np.array([f.m.body(n).id for n in names]))

    model, qfull = _finish(avatar, asset, q[:70], object_pose, contacts, data_terms,
                           PENETRATION_WEIGHT_M, PRIOR_WEIGHT_M * 0.1, metrics, bar, model=model)
    err = np.linalg.norm(body_positions(model, qfull, names) - targets, axis=1)
    metrics.update(joint_error_mm_mean=float(1000 * err.mean()), joint_error_mm_max=float(1000 * err.max()),
                   height_m=avatar.height, scale=1.0)
    bar.update(1)
    bar.close()
    return ComposeResult(avatar, qfull[:70], (qfull[-7:-4], qfull[-4:]), 1.0, metrics)


# ================================================================================================
# Output
# ================================================================================================

def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
        return int(v)
    return v


def write_composed_scene(result: ComposeResult, asset, out: str | os.PathLike[str], *, camera=None,
                         density: float | None = 1000.0, total_mass: float | None = None,
                         overwrite: bool = False, provenance: dict | None = None):
    """Write a new scene directory whose ``static`` keyframe is the composed frame 0 (complete or
    absent). The manifest records the fit metrics and, for a mannequin, its bone lengths so later
    commands can rebuild the same avatar."""
    from anchorhoi_sim.model.scene import write_scene

    prov = {"compose": _jsonable(result.metrics)}
    bones = result.avatar.source.get("bone_lengths") if result.avatar.name == "mannequin" else None
    if bones:
        prov["avatar_bone_lengths"] = {k: float(v) for k, v in bones.items()}
    if provenance:
        prov.update(provenance)
    return write_scene(result.avatar, asset, out, camera=camera, density=density, total_mass=total_mass,
                       object_pose=result.object_pose, human_qpos=result.human_qpos, overwrite=overwrite,
                       provenance=prov)


def set_static_keyframe(scene_dir: str | os.PathLike[str], qpos: ArrayLike) -> Path:
    """Rewrite ``<key name="static" qpos=...>`` of an existing ``scene_dir/scene.xml`` in place
    (validated by loading the edited scene; written to a temporary file and renamed)."""
    scene_xml = Path(scene_dir) / "scene.xml"
    if not scene_xml.is_file():
        raise InputError(scene_dir, "is not a scene directory (no scene.xml)")
    q = np.asarray(qpos, dtype=float).reshape(-1)
    if not np.all(np.isfinite(q)):
        raise InputError(scene_xml, "the new keyframe qpos is not finite")
    tree = ET.parse(scene_xml)
    key = tree.getroot().find(f"./keyframe/key[@name='{STATIC_KEY}']")
    if key is None:
        raise InputError(scene_xml, f"has no keyframe {STATIC_KEY!r}")
    key.set("qpos", " ".join(f"{v:.9g}" for v in q))
    fd, tmp = tempfile.mkstemp(prefix=".scene.xml.partial-", suffix=".xml", dir=scene_xml.parent)
    os.close(fd)
    try:
        tree.write(tmp, encoding="unicode", xml_declaration=False)
        try:
            model = mujoco.MjModel.from_xml_path(tmp)
        except ValueError as exc:
            raise InputError(scene_xml, f"the edited keyframe does not load: {' '.join(str(exc).split())}") from None
        if model.nq != q.size:
            raise InputError(scene_xml, f"the scene has nq = {model.nq}, the keyframe has {q.size} values")
        os.replace(tmp, scene_xml)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return scene_xml


__all__ = [
    "StaticHOI", "SMPLXParams", "ComposeResult", "PoseFitter", "read_static_hoi", "static_hoi_from_dict",
    "read_smplx_params", "smplx_params_from_arrays", "parse_object_pose", "rescale_avatar", "build_scene_model",
    "compose_from_views", "compose_from_joints", "compose_from_smplx", "place_object_from_contacts",
    "push_object_out", "object_in_front", "penetration_depths", "body_positions", "project_keypoints", "umeyama", "triangulate",
    "undistort_pixels", "smplx_to_local_rotations", "hinge_angles_from_rotations", "write_composed_scene",
    "set_static_keyframe", "right_jacobian_so3",
]
