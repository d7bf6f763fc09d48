"""OpenPose keypoints <-> avatar sites, from ``anchorhoi_sim/data/openpose_sites.json``.

A site for keypoint ``name`` is called ``site_prefix + name`` (``"kp_nose"``), is attached to
``SiteDef.body`` and sits at rest at ``sum_j w_j * rest_joint_j + offset * height_scale``, where
``height_scale = avatar_height / 1.75`` and offsets are metres for the 1.75 m nominal avatar
(canonical rest frame: Z-up, facing +X, left +Y). The table is data: edit the JSON, not this code.

OpenPose defines its neck as the midpoint of the shoulders (and BODY_25's mid-hip as that of the hips).
A site rides one body, but the shoulders move with the collars: on a reach or a shrug the shoulders'
midpoint leaves a site fixed on the upper spine by up to 10 cm. Such keypoints are marked ``mean_of`` in the
table, and whatever projects or fits keypoints takes them as the mean of those keypoints' sites
(:func:`keypoint_blends`, :func:`blend_keypoints`); their own sites only mark them on the model.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

    from anchorhoi_sim.keypoints.openpose import KeypointSequence

__all__ = [
    "FORMATS",
    "SiteDef",
    "keypoint_names",
    "site_names",
    "site_prefix",
    "site_definitions",
    "site_rest_position",
    "Blend",
    "keypoint_blends",
    "blend_keypoints",
    "keypoint_points",
    "coco18_from_body25",
    "format_for_count",
]

FORMATS = ("COCO18", "BODY25")


@dataclass(frozen=True)
class SiteDef:
    """Where an OpenPose keypoint site lives on the avatar.

    Attributes:
        body: avatar body (SMPL-X joint name) the site is attached to.
        joints: rest-joint weights ``{joint_name: w}`` (weights sum to 1).
        offset: ``(3,)`` metres for the 1.75 m nominal avatar, canonical rest frame.
    """

    body: str
    joints: dict[str, float]
    offset: NDArray[np.float64]


@lru_cache(maxsize=1)
def _table() -> dict[str, Any]:
    text = resources.files("anchorhoi_sim.data").joinpath("openpose_sites.json").read_text("utf-8")
    return json.loads(text)


def _check_format(fmt: str) -> str:
    key = str(fmt).upper()
    if key not in _table()["formats"]:
        raise ValueError(f"unknown OpenPose format {fmt!r}; expected one of {sorted(_table()['formats'])}")
    return key


def keypoint_names(fmt: str) -> tuple[str, ...]:
    """Keypoint names of ``fmt`` (``"COCO18"`` or ``"BODY25"``) in OpenPose order."""
    return tuple(_table()["formats"][_check_format(fmt)])


def site_prefix() -> str:
    """The site-name prefix (``"kp_"``)."""
    return str(_table()["site_prefix"])


def site_names(fmt: str) -> tuple[str, ...]:
    """Avatar site names of ``fmt`` in OpenPose order (prefix + keypoint name)."""
    p = site_prefix()
    return tuple(p + n for n in keypoint_names(fmt))


def format_for_count(count: int) -> str | None:
    """The format with ``count`` keypoints (18 -> COCO18, 25 -> BODY25), else ``None``."""
    for fmt, names in _table()["formats"].items():
        if len(names) == count:
            return fmt
    return None


def site_definitions() -> dict[str, SiteDef]:
    """``{keypoint_name: SiteDef}`` for every keypoint in the table (fresh copies)."""
    out: dict[str, SiteDef] = {}
    for name, d in _table()["sites"].items():
        out[name] = SiteDef(
            body=str(d["body"]),
            joints={str(k): float(v) for k, v in d["joints"].items()},
            offset=np.asarray(d["offset"], dtype=np.float64).reshape(3),
        )
    return out


def site_rest_position(
    defn: SiteDef, rest_joints: Mapping[str, ArrayLike], height_scale: float = 1.0
) -> NDArray[np.float64]:
    """``(3,)`` rest position (metres): ``sum_j w_j * rest_joints[j] + offset * height_scale``.

    ``rest_joints`` maps joint names to ``(3,)`` rest positions; a missing joint is a ``KeyError``
    naming it.
    """
    pos = np.zeros(3)
    for joint, w in defn.joints.items():
        if joint not in rest_joints:
            raise KeyError(f"site needs rest joint {joint!r}, which the avatar does not have")
        pos += w * np.asarray(rest_joints[joint], dtype=np.float64).reshape(3)
    return pos + defn.offset * float(height_scale)


@dataclass(frozen=True)
class Blend:
    """Keypoint ``index`` is the mean of the keypoints ``of`` (indices into the same keypoint list)."""

    index: int
    of: tuple[int, ...]


def keypoint_blends(names: Sequence[str]) -> tuple[Blend, ...]:
    """The blended keypoints of the keypoint list ``names`` (the table's ``mean_of``), each with the
    positions of its sources in ``names``; a keypoint whose sources are not all listed is left as its site."""
    index = {n: k for k, n in enumerate(names)}
    out = []
    for k, name in enumerate(names):
        of = _table()["sites"].get(name, {}).get("mean_of")
        if of and all(o in index for o in of):
            out.append(Blend(k, tuple(index[o] for o in of)))
    return tuple(out)


def blend_keypoints(x: NDArray[np.float64], blends: Sequence[Blend], axis: int = -2,
                    in_place: bool = False) -> NDArray[np.float64]:
    """``x`` (keypoints along ``axis``: positions ``(..., K, 3)``, Jacobians ``(..., K, 3, nv)`` with
    ``axis=-3``) with each blended keypoint replaced by the mean of its sources: a copy when any is,
    unless ``in_place``."""
    if not blends:
        return x
    if not in_place:
        x = np.array(x, dtype=float, copy=True)
    moved = np.moveaxis(x, axis, 0)                       # a view: writes land in x
    for b in blends:
        moved[b.index] = moved[list(b.of)].mean(axis=0)
    return x


def keypoint_points(model: "mujoco.MjModel", data: "mujoco.MjData", fmt: str) -> NDArray[np.float64]:
    """``(K, 3)`` m: the keypoints of format ``fmt`` on a posed model (``data`` after kinematics): each
    keypoint's site, a blended keypoint at its sources' mean; NaN where the model lacks a site."""
    import mujoco

    names = keypoint_names(fmt)
    pts = np.full((len(names), 3), np.nan)
    for k, name in enumerate(site_names(fmt)):
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
        if sid >= 0:
            pts[k] = data.site_xpos[sid]
    return blend_keypoints(pts, keypoint_blends(names))


def coco18_from_body25(seq: "KeypointSequence") -> "KeypointSequence":
    """A COCO18 copy of a BODY25 sequence (drops ``midhip`` and the six foot keypoints).

    A COCO18 input is returned as a copy unchanged.
    """
    from anchorhoi_sim.keypoints.openpose import KeypointSequence

    if seq.format == "COCO18":
        return KeypointSequence(seq.format, tuple(seq.names), seq.xy.copy(), seq.conf.copy(),
                                tuple(seq.frame_names), list(seq.warnings))
    if seq.format != "BODY25":
        raise ValueError(f"expected a BODY25 sequence, got {seq.format!r}")
    names25 = list(seq.names)
    names18 = keypoint_names("COCO18")
    idx = [names25.index(n) for n in names18]
    return KeypointSequence(
        "COCO18", names18, seq.xy[:, idx].copy(), seq.conf[:, idx].copy(),
        tuple(seq.frame_names), list(seq.warnings),
    )
