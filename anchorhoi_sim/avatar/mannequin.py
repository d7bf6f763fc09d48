"""The built-in mannequin: a watertight human on the SMPL-X body skeleton, needing no licensed assets.

The surface is a manifold3d union of tapered capsules (limbs, neck) and ellipsoids (pelvis, trunk,
head, hands), each owned by one SMPL-X body joint. Skinning weights come from each vertex's signed
distance to the primitives: a vertex belongs to the primitive it lies on and blends with primitives
of other joints within a few centimetres.

It is parameterised by height (uniform scaling of the nominal 1.75 m skeleton), by bone lengths, or
by a posed skeleton (world joint positions keyed by SMPL-X name): bone lengths are taken from it, and
the joints that ride rigidly on one parent body (:data:`RIGID_GROUPS`: the hips and the lower spine on
the pelvis, the neck and the collars on the upper spine) keep the skeleton's offsets too (its hip
width, not the nominal one), rotated into the rest frame.

A ``sole`` (m) raises the ankles that far above the floor the soles stand on, and the heel and foot
pieces reach down to it: a shoe, or a capture whose planted feet stand that high over its floor
(compose fits it to the static HOI, :func:`anchorhoi_sim.compose.pipelines.compose_from_joints`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import manifold3d
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.avatar.rig import RiggedAvatar
from anchorhoi_sim.avatar.skeleton import (
    BODY_JOINT_NAMES,
    BODY_PARENTS,
    NOMINAL_HEIGHT,
    nominal_rest_joints,
)
from anchorhoi_sim.errors import InputError

#: Blend length of the skinning weights, metres (at 1.75 m).
SKIN_BLEND = 0.012
#: Polygon resolution of the primitives (segments around a full circle).
CIRCULAR_SEGMENTS = 28
#: Longest surface edge after refinement, metres (at 1.75 m), so the skin bends smoothly.
EDGE_LENGTH = 0.03
#: Thickest sole :func:`mannequin` builds, metres.
MAX_SOLE = 0.1
#: Joints rigidly attached to one parent body (their offsets from it move together in every pose).
RIGID_GROUPS: dict[str, tuple[str, ...]] = {
    "pelvis": ("left_hip", "right_hip", "spine1"),
    "spine3": ("neck", "left_collar", "right_collar"),
}


@dataclass(frozen=True)
class _Capsule:
    joint: str
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    ra: float
    rb: float

    def manifold(self) -> manifold3d.Manifold:
        sa = manifold3d.Manifold.sphere(self.ra, CIRCULAR_SEGMENTS).translate(tuple(self.a))
        sb = manifold3d.Manifold.sphere(self.rb, CIRCULAR_SEGMENTS).translate(tuple(self.b))
        return manifold3d.Manifold.batch_hull([sa, sb])

    def signed_distance(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        ab = self.b - self.a
        t = np.clip(((p - self.a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
        closest = self.a + t[:, None] * ab
        return np.linalg.norm(p - closest, axis=1) - (self.ra + t * (self.rb - self.ra))


@dataclass(frozen=True)
class _Ellipsoid:
    joint: str
    center: NDArray[np.float64]
    radii: NDArray[np.float64]

    def manifold(self) -> manifold3d.Manifold:
        return (manifold3d.Manifold.sphere(1.0, CIRCULAR_SEGMENTS)
                .scale(tuple(self.radii)).translate(tuple(self.center)))

    def signed_distance(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        q = (p - self.center) / self.radii
        return (np.linalg.norm(q, axis=1) - 1.0) * self.radii.min()


def _primitives(J: Mapping[str, NDArray[np.float64]], s: float) -> list[_Capsule | _Ellipsoid]:
    """The mannequin's primitives for joint positions ``J`` (Z-up, facing +X) and size factor ``s``."""
    v = np.array
    prims: list[_Capsule | _Ellipsoid] = [
        _Ellipsoid("pelvis", J["pelvis"] + v([-0.010, 0, -0.040]) * s, v([0.115, 0.165, 0.110]) * s),
        _Ellipsoid("spine1", J["spine1"] + v([0.000, 0, 0.010]) * s, v([0.115, 0.150, 0.115]) * s),
        _Ellipsoid("spine2", J["spine2"] + v([0.005, 0, 0.010]) * s, v([0.120, 0.165, 0.105]) * s),
        _Ellipsoid("spine3", J["spine3"] + v([0.000, 0, 0.060]) * s, v([0.120, 0.175, 0.120]) * s),
        _Capsule("neck", J["neck"] + v([0, 0, -0.030]) * s, J["head"], 0.050 * s, 0.048 * s),
        _Ellipsoid("head", J["head"] + v([0.015, 0, 0.075]) * s, v([0.100, 0.080, 0.095]) * s),
    ]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        j = {k: J[f"{side}_{k}"] for k in ("hip", "knee", "ankle", "foot", "collar", "shoulder",
                                           "elbow", "wrist")}
        lateral = v([0.0, sign, 0.0])
        toe_tip = j["foot"] + v([0.060, 0.0, 0.0]) * s
        prims += [
            _Capsule(f"{side}_hip", j["hip"], j["knee"], 0.090 * s, 0.058 * s),
            _Capsule(f"{side}_knee", j["knee"], j["ankle"], 0.056 * s, 0.040 * s),
            # Rear foot: ankle to heel, sole resting on the floor plane of the skeleton.
            _Capsule(f"{side}_ankle", j["ankle"], v([j["ankle"][0] - 0.045 * s, j["ankle"][1],
                                                     0.036 * s + J["_floor"][2]]), 0.038 * s, 0.036 * s),
            _Capsule(f"{side}_ankle", v([j["ankle"][0] - 0.045 * s, j["ankle"][1], 0.036 * s + J["_floor"][2]]),
                     v([j["foot"][0], j["foot"][1], 0.030 * s + J["_floor"][2]]), 0.036 * s, 0.030 * s),
            _Capsule(f"{side}_foot", v([j["foot"][0], j["foot"][1], 0.030 * s + J["_floor"][2]]),
                     v([toe_tip[0], toe_tip[1], 0.022 * s + J["_floor"][2]]), 0.030 * s, 0.022 * s),
            _Capsule(f"{side}_collar", j["collar"], j["shoulder"], 0.050 * s, 0.052 * s),
            _Capsule(f"{side}_shoulder", j["shoulder"], j["elbow"], 0.054 * s, 0.043 * s),
            _Capsule(f"{side}_elbow", j["elbow"], j["wrist"], 0.042 * s, 0.032 * s),
            _Ellipsoid(f"{side}_wrist", j["wrist"] + lateral * 0.085 * s, v([0.046, 0.090, 0.022]) * s),
        ]
    return prims


