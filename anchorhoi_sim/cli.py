"""``anchorhoi-sim``: the command line.

Every sub-command reads user files, writes one output directory that is complete or absent, and on
bad input prints one line ``anchorhoi-sim: error: <file>: <problem>`` and exits with status 2.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

# Before numpy loads its BLAS: the tracker's dense work is many small blocks (75 x 75 Cholesky steps,
# 3 x 3 solves), where a multi-threaded BLAS spends more time waking threads than computing (150-frame
# tracking: 2.2-2.7 s with the 2-thread default on a 2-core machine, 1.6-1.9 s single-threaded, measured
# by ``examples/bench.py``). A value the user sets is kept.
os.environ.setdefault("OMP_NUM_THREADS", "1")

from anchorhoi_sim.errors import InputError, read_json_file  # noqa: E402
from anchorhoi_sim.model.bodyfit import COLLISION_KINDS, DEFAULT_COLLISION  # noqa: E402

PROG = "anchorhoi-sim"

#: Modules that contribute sub-commands; each defines ``register(subparsers)`` and uses the shared
#: option helpers below (``add_avatar_options``, ``add_object_options``, ...).
COMMAND_MODULES: tuple[str, ...] = ("anchorhoi_sim.cli_anchors", "anchorhoi_sim.cli_track", "anchorhoi_sim.cli_run",
                                     "anchorhoi_sim.cli_video", "anchorhoi_sim.retarget.cli",
                                     "anchorhoi_sim.batch.cli")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see --help)\n")


# --------------------------------------------------------------------------- avatar / object options

def bounded(kind: type, low: float | None = None, high: float | None = None, *, low_open: bool = False,
            high_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type=``: parse ``kind`` (int or float) and require ``low <= v <= high`` (``<`` where
    ``*_open``); NaN and infinities are refused."""
    name = "an integer" if kind is int else "a number"
    if low is not None and high is not None:
        what = f"{name} in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    elif low is not None:
        what = f"{name} {'>' if low_open else '>='} {low:g}"
    else:
        what = name

    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        bad = not math.isfinite(value)
        bad |= low is not None and (value <= low if low_open else value < low)
        bad |= high is not None and (value >= high if high_open else value > high)
        if bad:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


_positive_float = bounded(float, 0, low_open=True)


def _parse_avatar(text: str) -> tuple[str, dict[str, float]]:
    kind, _, rest = text.partition(":")
    if kind not in ("mannequin", "smplx"):
        raise argparse.ArgumentTypeError(f"unknown avatar {kind!r}; use mannequin[:height=H] or smplx")
    params: dict[str, float] = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if key != "height" or not eq:
            raise argparse.ArgumentTypeError(f"unknown avatar option {item!r}; only height=H (metres)")
        params["height"] = _positive_float(value)
    return kind, params


def _skeleton_from_file(path: str) -> dict[str, object]:
    """Joint positions by SMPL-X name: ``{"human": {"joints3d": {...}}}`` (static_hoi.json) or a flat dict."""
    data = read_json_file(path, "skeleton")
    if isinstance(data, dict) and isinstance(data.get("human"), dict) and "joints3d" in data["human"]:
        data = data["human"]["joints3d"]
    elif isinstance(data, dict) and "joints3d" in data:
        data = data["joints3d"]
    if not isinstance(data, dict) or not data:
        raise InputError(path, "expected joint positions keyed by SMPL-X joint name")
    return data


def add_avatar_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("avatar")
    g.add_argument("--avatar", type=_parse_avatar, default=("mannequin", {}), metavar="KIND[:height=H]",
                   help="'mannequin' (built-in, default; optional height in metres, default 1.75) or "
                        "'smplx' (needs --smplx-model)")
    g.add_argument("--skeleton", metavar="JSON",
                   help="mannequin only: world joint positions by SMPL-X name (a flat dict, or the "
                        "static_hoi.json layout {'human': {'joints3d': {...}}}); bone lengths are taken from it")
    g.add_argument("--bone-lengths", metavar="JSON",
                   help="mannequin only: bone lengths in metres keyed by the child joint's SMPL-X name")
    g.add_argument("--smplx-model", metavar="FILE",
                   help="your licensed SMPL-X model file (.npz or .pkl, official layout)")
    g.add_argument("--betas", metavar="B1,B2,...",
                   help="SMPL-X shape coefficients, comma-separated (default: zeros)")
    g.add_argument("--density", type=bounded(float, 0, 1e4, low_open=True), metavar="KG_M3",
                   help="human body density in kg/m^3 (default 1000)")
    g.add_argument("--human-mass", type=bounded(float, 0, 1000, low_open=True), metavar="KG",
                   help="target total human mass in kg (instead of --density)")
    g.add_argument("--collision", choices=COLLISION_KINDS, default=DEFAULT_COLLISION,
                   help="human collision shapes fitted to each body's skin partition: 'hull' (convex hull, "
                        "<= 48 vertices, follows tapered limbs) or 'primitive' (capsules, boxes for flat parts; "
                        f"fastest in simulation). Default {DEFAULT_COLLISION}")


