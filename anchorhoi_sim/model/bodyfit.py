"""Per-body collision capsules and mass properties, fitted to the avatar's skin-weight partition.

No shrink factors: each body's capsule comes from the vertices whose largest skinning weight is that
body's (principal axis, axial extent and robust radial radius of that vertex set), and each body's
mass is its share of the closed mesh's volume times a density (or scaled to a target total mass).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.avatar.rig import RiggedAvatar
from anchorhoi_sim.conventions import mat_to_quat

#: Radial percentile of a body's surface vertices used as its capsule radius. The median keeps the
#: capsule inside the surface where the partition bulges at joints.
RADIUS_PERCENTILE = 50.0
#: Axial trim: the capsule spans this central quantile range of the vertices along its axis.
AXIAL_QUANTILES = (0.02, 0.98)
#: A partition whose thinnest principal spread is below this fraction of the middle one is flat
#: (a hand): it gets a box, because a capsule around it would stand off the flat faces.
FLATNESS_FOR_BOX = 0.65
#: Smallest box half-thickness as a fraction of its middle half-size (for one-sided skin patches).
MIN_BOX_THICKNESS_RATIO = 0.2


@dataclass(frozen=True)
class Capsule:
    """A capsule in world rest coordinates: segment ``a``-``b`` (metres) and ``radius`` (metres)."""

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    radius: float

    @property
    def center(self) -> NDArray[np.float64]:
        return 0.5 * (self.a + self.b)

    @property
    def half_length(self) -> float:
        return 0.5 * float(np.linalg.norm(self.b - self.a))

    @property
    def volume(self) -> float:
        r, h = self.radius, 2 * self.half_length
        return float(np.pi * r * r * h + 4.0 / 3.0 * np.pi * r ** 3)


@dataclass(frozen=True)
class Box:
    """An oriented box in world rest coordinates: ``center`` (m), ``axes`` (3, 3) columns = box axes,
    ``half_sizes`` (3,) metres."""

    center: NDArray[np.float64]
    axes: NDArray[np.float64]
    half_sizes: NDArray[np.float64]

    @property
    def volume(self) -> float:
        return float(8.0 * np.prod(self.half_sizes))


@dataclass(frozen=True)
class Hull:
    """A convex hull in world rest coordinates: ``vertices`` (N, 3) metres, ``faces`` (F, 3)."""

    vertices: NDArray[np.float64]
    faces: NDArray[np.int_]

    @property
    def center(self) -> NDArray[np.float64]:
        import trimesh

        return np.asarray(trimesh.Trimesh(self.vertices, self.faces, process=False).center_mass, float)


CollisionShape = Capsule | Box | Hull
#: Collision shape families ``build`` can fit: primitives (capsules, boxes for flat parts) or hulls.
COLLISION_KINDS = ("primitive", "hull")
DEFAULT_COLLISION = "hull"
#: Cap on vertices of a human collision hull (MJX / MuJoCo Warp want small hulls).
MAX_HULL_VERTICES = 48


@dataclass(frozen=True)
class BodyInertial:
    """Mass properties of one body in world rest coordinates (body frames are world-aligned)."""

    mass: float                    # kg
    com: NDArray[np.float64]       # (3,) m
    inertia: NDArray[np.float64]   # (3, 3) about the COM, kg m^2


def fit_capsule(points: NDArray[np.float64]) -> Capsule:
    """Fit a capsule to surface points ``(N, 3)`` of one body segment."""
    c = points.mean(axis=0)
    X = points - c
    _, _, vt = np.linalg.svd(X, full_matrices=False)
    axis = vt[0]
    t = X @ axis
    radial = np.linalg.norm(X - np.outer(t, axis), axis=1)
    lo, hi = np.quantile(t, AXIAL_QUANTILES)
    core = (t >= lo + 0.2 * (hi - lo)) & (t <= hi - 0.2 * (hi - lo))
    radius = float(np.percentile(radial[core] if core.sum() >= 8 else radial, RADIUS_PERCENTILE))
    # The segment ends stop one radius short of the extreme vertices so the caps stay on the surface.
    half = max(0.5 * (hi - lo) - radius, 0.0)
    mid = c + axis * 0.5 * (lo + hi)
    return Capsule(mid - half * axis, mid + half * axis, radius)


def fit_box(points: NDArray[np.float64]) -> Box:
    """Fit an oriented box to surface points ``(N, 3)``: principal axes, central-quantile extents."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    axes = vt.T.copy()
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    local = (points - c) @ axes
    lo, hi = np.quantile(local, AXIAL_QUANTILES[0], axis=0), np.quantile(local, AXIAL_QUANTILES[1], axis=0)
    half = 0.5 * (hi - lo)
    # A one-sided skin patch has no thickness of its own; give it a solid's minimum thickness.
    half[2] = max(half[2], MIN_BOX_THICKNESS_RATIO * half[1], 0.005)
    return Box(c + axes @ (0.5 * (lo + hi)), axes, half)


