"""Synthetic SMPL-X model files with the official layout, for tests (we never ship the real model).

The body is a closed union (manifold3d) of capsules and ellipsoids along an SMPL-X-like T-pose
skeleton in the Y-up model frame (x = subject's left, y = up, z = forward; pelvis near the origin,
feet near y = -0.97, head top near y = +0.8). It has the 55 SMPL-X joints and kinematic tree,
smooth nearest-bone skinning weights, a convex-combination joint regressor, small smooth shape
blend shapes and small pose correctives, stored with the official keys, shapes and dtypes:

    v_template (V,3) f8, shapedirs (V,3,S) f8, posedirs (V,3,486) f8, J_regressor (55,V) f8
    (scipy.sparse csc in the .pkl), weights (V,55) f8, kintree_table (2,55) i8 with 2**32-1 at the
    root, f (F,3) u4, plus the unused extras (hands PCA, landmarks, vt/ft, joint2num/part2num).
"""

from __future__ import annotations

import functools
import pickle
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.optimize import nnls

from anchorhoi_sim.avatar.skeleton import (BODY_JOINT_NAMES, NOMINAL_REST_JOINTS, SMPLX_JOINT_NAMES,
                                           SMPLX_PARENTS)
from anchorhoi_sim.conventions import zup_to_yup

ROOT_SENTINEL = 4294967295  # kintree_table[0, 0] in the official files (uint32 -1)
#: Pelvis position of the synthetic template, Y-up metres (off the origin on purpose).
PELVIS_YUP = np.array([0.003, 0.0, 0.012])


# --------------------------------------------------------------------------------------------------
# Skeleton
# --------------------------------------------------------------------------------------------------

def synth_joints() -> NDArray[np.float64]:
    """``(55, 3)`` designed rest joints, Y-up metres, SMPL-X order."""
    body_z = np.array([NOMINAL_REST_JOINTS[n] for n in BODY_JOINT_NAMES])
    body = zup_to_yup(body_z)
    body = body - body[0] + PELVIS_YUP
    J = np.zeros((55, 3))
    J[:22] = body
    head = body[15]
    J[22] = head + [0.0, -0.03, 0.05]            # jaw
    J[23] = head + [0.032, 0.04, 0.075]          # left eye
    J[24] = head + [-0.032, 0.04, 0.075]         # right eye
    # Fingers: T-pose, palms down, fingers along +-x from the wrist, spread front-to-back (z).
    spread = {"index": 0.022, "middle": 0.007, "pinky": -0.024, "ring": -0.009}
    for side, wrist, sx in (("left", 20, 1.0), ("right", 21, -1.0)):
        w = body[wrist]
        for finger in ("index", "middle", "pinky", "ring", "thumb"):
            base = SMPLX_JOINT_NAMES.index(f"{side}_{finger}1")
            for k in range(3):
                if finger == "thumb":
                    p = w + [sx * (0.025 + 0.022 * k), -0.012, 0.028 + 0.014 * k]
                else:
                    p = w + [sx * (0.085 + 0.028 * k), 0.0, spread[finger]]
                J[base + k] = p
    return J


