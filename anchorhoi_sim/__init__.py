"""anchorhoi_sim: the physics-aware motion stage of AnchorHOI.

Data flow (one way): avatar + object mesh -> ``build`` (MuJoCo MJCF bundle) -> ``compose``
(static HOI as frame 0) -> ``track`` (anchor keypoints -> motion) -> ``check`` -> ``export`` / ``replay``.

Conventions live in :mod:`anchorhoi_sim.conventions`: SI units, Z-up world, w,x,y,z quaternions,
OpenCV pinhole cameras, SMPL-X joint names.
"""

from anchorhoi_sim._compat import choose_gl_backend as _choose_gl_backend

_choose_gl_backend()  # headless machines render offscreen with EGL/OSMesa unless MUJOCO_GL says otherwise

__version__ = "0.1.0"
__all__ = ["__version__"]
