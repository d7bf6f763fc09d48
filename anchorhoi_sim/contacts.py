"""Contact keypoints (seed §4.3(c)): human/object point pairs taken from the static HOI.

Pipeline (all deterministic for a given ``seed``):

1. **Object points** ``V_o`` (``N_o`` = 512 by default): ``DENSE_FACTOR * N_o`` points sampled on the
   object surface (area-weighted, ``numpy`` generator seeded with ``seed``), then farthest point
   sampling down to ``N_o`` starting from the first dense sample. Each point keeps the outward
   normal of the face it lies on. Object frame.
2. **Human candidates** ``C(V_h)``: avatar vertices of the body regions chosen by the interaction
   (``anchorhoi_sim/data/contact_regions.json``: hold/carry/lift/push/pull -> hands, sit/lie ->
   buttocks, thighs, back, ride/stand_on/step -> feet; or any explicit region list). The surface is
   the avatar skinned (LBS) with the MuJoCo body frames of the scene at its ``static`` keyframe,
   with area-weighted outward vertex normals.
3. **Pairs**: for every object point (moved to the world by the object pose) its nearest human
   candidate (``scipy.spatial.cKDTree``). A pair is kept when

   * ``rho(d) = d^2 / (d^2 + sigma^2) < tau_d`` (Geman–McClure of the point distance ``d``), and
   * ``1 + n_o . n_h < tau_n`` (antiparallel outward normals).

   The seed prints the normal test as ``(1 - n_o . n_h) < tau_n``; with outward normals a real
   contact has ``n_o . n_h ~ -1``, so the printed test (``~2 < tau_n``) would reject every real
   contact. We implement the stated intent (antiparallel normals); :func:`seed_printed_normal_test`
   keeps the printed form so tests can show the difference.

Defaults: ``sigma = 0.02 m``, ``tau_d = 0.6`` (keeps ``d < sigma * sqrt(tau_d / (1 - tau_d))``
= 2.45 cm), ``tau_n = 0.35`` (keeps normals within 49.5 degrees of antiparallel).

``contacts.json`` (written to a temporary name and renamed; JSON numbers, metres)::

    {"format": "anchorhoi_sim.contacts", "version": 1, "units": "m", "quat_order": "wxyz",
     "interaction": "hold", "regions": ["left_hand", "right_hand"],
     "sigma": 0.02, "tau_d": 0.6, "tau_n": 0.35, "max_distance": 0.0245, "seed": 0,
     "num_object_points": 512, "normal_test": "1 + n_o.n_h < tau_n",
     "object_pose": {"position": [x, y, z], "quaternion_wxyz": [w, x, y, z]},
     "pairs": [{"body": "left_wrist", "region": "left_hand",
                "human_point": [...], "human_normal": [...],      # in the body's frame
                "object_point": [...], "object_normal": [...],    # in the object frame
                "distance": 0.004, "signed_gap": 0.003,           # metres
                "object_index": 17, "human_vertex": 5123,
                "frame": 0}, ...]}                                # frame the pair was found at

``frame`` is 0 for pairs of the static HOI; pairs found over a sequence
(:mod:`anchorhoi_sim.engagement`) carry the frame their region reached the object, and the tracker
keeps them released before it.

Body frames are the MuJoCo body frames at the static pose (``p_body = xmat^T (p_world - xpos)``).
``signed_gap = (p_h - p_o) . n_o`` in the world: negative when the human point is inside the object.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from anchorhoi_sim.avatar.rig import RiggedAvatar, skin
from anchorhoi_sim.errors import InputError, json_number, read_json_file

if TYPE_CHECKING:  # trimesh and scipy load on first use: reading contacts.json (track) needs neither
    import trimesh

FORMAT = "anchorhoi_sim.contacts"
VERSION = 1

DEFAULT_NUM_OBJECT_POINTS = 512
#: Largest |value| of a number in contacts.json (points in m, distances, thresholds).
MAX_CONTACT_VALUE = 1e3
#: Most object surface points sampled (``--num-object-points``): memory grows with their number.
MAX_NUM_OBJECT_POINTS = 20_000
#: Dense pool size per farthest-point sample (at least :data:`MIN_DENSE_SAMPLES` points).
DENSE_FACTOR = 32
MIN_DENSE_SAMPLES = 8192
#: Geman–McClure scale, metres.
DEFAULT_SIGMA = 0.02
#: Threshold on rho(d) = d^2 / (d^2 + sigma^2); 0.6 keeps pairs closer than 2.45 cm.
DEFAULT_TAU_D = 0.6
#: Threshold on 1 + n_o . n_h; 0.35 keeps normals within 49.5 degrees of antiparallel.
DEFAULT_TAU_N = 0.35
NORMAL_TEST = "1 + n_o.n_h < tau_n"

OBJECT_BODY = "object"
STATIC_KEY = "static"


# --------------------------------------------------------------------------- small pure functions

def geman_mcclure(d: ArrayLike, sigma: float) -> NDArray[np.float64]:
    """Geman–McClure ``rho(d) = d^2 / (d^2 + sigma^2)`` of distances ``d`` (metres), in [0, 1)."""
    d2 = np.square(np.asarray(d, dtype=float))
    return d2 / (d2 + sigma * sigma)


def max_contact_distance(sigma: float = DEFAULT_SIGMA, tau_d: float = DEFAULT_TAU_D) -> float:
    """The distance (metres) below which ``rho(d) < tau_d``: ``sigma * sqrt(tau_d / (1 - tau_d))``."""
    return float(sigma * math.sqrt(tau_d / (1.0 - tau_d)))


def antiparallel_normal_test(n_o: ArrayLike, n_h: ArrayLike, tau_n: float = DEFAULT_TAU_N) -> NDArray[np.bool_]:
    """``(N,)`` the implemented test ``1 + n_o . n_h < tau_n`` for unit normals ``(N, 3)``."""
    dot = np.einsum("ij,ij->i", np.atleast_2d(n_o), np.atleast_2d(n_h))
    return 1.0 + dot < tau_n


def seed_printed_normal_test(n_o: ArrayLike, n_h: ArrayLike, tau_n: float = DEFAULT_TAU_N) -> NDArray[np.bool_]:
    """``(N,)`` the seed's test as printed, ``1 - n_o . n_h < tau_n`` (rejects real contact; kept
    only to document why it is not used)."""
    dot = np.einsum("ij,ij->i", np.atleast_2d(n_o), np.atleast_2d(n_h))
    return 1.0 - dot < tau_n


def farthest_point_sample(points: NDArray[np.float64], k: int, start: int = 0) -> NDArray[np.int_]:
    """``(k,)`` indices of a farthest point sample of ``points`` ``(N, 3)``, starting at ``start``.

    Deterministic; ``k`` is capped at ``N``.
    """
    n = len(points)
    k = min(int(k), n)
    chosen = np.empty(k, dtype=np.int64)
    if k == 0:
        return chosen
    chosen[0] = start
    dist = np.sum((points - points[start]) ** 2, axis=1)
    for i in range(1, k):
        nxt = int(np.argmax(dist))
        chosen[i] = nxt
        dist = np.minimum(dist, np.sum((points - points[nxt]) ** 2, axis=1))
    return chosen


def sample_object_surface(mesh: trimesh.Trimesh, num_points: int = DEFAULT_NUM_OBJECT_POINTS,
                          seed: int = 0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(N_o, 3)`` surface points and ``(N_o, 3)`` outward unit normals of ``mesh`` (its frame).

    Dense area-weighted sampling with ``seed``, then farthest point sampling.
    """
    import trimesh

    if len(mesh.faces) == 0 or not mesh.area > 0:
        raise InputError("object mesh", "has no surface area to sample contact points on")
    dense = max(MIN_DENSE_SAMPLES, DENSE_FACTOR * int(num_points))
    pts, face = trimesh.sample.sample_surface(mesh, dense, seed=int(seed))
    idx = farthest_point_sample(np.asarray(pts, dtype=float), num_points)
    normals = np.asarray(mesh.face_normals, dtype=float)[face[idx]]
    return np.asarray(pts, dtype=float)[idx], normals