def make_avatar(args: argparse.Namespace):
    """The :class:`RiggedAvatar` described by the avatar options."""
    kind, params = args.avatar
    if kind == "smplx":
        if not args.smplx_model:
            raise InputError("--avatar smplx", "needs --smplx-model FILE (your licensed SMPL-X model)")
        if args.skeleton or args.bone_lengths:
            raise InputError("--avatar smplx", "--skeleton/--bone-lengths apply to the mannequin only")
        from anchorhoi_sim.avatar.smplx import smplx_avatar

        betas = None
        if args.betas:
            try:
                betas = [float(b) for b in args.betas.split(",")]
            except ValueError:
                raise InputError("--betas", f"expected comma-separated numbers, got {args.betas!r}") from None
        return smplx_avatar(args.smplx_model, betas)
    if args.smplx_model or args.betas:
        raise InputError("--avatar mannequin", "--smplx-model/--betas need --avatar smplx")
    from anchorhoi_sim.avatar.mannequin import mannequin

    if args.skeleton and args.bone_lengths:
        raise InputError("--skeleton", "give either --skeleton or --bone-lengths, not both")
    if args.skeleton:
        return naming_file(args.skeleton, mannequin, skeleton=_skeleton_from_file(args.skeleton))
    if args.bone_lengths:
        data = read_json_file(args.bone_lengths, "bone lengths")
        if not isinstance(data, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                 for v in data.values()):
            raise InputError(args.bone_lengths, "expected {joint name: length in metres} (numbers, not true/false)")
        for name, v in data.items():
            if not (v == v and 0 < v <= 3):        # also NaN, and integers too big for a float
                raise InputError(args.bone_lengths, f"bone {name!r} length {str(v)[:40]} m is not in (0, 3]")
        return naming_file(args.bone_lengths, mannequin, bone_lengths={k: float(v) for k, v in data.items()})
    return mannequin(height=params.get("height", 1.75))


def naming_file(path: str, fn: Callable, *args, **kwargs):
    """``fn(*args, **kwargs)`` with any :class:`InputError` it raises about the data read from ``path``
    re-raised naming ``path`` (errors always name the file)."""
    try:
        return fn(*args, **kwargs)
    except InputError as err:
        if err.source == str(path):
            raise
        raise InputError(path, f"{err.source}: {err.problem}") from None


def add_object_options(p: argparse.ArgumentParser, required: bool) -> None:
    g = p.add_argument_group("object")
    g.add_argument("--object", required=required, metavar="MESH",
                   help="object mesh (OBJ, PLY, STL or GLB), in metres unless --scale is given")
    g.add_argument("--scale", type=_positive_float, default=1.0,
                   help="multiply the mesh coordinates by this (e.g. 0.001 for millimetres; default 1)")
    m = g.add_mutually_exclusive_group()
    m.add_argument("--object-density", type=_positive_float, metavar="KG_M3",
                   help="object density in kg/m^3 (default 500)")
    m.add_argument("--mass", type=_positive_float, metavar="KG", help="object mass in kg")
    g.add_argument("--max-hulls", type=bounded(int, 1, 256), default=16,
                   help="cap on convex hulls for collision (1-256, default 16)")
    g.add_argument("--max-hull-vertices", type=bounded(int, 4, 1024), default=64,
                   help="cap on vertices per convex hull (4-1024, default 64)")


def check_object_options(args: argparse.Namespace) -> None:
    """The object file and its numeric options, checked before anything slow (the avatar) is built."""
    from anchorhoi_sim.objects.reader import check_mesh_file, check_positive

    check_mesh_file(args.object)
    for name, value in (("scale", args.scale), ("density", args.object_density), ("mass", args.mass)):
        check_positive(args.object, name, value)


