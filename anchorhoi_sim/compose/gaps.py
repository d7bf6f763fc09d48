"""Close the gap between the static HOI's interacting regions and the object.

A static HOI declares an interaction (a hand holds the box) but the avatar's skin need not meet the
captured object: the avatar's hand is not the captured hand, and the fingers of a real grip hold the
object 10-15 cm from the wrist joint. Contact keypoints are taken only where the skin meets the
object (:mod:`anchorhoi_sim.contacts`), so a region a few centimetres short gets none. Here each
region of the interaction whose collision geoms stop short of the object by more than ``touch_tol``
but no more than ``reach_tol`` is moved onto it: its body's origin gets a 3D target displaced by the
gap (the closest points of its geoms and the object's hulls, less ``margin``), every other body keeps
its place as a target, and the pose is refitted with the pose prior and the penetration residuals
(joint limits as bounds). A region farther off is not part of the static contact and is left alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import mujoco
import numpy as np

from anchorhoi_sim.compose.constants import PENETRATION_WEIGHT_M, PRIOR_WEIGHT_M
from anchorhoi_sim.compose.fitter import PoseFitter
from anchorhoi_sim.compose.geometry import body_positions, build_scene_model, penetration_depths
from anchorhoi_sim.contacts import load_contact_table
from anchorhoi_sim.model.proximity import closest_points, object_hull_geoms, region_geoms

#: m: a region this close already touches.
TOUCH_TOL = 0.01
#: m: a region farther than this is not in the static contact.
REACH_TOL = 0.06
#: m: how far short of the object's surface a moved region's geoms end (the refit's penetration margin).
MARGIN = 0.002


def close_contact_gaps(result, asset, regions: Sequence[str], *, touch_tol: float = TOUCH_TOL,
                       reach_tol: float = REACH_TOL):
    """``result`` (a :class:`~anchorhoi_sim.compose.pipelines.ComposeResult`) with the regions named in
    ``regions`` that stop ``touch_tol``-``reach_tol`` m short of the object moved onto it (module
    docstring); ``metrics["gaps_closed"]`` says per region the gap before and after and how far its
    body moved (mm), ``metrics["gaps_left"]`` the regions out of reach (gap in mm)."""
    model = build_scene_model(result.avatar, asset, result.object_pose)
    names = list(result.avatar.joint_names)
    q = np.concatenate([result.human_qpos, result.object_pose[0], result.object_pose[1]])
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    hulls = object_hull_geoms(model)
    table = load_contact_table()["regions"]
    targets = body_positions(model, q, names)
    moves, left = {}, {}
    for r in regions:
        gap, p_region, p_object, _ = closest_points(model, d, region_geoms(model, r), hulls)
        if gap <= touch_tol:
            continue
        if gap > reach_tol:
            left[r] = 1000 * gap
            continue
        body = table[r]["bodies"][0]
        step = (p_object - p_region) * (1.0 - MARGIN / gap)
        targets[names.index(body)] += step
        moves[r] = (body, gap)
    if not moves:
        return replace(result, metrics={**result.metrics, "gaps_closed": {}, "gaps_left": left})
    fitter = PoseFitter(model, q, names)
    fitter.add_point_targets(targets, np.ones(len(names)), bodies=np.array([model.body(n).id for n in names]))
    fitter.add_prior(PRIOR_WEIGHT_M)
    fitter.add_penetration(PENETRATION_WEIGHT_M)
    q_new = fitter.qpos_of(fitter.solve())
    d.qpos[:] = q_new
    mujoco.mj_kinematics(model, d)
    before = body_positions(model, q, names)
    after = body_positions(model, q_new, names)
    closed = {}
    for r, (body, gap) in moves.items():
        now = closest_points(model, d, region_geoms(model, r), hulls)[0]
        i = names.index(body)
        closed[r] = {"body": body, "gap_before_mm": 1000 * gap, "gap_after_mm": 1000 * now,
                     "moved_mm": 1000 * float(np.linalg.norm(after[i] - before[i]))}
    pen_obj, pen_floor = penetration_depths(model, q_new, names)
    metrics = {**result.metrics, "gaps_closed": closed, "gaps_left": left,
               "penetration_mm": {"object": 1000 * pen_obj, "floor": 1000 * pen_floor},
               "max_body_moved_mm": 1000 * float(np.linalg.norm(after - before, axis=1).max())}
    return replace(result, human_qpos=q_new[:len(result.human_qpos)], metrics=metrics)