def _skin_weights(vertices: NDArray[np.float64], prims: list, joint_names: tuple[str, ...],
                  blend: float) -> NDArray[np.float64]:
    """``(V, J)`` weights: softmin over joints of the distance to each joint's primitives."""
    V, Jn = len(vertices), len(joint_names)
    dist = np.full((V, Jn), np.inf)
    for prim in prims:
        j = joint_names.index(prim.joint)
        dist[:, j] = np.minimum(dist[:, j], prim.signed_distance(vertices))
    rel = (dist - dist.min(axis=1, keepdims=True)) / blend
    w = np.exp(-rel)
    # Keep the four largest influences, as game engines and MJCF skins expect.
    if Jn > 4:
        cutoff = np.partition(w, Jn - 4, axis=1)[:, Jn - 4][:, None]
        w = np.where(w >= cutoff, w, 0.0)
    return w / w.sum(axis=1, keepdims=True)


def _joints_from_bone_lengths(bone_lengths: Mapping[str, float], height: float,
                              bone_offsets: Mapping[str, object] | None = None) -> NDArray[np.float64]:
    """Rest joints with the nominal bone directions and the given lengths (metres, keyed by the
    child joint's SMPL-X name); bones not given keep the nominal length scaled to ``height``.
    ``bone_offsets`` (rest-frame vectors from the parent joint, m) replace direction and length."""
    nominal = nominal_rest_joints(height)
    joints = nominal.copy()
    for j, name in enumerate(BODY_JOINT_NAMES):
        p = BODY_PARENTS[j]
        if p < 0:
            continue
        offset = nominal[j] - nominal[p]
        if bone_offsets and name in bone_offsets:
            offset = np.asarray(bone_offsets[name], dtype=float)
            length = float(np.linalg.norm(offset)) if offset.shape == (3,) else float("nan")
            if not np.isfinite(length) or not 0.005 <= length <= 1.5:
                raise InputError("bone offsets", f"bone '{name}' has implausible offset {bone_offsets[name]!r}")
        elif name in bone_lengths:
            length = float(bone_lengths[name])
            if not np.isfinite(length) or not 0.005 <= length <= 1.5:
                raise InputError("bone lengths", f"bone '{name}' has implausible length {length!r} m")
            offset = offset / np.linalg.norm(offset) * length
        joints[j] = joints[p] + offset
    return joints