def load_contact_table() -> dict:
    """``contact_regions.json`` (regions and interaction -> region lists)."""
    from anchorhoi_sim.model.human import load_data_json

    return load_data_json("contact_regions.json")


def regions_for(interaction: str | None, regions: Sequence[str] | None = None) -> tuple[str, ...]:
    """Region names for an interaction verb, or the explicit ``regions`` (validated)."""
    table = load_contact_table()
    known = table["regions"]
    if regions:
        bad = [r for r in regions if r not in known]
        if bad:
            raise InputError("--regions", f"unknown region(s) {', '.join(bad)}; known: {', '.join(known)}")
        return tuple(dict.fromkeys(regions))
    if interaction is None:
        raise InputError("--interaction", "give an interaction or explicit regions")
    verbs = table["interactions"]
    if interaction not in verbs:
        raise InputError("--interaction", f"unknown interaction {interaction!r}; known: {', '.join(verbs)} "
                         "(or give --regions)")
    return tuple(verbs[interaction])


# --------------------------------------------------------------------------- human surface

def human_body_frames(model: mujoco.MjModel, data: mujoco.MjData, avatar: RiggedAvatar
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World rotations ``(J, 3, 3)`` and positions ``(J, 3)`` of the avatar's bodies in ``data``
    (after ``mj_kinematics``)."""
    ids = []
    for name in avatar.joint_names:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise InputError("scene", f"the scene has no human body {name!r}; was it built from this avatar?")
        ids.append(bid)
    ids = np.asarray(ids)
    return data.xmat[ids].reshape(-1, 3, 3).copy(), data.xpos[ids].copy()


def posed_human_surface(model: mujoco.MjModel, data: mujoco.MjData, avatar: RiggedAvatar
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Skinned vertices ``(V, 3)`` and outward unit vertex normals ``(V, 3)`` at the pose in ``data``."""
    import trimesh

    R, p = human_body_frames(model, data, avatar)
    verts = skin(avatar, R, p)
    mesh = trimesh.Trimesh(verts, avatar.faces, process=False)
    return verts, np.asarray(mesh.vertex_normals, dtype=float)


# --------------------------------------------------------------------------- pairing

def find_pairs(object_points: NDArray[np.float64], object_normals: NDArray[np.float64],
               human_points: NDArray[np.float64], human_normals: NDArray[np.float64],
               sigma: float = DEFAULT_SIGMA, tau_d: float = DEFAULT_TAU_D, tau_n: float = DEFAULT_TAU_N
               ) -> tuple[NDArray[np.int_], NDArray[np.int_], NDArray[np.float64]]:
    """Nearest-neighbour pairs passing the proximity and normal tests (all inputs in one frame).

    Returns object indices ``(P,)``, human indices ``(P,)`` and distances ``(P,)`` (metres).
    """
    from scipy.spatial import cKDTree

    if len(human_points) == 0 or len(object_points) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    dist, j = cKDTree(human_points).query(object_points, k=1)
    keep = (geman_mcclure(dist, sigma) < tau_d) & antiparallel_normal_test(object_normals, human_normals[j], tau_n)
    i = np.flatnonzero(keep)
    return i, np.asarray(j[i], dtype=np.int64), np.asarray(dist[i], dtype=float)


# --------------------------------------------------------------------------- result

@dataclass(frozen=True)
class ContactPair:
    """One contact keypoint pair (see the module docstring for frames)."""

    body: str
    region: str
    human_point: NDArray[np.float64]     # (3,) m, body frame
    human_normal: NDArray[np.float64]    # (3,) unit, body frame
    object_point: NDArray[np.float64]    # (3,) m, object frame
    object_normal: NDArray[np.float64]   # (3,) unit, object frame
    distance: float                      # m
    signed_gap: float                    # m, (p_h - p_o) . n_o in the world
    object_index: int
    human_vertex: int
    frame: int = 0                       # the frame the pair was found at (the region reaches the object)


@dataclass(frozen=True)
class ContactSet:
    """Contact keypoints of a static HOI and how they were extracted."""

    pairs: tuple[ContactPair, ...]
    interaction: str | None
    regions: tuple[str, ...]
    sigma: float
    tau_d: float
    tau_n: float
    seed: int
    num_object_points: int
    object_position: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    object_quat: NDArray[np.float64] = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))

    @property
    def bodies(self) -> tuple[str, ...]:
        """Human bodies carrying at least one pair, in first-seen order (contact groups)."""
        return tuple(dict.fromkeys(p.body for p in self.pairs))

    def arrays(self) -> dict[str, NDArray]:
        """Stacked arrays: ``body`` (P,) str, ``human_point``/``object_point``/normals (P, 3), ``distance`` (P,)."""
        P = len(self.pairs)
        get = lambda k: np.array([getattr(p, k) for p in self.pairs], dtype=float).reshape(P, -1)  # noqa: E731
        return {"body": np.array([p.body for p in self.pairs], dtype=str),
                "human_point": get("human_point"), "human_normal": get("human_normal"),
                "object_point": get("object_point"), "object_normal": get("object_normal"),
                "distance": get("distance").reshape(P)}

    def save(self, path: str | os.PathLike[str], overwrite: bool = False) -> Path:
        """Write ``contacts.json`` (:func:`write_contacts`)."""
        return write_contacts(self, path, overwrite=overwrite)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ContactSet:
        """Read and validate ``contacts.json`` (:func:`read_contacts`)."""
        return read_contacts(path)


