"""The rigged avatar every builder consumes, and linear blend skinning."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class RiggedAvatar:
    """A skinned human at rest (T-pose), in the Z-up world frame with the feet on the floor (z = 0).

    Attributes:
        name: ``"mannequin"`` or ``"smplx"`` (free text for users).
        joint_names: ``(J,)`` SMPL-X joint names; ``joint_names[0]`` is the root (pelvis).
        parents: ``(J,)`` parent index per joint, ``-1`` for the root; parents precede children.
        joints: ``(J, 3)`` rest joint positions, metres.
        vertices: ``(V, 3)`` rest surface vertices, metres (a closed, outward-oriented mesh).
        faces: ``(F, 3)`` triangle vertex indices.
        weights: ``(V, J)`` linear-blend skinning weights, rows sum to 1.
        rest_offset: ``(3,)`` translation (metres, Z-up) that was added to the source model's
            coordinates to put the feet on the floor; exporters subtract it to recover e.g. SMPL-X
            ``transl``.
        source: free-form provenance (model file, betas, height) recorded in the scene manifest.
    """

    name: str
    joint_names: tuple[str, ...]
    parents: NDArray[np.int_]
    joints: NDArray[np.float64]
    vertices: NDArray[np.float64]
    faces: NDArray[np.int_]
    weights: NDArray[np.float64]
    rest_offset: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    source: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        J = len(self.joint_names)
        if self.parents.shape != (J,) or self.joints.shape != (J, 3):
            raise ValueError("joint_names, parents and joints disagree in length")
        if self.weights.shape != (len(self.vertices), J):
            raise ValueError(f"weights must be (V, J) = ({len(self.vertices)}, {J}), got {self.weights.shape}")
        for j, p in enumerate(self.parents):
            if p >= j:
                raise ValueError("parents must precede their children")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def joint_index(self, name: str) -> int:
        return self.joint_names.index(name)

    @property
    def height(self) -> float:
        """Standing height at rest, metres (top of the mesh above the floor)."""
        return float(self.vertices[:, 2].max() - self.vertices[:, 2].min())

    def partition(self) -> NDArray[np.int_]:
        """``(V,)`` index of the joint with the largest skinning weight per vertex."""
        return np.argmax(self.weights, axis=1)


def forward_kinematics(parents: NDArray[np.int_], rest_joints: NDArray[np.float64],
                       local_rotations: NDArray[np.float64], root_translation: NDArray[np.float64]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World joint rotations ``(J, 3, 3)`` and positions ``(J, 3)``.

    ``local_rotations`` ``(J, 3, 3)`` rotate each joint relative to its parent about the joint's rest
    position (rest frames are world-aligned); ``root_translation`` ``(3,)`` displaces the root joint.
    """
    J = len(parents)
    Rw = np.empty((J, 3, 3))
    pw = np.empty((J, 3))
    for j in range(J):
        p = parents[j]
        if p < 0:
            Rw[j] = local_rotations[j]
            pw[j] = rest_joints[j] + root_translation
        else:
            Rw[j] = Rw[p] @ local_rotations[j]
            pw[j] = pw[p] + Rw[p] @ (rest_joints[j] - rest_joints[p])
    return Rw, pw


def skin(avatar: RiggedAvatar, world_rotations: NDArray[np.float64], world_positions: NDArray[np.float64],
         vertices: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Linear blend skinning: posed vertices ``(V, 3)`` from world joint rotations ``(J, 3, 3)`` and
    positions ``(J, 3)`` (e.g. MuJoCo ``xmat``/``xpos`` of the human bodies, whose rest frames are
    world-aligned at the rest joints)."""
    v = avatar.vertices if vertices is None else vertices
    # Per-joint transform of a rest point x: R_j (x - J_j) + p_j
    local = v[None, :, :] - avatar.joints[:, None, :]                       # (J, V, 3)
    moved = np.einsum("jab,jvb->jva", world_rotations, local) + world_positions[:, None, :]
    return np.einsum("vj,jva->va", avatar.weights, moved)
