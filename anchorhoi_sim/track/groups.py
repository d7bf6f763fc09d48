"""Contact groups that can grasp: hands and forearms hold an object off its support; thighs,
buttocks, back and feet only rest on it (a chair being sat on stays where it stands)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: Bodies that can grasp (hold an object off its support).
GRASP_BODIES = frozenset({"left_wrist", "right_wrist", "left_elbow", "right_elbow"})


def grasp_mask(groups: tuple[str, ...]) -> NDArray[np.bool_]:
    """``(C,)`` whether each contact group can move the object."""
    return np.array([g in GRASP_BODIES for g in groups], dtype=bool)


def grasping_groups(labels: NDArray[np.uint8], groups: tuple[str, ...]) -> NDArray[np.int_]:
    """``(T,)`` how many grasping contact groups are engaged on each frame."""
    mask = grasp_mask(groups)
    return labels[:, mask].astype(int).sum(axis=1) if labels.size and mask.any() else np.zeros(len(labels), int)


def object_held(labels: NDArray[np.uint8], groups: tuple[str, ...]) -> NDArray[np.bool_]:
    """``(T,)`` frames where a grasping contact group is engaged (the object may move)."""
    return grasping_groups(labels, groups) > 0
