"""Every setting of ``anchorhoi-sim track``: the objective's weights and scales, the label and
schedule thresholds, the solver's stopping rules and the skin clearance pass after it, in one frozen
:class:`TrackSettings`.

A ``--config track.json`` file holds any subset of the sections and keys below, e.g.
``{"terms": {"held": {"weight": 1e6, "sigma": 0.01}}, "solver": {"iterations": 40}}``; unknown keys,
values of the wrong type and negative numbers are an :class:`~anchorhoi_sim.errors.InputError`
naming the file. ``--weights k=v,...`` is a shorthand for the term weights and scales by their flat
names (:data:`WEIGHT_KEYS`, e.g. ``held_sigma=0.02``).

Units: weights multiply squared residuals (``1 / unit^2`` of the residual); ``sigma`` is a
Geman-McClure scale in the residual's unit (a residual far beyond it costs at most ``weight sigma^2
/ 2``); frames at 30 fps.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, get_type_hints

from anchorhoi_sim.errors import InputError, json_number, read_json_file


@dataclass(frozen=True)
class Robust:
    """A robust term: weight and Geman-McClure scale."""

    weight: float
    sigma: float


@dataclass(frozen=True)
class Plain:
    """A squared term: its weight."""

    weight: float


@dataclass(frozen=True)
class PenetrationSettings:
    """1 / m^2 on ``max(0, margin - d)``; margins in m (human-object and floor pairs, self pairs)."""

    weight: float = 1.0e7
    margin: float = 0.0
    self_margin: float = 0.0


@dataclass(frozen=True)
class AccelSettings:
    """1 / (rad or m per frame^2)^2: the human's dofs, the object's, the human root translation
    (single-view depth is weakly observed, so its acceleration is held stiffer)."""

    weight: float = 1.0e4
    object: float = 1.0e5
    root: float = 1.0e6


@dataclass(frozen=True)
class VelocitySettings:
    """1 / (rad or m per frame)^2: the human's dofs; the object's where it is released (it stays
    where it was put) and where a contact group holds it (smooth, no jitter)."""

    weight: float = 10.0
    object: float = 1.0e6
    object_engaged: float = 1.0e5


@dataclass(frozen=True)
class PriorSettings:
    """1 / rad^2: the human hinges toward the static pose on every frame; the wrist hinges, which
    body keypoints do not see turn, get ``ends``; the spine's axial hinges get ``twist``. One camera
    sees the shoulder line only up to a mirror in depth, and on bent-over lifts the trunk can come out
    twisted by up to 100 degrees where people keep it within about 10: ``twist`` = 1e3 holds it (on
    the real-clip suite it lowers the median root-aligned error but moves individual clips both ways
    and lets a scripted carry's labels go on one noise draw, so it is not the default)."""

    weight: float = 1.0
    ends: float = 3.0
    twist: float = 1.0


@dataclass(frozen=True)
class BalanceSettings:
    """1 / m^2 on the centre of mass's horizontal distance from the feet's middle beyond ``radius``
    (m, half the support's width); Geman-McClure ``sigma`` m (a real lean costs a bounded amount)."""

    weight: float = 1.0e5
    sigma: float = 0.05
    radius: float = 0.07


@dataclass(frozen=True)
class TermSettings:
    """Weight and scale of every term of the objective (units in each term's module)."""

    #: 1 / px^2 times the keypoint confidence; Geman-McClure sigma in px.
    keypoints: Robust = Robust(1.0, 100.0)
    #: 1 / m^2 on engaged frames: a carried object follows its contacts.
    contact: Plain = Plain(1.0e6)
    penetration: PenetrationSettings = PenetrationSettings()
    accel: AccelSettings = AccelSettings()
    velocity: VelocitySettings = VelocitySettings()
    prior: PriorSettings = PriorSettings()
    #: 1 / (rad or m)^2: frame 0 toward the static HOI.
    static: Plain = Plain(1.0e6)
    #: 1 / m^2: the lowest foot (and each still foot) on the floor; sigma m.
    ground: Robust = Robust(1.0e6, 0.05)
    #: 1 / m^2: an object one hand drags stays on the floor.
    object_support: Plain = Plain(1.0e6)
    #: 1 / (m per frame)^2: a planted foot's ankle and toe joints stay put; sigma m per frame.
    stance: Robust = Robust(1.0e6, 0.01)
    #: 1 / rad^2: a still foot's sole flat on the floor; sigma rad (tiptoe costs a bounded amount).
    foot_flat: Robust = Robust(1.0e3, 0.3)
    #: 1 / rad^2: an object one hand drags keeps its yaw relative to the heading; sigma rad.
    drag_heading: Robust = Robust(1.0e4, 0.5)
    #: 1 / sin^2: a moved object stays level; sigma on the tilt's sine.
    object_level: Robust = Robust(1.0e4, 0.25)
    balance: BalanceSettings = BalanceSettings()
    #: 1 / (m per frame)^2: an object held in both hands moves with the shoulders; sigma m per frame.
    held: Robust = Robust(1.0e6, 0.01)
    #: 1 / px^2: the object's outline on its mask; sigma px (occluding hands cost a bounded amount).
    mask: Robust = Robust(10.0, 5.0)
    #: 1 / px^2: each of the object's surface points inside its mask (one-sided); sigma px.
    mask_surface: Robust = Robust(1.0, 5.0)
    #: 1 / sin^2: the hip line stays horizontal; sigma on its tilt's sine (off by default).
    pelvis_roll: Robust = Robust(0.0, 0.2)


@dataclass(frozen=True)
class LabelSettings:
    """Thresholds of the contact labels and of the per-frame schedules built from them."""

    #: m: contact pairs this close in the static HOI are anchored to it and start engaged.
    static_contact_tol: float = 0.03
    #: m: a support contact (not a hand) this far apart in the warm start is let go in the hypothesis.
    far_contact: float = 0.05
    #: m: an object whose lowest point is this far above the floor under the engaged hypothesis is
    #: lifted (the hypothesis solve is not converged, so a margin above the floor).
    lift_tol: float = 0.04
    #: m: where the object's masks show it resting, the engaged hypothesis may hold it this much higher
    #: than they do before the lift counts against the hands (the solve is not converged, and a hand's
    #: depth error tilts a chair it holds a few cm more than the masks do; hands that let go and stand
    #: up drag it 0.2-1 m).
    seen_lift_tol: float = 0.1
    #: m: once the engaged hypothesis has put the object down (its lowest point came back within
    #: ``lift_tol`` of the floor after rising more than ``put_down_lift`` above it, or after sliding
    #: ``put_down_drag`` from its static place on the floor, sunk no deeper than ``put_down_sink``),
    #: a frame where it lifts the object again gives the hands no margin (:func:`~anchorhoi_sim.track.
    #: labels.put_down_relift`): without masks nothing observes an object that was put down, and hands
    #: forced onto it carry it up as the person stands.
    put_down_lift: float = 0.1
    #: m: see ``put_down_lift``.
    put_down_drag: float = 0.3
    #: m: see ``put_down_lift`` (an unconverged hypothesis can push an object through the floor).
    put_down_sink: float = 0.05
    #: cost units: forcing a contact must cost this much more than releasing it (keypoint noise)
    #: before the frame counts against it.
    label_margin: float = 300.0
    #: cost units per switch of a group's label (about 20-40 frames of keypoint noise: a grip is not
    #: let go and retaken for a few frames on noisy evidence).
    switch_penalty: float = 3000.0
    #: px: a grasped object rests until its wrist keypoint's offset from it moves this far ...
    rest_tol_px: float = 9.0
    #: frames: ... as the median over this many frames.
    rest_window: int = 7
    #: m: an object whose lowest point is this far above the floor is held up, not leant on.
    lifted_clearance: float = 0.02
    #: m: an object this close to the floor at the static pose stands on it.
    on_floor: float = 0.01
    #: m: the ankle joint less than this above its rest height may be planted.
    ankle_lift: float = 0.045
    #: m: the toe joint likewise.
    toe_lift: float = 0.035
    #: m/s: a foot keypoint slower than this (at the foot's depth) may be on a planted foot.
    stance_speed: float = 0.25
    #: frames: half width of the window the foot keypoint's image speed is fitted over.
    stance_window: int = 3
    #: frames: the half width used when fewer than three observations of that window are seen.
    stance_wide_window: int = 6
    #: confidence from which a foot keypoint counts as seen (an occluded one is a guess).
    stance_seen: float = 0.2
    #: frames: a shorter run of one-hand frames is no drag (two hands letting go a few frames apart).
    drag_min_frames: int = 15
    #: frames on either side of a change of support without balance rows (rising or sitting down
    #: passes through poses only momentum holds up).
    settle_frames: int = 15
    #: m: how far past its wrist joint a hand holds an object (palm and fingers): the image's grip
    #: evidence compares the wrist keypoint's distance to the object's outline with it.
    hand_reach: float = 0.15
    #: label margins: the weight of that evidence where the object's masks are given and the wrist is
    #: seen; a clear score replaces the 3D evidence, an ambiguous one leaves it its share
    #: (:func:`~anchorhoi_sim.track.labels.with_image_grip`: single-view depth leaves a holding hand
    #: 10-20 cm off the object in 3D, so forcing the contact bends the arm by more than the keypoints' noise).
    image_grip_weight: float = 3.0
    #: m: the masks' path this far from its first fit for ``move_frames`` frames: the object moved.
    move_tol: float = 0.04
    #: frames: see ``move_tol`` (a mask corrupted on a frame or two does not move the object).
    move_frames: int = 3
    #: m: an arm that sinks this deep (collision shapes) into the object resting where the labels had
    #: it let go had not let go (:mod:`~anchorhoi_sim.track.release`).
    release_depth: float = 0.03


@dataclass(frozen=True)
class SolverSettings:
    """Iterations and stopping rules of the whole-sequence LM (:mod:`~anchorhoi_sim.track.solver`)."""

    #: most iterations of the final solve.
    iterations: int = 25
    #: iterations of the all-engaged hypothesis solve the labels are estimated from.
    hypothesis_iterations: int = 3
    #: stop on a relative cost decrease below this ...
    ftol: float = 5e-3
    #: ... by a step whose gain ratio is above this ...
    good_fit: float = 0.25
    #: ... or that the model itself promised a relative decrease below this for.
    ptol: float = 5e-3
    #: stop after this many accepted steps in a row below ``ftol`` (0: never).
    slow_iterations: int = 3
    #: stop on a step norm below this (tangent units).
    xtol: float = 1e-6
    #: initial damping.
    mu0: float = 1e-3
    #: damping above this: no descent possible.
    mu_max: float = 1e8
    #: rad or m: largest move of one dof per iteration.
    max_step: float = 0.5
    #: per-frame sweeps the solves start from, each solved to the end, the lowest final keypoint cost kept:
    #: 1, the sweep whose prediction damps all motion by one momentum; 2, also the sweep that damps
    #: the motion the keypoints do not see by ``unseen_momentum``
    #: (:func:`~anchorhoi_sim.track.warmstart.sequential_warm_start`). 2 costs about twice the solve
    #: time; single-view depth is ambiguous, and the two sweeps can settle on different sides of it.
    warm_starts: int = 2
    #: the second sweep's damping of the motion its prediction carries on that the keypoints do not see.
    unseen_momentum: float = 0.0


@dataclass(frozen=True)
class ClearanceSettings:
    """The last pass that lifts the skin out of the object's visual mesh
    (:mod:`~anchorhoi_sim.track.skin_clearance`)."""

    #: Gauss-Newton steps per frame (0: no pass).
    iterations: int = 20
    #: m: frames whose deepest skin vertex is inside the object by no more than this are left as solved.
    tolerance: float = 0.0005
    #: m: vertices inside the object (or nearer than this outside) are pushed to this far outside.
    margin: float = 0.001
    #: weight of keeping every human body origin where the solve put it (per m^2; the pushes weigh 1).
    keep: float = 0.01
    #: weight of keeping each engaged contact's human point where the solve put it (a grip stays on).
    hold: float = 1.0
    #: m^2 per rad^2 (or per m^2): damping of every joint step.
    damping: float = 1e-3
    #: at most this many vertices push per step (those farthest from where they must be).
    max_vertices: int = 400
    #: rad or m: largest move of one dof per step.
    max_step: float = 0.2
    #: m: no body origin moves farther than this from where the solve put it.
    max_move: float = 0.05


@dataclass(frozen=True)
class TrackSettings:
    """All settings of a track run (defaults: ``TrackSettings()``)."""

    terms: TermSettings = field(default_factory=TermSettings)
    labels: LabelSettings = field(default_factory=LabelSettings)
    solver: SolverSettings = field(default_factory=SolverSettings)
    clearance: ClearanceSettings = field(default_factory=ClearanceSettings)

    def with_weights(self, **values: float) -> "TrackSettings":
        """These settings with term weights and scales replaced by their flat names (:data:`WEIGHT_KEYS`)."""
        terms = self.terms
        for key, value in values.items():
            if key not in WEIGHT_KEYS:
                raise KeyError(key)
            term, attr = WEIGHT_KEYS[key]
            terms = replace(terms, **{term: replace(getattr(terms, term), **{attr: float(value)})})
        return replace(self, terms=terms)

    def flat_weights(self) -> dict[str, float]:
        """The term weights and scales by their flat names (the run manifest records them)."""
        return {key: float(getattr(getattr(self.terms, term), attr)) for key, (term, attr) in WEIGHT_KEYS.items()}


#: Flat names that differ from the rule of :func:`_flat_name`.
_FLAT_ALIASES = {("keypoints", "sigma"): "gmof_sigma", ("penetration", "margin"): "pen_margin",
                 ("penetration", "self_margin"): "self_margin"}


def _flat_name(term: str, attr: str) -> str:
    """A term setting's flat name (``--weights``): the term's name for its weight, else
    ``<term>_<attribute>``."""
    return _FLAT_ALIASES.get((term, attr), term if attr == "weight" else f"{term}_{attr}")


#: Flat names of the term weights and scales (``--weights``): name -> (term, attribute).
WEIGHT_KEYS: dict[str, tuple[str, str]] = {
    _flat_name(term.name, attr.name): (term.name, attr.name)
    for term in fields(TermSettings) for attr in fields(getattr(TermSettings(), term.name))}


def as_settings(weights: "TrackSettings | dict[str, float] | None") -> TrackSettings:
    """``weights`` as settings: settings as they are, else the defaults with these term weights by flat
    name (:data:`WEIGHT_KEYS`; None: the defaults)."""
    return weights if isinstance(weights, TrackSettings) else TrackSettings().with_weights(**(weights or {}))


def parse_weights(text: str | None, base: TrackSettings | None = None) -> TrackSettings:
    """``base`` (default settings) with the ``"k=v,k=v"`` weights of ``--weights`` applied."""
    out = base or TrackSettings()
    values: dict[str, float] = {}
    for item in filter(None, (text or "").split(",")):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or key not in WEIGHT_KEYS:
            raise InputError("--weights", f"unknown weight {item!r}; known: {', '.join(sorted(WEIGHT_KEYS))}")
        try:
            v = float(value)
        except ValueError:
            raise InputError("--weights", f"weight {key} must be a number, got {value!r}") from None
        if not math.isfinite(v) or v < 0:
            raise InputError("--weights", f"weight {key} must be finite and >= 0, got {v!r}")
        values[key] = v
    return out.with_weights(**values)


#: Largest value of any setting (weights, scales, thresholds, iteration counts): larger ones overflow the solve.
MAX_SETTING = 1e12


def _check_number(value: Any, kind: type, where: str, source: str) -> float | int:
    """``value`` as a finite number in ``[0, MAX_SETTING]`` of ``kind`` (``int``: a whole number), else an
    InputError."""
    if json_number(value) is None:
        raise InputError(source, f"{where} must be a finite number, got {str(value)[:40]!r}")
    if value > MAX_SETTING:
        raise InputError(source, f"{where} must be at most {MAX_SETTING:g}, got {value:.3g}")
    if value < 0:
        raise InputError(source, f"{where} must be >= 0, got {value!r}")
    if kind is int:
        if value != int(value):
            raise InputError(source, f"{where} must be a whole number, got {value!r}")
        return int(value)
    return float(value)


def _merge(obj: Any, data: Any, where: str, source: str) -> Any:
    """The frozen dataclass ``obj`` with the values of the JSON object ``data`` (validated)."""
    if not isinstance(data, dict):
        raise InputError(source, f"{where or 'the file'} must be a JSON object, got {type(data).__name__}")
    hints = get_type_hints(type(obj))
    known = [f.name for f in fields(obj)]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise InputError(source, f"unknown key(s) {', '.join(map(repr, unknown))}"
                                 f"{' in ' + where if where else ''}; known: {', '.join(known)}")
    values = {}
    for key, value in data.items():
        name = f"{where}.{key}" if where else key
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            values[key] = _merge(current, value, name, source)
        else:
            values[key] = _check_number(value, hints[key], name, source)
    return replace(obj, **values)


def settings_from_dict(data: object, source: str = "config") -> TrackSettings:
    """The default settings overridden by ``data`` (the JSON layout of the module docstring)."""
    out = _merge(TrackSettings(), data, "", source)
    if out.solver.iterations < 1:
        raise InputError(source, "solver.iterations must be at least 1")
    if out.solver.warm_starts not in (1, 2):
        raise InputError(source, f"solver.warm_starts must be 1 or 2, got {out.solver.warm_starts}")
    return out


def load_settings(path: str | Path | None) -> TrackSettings:
    """The defaults, or the defaults overridden by the JSON file at ``path``."""
    if path is None:
        return TrackSettings()
    return settings_from_dict(read_json_file(path, "track config"), str(Path(path)))