def bone_lengths_from_skeleton(positions: Mapping[str, object], source: str = "skeleton") -> dict[str, float]:
    """Bone lengths (metres, keyed by child joint name) from world joint positions by SMPL-X name."""
    pts: dict[str, NDArray[np.float64]] = {}
    for name, value in positions.items():
        arr = np.asarray(value, dtype=float)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise InputError(source, f"joint '{name}' must be 3 finite numbers")
        pts[name] = arr
    missing = [n for n in ("pelvis", "left_hip", "left_knee", "left_ankle", "neck", "head") if n not in pts]
    if missing:
        raise InputError(source, f"skeleton lacks joints {', '.join(missing)}")
    lengths = {}
    for j, name in enumerate(BODY_JOINT_NAMES):
        p = BODY_PARENTS[j]
        if p >= 0 and name in pts and BODY_JOINT_NAMES[p] in pts:
            lengths[name] = float(np.linalg.norm(pts[name] - pts[BODY_JOINT_NAMES[p]]))
    return lengths


def rigid_offsets_from_skeleton(positions: Mapping[str, NDArray[np.float64]]) -> dict[str, NDArray[np.float64]]:
    """Rest-frame offsets (m, keyed by child joint) of the :data:`RIGID_GROUPS` joints from their
    parent: the skeleton's offsets rotated back by the rotation that best aligns the nominal rest
    offsets with them (Kabsch), so the parent body posed by that rotation reproduces them exactly.
    Groups with a missing joint, or whose offsets are collinear, are left out (nominal directions)."""
    nominal = nominal_rest_joints(NOMINAL_HEIGHT)
    index = {n: i for i, n in enumerate(BODY_JOINT_NAMES)}
    out: dict[str, NDArray[np.float64]] = {}
    for parent, kids in RIGID_GROUPS.items():
        if parent not in positions or any(k not in positions for k in kids):
            continue
        seen = np.array([positions[k] - positions[parent] for k in kids], dtype=float)      # (3, 3)
        rest = np.array([nominal[index[k]] - nominal[index[parent]] for k in kids])
        if np.linalg.matrix_rank(seen, tol=1e-3 * max(np.abs(seen).max(), 1e-12)) < 2:
            continue
        U, _, Vt = np.linalg.svd(rest.T @ seen)
        d = np.sign(np.linalg.det(Vt.T @ U.T))
        R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T        # argmin sum |R rest_k - seen_k|^2
        for k, v in zip(kids, seen):
            out[k] = R.T @ v
    return out


def _height_scale(lengths: Mapping[str, float]) -> float:
    """Overall size factor implied by bone lengths (median ratio to the nominal skeleton)."""
    nominal = nominal_rest_joints(NOMINAL_HEIGHT)
    ratios = []
    for j, name in enumerate(BODY_JOINT_NAMES):
        p = BODY_PARENTS[j]
        if p >= 0 and name in lengths:
            ratios.append(lengths[name] / np.linalg.norm(nominal[j] - nominal[p]))
    return float(np.median(ratios)) if ratios else 1.0


