"""Retargeting a tracked run onto a user's robot (MJCF or URDF): ``anchorhoi-sim retarget``.

:mod:`.robot` loads the robot file, :mod:`.mapping` maps its bodies to SMPL-X joints, :mod:`.scene`
writes the robot run's scene, :mod:`.targets` scales the human's motion to the robot, :mod:`.solve`
solves the robot's motion, :mod:`.metrics` measures it, :mod:`.exports` writes the trainers' layouts
and :mod:`.run` ties them together (:mod:`.cli` registers the command).
"""
