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
