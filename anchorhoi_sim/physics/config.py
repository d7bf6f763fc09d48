"""Pass/fail thresholds of ``anchorhoi-sim check`` and their JSON override file.

Every threshold is a plain number in the unit its name ends with (``_mm``, ``_cm``, ``_cm3``,
``_m``, ``_m_s`` = m/s, ``_m_s2`` = m/s^2, ``_deg``, ``_frac`` = a fraction of 1). A ``--config``
file is a JSON object holding any subset of the keys below; unknown keys, non-numbers and
out-of-range values are :class:`~anchorhoi_sim.errors.InputError`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

from anchorhoi_sim.errors import InputError, json_number, read_json_file


@dataclass(frozen=True)
class Thresholds:
    """Limits a run must meet (defaults chosen for a clean 30-60 fps HOI clip)."""

    #: Deepest human skin vertex inside the object's full-resolution mesh, mm.
    max_human_object_penetration_mm: float = 5.0
    #: Human (visual hulls) ∩ object (collision hulls) volume on sampled frames, cm^3.
    max_penetration_volume_cm3: float = 30.0
    #: Lowest human skin vertex below the floor (z = 0), mm.
    max_human_floor_penetration_mm: float = 5.0
    #: Lowest object vertex below the floor, mm.
    max_object_floor_penetration_mm: float = 5.0
    #: Deepest overlap of two human collision capsules that are allowed to collide, mm.
    max_self_penetration_mm: float = 10.0
    #: A human body / contact group is "touching" the object when its skin is this close, mm.
    contact_distance_mm: float = 20.0
    #: Fraction of (frame, contact group) samples where the measured touch state equals contact_labels.
    min_contact_label_agreement_frac: float = 0.8
    #: Mean distance of the anchor contact pairs (contacts.json) over engaged frames, mm.
    max_anchor_distance_mm: float = 30.0
    #: OMOMO foot sliding: ankle / toe (SMPL-X ``*_ankle`` / ``*_foot``) height thresholds, m.
    skate_ankle_height_m: float = 0.08
    skate_toe_height_m: float = 0.04
    #: Foot skating ratio: a foot joint lower than this is "planted", m ...
    skate_height_m: float = 0.05
    #: ... and skates when it moves horizontally faster than this, m/s.
    skate_speed_m_s: float = 0.1
    #: Largest allowed fraction of frames with a skating foot.
    max_skate_ratio_frac: float = 0.1
    #: Largest hinge excursion beyond its range, degrees.
    max_joint_limit_violation_deg: float = 1.0
    #: Largest acceleration of any human body position (finite differences), m/s^2.
    max_human_acceleration_m_s2: float = 150.0
    #: Largest acceleration of the object position, m/s^2.
    max_object_acceleration_m_s2: float = 50.0
    #: Human root residual force not explained by floor/object contacts, mean over frames, fraction of m g.
    max_root_residual_force_frac: float = 0.2
    #: Object residual force not explained by contacts, mean over frames, fraction of m_object g.
    max_object_residual_force_frac: float = 0.5
    #: Coulomb friction coefficient used to explain residual forces by contacts.
    friction_coefficient: float = 0.8
    #: Points closer than this to the floor / the object may carry contact force, m.
    support_distance_m: float = 0.02
    #: Largest drift of the forward-simulated object from the tracked trajectory, cm.
    max_object_drift_cm: float = 10.0
    #: Every n-th frame gets the (slower) manifold3d penetration-volume measurement.
    volume_every_n_frames: float = 10.0

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


DEFAULTS = Thresholds()
_FRACTIONS = {f.name for f in fields(Thresholds) if f.name.endswith("_frac")}


def thresholds_from_dict(data: object, source: str = "config") -> Thresholds:
    """Defaults overridden by ``data`` (a dict of threshold name -> number); validated."""
    if not isinstance(data, dict):
        raise InputError(source, "expected a JSON object of threshold name -> number")
    known = {f.name for f in fields(Thresholds)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise InputError(source, f"unknown threshold(s) {', '.join(map(repr, unknown))}; known: {', '.join(sorted(known))}")
    values: dict[str, float] = {}
    for key, value in data.items():
        if json_number(value) is None:
            raise InputError(source, f"{key!r} must be a finite number, got {value!r}")
        if value < 0:
            raise InputError(source, f"{key!r} must be >= 0, got {value!r}")
        if key in _FRACTIONS and value > 1:
            raise InputError(source, f"{key!r} is a fraction and must be <= 1, got {value!r}")
        values[key] = float(value)
    out = replace(DEFAULTS, **values)
    if out.volume_every_n_frames < 1 or out.volume_every_n_frames != int(out.volume_every_n_frames):
        raise InputError(source, "'volume_every_n_frames' must be a positive integer")
    for key in ("skate_ankle_height_m", "skate_toe_height_m", "contact_distance_mm"):
        if getattr(out, key) <= 0:
            raise InputError(source, f"{key!r} must be > 0")
    return out


def load_thresholds(path: str | Path | None) -> Thresholds:
    """The defaults, or the defaults overridden by the JSON file at ``path``."""
    if path is None:
        return DEFAULTS
    return thresholds_from_dict(read_json_file(path, "threshold config"), str(Path(path)))