def extract_contacts(model: mujoco.MjModel, qpos: ArrayLike, avatar: RiggedAvatar, object_mesh: trimesh.Trimesh,
                     *, interaction: str | None = "hold", regions: Sequence[str] | None = None,
                     num_object_points: int = DEFAULT_NUM_OBJECT_POINTS, seed: int = 0,
                     sigma: float = DEFAULT_SIGMA, tau_d: float = DEFAULT_TAU_D,
                     tau_n: float = DEFAULT_TAU_N, shift: ArrayLike | None = None) -> ContactSet:
    """Contact keypoints of the scene ``model`` at ``qpos`` (``(nq,)``, e.g. the static keyframe).

    ``object_mesh`` is the object's closed surface in its own frame (``ObjectAsset.mesh``).
    ``shift`` ``(3,)`` m (world): the human surface is paired as if moved by it (a region that stops
    a few centimetres short of the object, moved onto it); the human points stay on the skin.
    """
    from anchorhoi_sim.model.human import contact_region_vertices

    if not (sigma > 0 and 0 < tau_d < 1 and 0 < tau_n <= 2 and 1 <= int(num_object_points) <= MAX_NUM_OBJECT_POINTS):
        raise InputError("contacts", f"need sigma > 0, 0 < tau_d < 1, 0 < tau_n <= 2 and "
                                     f"1..{MAX_NUM_OBJECT_POINTS} object points (got sigma={sigma}, tau_d={tau_d}, tau_n={tau_n}, "
                                     f"N_o={num_object_points})")
    names = regions_for(interaction, regions)
    qpos = np.asarray(qpos, dtype=float)
    if qpos.shape != (model.nq,):
        raise InputError("contacts", f"qpos must have {model.nq} values, got {qpos.shape}")
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    if obj < 0:
        raise InputError("scene", f"the scene has no body {OBJECT_BODY!r}")
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)

    verts, vnormals = posed_human_surface(model, data, avatar)
    region_ids = contact_region_vertices(avatar)
    cand_region = np.full(len(verts), -1, dtype=np.int64)
    for r, name in reversed(list(enumerate(names))):     # first listed region wins on overlap
        cand_region[region_ids[name]] = r
    cand = np.flatnonzero(cand_region >= 0)

    pts_o, nrm_o = sample_object_surface(object_mesh, num_object_points, seed)
    R_o, t_o = data.xmat[obj].reshape(3, 3).copy(), data.xpos[obj].copy()
    pw, nw = pts_o @ R_o.T + t_o, nrm_o @ R_o.T
    moved = verts if shift is None else verts + np.asarray(shift, float).reshape(1, 3)
    i, jj, dist = find_pairs(pw, nw, moved[cand], vnormals[cand], sigma, tau_d, tau_n)
    j = cand[jj]

    Rb, pb = human_body_frames(model, data, avatar)
    owner = avatar.partition()
    pairs = []
    for a, b, d in zip(i, j, dist):
        k = int(owner[b])
        gap = float((moved[b] - pw[a]) @ nw[a])
        pairs.append(ContactPair(
            body=avatar.joint_names[k], region=names[int(cand_region[b])],
            human_point=Rb[k].T @ (verts[b] - pb[k]), human_normal=Rb[k].T @ vnormals[b],
            object_point=pts_o[a].copy(), object_normal=nrm_o[a].copy(),
            distance=float(d), signed_gap=gap, object_index=int(a), human_vertex=int(b)))
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, data.xmat[obj])
    return ContactSet(tuple(pairs), interaction, names, float(sigma),
                      float(tau_d), float(tau_n), int(seed), int(num_object_points), t_o, quat)


