"""``anchorhoi-sim contacts`` and ``anchorhoi-sim compose``: anchor contact keypoints and frame 0.

``contacts`` reads a scene's static keyframe and writes ``contacts.json`` (a single file, written to a
temporary name and renamed; an existing file is replaced only with ``--overwrite``). ``compose`` fits
the avatar to a static HOI (3D joints), to multi-view 2D skeletons with cameras, or to SMPL-X
parameters, and writes a new scene directory whose ``static`` keyframe is the result.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from anchorhoi_sim.cli import bounded
from anchorhoi_sim.errors import InputError, read_json_file

_DEFAULT_AVATAR = ("mannequin", {})


_count = bounded(int, 1)
_nonneg_int = bounded(int, 0)
_fraction = bounded(float, 0, 1, low_open=True, high_open=True)
_tau_n = bounded(float, 0, 2, low_open=True)
_positive = bounded(float, 0, low_open=True)


def _regions(text: str) -> list[str]:
    items = [r.strip() for r in text.split(",") if r.strip()]
    if not items:
        raise argparse.ArgumentTypeError("expected comma-separated region names")
    return items


def _pose7(text: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z,QW,QX,QY,QZ numbers, got {text!r}") from None
    if len(v) != 7 or not all(np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected 7 finite numbers X,Y,Z,QW,QX,QY,QZ, got {text!r}")
    q = np.array(v[3:])
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise argparse.ArgumentTypeError(f"the quaternion QW,QX,QY,QZ must have unit length (got {np.linalg.norm(q):.4g})")
    return np.array(v[:3]), q / np.linalg.norm(q)


def _avatar_given(args: argparse.Namespace) -> bool:
    return bool(args.avatar != _DEFAULT_AVATAR or args.skeleton or args.bone_lengths or args.smplx_model
                or args.betas)


# --------------------------------------------------------------------------- contacts

def _scene_avatar(scene_dir: Path, args: argparse.Namespace):
    """The avatar a scene was built from: from the avatar options if given, else from its manifest."""
    from anchorhoi_sim.cli import make_avatar

    if _avatar_given(args):
        return make_avatar(args)
    manifest_path = scene_dir / "anchorhoi_sim.json"
    try:
        manifest = read_json_file(manifest_path, "scene manifest")
        info = manifest["avatar"]
        kind = info["name"]
    except (InputError, KeyError, TypeError):
        raise InputError(manifest_path, "cannot tell which avatar built this scene; pass the avatar options "
                                        "(--avatar/--skeleton/--bone-lengths/--smplx-model) it was built with") from None
    if kind == "mannequin":
        from anchorhoi_sim.avatar.mannequin import mannequin_from_source

        return mannequin_from_source({"avatar_bone_lengths": manifest.get("avatar_bone_lengths"), **info})
    if kind == "smplx" and info.get("model"):
        from anchorhoi_sim.avatar.smplx import smplx_avatar

        return smplx_avatar(info["model"], info.get("betas"))
    raise InputError(manifest_path, f"avatar {kind!r} cannot be rebuilt from the manifest; pass the avatar options")


def cmd_contacts(args: argparse.Namespace) -> int:
    from anchorhoi_sim.contacts import (check_avatar_matches, extract_contacts, load_scene_model,
                                        max_contact_distance, scene_object_mesh, write_contacts)

    from anchorhoi_sim.contacts import CONTACTS_KIND
    from anchorhoi_sim.outputs import check_output_file

    out = check_output_file(args.out, args.overwrite, (), kind=CONTACTS_KIND)
    if args.interaction is None and not args.regions:
        raise InputError("--interaction", "give --interaction VERB or --regions R1,R2")
    scene = Path(args.scene)
    observed = _read_observations(args) if args.keypoints else None     # the small files first
    model, qpos = load_scene_model(scene)
    avatar = _scene_avatar(scene, args)
    check_avatar_matches(model, avatar)
    if args.object:
        from anchorhoi_sim.objects import load_object

        mesh = load_object(args.object, scale=args.scale).mesh
    else:
        mesh = scene_object_mesh(scene)
    options = dict(num_object_points=args.num_object_points, seed=args.seed, sigma=args.sigma, tau_d=args.tau_d,
                   tau_n=args.tau_n)
    found = None
    if args.keypoints:
        cs, found = _sequence_contacts(args, observed, model, avatar, mesh, options)
    else:
        if args.camera or args.object_masks:
            raise InputError("--camera" if args.camera else "--object-masks", "goes with --keypoints")
        cs = extract_contacts(model, qpos, avatar, mesh, interaction=args.interaction, regions=args.regions,
                              **options)
    path = write_contacts(cs, out, overwrite=args.overwrite)
    per_body = {}
    for p in cs.pairs:
        per_body[p.body] = per_body.get(p.body, 0) + 1
    summary = ", ".join(f"{b} {n}" for b, n in per_body.items()) or "none"
    print(f"wrote {path}: {len(cs.pairs)} contact pairs within "
          f"{100 * max_contact_distance(cs.sigma, cs.tau_d):.1f} cm ({summary})")
    for f in found or ():
        if f.frame is None:
            print(f"  {f.region}: never within {100 * args.reach_tol:.0f} cm of the object "
                  f"(closest {100 * f.closest:.1f} cm)")
        else:
            where = " where the pairs found first carry it" if f.carried else ""
            print(f"  {f.region}: reaches the object{where} at frame {f.frame} (gap {100 * f.gap:.1f} cm): "
                  f"{f.pairs} pairs")
    if not cs.pairs:
        print("note: no human vertex of the chosen regions is near the object with antiparallel normals")
    return 0


def _read_observations(args: argparse.Namespace):
    """``(camera, keypoint sequence, object masks or None)`` of ``--keypoints/--camera/--object-masks``."""
    from anchorhoi_sim.keypoints.camera import read_camera
    from anchorhoi_sim.keypoints.openpose import read_openpose_dir, require_keypoints
    from anchorhoi_sim.track.silhouette import read_object_masks

    if not args.camera:
        raise InputError("--keypoints", "needs --camera (the camera the keypoints were seen by)")
    cam = read_camera(args.camera)
    seq = require_keypoints(read_openpose_dir(args.keypoints, width=cam.width, height=cam.height), args.keypoints)
    masks = read_object_masks(args.object_masks, len(seq.xy), cam, seq.first_number) if args.object_masks else None
    if not 0 <= args.static_frame < len(seq.xy):
        raise InputError("--static-frame", f"must be a frame of the keypoints (0..{len(seq.xy) - 1}), "
                                           f"got {args.static_frame}")
    return cam, seq, masks


def _sequence_contacts(args: argparse.Namespace, observed, model, avatar, mesh, options: dict):
    """Pairs over the whole sequence (:mod:`anchorhoi_sim.engagement`) from the keypoints, camera and masks."""
    from anchorhoi_sim.engagement import whole_sequence_contacts

    cam, seq, masks = observed
    return whole_sequence_contacts(model, cam, seq, masks, avatar, mesh, interaction=args.interaction,
                                   regions=args.regions, touch_tol=args.touch_tol, reach_tol=args.reach_tol,
                                   static_frame=args.static_frame, progress=True, **options)


# --------------------------------------------------------------------------- compose

def cmd_compose(args: argparse.Namespace) -> int:
    from anchorhoi_sim import compose as C
    from anchorhoi_sim.cli import make_avatar, make_object
    from anchorhoi_sim.outputs import check_writable_target

    check_writable_target(args.out, args.overwrite, kind="scene")
    camera = None
    if args.camera:
        from anchorhoi_sim.keypoints.camera import read_camera

        camera = read_camera(args.camera)
    contacts = None
    if args.contacts:
        from anchorhoi_sim.contacts import read_contacts

        contacts = read_contacts(args.contacts)
    object_pose = args.object_pose
    if not args.views and (args.cameras or args.frame or args.no_fit_scale):
        raise InputError("--cameras", "--cameras, --frame and --no-fit-scale go with --views")

    if args.static_hoi:
        hoi = C.read_static_hoi(args.static_hoi)
        if object_pose is None:
            object_pose = hoi.object_pose
        avatar = make_avatar(args) if _avatar_given(args) else None
        asset = make_object(args)
        result = C.compose_from_joints(hoi.joints3d, asset, object_pose=object_pose, avatar=avatar,
                                       contacts=contacts, progress=True)
        line = (f"joint error {result.metrics['joint_error_mm_mean']:.1f} mm mean, "
                f"{result.metrics['joint_error_mm_max']:.1f} mm max")
    elif args.views:
        from anchorhoi_sim.keypoints.camera import read_camera
        from anchorhoi_sim.keypoints.openpose import read_openpose_dir

        if not args.cameras or len(args.cameras) != len(args.views):
            raise InputError("--cameras", f"give one camera file per view ({len(args.views)} views, "
                                          f"{len(args.cameras or [])} cameras)")
        cams = [read_camera(c, name=f"view{i}") for i, c in enumerate(args.cameras)]
        views = [read_openpose_dir(v, width=c.width, height=c.height) for v, c in zip(args.views, cams)]
        for v, path in zip(views, args.views):
            for w in v.warnings:
                print(f"warning: {path}: {w}")
        avatar = make_avatar(args)
        asset = make_object(args)
        try:
            result = C.compose_from_views(views, cams, asset, avatar=avatar, fit_scale=not args.no_fit_scale,
                                          object_pose=object_pose, contacts=contacts, frame=args.frame, progress=True)
        except InputError as err:        # "view i: ..." names the keypoint directory given for view i
            named = {f"view {i}": v for i, v in enumerate(args.views)}
            if err.source not in named:
                raise
            raise InputError(named[err.source], err.problem) from None
        if camera is None:
            from dataclasses import replace

            camera = replace(cams[0], name="anchor_cam")
        line = (f"height {result.height:.3f} m (scale {result.scale:.4f}), reprojection "
                f"{result.metrics['reprojection_px_mean']:.2f} px mean")
    else:
        params = C.read_smplx_params(args.smplx_params)
        if args.avatar[0] == "smplx" and not args.betas and params.betas is not None:
            args.betas = ",".join(repr(float(b)) for b in params.betas)
        if args.avatar[0] != "smplx" and params.betas is not None and np.any(params.betas):
            print("note: betas in the SMPL-X parameters apply to an SMPL-X avatar only; the mannequin gets the pose")
        avatar = make_avatar(args)
        asset = make_object(args)
        result = C.compose_from_smplx(params, asset, avatar, object_pose=object_pose, contacts=contacts,
                                      progress=True)
        clipped = result.metrics["clipped_hinges"]
        line = f"{len(clipped)} hinge angle(s) clipped to the joint limits" + (f" ({', '.join(clipped)})"
                                                                               if clipped else "")
    if args.interaction:
        from anchorhoi_sim.compose.gaps import close_contact_gaps
        from anchorhoi_sim.contacts import regions_for

        result = close_contact_gaps(result, asset, regions_for(args.interaction))
    info = C.write_composed_scene(result, asset, args.out, camera=camera, density=args.density,
                                  total_mass=args.human_mass, overwrite=args.overwrite, collision=args.collision)
    pen = result.metrics["penetration_mm"]
    raised = (f"; raised {result.metrics['raised_mm']:.1f} mm out of the floor (its feet dipped into it)"
              if "raised_mm" in result.metrics else "")
    raised += (f"; the mannequin's soles made {result.metrics['sole_mm']:.1f} mm thick (its feet stood that far over "
               f"the floor)" if "sole_mm" in result.metrics else "")
    print(f"wrote {info.scene_xml}: {line}; penetration {pen['object']:.1f} mm into the object, "
          f"{pen['floor']:.1f} mm into the floor{raised}; object pose {result.metrics['object_pose_from']}")
    for region, g in result.metrics.get("gaps_closed", {}).items():
        print(f"  {region}: {g['gap_before_mm']:.0f} mm short of the object, moved onto it ({g['body']} moved "
              f"{g['moved_mm']:.0f} mm, gap now {g['gap_after_mm']:.1f} mm)")
    for region, gap in result.metrics.get("gaps_left", {}).items():
        print(f"  {region}: {gap:.0f} mm from the object, beyond reach: left as fitted")
    return 0


# --------------------------------------------------------------------------- registration

def register(sub) -> None:
    """Add the ``contacts`` and ``compose`` sub-commands to ``sub`` (an argparse subparsers object)."""
    from anchorhoi_sim.cli import add_avatar_options, add_object_options
    from anchorhoi_sim.contacts import (DEFAULT_NUM_OBJECT_POINTS, DEFAULT_SIGMA, DEFAULT_TAU_D, DEFAULT_TAU_N,
                                        MAX_NUM_OBJECT_POINTS, load_contact_table)

    table = load_contact_table()
    verbs = ", ".join(f"{k} -> {'+'.join(v)}" for k, v in table["interactions"].items())
    c = sub.add_parser(
        "contacts", help="static HOI scene -> contact keypoint pairs (contacts.json)",
        description="Extract contact keypoints (seed 4.3(c)): farthest-point samples on the object surface paired "
                    "with their nearest human vertices of the chosen body regions, kept when the Geman-McClure "
                    "distance rho(d) = d^2/(d^2+sigma^2) < tau_d and the outward normals are antiparallel "
                    "(1 + n_o.n_h < tau_n). The human is the scene's avatar skinned at the 'static' keyframe.")
    c.add_argument("--scene", required=True, metavar="DIR", help="scene directory (from build or compose)")
    c.add_argument("--interaction", metavar="VERB",
                   help=f"interaction verb choosing the human regions: {verbs}")
    c.add_argument("--regions", type=_regions, metavar="R1,R2",
                   help=f"explicit human regions instead of (or overriding) the verb's: {', '.join(table['regions'])}")
    c.add_argument("--num-object-points", type=bounded(int, 1, MAX_NUM_OBJECT_POINTS), default=DEFAULT_NUM_OBJECT_POINTS,
                   metavar="N", help=f"farthest-point samples on the object surface (1-{MAX_NUM_OBJECT_POINTS}, "
                                     f"default {DEFAULT_NUM_OBJECT_POINTS})")
    c.add_argument("--seed", type=_nonneg_int, default=0,
                   help="seed of the dense surface sampling; the same seed gives an identical file (default 0)")
    c.add_argument("--sigma", type=_positive, default=DEFAULT_SIGMA, metavar="M",
                   help=f"Geman-McClure scale in metres (default {DEFAULT_SIGMA})")
    c.add_argument("--tau-d", type=_fraction, default=DEFAULT_TAU_D, metavar="T",
                   help=f"keep pairs with rho(d) < T, in (0, 1); default {DEFAULT_TAU_D} keeps d < 2.45 cm "
                        "with the default sigma")
    c.add_argument("--tau-n", type=_tau_n, default=DEFAULT_TAU_N, metavar="T",
                   help=f"keep pairs with 1 + n_o.n_h < T, in (0, 2]; default {DEFAULT_TAU_N} keeps normals within "
                        "49.5 degrees of antiparallel")
    c.add_argument("--object", metavar="MESH",
                   help="object mesh to sample instead of the scene's assets/object_visual.obj (must be the "
                        "scene's object, in its frame)")
    c.add_argument("--scale", type=float, default=1.0, help="scale of --object (default 1)")
    add_avatar_options(c)
    from anchorhoi_sim.engagement import REACH_TOL, TOUCH_TOL

    c.add_argument("--keypoints", metavar="DIR",
                   help="OpenPose JSON directory of the clip: find the pairs over the whole sequence instead of "
                        "at the static pose (a contact-free track, then each region's pairs at the first frame it "
                        "touches the object, else at its closest approach; without --object-masks, a region with "
                        "no pairs while a hand has some is searched again on the motion tracked with those pairs); "
                        "needs --camera")
    c.add_argument("--camera", metavar="CAM.json", help="OpenCV camera of --keypoints")
    c.add_argument("--object-masks", metavar="DIR",
                   help="per-frame object masks (as for track): with --keypoints the object follows them in the "
                        "contact-free track, so a region that reaches a moving object is found")
    c.add_argument("--static-frame", type=_nonneg_int, default=0, metavar="K",
                   help="with --keypoints: the frame of the clip the scene's static HOI shows (as for track)")
    c.add_argument("--touch-tol", type=_positive, default=TOUCH_TOL, metavar="M",
                   help=f"with --keypoints: a region this close to the object touches it (default {TOUCH_TOL} m)")
    c.add_argument("--reach-tol", type=_positive, default=REACH_TOL, metavar="M",
                   help="with --keypoints: a region that never touches but comes this close reaches the object "
                        f"at its closest approach (default {REACH_TOL} m)")
    c.add_argument("--out", required=True, metavar="FILE", help="contacts.json to write (must not exist)")
    c.add_argument("--overwrite", action="store_true", help="replace FILE if it exists")
    c.set_defaults(func=cmd_contacts)

    p = sub.add_parser(
        "compose", help="fit frame 0 (avatar scale, root, joint angles, object pose) -> scene",
        description="Compose the static HOI (frame 0): fit the avatar's scale, root pose and hinge angles to "
                    "3D joints (--static-hoi), to multi-view OpenPose skeletons with their cameras (--views + "
                    "--cameras; robust Geman-McClure reprojection, seed eq. 1) or to SMPL-X parameters "
                    "(--smplx-params), with the joint limits as bounds, then remove human-object and "
                    "human-floor penetration, and write a scene whose 'static' keyframe is the result.")
    src = p.add_argument_group("input (exactly one)")
    m = src.add_mutually_exclusive_group(required=True)
    m.add_argument("--static-hoi", metavar="JSON",
                   help="static_hoi.json: {'human': {'joints3d': {SMPL-X name: [x,y,z]}}, 'object': {'position': "
                        "[x,y,z], 'quaternion_wxyz': [w,x,y,z]}} in Z-up metres; without avatar options the "
                        "mannequin takes its bone lengths from joints3d")
    m.add_argument("--views", nargs="+", metavar="DIR",
                   help="one OpenPose output directory (or *_keypoints.json file) per view; --frame selects the "
                        "frame; the avatar's scale is fitted unless --no-fit-scale")
    m.add_argument("--smplx-params", metavar="FILE",
                   help="SMPL-X parameters (.npz or .json: global_orient (3), body_pose (63), transl (3), "
                        "optional betas; Y-up, radians, metres; a leading frame axis uses frame 0)")
    src.add_argument("--cameras", nargs="+", metavar="CAM.json",
                     help="with --views: one OpenCV camera file per view, in the same order")
    src.add_argument("--frame", type=_nonneg_int, default=0, help="with --views: frame index to fit (default 0)")
    src.add_argument("--no-fit-scale", action="store_true", help="with --views: keep the avatar's size")
    o = p.add_argument_group("object placement")
    o.add_argument("--object-pose", type=_pose7, metavar="X,Y,Z,QW,QX,QY,QZ",
                   help="object position (m) and w,x,y,z quaternion (overrides the static HOI's)")
    o.add_argument("--interaction", metavar="VERB",
                   help="the static HOI's interaction (as for contacts): each of its regions that stops 1-6 cm "
                        "short of the object is moved onto it, and how far is reported")
    o.add_argument("--contacts", metavar="JSON",
                   help="contacts.json: with no object pose, place the object by fitting its contact points to "
                        "the composed human's (then push it out of the human)")
    add_avatar_options(p)
    add_object_options(p, required=True)
    p.add_argument("--camera", metavar="CAM.json",
                   help="scene camera 'anchor_cam' (default: the first view's camera with --views, else a front camera)")
    p.add_argument("--out", required=True, metavar="DIR", help="scene directory to write (must not exist or be empty)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace DIR if it holds an earlier anchorhoi-sim output (never anything else)")
    p.set_defaults(func=cmd_compose)
