"""anchorhoi_sim: the physics-aware motion stage of AnchorHOI.

Data flow (one way): avatar + object mesh -> ``build`` (MuJoCo MJCF bundle) -> ``compose``
(static HOI as frame 0) -> ``track`` (anchor keypoints -> motion) -> ``check`` -> ``export`` / ``replay``.

Conventions live in :mod:`anchorhoi_sim.conventions`: SI units, Z-up world, w,x,y,z quaternions,
OpenCV pinhole cameras, SMPL-X joint names.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