def make_object(args: argparse.Namespace, path: str | None = None, progress: bool = True):
    from anchorhoi_sim.objects import load_object

    return load_object(path or args.object, scale=args.scale, density=args.object_density, mass=args.mass,
                       max_hulls=args.max_hulls, max_hull_vertices=args.max_hull_vertices, progress=progress)


# --------------------------------------------------------------------------- commands

def cmd_build(args: argparse.Namespace) -> int:
    from anchorhoi_sim.api import build_scene
    from anchorhoi_sim.outputs import check_writable_target

    check_writable_target(Path(args.out), args.overwrite, kind="scene")  # refuse before any work
    camera = None
    if args.camera:
        from anchorhoi_sim.keypoints.camera import read_camera

        camera = read_camera(args.camera)
    check_object_options(args)
    avatar = make_avatar(args)                    # avatar errors before the object's (slower) load
    scene = build_scene(make_object(args), avatar=avatar, camera=camera, collision=args.collision,
                        density=args.density, human_mass=args.human_mass)
    out = scene.save(args.out, overwrite=args.overwrite)
    print(f"wrote {out / 'scene.xml'}  (human {scene.human_mass_kg:.1f} kg, object {scene.object_mass_kg:.2f} kg, "
          f"nq={scene.model.nq}, nbody={scene.model.nbody})")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from anchorhoi_sim.demo import run_demo

    if not 10 <= args.frames <= 3000:
        raise InputError("--frames", f"must be between 10 and 3000, got {args.frames}")
    return run_demo(args.out, overwrite=args.overwrite, frames=args.frames)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Physics-aware motion stage of AnchorHOI: build MuJoCo scenes "
                     "from an avatar and an object mesh, track anchor keypoints, check and export the motion.")
    from anchorhoi_sim import __version__

    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    b = sub.add_parser("build", help="avatar + object mesh -> MuJoCo MJCF scene bundle",
                       description="Build a MuJoCo scene bundle (scene.xml including human.xml and "
                       "object.xml, assets/, scene_mjx.xml for MJX / MuJoCo Warp (primitive colliders, explicit "
                       "pairs, size hints) and a keyframe 'static' whose ctrl holds its pose).")
    add_avatar_options(b)
    add_object_options(b, required=True)
    b.add_argument("--camera", metavar="CAM.json",
                   help="OpenCV pinhole camera file (K, dist, world-to-camera R, t, width, height) to add "
                        "as the scene camera 'anchor_cam' (default: a front camera)")
    b.add_argument("--out", required=True, metavar="DIR", help="output directory (must not exist or be empty)")
    b.add_argument("--overwrite", action="store_true",
                   help="replace DIR if it holds an earlier anchorhoi-sim output (never anything else)")
    b.set_defaults(func=cmd_build)

    d = sub.add_parser("demo", help="run the embedded default end to end",
                       description="The embedded default, end to end, with no licensed assets: the built-in "
                       "1.75 m mannequin, seated on the bundled chair, stands up and sits down again (the scripted "
                       "'sit' benchmark scenario, convex-hull collision); its "
                       "anchor keypoints are rendered through a camera, tracked, checked, exported in every "
                       "format and replayed to replay.mp4, all into one run directory. Exit 0 when the physics "
                       "report passes, 1 when it fails, 2 on bad input.")
    d.add_argument("--out", default="anchorhoi_demo", metavar="DIR", help="run directory (default ./anchorhoi_demo)")
    d.add_argument("--frames", type=int, default=150, help="length of the scenario in frames at 30 fps (default 150)")
    d.add_argument("--overwrite", action="store_true", help="replace an earlier demo output in DIR")
    d.set_defaults(func=cmd_demo)

    for module in COMMAND_MODULES:
        importlib.import_module(module).register(sub)
    return parser


@functools.lru_cache(maxsize=1)
def _parser() -> argparse.ArgumentParser:
    return build_parser()     # built once per process (argparse's set-up is most of a quick command's time)


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version and usage errors (already printed, one line)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    try:
        return int(args.func(args) or 0)
    except InputError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; nothing was written", file=sys.stderr)
        return 130
    except OSError as err:          # e.g. the disk filled up while writing: one line, nothing left half-written
        print(f"{PROG}: error: {err.filename or 'output'}: {err.strerror or err}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"{PROG}: error: out of memory; nothing was written", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
