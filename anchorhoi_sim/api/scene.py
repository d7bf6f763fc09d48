"""The scene side of the Python API: :class:`Scene` (a MuJoCo bundle held in memory),
:func:`build_scene`, :func:`compose_hoi` and :func:`extract_contacts`.

Each function calls the library functions the ``build``, ``compose`` and ``contacts`` commands call;
the bundle is written once into a private temporary directory (the builders write directories) and
read back into memory, so a :class:`Scene` owns no files until :meth:`Scene.save`.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.model.bodyfit import COLLISION_KINDS, DEFAULT_COLLISION
from anchorhoi_sim.outputs import MANIFEST_NAME, staged_directory

if TYPE_CHECKING:
    from anchorhoi_sim.avatar.rig import RiggedAvatar
    from anchorhoi_sim.compose.inputs import SMPLXParams, StaticHOI
    from anchorhoi_sim.contacts import ContactSet
    from anchorhoi_sim.keypoints.camera import PinholeCamera
    from anchorhoi_sim.objects.load import ObjectAsset

SCENE_XML = "scene.xml"
STATIC_KEY = "static"
PathLike = str | os.PathLike[str]


# --------------------------------------------------------------------------- files <-> memory

def read_tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` as ``{relative posix path: bytes}``, sorted by path."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def write_tree(files: Mapping[str, bytes], root: Path) -> None:
    """Write ``files`` (``{relative path: bytes}``) under the existing directory ``root``."""
    for rel, data in files.items():
        target = root / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)


@contextmanager
def private_directory(prefix: str) -> Iterator[Path]:
    """A temporary directory of our own, removed afterwards."""
    with tempfile.TemporaryDirectory(prefix=f"anchorhoi_{prefix}-") as tmp:
        yield Path(tmp)


# --------------------------------------------------------------------------- Scene

@dataclass(frozen=True, eq=False)
class Scene:
    """A MuJoCo scene bundle in memory: the files ``build``/``compose`` write, and what built them.

    Attributes:
        files: ``{relative path: bytes}``: ``scene.xml`` (includes ``human.xml``, ``object.xml``; keyframe
            ``static``), ``scene_mjx.xml`` and ``assets/*.obj``.
        manifest: what the scene was built from (the directory's ``anchorhoi_sim.json``).
        avatar: the avatar of the human, or ``None`` for a scene loaded without one.
        object: the object asset (its repaired mesh is what contacts are sampled on), or ``None`` for a
            loaded scene (contacts then use the scene's ``assets/object_visual.obj``, as the CLI does).
        camera: the scene camera ``anchor_cam`` as an OpenCV camera, when known.
        collision, density, human_mass: the human build options (``"hull"``/``"primitive"``, kg/m^3, kg).
    """

    files: Mapping[str, bytes]
    manifest: dict = field(default_factory=dict)
    avatar: RiggedAvatar | None = None
    object: ObjectAsset | None = None
    camera: PinholeCamera | None = None
    collision: str = DEFAULT_COLLISION
    density: float | None = None
    human_mass: float | None = None

    def __post_init__(self) -> None:
        if SCENE_XML not in self.files:
            raise InputError("scene", "the bundle has no scene.xml")

    def compile(self) -> mujoco.MjModel:
        """A fresh ``MjModel`` of the bundle (compiled from memory)."""
        assets = {k: v for k, v in self.files.items() if k != SCENE_XML}
        try:
            return mujoco.MjModel.from_xml_string(self.files[SCENE_XML].decode("utf-8"), assets)
        except ValueError as exc:
            raise InputError("scene", f"MuJoCo cannot load it: {' '.join(str(exc).split())}") from None

    @cached_property
    def model(self) -> mujoco.MjModel:
        """The compiled scene (one shared ``MjModel``; use :meth:`compile` for one to modify)."""
        return self.compile()

    @property
    def static_qpos(self) -> NDArray[np.float64]:
        """``(nq,)`` the ``static`` keyframe: root position (m), quaternions w,x,y,z, hinges (rad), object pose."""
        k = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, STATIC_KEY)
        if k < 0:
            raise InputError("scene", f"has no keyframe {STATIC_KEY!r}")
        return np.array(self.model.key_qpos[k], dtype=float)

    @property
    def human_mass_kg(self) -> float:
        """Total mass of the human, kg."""
        return float(self.model.body_subtreemass[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")])

    @property
    def object_mass_kg(self) -> float:
        """Mass of the object, kg."""
        return float(self.model.body_subtreemass[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "object")])

    def save(self, path: PathLike, overwrite: bool = False) -> Path:
        """Write the bundle as a scene directory (complete or absent; loadable by every command).
        An existing directory is replaced only if it is an earlier anchorhoi-sim output and ``overwrite``."""
        manifest = {k: v for k, v in self.manifest.items() if k not in ("kind", "writer")}
        with staged_directory(path, kind="scene", overwrite=overwrite, manifest=manifest) as stage:
            write_tree(self.files, stage)
        return Path(path).absolute()

    @classmethod
    def load(cls, path: PathLike, avatar: RiggedAvatar | None = None) -> Scene:
        """Read a scene directory (from ``build``/``compose``, or a run's ``scene/``). ``avatar``: the one it
        was built from; default rebuilt from its manifest when that can be done (the mannequin)."""
        root = Path(path)
        if not (root / SCENE_XML).is_file():
            raise InputError(root, "is not a scene directory (no scene.xml)")
        files = read_tree(root)
        manifest: dict = {}
        if MANIFEST_NAME in files:
            try:
                manifest = json.loads(files.pop(MANIFEST_NAME))
            except ValueError:
                raise InputError(root / MANIFEST_NAME, "is not valid JSON") from None
        scene = cls(files, manifest, None, None, None, manifest.get("human_collision", DEFAULT_COLLISION),
                    manifest.get("human_density"), manifest.get("human_total_mass"))
        if avatar is None:
            return replace(scene, avatar=avatar_from_manifest(manifest))
        from anchorhoi_sim.contacts import check_avatar_matches

        try:
            check_avatar_matches(scene.model, avatar)
        except InputError as err:      # the CLI's wording names its options; here it is an argument
            raise InputError(root, err.problem.split(";")[0] + "; pass the avatar it was built with") from None
        return replace(scene, avatar=avatar)

    def __repr__(self) -> str:
        name = self.avatar.name if self.avatar is not None else "unknown avatar"
        obj = self.object.name if self.object is not None else "object from files"
        return f"Scene({name}, {obj}, {len(self.files)} files)"


def avatar_from_manifest(manifest: dict) -> RiggedAvatar | None:
    """The avatar a scene manifest describes: the mannequin (bone lengths and offsets, or size), or an
    SMPL-X body whose model file is still where it was; else ``None``."""
    info = manifest.get("avatar")
    if not isinstance(info, dict):
        return None
    if info.get("name") == "smplx" and info.get("model") and Path(info["model"]).is_file():
        from anchorhoi_sim.avatar.smplx import smplx_avatar

        return smplx_avatar(info["model"], info.get("betas"))
    if info.get("name") != "mannequin":
        return None
    from anchorhoi_sim.avatar.mannequin import mannequin_from_source

    return mannequin_from_source({"avatar_bone_lengths": manifest.get("avatar_bone_lengths"), **info})


def _object(obj: ObjectAsset | PathLike) -> ObjectAsset:
    from anchorhoi_sim.objects.load import ObjectAsset, load_object

    if isinstance(obj, ObjectAsset):
        return obj
    if isinstance(obj, (str, os.PathLike)):
        return load_object(obj)
    raise InputError("object", f"expected an ObjectAsset or a mesh path, got {type(obj).__name__}")


def as_camera(camera: PinholeCamera | PathLike | None) -> PinholeCamera | None:
    """``camera`` itself, or read from an OpenCV camera JSON file; ``None`` stays ``None``."""
    from anchorhoi_sim.keypoints.camera import PinholeCamera, read_camera

    if camera is None or isinstance(camera, PinholeCamera):
        return camera
    if isinstance(camera, (str, os.PathLike)):
        return read_camera(camera)
    raise InputError("camera", f"expected a PinholeCamera or a camera JSON path, got {type(camera).__name__}")


def _check_collision(collision: str) -> None:
    if collision not in COLLISION_KINDS:
        raise InputError("collision", f"unknown collision kind {collision!r}; one of {', '.join(COLLISION_KINDS)}")


def _written_scene(avatar: RiggedAvatar, asset: ObjectAsset, camera: PinholeCamera | None, collision: str,
                   density: float | None, human_mass: float | None, **write_options) -> Scene:
    """``write_scene`` into a private directory, read back into a :class:`Scene`."""
    from anchorhoi_sim.model.scene import write_scene

    with private_directory("scene") as tmp:
        write_scene(avatar, asset, tmp / "scene", camera=camera, density=density, total_mass=human_mass,
                    collision=collision, **write_options)
        files = read_tree(tmp / "scene")
    manifest = json.loads(files.pop(MANIFEST_NAME))
    return Scene(files, manifest, avatar, asset, camera, collision, density, human_mass)


# --------------------------------------------------------------------------- build / compose / contacts

def build_scene(object: ObjectAsset | PathLike, *, avatar: RiggedAvatar | None = None,
                camera: PinholeCamera | PathLike | None = None, collision: str = DEFAULT_COLLISION,
                density: float | None = None, human_mass: float | None = None) -> Scene:
    """The scene of ``avatar`` (default: the 1.75 m mannequin) in its rest pose and ``object`` (an
    ``ObjectAsset`` from :func:`load_object`, or a mesh path in metres) standing in front of it.

    ``camera``: the scene camera ``anchor_cam`` (default a front camera); ``collision``: human collision
    shapes, ``"hull"`` or ``"primitive"``; ``density`` (kg/m^3, default 1000) or ``human_mass`` (kg).
    What ``anchorhoi-sim build`` writes.
    """
    _check_collision(collision)
    asset = _object(object)
    if avatar is None:
        from anchorhoi_sim.avatar.mannequin import mannequin

        avatar = mannequin()
    cam = as_camera(camera)
    return _written_scene(avatar, asset, cam, collision, density, human_mass)


@dataclass(frozen=True, eq=False)
class ComposedHOI:
    """A composed frame 0: the new scene (its ``static`` keyframe is the fit) and how the fit went.

    Attributes:
        scene: the composed :class:`Scene`.
        qpos: ``(nq,)`` the static keyframe (human root, hinges in rad, object pose).
        scale: fitted scale of the avatar (1 when not fitted).
        metrics: joint error (mm), penetration before/after (mm), object pose source, iterations.
    """

    scene: Scene
    qpos: NDArray[np.float64]
    scale: float
    metrics: dict

    @property
    def avatar(self) -> RiggedAvatar:
        """The fitted avatar."""
        assert self.scene.avatar is not None
        return self.scene.avatar

    def save(self, path: PathLike, overwrite: bool = False) -> Path:
        """Write the composed scene directory (:meth:`Scene.save`)."""
        return self.scene.save(path, overwrite=overwrite)


def _static_input(hoi: object) -> StaticHOI | SMPLXParams:
    from anchorhoi_sim.compose.inputs import SMPLXParams, StaticHOI, read_static_hoi, static_hoi_from_dict

    if isinstance(hoi, (StaticHOI, SMPLXParams)):
        return hoi
    if isinstance(hoi, dict):
        return static_hoi_from_dict(hoi, "static HOI")
    if isinstance(hoi, (str, os.PathLike)):
        return read_static_hoi(hoi)
    raise InputError("static HOI", f"expected a StaticHOI, SMPLXParams, static_hoi dict or JSON path, "
                                   f"got {type(hoi).__name__}")


def compose_hoi(static_hoi: StaticHOI | SMPLXParams | dict | PathLike, base: Scene | ObjectAsset | PathLike, *,
                avatar: RiggedAvatar | None = None, camera: PinholeCamera | PathLike | None = None,
                contacts: ContactSet | None = None, collision: str | None = None, density: float | None = None,
                human_mass: float | None = None, interaction: str | None = None) -> ComposedHOI:
    """Fit frame 0 to a static HOI and return the composed scene (``anchorhoi-sim compose``).

    ``static_hoi``: 3D joints by SMPL-X name (m, Z-up) and the object pose (a ``StaticHOI``, its dict or
    ``static_hoi.json``), or SMPL-X parameters (``SMPLXParams``). ``base``: a :class:`Scene` (its object,
    avatar, camera and build options are used, each unless given here) or the object (``ObjectAsset`` or
    mesh path; the avatar is then the mannequin with bone lengths from the joints). ``contacts``: with no
    object pose in ``static_hoi``, place the object by fitting these contact pairs. ``interaction``: the
    static HOI's interaction verb; its regions 1-6 cm short of the object are moved onto it
    (:mod:`anchorhoi_sim.compose.gaps`, reported in ``metrics["gaps_closed"]``).
    """
    from anchorhoi_sim.compose.inputs import SMPLXParams
    from anchorhoi_sim.compose.pipelines import compose_from_joints, compose_from_smplx
    from anchorhoi_sim.compose.scene_io import jsonable

    hoi = _static_input(static_hoi)
    if isinstance(base, Scene):
        if base.object is None:
            raise InputError("scene", "was loaded from disk and holds no ObjectAsset; pass the object "
                                      "(load_object(...)) as base instead")
        asset = base.object
        avatar = avatar if avatar is not None else base.avatar
        cam = as_camera(camera) if camera is not None else base.camera
        collision = collision or base.collision
        density = density if density is not None else base.density
        human_mass = human_mass if human_mass is not None else base.human_mass
    else:
        asset, cam = _object(base), as_camera(camera)
        collision = collision or DEFAULT_COLLISION
    _check_collision(collision)
    if isinstance(hoi, SMPLXParams):
        if avatar is None:
            from anchorhoi_sim.avatar.mannequin import mannequin

            avatar = mannequin()
        comp = compose_from_smplx(hoi, asset, avatar, contacts=contacts)
    else:
        comp = compose_from_joints(hoi.joints3d, asset, object_pose=hoi.object_pose, avatar=avatar,
                                   contacts=contacts)
    if interaction is not None:
        from anchorhoi_sim.compose.gaps import close_contact_gaps
        from anchorhoi_sim.contacts import regions_for

        comp = close_contact_gaps(comp, asset, regions_for(interaction))
    scene = _written_scene(comp.avatar, asset, cam, collision, density, human_mass,
                           object_pose=comp.object_pose, human_qpos=comp.human_qpos,
                           provenance={"compose": jsonable(comp.metrics)})
    return ComposedHOI(scene, comp.qpos, float(comp.scale), comp.metrics)


def extract_contacts(scene: Scene | ComposedHOI, interaction: str | None = None, *,
                     regions: list[str] | tuple[str, ...] | None = None, num_object_points: int | None = None,
                     seed: int = 0, sigma: float | None = None, tau_d: float | None = None,
                     tau_n: float | None = None, keypoints=None, camera: PinholeCamera | PathLike | None = None,
                     object_masks: PathLike | None = None) -> ContactSet:
    """Anchor contact pairs of the scene's static HOI (``anchorhoi-sim contacts``).

    With ``keypoints`` (a ``KeypointSequence`` or an OpenPose directory; ``camera`` defaults to the
    scene's) the pairs are found over the whole sequence (``contacts --keypoints``,
    :mod:`anchorhoi_sim.engagement`): each region's pairs at the frame it reaches the object in a
    contact-free track, the object following ``object_masks`` (a mask directory) if given; without
    masks, a region with no pairs while a hand has some is searched again on the motion tracked with
    those pairs.

    ``interaction``: a verb choosing the human regions (``hold``, ``carry``, ``sit``, ...; see
    ``anchorhoi_sim/data/contact_regions.json``) and/or explicit ``regions``. ``sigma`` (m), ``tau_d``,
    ``tau_n``, ``num_object_points``: the extraction parameters (defaults of :mod:`anchorhoi_sim.contacts`).
    """
    from anchorhoi_sim import contacts as C

    if isinstance(scene, ComposedHOI):
        scene = scene.scene
    if not isinstance(scene, Scene):
        raise InputError("scene", f"expected a Scene or ComposedHOI, got {type(scene).__name__}")
    if interaction is None and not regions:
        raise InputError("interaction", "give an interaction verb or regions")
    if scene.avatar is None:
        raise InputError("scene", "has no avatar to sample the human surface on; load it with Scene.load(path, "
                                  "avatar=...)")
    if scene.object is not None:
        mesh = scene.object.mesh
    else:
        with private_directory("contacts") as tmp:
            write_tree({k: v for k, v in scene.files.items() if k.startswith("assets/")}, tmp)
            mesh = C.scene_object_mesh(tmp)
    options = dict(
        num_object_points=C.DEFAULT_NUM_OBJECT_POINTS if num_object_points is None else num_object_points,
        seed=seed, sigma=C.DEFAULT_SIGMA if sigma is None else sigma, tau_d=C.DEFAULT_TAU_D if tau_d is None else tau_d,
        tau_n=C.DEFAULT_TAU_N if tau_n is None else tau_n)
    if keypoints is None:
        if camera is not None or object_masks is not None:
            raise InputError("camera" if camera is not None else "object_masks", "goes with keypoints")
        return C.extract_contacts(scene.model, scene.static_qpos, scene.avatar, mesh, interaction=interaction,
                                  regions=regions, **options)
    from anchorhoi_sim.api.run import _keypoints
    from anchorhoi_sim.engagement import whole_sequence_contacts
    from anchorhoi_sim.track.silhouette import read_object_masks

    cam = as_camera(camera) if camera is not None else scene.camera
    if cam is None:
        raise InputError("camera", "the scene has no camera; pass the camera the keypoints were seen by")
    seq = _keypoints(keypoints, cam)
    masks = read_object_masks(object_masks, len(seq.xy), cam, seq.first_number) if object_masks is not None else None
    return whole_sequence_contacts(scene.model, cam, seq, masks, scene.avatar, mesh, interaction=interaction,
                                   regions=regions, progress=False, **options)[0]