# --------------------------------------------------------------------------- scene helpers

def load_scene_model(scene_dir: str | os.PathLike[str]) -> tuple[mujoco.MjModel, NDArray[np.float64]]:
    """The scene's ``MjModel`` and its ``static`` keyframe qpos ``(nq,)``."""
    scene_xml = Path(scene_dir) / "scene.xml"
    if not scene_xml.is_file():
        raise InputError(scene_dir, "is not a scene directory (no scene.xml); make one with anchorhoi-sim build")
    try:
        model = mujoco.MjModel.from_xml_path(str(scene_xml))
    except ValueError as exc:
        raise InputError(scene_xml, f"MuJoCo cannot load it: {' '.join(str(exc).split())}") from None
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, STATIC_KEY)
    if key < 0:
        raise InputError(scene_xml, f"has no keyframe {STATIC_KEY!r}")
    return model, model.key_qpos[key].copy()


def orient_faces_outward(mesh: trimesh.Trimesh, hulls: Sequence[trimesh.Trimesh], eps: float = 2e-3
                         ) -> trimesh.Trimesh:
    """A copy of ``mesh`` whose faces are flipped where their normal points into the solid spanned
    by the convex ``hulls`` (signed distance from the hull planes, probed ``eps`` m off each face).

    Works on open or inconsistently wound meshes (no networkx).
    """
    import trimesh
    from scipy.spatial import ConvexHull

    planes = [ConvexHull(np.asarray(h.vertices, dtype=float)).equations for h in hulls if len(h.vertices) >= 4]
    if not planes:
        return mesh.copy()
    centers = np.asarray(mesh.triangles_center, dtype=float)
    normals = np.asarray(mesh.face_normals, dtype=float)

    def inside_depth(x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Signed distance (< 0 inside) to the union of the hulls (exact inside, a bound outside)."""
        return np.min([np.max(x @ eq[:, :3].T + eq[:, 3], axis=1) for eq in planes], axis=0)

    flip = inside_depth(centers + eps * normals) < inside_depth(centers - eps * normals)
    faces = np.asarray(mesh.faces).copy()
    faces[flip] = faces[flip][:, ::-1]
    return trimesh.Trimesh(mesh.vertices.copy(), faces, process=False)


def scene_object_mesh(scene_dir: str | os.PathLike[str]) -> trimesh.Trimesh:
    """The scene's object surface (``assets/object_visual.obj``, object frame) with outward normals:
    kept as is when it is a closed, consistently wound solid, else each face is oriented against the
    scene's convex collision hulls (``assets/object_hull_*.obj``)."""
    import trimesh

    assets = Path(scene_dir) / "assets"
    path = assets / "object_visual.obj"
    if not path.is_file():
        raise InputError(path, "object mesh not found in the scene's assets")
    mesh = trimesh.load(str(path), force="mesh", process=True)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(path, "holds no triangles")
    if mesh.is_watertight and mesh.is_winding_consistent:
        return mesh if mesh.volume > 0 else trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1], process=False)
    hulls = [trimesh.load(str(h), force="mesh", process=False) for h in sorted(assets.glob("object_hull_*.obj"))]
    return orient_faces_outward(mesh, hulls)


