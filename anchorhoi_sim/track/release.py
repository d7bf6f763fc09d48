"""Releases the arm contradicts: an object let go stays where it was let go.

The hypothesis test (:mod:`~anchorhoi_sim.track.labels`) decides from the keypoints whether a hand
holds the object. Without masks, a hand a few centimetres off in depth can look as if it let go while
it still carries the object; the object is then left resting where it was "released", and the arm,
which goes on as the keypoints show, moves through it.

A released object rests, and the arm that let go of it cannot pass through it. So, in the final
solve's start, a release after which the holding arm (upper arm, forearm, hand) sinks deeper than
``release_depth`` (collision shapes, m) into the resting object did not happen there: the hands that
held it keep holding it up to the last frame of that penetration, and the start is rebuilt. A few
rounds settle it (each moves a release later, to where the object then rests). Other bodies are left
out: a person sits on a chair they have just put down.
"""

from __future__ import annotations

from typing import Callable

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.track.groups import grasp_mask, object_held
from anchorhoi_sim.track.problem import TrackProblem

#: rounds of moving releases later (each rebuilds the start and measures it again).
MAX_ROUNDS = 4


def arm_bodies(model: mujoco.MjModel, group: str) -> frozenset[int]:
    """Body ids of the arm a grasping contact group hangs from: the subtree below the collar (upper
    arm, forearm, hand, fingers), or the group body's parent's subtree on a tree without collars."""
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, group)
    if b < 0:
        return frozenset()
    root = b
    while model.body_parentid[root] > 0 and not model.body(int(model.body_parentid[root])).name.endswith("collar"):
        root = int(model.body_parentid[root])
    if model.body_parentid[root] <= 0:                   # no collar above it: the parent's subtree
        root = int(model.body_parentid[b]) or b
    out, stack = set(), [root]
    while stack:
        k = stack.pop()
        out.add(k)
        stack.extend(int(c) for c in np.flatnonzero(model.body_parentid == k) if c != k)
    return frozenset(out)


def arm_object_depth(problem: TrackProblem, qpos: NDArray[np.float64], bodies: frozenset[int]
                     ) -> NDArray[np.float64]:
    """``(T,)`` m: deepest penetration of the collision geoms of ``bodies`` into the object per frame
    of ``qpos`` ``(T, nq)`` (exact ``mj_geomDistance``; 0 where apart)."""
    m = problem.model
    kind = problem.pen_kinds()
    pairs = [(int(a), int(b)) for (a, b), k in zip(problem.pen_pairs, kind)
             if k == 0 and (m.geom_bodyid[a] in bodies or m.geom_bodyid[b] in bodies)]
    depth = np.zeros(len(qpos))
    if not pairs:
        return depth
    g1, g2 = np.array(pairs).T
    rsum = m.geom_rbound[g1] + m.geom_rbound[g2]
    d = mujoco.MjData(m)
    fromto = np.zeros(6)
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        gap = np.linalg.norm(d.geom_xpos[g2] - d.geom_xpos[g1], axis=1) - rsum
        for k in np.flatnonzero(gap < 0):
            depth[t] = max(depth[t], -mujoco.mj_geomDistance(m, d, int(g1[k]), int(g2[k]), 0.05, fromto))
    return depth


def released_spans(held: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """``[(a, b), ...]``: the frames ``a..b-1`` during which nothing holds the object, after it was
    held on frame ``a - 1`` (a release; not the frames before the first grasp)."""
    spans = []
    T = len(held)
    t = 1
    while t < T:
        if held[t - 1] and not held[t]:
            b = t
            while b < T and not held[b]:
                b += 1
            spans.append((t, b))
            t = b
        t += 1
    return spans


def hold_through_body(problem: TrackProblem, labels: NDArray[np.uint8],
                      start_of: Callable[[NDArray[np.uint8]], NDArray[np.float64]],
                      depth_tol: float) -> tuple[NDArray[np.uint8], NDArray[np.float64], int]:
    """Labels ``(T, C)`` with releases the body contradicts moved later (module docstring), the final
    solve's start ``(T, nq)`` built from them by ``start_of``, and how many frames were re-engaged.

    ``depth_tol`` (m) is well above the few millimetres a converged solve leaves and the solve's own
    margins, so only a body passing through the resting object counts."""
    groups = problem.contact_groups
    grasp = grasp_mask(groups)
    labels = np.array(labels, dtype=np.uint8, copy=True)
    q = start_of(labels)
    if not grasp.any() or problem.layout.object_body < 0:
        return labels, q, 0
    arms = {c: arm_bodies(problem.model, g) for c, g in enumerate(groups) if grasp[c]}
    added = 0
    for _ in range(MAX_ROUNDS):
        held = object_held(labels, groups)
        changed = False
        for a, b in released_spans(held):
            holders = [c for c in np.flatnonzero(grasp & (labels[a - 1] > 0)) if arms[c]]
            if not holders:
                continue
            depth = arm_object_depth(problem, q[a:b], frozenset().union(*(arms[c] for c in holders)))
            deep = np.flatnonzero(depth > depth_tol)
            if not len(deep):
                continue
            last = a + int(deep[-1])
            labels[a:last + 1, holders] = 1
            added += last + 1 - a
            changed = True
        if not changed:
            break
        q = start_of(labels)
    return labels, q, added