def mannequin(height: float = NOMINAL_HEIGHT, bone_lengths: Mapping[str, float] | None = None,
              skeleton: Mapping[str, object] | None = None,
              bone_offsets: Mapping[str, object] | None = None, sole: float = 0.0) -> RiggedAvatar:
    """Build the mannequin.

    Args:
        height: standing height in metres (used alone, or as the fallback size when bone lengths are
            given for only some bones).
        bone_lengths: metres per bone, keyed by the child joint's SMPL-X name (e.g. ``left_knee`` is
            the thigh).
        skeleton: world joint positions ``{name: (x, y, z)}`` in any pose; bone lengths are taken
            from it, and the offsets of the joints in :data:`RIGID_GROUPS`
            (:func:`rigid_offsets_from_skeleton`).
        bone_offsets: rest-frame offsets from the parent joint (m, keyed by child joint name) that
            replace the nominal direction and the length of those bones (as recorded in ``source``).
        sole: metres (0 to :data:`MAX_SOLE`) the ankles stand higher over the floor than the
            nominal skeleton's, the heel and foot pieces reaching down to it.

    Returns:
        A :class:`RiggedAvatar` in T-pose, Z-up, facing +X, feet on z = 0.
    """
    if not np.isfinite(height) or not 0.5 <= height <= 2.5:
        raise InputError("mannequin", f"height {height!r} m is outside 0.5-2.5 m")
    if not np.isfinite(sole) or not 0.0 <= sole <= MAX_SOLE:
        raise InputError("mannequin", f"sole {sole!r} m is outside 0-{MAX_SOLE} m")
    if skeleton is not None:
        bone_lengths = bone_lengths_from_skeleton(skeleton)
        bone_offsets = rigid_offsets_from_skeleton({n: np.asarray(v, dtype=float) for n, v in skeleton.items()})
    if bone_lengths or bone_offsets:
        bone_lengths = dict(bone_lengths or {})
        size = _height_scale(bone_lengths)
        joints = _joints_from_bone_lengths(bone_lengths, NOMINAL_HEIGHT * size, bone_offsets)
    else:
        size = height / NOMINAL_HEIGHT
        joints = nominal_rest_joints(height)
    # Keep the feet on the floor: the ankles sit at the nominal height (plus the sole) above z = 0.
    ankle_z = nominal_rest_joints(NOMINAL_HEIGHT * size)[BODY_JOINT_NAMES.index("left_ankle"), 2] + sole
    joints[:, 2] += ankle_z - min(joints[BODY_JOINT_NAMES.index("left_ankle"), 2],
                                  joints[BODY_JOINT_NAMES.index("right_ankle"), 2])
    named = {n: joints[i] for i, n in enumerate(BODY_JOINT_NAMES)}
    named["_floor"] = np.zeros(3)
    prims = _primitives(named, size)
    solid = manifold3d.Manifold.batch_boolean([p.manifold() for p in prims], manifold3d.OpType.Add)
    if solid.status() != manifold3d.Error.NoError or solid.is_empty():
        raise RuntimeError(f"mannequin union failed: {solid.status()}")
    solid = solid.refine_to_length(EDGE_LENGTH * size)
    mesh = solid.to_mesh()
    vertices = np.asarray(mesh.vert_properties[:, :3], dtype=float)
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    lift = -vertices[:, 2].min()
    vertices[:, 2] += lift
    joints[:, 2] += lift
    weights = _skin_weights(vertices, prims, BODY_JOINT_NAMES, SKIN_BLEND * size)
    return RiggedAvatar(
        name="mannequin",
        joint_names=BODY_JOINT_NAMES,
        parents=np.array(BODY_PARENTS, dtype=np.int64),
        joints=joints,
        vertices=vertices,
        faces=faces,
        weights=weights,
        source={"kind": "mannequin", "size_factor": size,
                "bone_lengths": dict(bone_lengths) if bone_lengths else None,
                "bone_offsets": ({k: [float(x) for x in np.asarray(v, dtype=float)] for k, v in bone_offsets.items()}
                                 if bone_offsets else None),
                "sole_m": float(sole)},
    )


def mannequin_from_source(source: Mapping[str, object], scale: float = 1.0) -> RiggedAvatar:
    """The mannequin a ``source`` record (:attr:`RiggedAvatar.source`, or a scene manifest's
    ``avatar``) describes, every length times ``scale``: bone lengths and offsets, else its size factor;
    and its sole. ``avatar_bone_lengths`` is where older composed scenes kept the lengths."""
    lengths = source.get("bone_lengths") or source.get("avatar_bone_lengths") or {}
    offsets = source.get("bone_offsets") or {}
    sole = float(source.get("sole_m") or 0.0) * scale
    if lengths or offsets:
        return mannequin(bone_lengths={k: float(v) * scale for k, v in lengths.items()},
                         bone_offsets={k: [float(x) * scale for x in v] for k, v in offsets.items()}, sole=sole)
    return mannequin(height=NOMINAL_HEIGHT * float(source.get("size_factor", 1.0)) * scale, sole=sole)