def check_avatar_matches(model: mujoco.MjModel, avatar: RiggedAvatar, tol: float = 1e-3) -> None:
    """Raise :class:`InputError` unless the scene's rest body offsets match ``avatar`` (within ``tol`` m)."""
    worst = 0.0
    for j, name in enumerate(avatar.joint_names):
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise InputError("scene", f"has no human body {name!r}; it was built from another avatar")
        p = avatar.parents[j]
        if p >= 0:
            worst = max(worst, float(np.abs(model.body_pos[bid] - (avatar.joints[j] - avatar.joints[p])).max()))
    if worst > tol:
        raise InputError("scene", f"its human skeleton differs from the avatar by {1000 * worst:.1f} mm; pass "
                                  "the avatar options (--avatar/--skeleton/--bone-lengths/...) it was built with")


# --------------------------------------------------------------------------- contacts.json

def _vec(v: NDArray[np.float64]) -> list[float]:
    return [float(x) for x in v]


def contacts_to_dict(cs: ContactSet) -> dict:
    """The JSON-ready dict of a :class:`ContactSet` (see the module docstring)."""
    return {
        "format": FORMAT, "version": VERSION, "units": "m", "quat_order": "wxyz",
        "interaction": cs.interaction, "regions": list(cs.regions),
        "sigma": cs.sigma, "tau_d": cs.tau_d, "tau_n": cs.tau_n,
        "max_distance": max_contact_distance(cs.sigma, cs.tau_d), "seed": cs.seed,
        "num_object_points": cs.num_object_points, "normal_test": NORMAL_TEST,
        "frames": "human_point/human_normal in the named body's MuJoCo frame at the static pose; "
                  "object_point/object_normal in the object frame",
        "object_pose": {"position": _vec(cs.object_position), "quaternion_wxyz": _vec(cs.object_quat)},
        "pairs": [{"body": p.body, "region": p.region, "human_point": _vec(p.human_point),
                   "human_normal": _vec(p.human_normal), "object_point": _vec(p.object_point),
                   "object_normal": _vec(p.object_normal), "distance": p.distance, "signed_gap": p.signed_gap,
                   "object_index": p.object_index, "human_vertex": p.human_vertex, "frame": p.frame}
                  for p in cs.pairs],
    }