# --------------------------------------------------------------------------------------------------
# Mesh
# --------------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=4)
def synth_mesh(segments: int = 24) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """A closed, outward-oriented human-shaped mesh ``(V, 3)``, ``(F, 3)`` around :func:`synth_joints`."""
    import manifold3d as m3d

    J = synth_joints()
    idx = {n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}

    def ball(c: Any, r: float, scale: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> "m3d.Manifold":
        return m3d.Manifold.sphere(r, segments).scale(scale).translate(tuple(float(x) for x in c))

    def capsule(a: Any, b: Any, ra: float, rb: float | None = None) -> "m3d.Manifold":
        return m3d.Manifold.batch_hull([ball(a, ra), ball(b, ra if rb is None else rb)])

    P = {n: J[i] for n, i in idx.items()}
    up = np.array([0.0, 1.0, 0.0])
    fwd = np.array([0.0, 0.0, 1.0])
    parts = [
        capsule(P["left_hip"], P["right_hip"], 0.10),                       # hips
        capsule(P["pelvis"], P["spine2"], 0.115, 0.125),                    # belly
        capsule(P["spine2"], P["spine3"] + 0.03 * up, 0.125, 0.13),         # chest
        capsule(P["left_collar"], P["right_collar"], 0.085),                # upper chest
        capsule(P["left_shoulder"], P["right_shoulder"], 0.06),             # shoulders
        capsule(P["spine3"], P["neck"], 0.07, 0.055),                       # neck base
        capsule(P["neck"], P["head"], 0.055, 0.05),                         # neck
        ball(P["head"] + 0.085 * up + 0.01 * fwd, 0.1, (0.85, 1.0, 0.95)),  # skull
    ]
    for s in ("left", "right"):
        parts += [
            capsule(P[f"{s}_hip"], P[f"{s}_knee"], 0.075, 0.055),
            capsule(P[f"{s}_knee"], P[f"{s}_ankle"], 0.055, 0.04),
            capsule(P[f"{s}_ankle"], P[f"{s}_foot"] + 0.04 * fwd, 0.04, 0.035),
            capsule(P[f"{s}_shoulder"], P[f"{s}_elbow"], 0.045, 0.038),
            capsule(P[f"{s}_elbow"], P[f"{s}_wrist"], 0.038, 0.03),
            capsule(P[f"{s}_wrist"], P[f"{s}_middle3"], 0.03, 0.02),       # hand
            capsule(P[f"{s}_wrist"], P[f"{s}_thumb3"], 0.018, 0.012),      # thumb
        ]
    body = m3d.Manifold.batch_boolean(parts, m3d.OpType.Add)
    mesh = body.to_mesh()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    return verts, faces


# --------------------------------------------------------------------------------------------------
# Rig
# --------------------------------------------------------------------------------------------------

def _segment_distance(p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def synth_weights(verts: NDArray[np.float64], J: NDArray[np.float64], sigma: float = 0.035
                  ) -> NDArray[np.float64]:
    """``(V, 55)`` smooth skinning weights from the distance to each joint's bones; rows sum to 1."""
    parents = SMPLX_PARENTS
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    D = np.empty((len(verts), len(J)))
    for j in range(len(J)):
        if kids[j]:
            d = np.min([_segment_distance(verts, J[j], J[c]) for c in kids[j]], axis=0)
        else:  # leaf: a short bone continuing its parent's direction
            d = _segment_distance(verts, J[j], J[j] + 0.5 * (J[j] - J[parents[j]]))
        D[:, j] = d
    logits = -(D**2 - D.min(axis=1, keepdims=True) ** 2) / sigma**2
    W = np.exp(logits)
    W[W < 1e-3 * W.max(axis=1, keepdims=True)] = 0.0  # sparse, as the official weights are
    return W / W.sum(axis=1, keepdims=True)


def synth_regressor(verts: NDArray[np.float64], J: NDArray[np.float64], k: int = 160
                    ) -> NDArray[np.float64]:
    """``(55, V)`` joint regressor: per joint a convex combination of nearby vertices (NNLS fit)."""
    R = np.zeros((len(J), len(verts)))
    for j, target in enumerate(J):
        near = np.argsort(np.linalg.norm(verts - target, axis=1))[:k]
        A = np.vstack([verts[near].T, 100.0 * np.ones(k)])
        w, _ = nnls(A, np.concatenate([target, [100.0]]))
        R[j, near] = w / w.sum()
    return R


def synth_shapedirs(verts: NDArray[np.float64], S: int, seed: int = 0) -> NDArray[np.float64]:
    """``(V, 3, S)`` smooth random blend shapes, ~1 cm per unit coefficient; component 0 scales."""
    rng = np.random.default_rng(seed)
    c = verts - verts.mean(axis=0)
    phi = np.hstack([c, np.sin(2.0 * np.pi * c), np.cos(2.0 * np.pi * c)])  # (V, 9), smooth
    B = rng.normal(0.0, 1.0 / 3.0, (S, phi.shape[1], 3))
    dirs = 0.01 * np.einsum("vf,sfc->vcs", phi, B)
    dirs[:, :, 0] = 0.03 * c  # beta_0 ~ overall size, as in SMPL-X
    return dirs


def synth_model(S: int = 10, *, seed: int = 0, segments: int = 24, pose_scale: float = 1e-4
                ) -> dict[str, Any]:
    """A model dict with the official SMPL-X keys, shapes and dtypes (``J_regressor`` dense)."""
    rng = np.random.default_rng(seed + 1)
    verts, faces = synth_mesh(segments)
    J = synth_joints()
    V = len(verts)
    kintree = np.array([SMPLX_PARENTS, range(55)], dtype=np.int64)
    kintree[0, 0] = ROOT_SENTINEL
    joint2num = np.array({n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}, dtype=object)
    return {
        "v_template": verts,
        "f": faces.astype(np.uint32),
        "shapedirs": synth_shapedirs(verts, S, seed),
        "posedirs": pose_scale * rng.normal(size=(V, 3, 486)),
        "J_regressor": synth_regressor(verts, J),
        "weights": synth_weights(verts, J),
        "kintree_table": kintree,
        # Unused extras of the official file.
        "hands_componentsl": rng.normal(size=(45, 45)), "hands_componentsr": rng.normal(size=(45, 45)),
        "hands_meanl": np.zeros(45), "hands_meanr": np.zeros(45),
        "lmk_faces_idx": np.arange(51, dtype=np.int64), "lmk_bary_coords": np.full((51, 3), 1 / 3),
        "dynamic_lmk_faces_idx": np.zeros((79, 17), dtype=np.int64),
        "dynamic_lmk_bary_coords": np.full((79, 17, 3), 1 / 3),
        "vt": rng.random((V, 2)), "ft": faces.astype(np.uint32),
        "joint2num": joint2num, "part2num": joint2num,
    }


# --------------------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------------------

def write_npz(path: str | Path, model: dict[str, Any]) -> Path:
    """Write ``model`` as an official-layout ``.npz`` (object extras are pickled inside, as np.savez does)."""
    path = Path(path)
    np.savez(path, **model)
    return path


class _FakeChumpy:
    """Context that registers a throw-away ``chumpy.ch.Ch`` class so we can pickle chumpy arrays."""

    def __enter__(self) -> type:
        self._saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
        pkg, mod = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")

        class Ch:  # the pickled state mirrors chumpy.Ch.__getstate__ (its __dict__ minus caches)
            pass

        Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
        mod.Ch, pkg.ch = Ch, mod  # type: ignore[attr-defined]
        sys.modules["chumpy"], sys.modules["chumpy.ch"] = pkg, mod
        return Ch

    def __exit__(self, *exc: Any) -> None:
        for k, v in self._saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def write_pkl(path: str | Path, model: dict[str, Any], *, protocol: int = 2, sparse_regressor: bool = True,
              chumpy_keys: tuple[str, ...] = ("shapedirs",), posedirs_flat: bool = False) -> Path:
    """Write ``model`` as an official-style ``.pkl``: a dict pickled with a Python-2 protocol, with
    ``J_regressor`` as ``scipy.sparse.csc_matrix`` and ``chumpy_keys`` as ``chumpy.ch.Ch`` objects
    (chumpy need not be installed). ``posedirs_flat`` stores posedirs as (P, V*3)."""
    path = Path(path)
    data = dict(model)
    if sparse_regressor:
        data["J_regressor"] = sp.csc_matrix(model["J_regressor"])
    if posedirs_flat:
        pd = np.asarray(model["posedirs"])
        data["posedirs"] = pd.reshape(-1, pd.shape[-1]).T.copy()
    with _FakeChumpy() as Ch:
        for key in chumpy_keys:
            obj = Ch()
            obj.__dict__.update({"x": np.asarray(model[key]), "_dirty_vars": set(), "_itr": None,
                                 "_depends_on_deps": {}, "_make_dense": False, "_make_sparse": False})
            data[key] = obj
        with open(path, "wb") as fh:
            pickle.dump(data, fh, protocol=protocol)
    return path
