"""The batch manifest: one clip per row, its inputs and interaction, and the commands one clip runs.

A manifest is a CSV file (a header row naming the columns) or a JSON file (a list of objects, or
``{"clips": [...]}``) with the columns of :data:`COLUMNS`. Each column is an option of the single-clip
commands (:func:`pipeline_commands`), so a row says exactly what a user would type::

    compose  --static-hoi STATIC_HOI | --smplx-params SMPLX_PARAMS  --object OBJECT [--scale S] [--mass KG]
             --camera CAMERA [--interaction VERB] --out scene/
    contacts --scene scene/ --interaction VERB | --regions R1,R2 --keypoints KEYPOINTS --camera CAMERA
             [--object-masks MASKS] [--static-frame K] --out contacts.json
    track    --scene scene/ --keypoints KEYPOINTS --camera CAMERA --contacts contacts.json
             [--object-masks MASKS] [--static-frame K] [--fps F] [--config TRACK_CONFIG] --out run/
    check    run/ [--config CHECK_CONFIG]

Relative paths resolve against the manifest's own directory (not the working directory), so a
manifest moves with its data. An empty CSV cell is an absent value. A malformed manifest (unknown
column, missing input, bad number, duplicate clip name) is one :class:`InputError` naming the file and
the row, raised before any clip runs; problems inside a clip's files surface when that clip runs.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

from anchorhoi_sim.errors import InputError, json_number, read_bytes_file

#: column -> what it holds (``--help`` and docs/cli.md list the same).
COLUMNS: dict[str, str] = {
    "clip": "name of the clip's run directory under --out (letters, digits, '.', '_', '-'); required",
    "static_hoi": "compose --static-hoi: static_hoi.json (3D joints and the object pose)",
    "smplx_params": "compose --smplx-params: SMPL-X parameters (.npz/.json), instead of static_hoi",
    "object": "object mesh (OBJ, PLY, STL, GLB); required",
    "scale": "compose --scale: mesh coordinates times this (default 1)",
    "mass": "compose --mass: object mass in kg (default from density 500 kg/m^3)",
    "camera": "OpenCV camera.json of the keypoints; required",
    "keypoints": "OpenPose JSON directory; required",
    "object_masks": "per-frame object mask directory (contacts and track --object-masks)",
    "interaction": "interaction verb (compose, contacts --interaction); required unless regions",
    "regions": "contacts --regions R1;R2 (';' or ',' separated) instead of the verb's",
    "static_frame": "frame of the clip the static HOI shows (contacts, track --static-frame; default 0)",
    "fps": "track --fps (default 30)",
    "track_config": "track --config track.json",
    "check_config": "check --config thresholds.json",
}
PATH_COLUMNS = ("static_hoi", "smplx_params", "object", "camera", "keypoints", "object_masks", "track_config",
                "check_config")
REQUIRED = ("clip", "object", "camera", "keypoints")
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
#: Largest manifest read (bytes): a million rows of paths.
MAX_MANIFEST_BYTES = 256 << 20


@dataclass(frozen=True)
class Clip:
    """One manifest row: absolute paths, numbers checked (see :data:`COLUMNS` for each field)."""

    clip: str
    object: str
    camera: str
    keypoints: str
    static_hoi: str | None = None
    smplx_params: str | None = None
    scale: float | None = None
    mass: float | None = None
    object_masks: str | None = None
    interaction: str | None = None
    regions: str | None = None
    static_frame: int | None = None
    fps: float | None = None
    track_config: str | None = None
    check_config: str | None = None

    def spec(self) -> dict:
        """The row as plain data (absent values left out): what a finished clip records, so a rerun
        knows whether its output was made from the same inputs."""
        return {k: v for k, v in asdict(self).items() if v is not None}


def pipeline_commands(clip: Clip, scene: Path, contacts: Path, run: Path) -> dict[str, list[str]]:
    """The ``anchorhoi-sim`` argument lists of one clip, stage by stage (``compose``, ``contacts``,
    ``track``, ``check``), writing ``scene``, ``contacts`` and ``run``."""
    src = ["--static-hoi", clip.static_hoi] if clip.static_hoi else ["--smplx-params", str(clip.smplx_params)]
    obj = ["--object", clip.object]
    obj += ["--scale", repr(clip.scale)] if clip.scale is not None else []
    obj += ["--mass", repr(clip.mass)] if clip.mass is not None else []
    verb = ["--interaction", clip.interaction] if clip.interaction else []
    which = verb + (["--regions", clip.regions] if clip.regions else [])
    masks = ["--object-masks", clip.object_masks] if clip.object_masks else []
    frame = ["--static-frame", str(clip.static_frame)] if clip.static_frame else []
    seen = ["--keypoints", clip.keypoints, "--camera", clip.camera]
    return {
        "compose": ["compose", *src, *obj, "--camera", clip.camera, *verb, "--out", str(scene)],
        "contacts": ["contacts", "--scene", str(scene), *which, *seen, *masks, *frame, "--out", str(contacts)],
        "track": ["track", "--scene", str(scene), *seen, "--contacts", str(contacts), *masks, *frame,
                  *(["--fps", repr(clip.fps)] if clip.fps is not None else []),
                  *(["--config", clip.track_config] if clip.track_config else []), "--out", str(run)],
        "check": ["check", str(run), *(["--config", clip.check_config] if clip.check_config else [])],
    }


# --------------------------------------------------------------------------- reading

def known_interactions() -> dict[str, list[str]]:
    """Interaction verb -> human regions (the contact table ``contacts --interaction`` reads)."""
    text = resources.files("anchorhoi_sim.data").joinpath("contact_regions.json").read_text(encoding="utf-8")
    return json.loads(text)["interactions"]


def known_regions() -> list[str]:
    text = resources.files("anchorhoi_sim.data").joinpath("contact_regions.json").read_text(encoding="utf-8")
    return list(json.loads(text)["regions"])


def _number(value: object, where: str, column: str, kind: type, low: float, low_open: bool) -> float | int:
    x = json_number(value)
    if x is None and isinstance(value, str):
        try:
            x = json_number(float(value.strip()))
        except ValueError:
            x = None
    if x is None or (kind is int and x != int(x)) or (x <= low if low_open else x < low):
        bound = f"{'>' if low_open else '>='} {low:g}"
        raise InputError(where, f"{column} must be {'an integer' if kind is int else 'a number'} {bound}, "
                                f"got {str(value)[:40]!r}")
    return kind(x)


def clip_from_row(row: dict, base: Path, where: str) -> Clip:
    """The :class:`Clip` of one row (``{column: value}``; ``""``/None is absent); paths resolve against
    ``base``; ``where`` (``manifest.csv: row 3``) names the row in errors."""
    unknown = [k for k in row if k not in COLUMNS]
    if unknown:
        raise InputError(where, f"unknown column {unknown[0]!r}; columns: {', '.join(COLUMNS)}")
    values = {k: (v.strip() if isinstance(v, str) else v) for k, v in row.items()}
    values = {k: v for k, v in values.items() if v not in ("", None)}
    for k in REQUIRED:
        if k not in values:
            raise InputError(where, f"no {k!r}: {COLUMNS[k]}")
    name = values["clip"]
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise InputError(where, f"clip name {str(name)[:60]!r} is not a plain directory name (letters, digits, "
                                "'.', '_', '-', at most 128, not starting with '.' or '-')")
    where = f"{where} (clip {name})"
    if ("static_hoi" in values) == ("smplx_params" in values):
        raise InputError(where, "give exactly one of static_hoi and smplx_params (the static HOI compose fits)")
    if "interaction" not in values and "regions" not in values:
        raise InputError(where, "give an interaction (e.g. carry, lift, sit) or regions")
    for k, v in values.items():
        if k in PATH_COLUMNS or k in ("interaction", "regions"):
            if not isinstance(v, str):
                raise InputError(where, f"{k} must be text, got {str(v)[:40]!r}")
    verbs = known_interactions()
    if "interaction" in values and values["interaction"] not in verbs:
        raise InputError(where, f"unknown interaction {values['interaction']!r}; known: {', '.join(verbs)}")
    if "regions" in values:
        items = [r.strip() for r in re.split(r"[;,]", values["regions"]) if r.strip()]
        bad = [r for r in items if r not in known_regions()]
        if not items or bad:
            raise InputError(where, f"unknown region(s) {', '.join(bad) or '(none given)'}; known: "
                                    f"{', '.join(known_regions())}")
        values["regions"] = ",".join(items)
    for k in PATH_COLUMNS:
        if k in values:
            values[k] = os.path.abspath(base / os.path.expanduser(values[k]))
    for k, kind, low, low_open in (("scale", float, 0, True), ("mass", float, 0, True), ("fps", float, 0, True),
                                   ("static_frame", int, 0, False)):
        if k in values:
            values[k] = _number(values[k], where, k, kind, low, low_open)
    return Clip(**values)


def _decode(data: bytes, path: Path) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(path, "manifest is not UTF-8 text") from None


def read_manifest(path: str | os.PathLike[str]) -> list[Clip]:
    """The clips of the manifest ``path`` (``.csv`` or ``.json``), in file order."""
    from anchorhoi_sim.errors import parse_json_text

    p = Path(os.path.abspath(path))
    suffix = p.suffix.lower()
    if suffix not in (".csv", ".json"):
        raise InputError(p, "expected a manifest ending in .csv or .json")
    text = _decode(read_bytes_file(p, "manifest", MAX_MANIFEST_BYTES), p)
    if suffix == ".csv":
        reader = csv.DictReader(io.StringIO(text))
        if not reader.fieldnames:
            raise InputError(p, f"has no header row; the first line names the columns ({', '.join(COLUMNS)})")
        rows = []
        try:
            for r in reader:
                if None in r:
                    raise InputError(f"{p}: row {reader.line_num}", f"has more cells than the header's "
                                                                    f"{len(reader.fieldnames)} columns")
                rows.append((reader.line_num, r))
        except csv.Error as exc:
            raise InputError(p, f"not a readable CSV file ({exc})") from None
    else:
        data = parse_json_text(text, p, "manifest")
        if isinstance(data, dict) and isinstance(data.get("clips"), list):
            data = data["clips"]
        if not isinstance(data, list) or not all(isinstance(r, dict) for r in data):
            raise InputError(p, 'expected a list of clip objects (or {"clips": [...]})')
        rows = [(i + 1, r) for i, r in enumerate(data)]
    clips: list[Clip] = []
    seen: dict[str, str] = {}
    for n, row in rows:
        if all(v in ("", None) for v in row.values()):
            continue                             # a blank line
        label = f"{p}: {'row' if suffix == '.csv' else 'clip'} {n}"
        c = clip_from_row(row, p.parent, label)
        if c.clip in seen:
            raise InputError(label, f"clip name {c.clip!r} is also at {seen[c.clip]}; names must be unique "
                                    "(each is a run directory)")
        seen[c.clip] = f"{'row' if suffix == '.csv' else 'clip'} {n}"
        clips.append(c)
    if not clips:
        raise InputError(p, "has no clips")
    return clips


# --------------------------------------------------------------------------- making one

#: Files a clip directory holds for :func:`make_manifest` (the layout of ``../shared/real/NAME``).
MESH_NAMES = ("object.obj", "object.ply", "object.stl", "object.glb")


def parse_interactions(text: str) -> tuple[str | None, list[tuple[str, str]]]:
    """``VERB`` or ``PREFIX=VERB,...[,VERB]`` -> (default verb or None, [(name prefix, verb)])."""
    default, rules = None, []
    for item in filter(None, (s.strip() for s in text.split(","))):
        prefix, eq, verb = item.rpartition("=")
        if eq:
            rules.append((prefix, verb))
        else:
            default = verb
    return default, rules


def make_manifest(root: str | os.PathLike[str], interaction: str | None = None) -> list[Clip]:
    """A clip per subdirectory of ``root`` that holds ``camera.json``, ``keypoints/``, ``static_hoi.json``
    (or ``smplx_params.json``/``.npz``) and an ``object.{obj,ply,stl,glb}``, with ``masks/`` as its
    object masks when present; absolute paths. ``interaction``: ``VERB`` for every clip, or
    ``PREFIX=VERB,...`` by clip-name prefix (first match; a bare ``VERB`` among them is the default)."""
    root = Path(os.path.abspath(root))
    if not root.is_dir():
        raise InputError(root, "is not a directory of clip directories")
    default, rules = parse_interactions(interaction or "")
    verbs = known_interactions()
    for v in [default, *(v for _, v in rules)]:
        if v is not None and v not in verbs:
            raise InputError("--interaction", f"unknown interaction {v!r}; known: {', '.join(verbs)}")
    clips = []
    for d in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        mesh = next((d / m for m in MESH_NAMES if (d / m).is_file()), None)
        static = next((d / s for s in ("static_hoi.json", "smplx_params.json", "smplx_params.npz")
                       if (d / s).is_file()), None)
        if mesh is None or static is None or not (d / "camera.json").is_file() or not (d / "keypoints").is_dir():
            continue
        verb = next((v for prefix, v in rules if d.name.startswith(prefix)), default)
        if verb is None:
            raise InputError(d, "no interaction for this clip; pass --interaction VERB (or NAME_PREFIX=VERB,...)")
        row = {"clip": d.name, "object": str(mesh), "camera": str(d / "camera.json"), "keypoints": str(d / "keypoints"),
               "static_hoi" if static.name == "static_hoi.json" else "smplx_params": str(static),
               "interaction": verb}
        if (d / "masks").is_dir():
            row["object_masks"] = str(d / "masks")
        clips.append(clip_from_row(row, root, f"{d}"))
    if not clips:
        raise InputError(root, "holds no clip directory (each needs camera.json, keypoints/, static_hoi.json "
                               "and object.obj)")
    return clips


def manifest_csv(clips: list[Clip]) -> str:
    """``clips`` as manifest CSV text (the columns any clip uses, in :data:`COLUMNS` order)."""
    used = [k for k in COLUMNS if any(getattr(c, k) is not None for c in clips)]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(used)
    for c in clips:
        w.writerow(["" if getattr(c, k) is None else getattr(c, k) for k in used])
    return buf.getvalue()