def write_contacts(cs: ContactSet, path: str | os.PathLike[str], overwrite: bool = False) -> Path:
    """Write ``contacts.json`` atomically (temporary file + rename); refuse to replace an existing file
    unless ``overwrite``."""
    from anchorhoi_sim.outputs import check_output_file, staged_file

    out = check_output_file(path, overwrite, (), kind=CONTACTS_KIND)
    text = json.dumps(contacts_to_dict(cs), indent=1, allow_nan=False) + "\n"
    with staged_file(out, CONTACTS_KIND, overwrite) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return out


#: ``kind`` recorded for contacts files (:mod:`anchorhoi_sim.outputs`).
CONTACTS_KIND = "contacts"


def _number(v: object, what: str, src: str) -> float:
    x = json_number(v)
    if x is None or abs(x) > MAX_CONTACT_VALUE:
        shown = "a huge integer" if isinstance(v, int) and not isinstance(v, bool) and abs(v) > 10**30 else repr(v)[:40]
        raise InputError(src, f"{what} must be a finite number of at most {MAX_CONTACT_VALUE:g}, got {shown}")
    return x


def _index(v: object, what: str, src: str) -> int:
    """An integer index in ``[-1, 2**31)`` (-1: none)."""
    if isinstance(v, bool) or not isinstance(v, int) or not -1 <= v < 2 ** 31:
        raise InputError(src, f"{what} must be an integer index (-1 for none), got {repr(v)[:40]}")
    return v


def _vector(v: object, what: str, src: str, unit: bool = False) -> NDArray[np.float64]:
    if not isinstance(v, list) or len(v) != 3:
        raise InputError(src, f"{what} must be a list of 3 numbers")
    arr = np.array([_number(x, what, src) for x in v])
    if unit and abs(np.linalg.norm(arr) - 1.0) > 1e-3:
        raise InputError(src, f"{what} must be a unit vector, has length {np.linalg.norm(arr):.4g}")
    return arr


