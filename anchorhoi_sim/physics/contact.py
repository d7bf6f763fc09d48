"""Contact measures: anchor contact-pair distances, the touch state of contact groups, the contact
ratio, and agreement of the touch state with the motion's ``contact_labels``.

A human body (or contact region) *touches* the object at a frame when the closest signed distance of
its skin to the object's full mesh is at most ``contact_distance`` (negative = penetrating, which
also counts as touching). Contact groups (``motion.contact_names``) are SMPL-X body names or region
names of ``contact_regions.json`` (a region touches when any of its bodies does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.physics.penetration import HumanObjectDistances
from anchorhoi_sim.physics.surfaces import Trajectory, to_world


def group_bodies(name: str, body_names: tuple[str, ...]) -> tuple[str, ...]:
    """Bodies a contact group stands for: itself if it is a body, else the bodies of that region."""
    if name in body_names:
        return (name,)
    from anchorhoi_sim.contacts import load_contact_table

    regions = load_contact_table()["regions"]
    if name in regions:
        return tuple(b for b in regions[name]["bodies"] if b in body_names)
    return ()


def group_distance(hod: HumanObjectDistances, groups: tuple[str, ...]) -> NDArray[np.float64]:
    """(T, C) m, closest signed distance of each contact group's skin to the object (inf if unknown)."""
    T = len(hod.depth)
    out = np.full((T, len(groups)), np.inf)
    for c, g in enumerate(groups):
        cols = group_columns(hod, g)
        if cols:
            out[:, c] = hod.body_distance[:, cols].min(axis=1)
    return out


def group_columns(hod: HumanObjectDistances, group: str) -> list[int]:
    """Skin pieces (columns of ``hod.body_distance``) of contact group ``group`` (empty: not measurable)."""
    bodies = group_bodies(group, hod.body_names)
    return [i for i, b in enumerate(hod.body_names) if b in bodies]


@dataclass(frozen=True)
class ContactSummary:
    contact_ratio: float                       # fraction of frames where any human skin touches the object
    touching: NDArray[np.bool_]                # (T, C) measured touch state per contact group
    group_distance: NDArray[np.float64]        # (T, C) m
    measurable: NDArray[np.bool_]              # (C,) the group has skin in the scene (its touch state is known)
    label_agreement: float | None              # fraction of measurable (t, c) with touching == label; None if none
    mismatched_frames: int                     # frames where any measurable group disagrees
    events: int                                # measurable (t, c) samples labelled 1 or measured touching


def contact_summary(hod: HumanObjectDistances, contact_names: tuple[str, ...], labels: NDArray[np.uint8],
                    contact_distance: float) -> ContactSummary:
    """Touch states, contact ratio and label agreement (see the module docstring).

    A group without skin in the scene has no measured touch state; its samples are left out of the
    agreement rather than counted as "not touching".
    """
    dist = group_distance(hod, contact_names)
    touching = dist <= contact_distance
    any_touch = hod.min_distance <= contact_distance
    ratio = float(any_touch.mean()) if len(any_touch) else 0.0
    measurable = np.array([bool(group_columns(hod, g)) for g in contact_names], dtype=bool)
    if not measurable.any() or len(touching) == 0:
        return ContactSummary(ratio, touching, dist, measurable, None, 0, 0)
    lab = labels.astype(bool)[:, measurable]
    got = touching[:, measurable]
    agree = got == lab
    return ContactSummary(ratio, touching, dist, measurable, float(agree.mean()), int((~agree).any(axis=1).sum()),
                          int((got | lab).sum()))


@dataclass(frozen=True)
class AnchorDistances:
    bodies: tuple[str, ...]                    # (P,) human body of each pair
    distance: NDArray[np.float64]              # (T, P) m, |p_human - p_object| in the world
    engaged: NDArray[np.bool_]                 # (T, P) pair expected in contact (label of its body, else always)

    @property
    def mean_engaged(self) -> float:
        d = self.distance[self.engaged]
        return float(d.mean()) if d.size else 0.0

    @property
    def max_engaged(self) -> float:
        d = self.distance[self.engaged]
        return float(d.max()) if d.size else 0.0

    @property
    def per_frame_mean(self) -> NDArray[np.float64]:
        """(T,) m, mean over engaged pairs per frame (nan where none is engaged)."""
        d = np.where(self.engaged, self.distance, np.nan)
        with np.errstate(invalid="ignore"):
            return np.array([np.nanmean(r) if np.isfinite(r).any() else np.nan for r in d])


def anchor_distances(traj: Trajectory, contacts, body_ids: dict[str, int], object_body: int,
                     contact_names: tuple[str, ...], labels: NDArray[np.uint8]) -> AnchorDistances:
    """Distances of the anchor contact pairs (``anchorhoi_sim.contacts.ContactSet``) every frame.

    Pairs on bodies missing from the scene are skipped. A pair is engaged at a frame when its body
    is a contact group with label 1 there (or always, if its body is not a contact group).
    """
    pairs = [p for p in contacts.pairs if p.body in body_ids]
    T, P = traj.num_frames, len(pairs)
    dist = np.zeros((T, P))
    engaged = np.ones((T, P), dtype=bool)
    for k, p in enumerate(pairs):
        b = body_ids[p.body]
        for t in range(T):
            ph = to_world(p.human_point[None], traj.xpos[t, b], traj.xmat[t, b])[0]
            po = to_world(p.object_point[None], traj.xpos[t, object_body], traj.xmat[t, object_body])[0]
            dist[t, k] = np.linalg.norm(ph - po)
        if p.body in contact_names:
            engaged[:, k] = labels[:, contact_names.index(p.body)].astype(bool)
    return AnchorDistances(tuple(p.body for p in pairs), dist, engaged)