def _outside_distance(hull, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """How far each point ``(N, 3)`` lies outside a convex ``hull`` (largest face-plane distance)."""
    plane = np.einsum("fi,fi->f", hull.face_normals, hull.triangles[:, 0])
    return (points @ hull.face_normals.T - plane).max(axis=1)


def fit_hull(points: NDArray[np.float64], max_vertices: int = MAX_HULL_VERTICES) -> Hull:
    """Convex hull of surface points ``(N, 3)`` with at most ``max_vertices`` vertices.

    Greedy and incremental, like quickhull stopped early: start from the extreme points along the
    principal axes, then keep adding the point farthest outside the current hull, which minimises the
    worst skin-outside-hull distance for the vertex budget.
    """
    import trimesh

    candidates = np.asarray(trimesh.convex.convex_hull(points).vertices, float)
    if len(candidates) > max_vertices:
        c = candidates.mean(axis=0)
        _, _, vt = np.linalg.svd(candidates - c, full_matrices=False)
        proj = (candidates - c) @ vt.T
        chosen = sorted({int(i) for k in range(3) for i in (proj[:, k].argmin(), proj[:, k].argmax())})
        while len(chosen) < max_vertices:
            hull = trimesh.convex.convex_hull(candidates[chosen])
            gap = _outside_distance(hull, candidates)
            gap[chosen] = -np.inf
            if gap.max() <= 1e-6:
                break
            chosen.append(int(gap.argmax()))
        candidates = candidates[chosen]
    hull = trimesh.convex.convex_hull(candidates)
    return Hull(np.asarray(hull.vertices, float), np.asarray(hull.faces, np.int64))


def fit_collision_shape(points: NDArray[np.float64]) -> CollisionShape:
    """A capsule, or a box for flat vertex sets (see :data:`FLATNESS_FOR_BOX`)."""
    spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if spread[2] < FLATNESS_FOR_BOX * spread[1]:
        return fit_box(points)
    return fit_capsule(points)


def fit_capsules(avatar: RiggedAvatar, kind: str = DEFAULT_COLLISION) -> list[CollisionShape]:
    """One collision shape per joint (body) of ``avatar``, from its skin-weight partition.

    ``kind="primitive"``: a capsule, or a box where the partition is flat. ``kind="hull"``: the convex
    hull of the partition (at most :data:`MAX_HULL_VERTICES` vertices), which follows tapered limbs.
    """
    if kind not in COLLISION_KINDS:
        raise ValueError(f"unknown collision kind {kind!r}; one of {COLLISION_KINDS}")
    part = avatar.partition()
    caps = []
    for j in range(avatar.num_joints):
        pts = avatar.vertices[part == j]
        if len(pts) < 8:
            # A body that dominates no vertex (e.g. its weights overlap a neighbour's everywhere):
            # take the vertices where its own influence is strongest.
            w = avatar.weights[:, j]
            pts = avatar.vertices[w >= 0.5 * w.max()] if w.max() > 0 else pts
        if len(pts) < 8:
            raise ValueError(f"body '{avatar.joint_names[j]}' owns only {len(pts)} vertices; cannot fit a capsule")
        caps.append(fit_hull(pts) if kind == "hull" else fit_collision_shape(pts))
    return caps


def partition_volumes(avatar: RiggedAvatar) -> NDArray[np.float64]:
    """``(J,)`` volume (m^3) of each body's share of the closed mesh.

    Each face goes to the body owning most of its vertices; a body's volume is the signed volume of
    the cones from its joint to its faces, rescaled so the shares sum to the exact mesh volume.
    """
    part = avatar.partition()
    tri = avatar.vertices[avatar.faces]                                   # (F, 3, 3)
    owner = np.array([np.bincount(row, minlength=avatar.num_joints).argmax()
                      for row in part[avatar.faces]])
    apex = avatar.joints[owner]
    cone = np.einsum("fi,fi->f", tri[:, 0] - apex, np.cross(tri[:, 1] - apex, tri[:, 2] - apex)) / 6.0
    total = np.einsum("fi,fi->f", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    vol = np.bincount(owner, weights=cone, minlength=avatar.num_joints)
    vol = np.clip(vol, 1e-6, None)
    return vol * (total / vol.sum())


def shape_inertia(shape: CollisionShape, mass: float) -> NDArray[np.float64]:
    """``(3, 3)`` inertia (kg m^2) of a solid shape of ``mass`` about its centre, world axes."""
    if isinstance(shape, Capsule):
        return capsule_inertia(shape, mass)
    if isinstance(shape, Hull):
        import trimesh

        mesh = trimesh.Trimesh(shape.vertices, shape.faces, process=False)
        return np.asarray(mesh.moment_inertia, float) * (mass / max(mesh.volume, 1e-12))
    a, b, c = 2 * shape.half_sizes
    local = mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    return shape.axes @ local @ shape.axes.T


def principal_inertia(inertia: NDArray[np.float64], floor: float = 1e-9) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Principal moments ``(3,)`` (kg m^2, ascending) and the w,x,y,z quaternion of the principal axes
    of a ``(3, 3)`` inertia, made acceptable to MuJoCo: every moment at least ``floor`` and the largest
    no more than the sum of the other two, with a margin (1e-4 relative) that survives MJCF's 6
    significant digits. A nearly flat convex hull gives moments on that limit, where rounding breaks it
    and MuJoCo then refuses the model ("inertia must satisfy A + B >= C")."""
    evals, evecs = np.linalg.eigh(np.asarray(inertia, dtype=float))
    if np.linalg.det(evecs) < 0:
        evecs[:, 0] *= -1
    evals = np.maximum(evals, floor)
    evals[2] = min(evals[2], (evals[0] + evals[1]) * (1.0 - 1e-4))
    return evals, mat_to_quat(evecs)


def set_explicit_inertial(body, mass: float, com: NDArray[np.float64], inertia: NDArray[np.float64]) -> None:
    """Give an ``mujoco.MjsBody`` an explicit inertial: ``mass`` (kg), ``com`` ``(3,)`` (m, body frame)
    and ``inertia`` ``(3, 3)`` about the COM (kg m^2, body axes), as principal moments and axes.

    MuJoCo's MJCF writer leaves out an ``<inertial>`` whose position is exactly zero, and the model read
    back then takes its mass from the geoms; a COM exactly at the body origin is moved by 1e-12 m so the
    written file keeps it."""
    com = np.asarray(com, dtype=float)
    body.explicitinertial = True
    body.mass = float(mass)
    body.ipos = com if np.any(com != 0.0) else np.array([1e-12, 0.0, 0.0])
    body.inertia, body.iquat = principal_inertia(inertia)


def capsule_inertia(cap: Capsule, mass: float) -> NDArray[np.float64]:
    """``(3, 3)`` inertia (kg m^2) about the centre of a solid capsule of ``mass``, world axes."""
    r, h = cap.radius, 2 * cap.half_length
    v_cyl, v_caps = np.pi * r * r * h, 4.0 / 3.0 * np.pi * r ** 3
    rho = mass / (v_cyl + v_caps)
    m_cyl, m_caps = rho * v_cyl, rho * v_caps
    i_axial = m_cyl * r * r / 2 + m_caps * 2 * r * r / 5
    i_perp = m_cyl * (h * h / 12 + r * r / 4) + m_caps * (2 * r * r / 5 + h * h / 4 + 3 * h * r / 8)
    if cap.half_length > 0:
        u = (cap.b - cap.a) / (2 * cap.half_length)
    else:
        u = np.array([0.0, 0.0, 1.0])
    return i_perp * np.eye(3) + (i_axial - i_perp) * np.outer(u, u)


def body_inertials(avatar: RiggedAvatar, capsules: list[CollisionShape], density: float | None = 1000.0,
                   total_mass: float | None = None) -> list[BodyInertial]:
    """Per-body mass (from partition volume × ``density``, or scaled to ``total_mass`` kg), with the
    COM and inertia of the body's fitted collision shape carrying that mass."""
    vol = partition_volumes(avatar)
    if total_mass is not None:
        masses = vol * (total_mass / vol.sum())
    else:
        masses = vol * float(density if density is not None else 1000.0)
    return [BodyInertial(float(m), cap.center, shape_inertia(cap, float(m))) for m, cap in zip(masses, capsules)]