def contacts_from_dict(data: object, src: str = "contacts.json") -> ContactSet:
    """Parse and validate the dict of a ``contacts.json``; problems are :class:`InputError`."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(src, f"not a contacts file (expected \"format\": \"{FORMAT}\")")
    if data.get("version") != VERSION:
        raise InputError(src, f"unsupported contacts version {data.get('version')!r} (this reader: {VERSION})")
    for key in ("regions", "sigma", "tau_d", "tau_n", "seed", "num_object_points", "pairs", "object_pose"):
        if key not in data:
            raise InputError(src, f"missing key {key!r}")
    table = load_contact_table()["regions"]
    regions = data["regions"]
    if not isinstance(regions, list) or not all(isinstance(r, str) and r in table for r in regions):
        raise InputError(src, f"regions must be a list of known regions ({', '.join(table)})")
    sigma, tau_d, tau_n = (_number(data[k], k, src) for k in ("sigma", "tau_d", "tau_n"))
    if not (sigma > 0 and 0 < tau_d < 1 and 0 < tau_n <= 2):
        raise InputError(src, "need sigma > 0, 0 < tau_d < 1 and 0 < tau_n <= 2")
    seed, n_o = data["seed"], data["num_object_points"]
    if not isinstance(seed, int) or isinstance(seed, bool) or not isinstance(n_o, int) or n_o < 1:
        raise InputError(src, "seed and num_object_points must be integers (num_object_points >= 1)")
    pose = data["object_pose"]
    if not isinstance(pose, dict) or "position" not in pose or "quaternion_wxyz" not in pose:
        raise InputError(src, "object_pose must hold position and quaternion_wxyz")
    pos = _vector(pose["position"], "object_pose.position", src)
    q = pose["quaternion_wxyz"]
    if not isinstance(q, list) or len(q) != 4:
        raise InputError(src, "object_pose.quaternion_wxyz must be 4 numbers")
    quat = np.array([_number(x, "object_pose.quaternion_wxyz", src) for x in q])
    if abs(np.linalg.norm(quat) - 1.0) > 1e-3:
        raise InputError(src, "object_pose.quaternion_wxyz must be a unit quaternion")
    from anchorhoi_sim.avatar.skeleton import SMPLX_JOINT_NAMES

    if not isinstance(data["pairs"], list):
        raise InputError(src, "pairs must be a list")
    pairs = []
    for n, p in enumerate(data["pairs"]):
        where = f"pair {n}"
        if not isinstance(p, dict):
            raise InputError(src, f"{where} must be an object")
        missing = [k for k in ("body", "human_point", "human_normal", "object_point", "object_normal", "distance")
                   if k not in p]
        if missing:
            raise InputError(src, f"{where} lacks {', '.join(missing)}")
        if p["body"] not in SMPLX_JOINT_NAMES:
            raise InputError(src, f"{where}: unknown body {p['body']!r} (expected an SMPL-X joint name)")
        dist = _number(p["distance"], f"{where} distance", src)
        if dist < 0:
            raise InputError(src, f"{where}: distance must be >= 0, got {dist}")
        region = p.get("region", "")
        if not isinstance(region, str):
            raise InputError(src, f"{where}: region must be a string")
        frame = p.get("frame", 0)
        if not isinstance(frame, int) or isinstance(frame, bool) or not 0 <= frame < 2 ** 31:
            raise InputError(src, f"{where}: frame must be a non-negative integer, got {frame!r}")
        pairs.append(ContactPair(
            body=p["body"], region=region,
            human_point=_vector(p["human_point"], f"{where} human_point", src),
            human_normal=_vector(p["human_normal"], f"{where} human_normal", src, unit=True),
            object_point=_vector(p["object_point"], f"{where} object_point", src),
            object_normal=_vector(p["object_normal"], f"{where} object_normal", src, unit=True),
            distance=dist, signed_gap=_number(p.get("signed_gap", dist), f"{where} signed_gap", src),
            object_index=_index(p.get("object_index", -1), f"{where} object_index", src),
            human_vertex=_index(p.get("human_vertex", -1), f"{where} human_vertex", src),
            frame=frame))
    interaction = data.get("interaction")
    if interaction is not None and not isinstance(interaction, str):
        raise InputError(src, "interaction must be a string or null")
    return ContactSet(tuple(pairs), interaction, tuple(regions), sigma, tau_d, tau_n, seed, n_o, pos, quat)


def read_contacts(path: str | os.PathLike[str]) -> ContactSet:
    """Read and validate ``contacts.json``; every problem is one-line :class:`InputError`."""
    return contacts_from_dict(read_json_file(path, "contacts"), str(Path(path)))
