"""Anatomical joint convention of the simulated human.

Every non-root SMPL-X body joint is three hinges in one body, named ``<joint>_x``, ``<joint>_y``,
``<joint>_z``, about the body's own axes. Body frames are world-aligned at the rest T-pose (x forward,
y left, z up). MuJoCo applies the hinges of a body in the order they are declared, each about the
frame left by the previous ones, so a joint's rotation is the **intrinsic** Euler product in
:attr:`JointSpec.order`, e.g. order ``"yxz"`` gives ``R = R_y(q_y) @ R_x(q_x) @ R_z(q_z)``.

The middle axis of each order is the one with the smallest range (< 90 degrees), so the hinge
chain is never at gimbal lock inside its limits. The root is a free joint (position + w,x,y,z
quaternion).

Sign reminders (right-hand rule, rest frame): +y bends the trunk forward and the knee into flexion,
-y flexes the hip (thigh forward); +x lowers the right arm and raises the left; on the left arm -z
swings it forward, on the right arm +z does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class JointSpec:
    """Limits and actuation of one 3-DoF human joint."""

    order: str                                       # intrinsic Euler order, e.g. "yxz"
    range_deg: dict[str, tuple[float, float]]       # per axis ("x", "y", "z"), degrees
    kp: float                                        # position-actuator stiffness, N m / rad
    damping: float                                   # joint damping, N m s / rad

    def range_rad(self, axis: str) -> tuple[float, float]:
        lo, hi = self.range_deg[axis]
        return float(np.deg2rad(lo)), float(np.deg2rad(hi))


def _mirror(spec: JointSpec, flip: str) -> JointSpec:
    """The other side's joint: axes in ``flip`` change sign (their ranges swap and negate)."""
    rng = {a: ((-hi, -lo) if a in flip else (lo, hi)) for a, (lo, hi) in spec.range_deg.items()}
    return JointSpec(spec.order, rng, spec.kp, spec.damping)


_LEFT: dict[str, JointSpec] = {
    "hip": JointSpec("yxz", {"y": (-125, 30), "x": (-30, 50), "z": (-45, 45)}, 300, 5.0),
    "knee": JointSpec("yxz", {"y": (0, 150), "x": (-10, 10), "z": (-25, 25)}, 250, 4.0),
    "ankle": JointSpec("yxz", {"y": (-40, 55), "x": (-30, 30), "z": (-30, 30)}, 120, 2.0),
    "foot": JointSpec("yxz", {"y": (-60, 35), "x": (-10, 10), "z": (-15, 15)}, 40, 1.0),
    "collar": JointSpec("xyz", {"x": (-15, 35), "y": (-20, 20), "z": (-35, 20)}, 150, 3.0),
    "shoulder": JointSpec("xyz", {"x": (-100, 100), "y": (-80, 80), "z": (-135, 50)}, 120, 2.0),
    "elbow": JointSpec("zxy", {"z": (-150, 0), "x": (-10, 10), "y": (-90, 90)}, 80, 1.5),
    "wrist": JointSpec("xyz", {"x": (-75, 75), "y": (-25, 25), "z": (-40, 40)}, 20, 0.5),
}
# Mirroring the left side through the x-z plane negates rotations about x and z.
_RIGHT = {k: _mirror(v, "xz") for k, v in _LEFT.items()}

JOINT_SPECS: dict[str, JointSpec] = {
    "spine1": JointSpec("yxz", {"y": (-30, 60), "x": (-30, 30), "z": (-35, 35)}, 400, 6.0),
    "spine2": JointSpec("yxz", {"y": (-20, 35), "x": (-20, 20), "z": (-25, 25)}, 400, 6.0),
    "spine3": JointSpec("yxz", {"y": (-20, 35), "x": (-20, 20), "z": (-25, 25)}, 400, 6.0),
    "neck": JointSpec("yxz", {"y": (-40, 60), "x": (-35, 35), "z": (-60, 60)}, 100, 2.0),
    "head": JointSpec("yxz", {"y": (-35, 45), "x": (-30, 30), "z": (-50, 50)}, 50, 1.0),
    **{f"left_{k}": v for k, v in _LEFT.items()},
    **{f"right_{k}": v for k, v in _RIGHT.items()},
}

ROOT_JOINT = "root"


def hinge_names(joint: str) -> list[str]:
    """MJCF hinge names of ``joint`` in declaration (Euler) order."""
    return [f"{joint}_{axis}" for axis in JOINT_SPECS[joint].order]


def euler_to_matrix(order: str, angles: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation ``(..., 3, 3)`` of intrinsic Euler ``angles`` ``(..., 3)`` (radians) in ``order``."""
    from scipy.spatial.transform import Rotation

    angles = np.asarray(angles, dtype=float)
    R = Rotation.from_euler(order.upper(), angles.reshape(-1, 3)).as_matrix()
    return R.reshape(angles.shape[:-1] + (3, 3))


def matrix_to_euler(order: str, R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Intrinsic Euler angles ``(..., 3)`` (radians, in ``order``) of rotations ``(..., 3, 3)``."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=float)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal-lock warning: the result is still valid
        e = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_euler(order.upper())
    return e.reshape(R.shape[:-2] + (3,))
