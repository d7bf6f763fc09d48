"""Sanity checks of a written scene: loads, steps, masses, and rest-pose contacts."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import mujoco
import numpy as np

from anchorhoi_sim.model.object import OBJECT_BODY
from anchorhoi_sim.model.scene import STATIC_KEY


@dataclass(frozen=True)
class SceneReport:
    nq: int
    nv: int
    nbody: int
    human_mass_kg: float
    object_mass_kg: float
    steps: int
    finite_after_steps: bool
    self_contacts_not_excluded: int
    max_floor_penetration_mm: float
    human_object_contacts: int

    def as_dict(self) -> dict:
        return asdict(self)


def _is_human(model: mujoco.MjModel, geom: int) -> bool:
    body = model.geom_bodyid[geom]
    return body != 0 and model.body(body).name != OBJECT_BODY


def check_scene(scene_xml: str | os.PathLike[str], steps: int = 1000, key: str = STATIC_KEY) -> SceneReport:
    """Load ``scene_xml`` (made absolute here; MuJoCo resolves its asset paths against the scene file's own
    directory, never the working directory), inspect the ``key`` pose, then step."""
    model = mujoco.MjModel.from_xml_path(str(Path(os.path.abspath(scene_xml))))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, key))
    mujoco.mj_forward(model, data)
    self_contacts, floor_pen, human_object = 0, 0.0, 0
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    for c in data.contact[: data.ncon]:
        h1, h2 = _is_human(model, c.geom1), _is_human(model, c.geom2)
        if h1 and h2:
            self_contacts += 1   # MuJoCo already dropped excluded pairs
        elif (h1 or h2) and floor in (c.geom1, c.geom2):
            floor_pen = max(floor_pen, -1000.0 * c.dist)
        elif (h1 or h2) and obj in (model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]):
            human_object += 1
    for _ in range(steps):
        mujoco.mj_step(model, data)
    finite = bool(np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel)))
    pelvis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    return SceneReport(model.nq, model.nv, model.nbody, float(model.body_subtreemass[pelvis]),
                       float(model.body_subtreemass[obj]), steps, finite, self_contacts, floor_pen, human_object)
