"""The terms of the tracking objective, one module each, and the one place they are assembled.

:func:`build_terms` turns a problem (its settings, observations and per-frame schedule) into the
immutable tuple of terms an evaluation sweeps; the order is the order of the rows within a frame and
of the costs. The interface: :mod:`~anchorhoi_sim.track.terms.base`.
"""

from __future__ import annotations

from collections.abc import Collection

import mujoco
import numpy as np

from anchorhoi_sim.track.feet import stance_body_ids
from anchorhoi_sim.track.heading import HEADING_BODY, object_axis
from anchorhoi_sim.track.level import UP
from anchorhoi_sim.track.problem import TrackProblem
from anchorhoi_sim.track.tangent import root_linear_dofs
from anchorhoi_sim.track.terms.balance import Balance, balance
from anchorhoi_sim.track.terms.base import CouplingTerm, Term
from anchorhoi_sim.track.terms.contact import Contact
from anchorhoi_sim.track.terms.drag_heading import DragHeading
from anchorhoi_sim.track.terms.foot_flat import FootFlat
from anchorhoi_sim.track.terms.ground import Ground, ground
from anchorhoi_sim.track.terms.held import Held, anchor_body_ids
from anchorhoi_sim.track.terms.keypoints import Keypoints
from anchorhoi_sim.track.terms.mask import Mask
from anchorhoi_sim.track.terms.object_level import ObjectLevel
from anchorhoi_sim.track.terms.object_support import ObjectSupport, object_support
from anchorhoi_sim.track.terms.pelvis_roll import PelvisRoll
from anchorhoi_sim.track.terms.penetration import Penetration, penetration
from anchorhoi_sim.track.terms.prior import Prior
from anchorhoi_sim.track.terms.stance import Stance
from anchorhoi_sim.track.terms.static import Static
from anchorhoi_sim.track.terms.temporal import Temporal

__all__ = ["CouplingTerm", "Term", "build_terms"]


def build_terms(problem: TrackProblem, only: Collection[str] | None = None,
                dense_penetration: bool = False) -> tuple[Term, ...]:
    """The terms of ``problem`` with rows to contribute, in row order; ``only``: just those with a
    listed cost id (``Term.cost_names``; ``accel`` and ``velocity`` select the two halves of the
    temporal term); ``dense_penetration``: one penetration row per pair."""
    m, lay, w = problem.model, problem.layout, problem.settings.terms
    feet = stance_body_ids(m)                          # (side, ankle | toe); -1 where the model lacks one
    has_feet = bool((feet >= 0).all())
    anchors = anchor_body_ids(m)
    masks = problem.object_masks is not None and problem.object_outline is not None
    candidates = (
        (Keypoints, True, lambda: Keypoints(w.keypoints, problem.site_ids, problem.kp_xy, problem.kp_conf,
                                              problem.K, problem.dist, problem.R, problem.t,
                                              problem.keypoint_blends)),
        (Contact, bool(problem.contacts), lambda: Contact(
            w.contact.weight, tuple(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, c.body) for c in problem.contacts),
            lay.object_body, np.array([c.human_point for c in problem.contacts], float),
            np.array([c.object_point for c in problem.contacts], float), problem.contact_weight)),
        (Penetration, len(problem.pen_pairs) > 0, lambda: penetration(
            w.penetration.weight, problem.pen_pairs, problem.pen_margin, problem.pen_kind, m, dense_penetration)),
        (Ground, True, lambda: ground(w.ground, m, problem.ground_geoms, problem.ground_weight, problem.foot_ground)),
        (ObjectSupport, problem.object_support is not None,
         lambda: object_support(w.object_support.weight, m, problem.object_support)),
        (DragHeading, problem.drag_heading is not None, lambda: DragHeading(
            w.drag_heading, problem.drag_heading, lay.object_body,
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, HEADING_BODY), object_axis(problem))),
        (ObjectLevel, problem.object_level is not None, lambda: ObjectLevel(
            w.object_level, problem.object_level, lay.object_body, problem.static_object_direction(UP))),
        (Balance, problem.balance is not None,
         lambda: balance(w.balance, m, lay.object_body, problem.balance, problem.balance_object)),
        (FootFlat, problem.foot_ground is not None and w.foot_flat.weight > 0 and has_feet,
         lambda: FootFlat(w.foot_flat, feet[:, 0], problem.foot_ground)),
        (Mask, masks, lambda: Mask(w.mask, lay.object_body, problem.object_outline, problem.object_masks,
                                     problem.K, problem.R, problem.t, problem.object_surface, w.mask_surface)),
        (PelvisRoll, w.pelvis_roll.weight > 0, lambda: PelvisRoll(w.pelvis_roll, m.body(HEADING_BODY).id)),
        (Static, True, lambda: Static(w.static.weight, problem.static_qpos, lay, problem.first_frame)),
        (Prior, True, lambda: Prior(problem.prior_weights(), problem.prior_targets(), lay)),
        (Temporal, True, lambda: Temporal(m, w.accel, w.velocity, lay, root_linear_dofs(m, lay),
                                            problem.object_rest, only is None or "accel" in only,
                                            only is None or "velocity" in only)),
        (Stance, problem.stance is not None and has_feet, lambda: Stance(w.stance, feet, problem.stance)),
        (Held, problem.held is not None and w.held.weight > 0 and len(anchors) > 0, lambda: Held(
            w.held, anchors, lay.object_qpos[:3], lay.object_dofs[:3], problem.held)),
    )
    return tuple(make() for cls, present, make in candidates
                 if present and (only is None or set(cls.costs or (cls.name,)) & set(only)))
