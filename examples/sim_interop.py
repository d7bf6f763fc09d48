"""What a robotics user loads, measured on a run directory (the demo's by default): keys that hold,
attachable MJCF, and the GPU-simulator scene under MJX and MuJoCo Warp.

    anchorhoi-sim demo --out /tmp/demo
    python examples/sim_interop.py /tmp/demo            # add --no-mjx / --no-warp to leave those out

Prints one table:

* keys: how many keys of ``exports/keyframes.xml`` are static equilibria (written at rest, their
  root and object settled) and how far the settle moved them; every seated frame (all contact groups
  engaged at the frame and its neighbours) and the scene's ``static`` key, reset to the key (qpos, qvel, ctrl) and stepped
  2 s in C MuJoCo: the largest pelvis, object and any body-origin or site displacement, with the
  exported holding ctrl and with ctrl = the hinge angles, each with the key's qvel and at rest
  (qvel 0); the same keys with ``ctrl`` zeroed (what a key without ctrl does); the holding ctrl's
  cost per key;
* attach: dm_control (two humans and the object, free joints on the attachment frames) and
  ``MjSpec.attach``; the largest body-position difference from ``scene.xml`` for the same static pose
  (the root pose shift), and whether 1 s of stepping stays finite;
* MJX (needs the ``gpu-sim`` extra): ``jax.jit(mjx.step)`` compile time, the process's peak RSS and
  the largest qpos difference from C MuJoCo over 100 steps, from a standing frame and from the
  seated static key (where the human drops onto the seat: against the object the scene's capsules
  collide through sphere chains, since MJX's capsule-box collider differs from C's);
* MuJoCo Warp (``gpu-sim``, CPU device): 100 steps with the scene's ``<size>`` hints and with
  MuJoCo Warp's default sizes: overflow flags, peak contacts / constraint rows, qpos difference.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from anchorhoi_sim.model.keyframes import actuator_targets, hold_drift, hold_drift_all, holding_ctrl  # noqa: E402
from anchorhoi_sim.run_dir import open_run  # noqa: E402

HOLD_SECONDS = 2.0
HOLD_TOL = 0.010
STEPS = 100


def row(name: str, value: str, note: str = "") -> None:
    print(f"| {name} | {value} | {note} |")


def seated_frames(labels: np.ndarray) -> list[int]:
    on = labels.all(axis=1)
    return [t for t in range(1, len(on) - 1) if on[t - 1] and on[t] and on[t + 1]]


def _hold_table(model: mujoco.MjModel, frames: list[int], rest: bool) -> np.ndarray:
    """``(len(frames), nbody + nsite)`` m: each key's body-origin and site drift in 2 s (``rest``: qvel 0)."""
    if rest:
        model.key_qvel[:] = 0.0
    return np.array([np.concatenate(hold_drift_all(model, t, HOLD_SECONDS)) for t in frames])


def _where(model: mujoco.MjModel, i: int) -> str:
    return model.body(i).name if i < model.nbody else f"site {model.site(i - model.nbody).name}"


def keys(run_dir: Path) -> None:
    run = open_run(run_dir)
    path = run_dir / "exports" / "keyframes.xml"
    model = mujoco.MjModel.from_xml_path(str(path))
    pelvis, obj = model.body("pelvis").id, model.body("object").id
    frames = seated_frames(run.motion.contact_labels)
    row("seated keys of keyframes.xml", f"{len(frames)} of {model.nkey}", "all contact groups engaged at t-1, t, t+1")
    rest = ~model.key_qvel.any(axis=1)
    root = model.jnt_qposadr[model.joint("root").id]
    obj_q = model.jnt_qposadr[model.joint("object_root").id]
    shift = 1000 * np.linalg.norm(model.key_qpos[:, root:root + 3] - run.motion.qpos[:, root:root + 3], axis=1)
    obj_shift = 1000 * np.linalg.norm(model.key_qpos[:, obj_q:obj_q + 3] - run.motion.qpos[:, obj_q:obj_q + 3], axis=1)
    row("keys written at rest (static equilibria)", f"{rest.sum()} of {model.nkey}",
        f"seated {rest[frames].sum()} of {len(frames)}; root moved by the settle: median {np.median(shift[rest]):.1f}, "
        f"max {shift.max():.1f} mm; object max {obj_shift.max():.1f} mm; hinges as tracked")
    qvel = model.key_qvel.copy()
    variants = (("ctrl = holding ctrl (exported)", model.key_ctrl.copy()),
                ("ctrl = the key's hinge angles", actuator_targets(model, model.key_qpos)))
    for label, ctrl in variants:
        for rest in (False, True):
            m = mujoco.MjModel.from_xml_path(str(path))
            m.key_ctrl[:] = ctrl
            drift = _hold_table(m, frames, rest)
            drift[:, 0] = 0.0
            k, i = np.unravel_index(drift.argmax(), drift.shape)
            over = [frames[j] for j in np.flatnonzero(drift.max(axis=1) > HOLD_TOL)]
            speeds = np.abs(qvel[over]).max(axis=1) if over else np.zeros(0)
            which = ""
            if 0 < len(over) <= 8:
                which = f": frames {', '.join(map(str, over))} (key max |qvel| {speeds.min():.1f}-{speeds.max():.1f})"
            row(f"{label}, {'qvel 0' if rest else 'key qvel'}: pelvis / object / any body or site, max (mm)",
                f"{1000 * drift[:, pelvis].max():.1f} / {1000 * drift[:, obj].max():.1f} / {1000 * drift[k, i]:.1f}",
                f"worst: {_where(m, i)}, frame {frames[k]}; median {1000 * np.median(drift.max(axis=1)):.1f}; "
                f"{len(over)} of {len(frames)} keys over 10 mm{which}")
    bare = mujoco.MjModel.from_xml_path(str(path))
    bare.key_ctrl[:] = 0.0
    zero = np.array([hold_drift(bare, t, HOLD_SECONDS)[pelvis] for t in frames[:5]])
    row("  pelvis drift with ctrl = 0 (mm)", f"{1000 * zero.max():.0f}", "first 5 seated keys: a key without ctrl")
    t0 = time.perf_counter()
    holding_ctrl(run.scene_xml, run.motion.qpos)
    per_key = (time.perf_counter() - t0) / model.nkey
    t0 = time.perf_counter()
    hold_drift(model, frames[0], HOLD_SECONDS)
    row("holding ctrl: time per key (ms)", f"{1000 * per_key:.0f}",
        f"{model.nkey} keys, added to `export --format mjcf-keyframes`; "
        f"{per_key / (time.perf_counter() - t0):.2f} x one key's 2 s hold run in this process")
    scene = mujoco.MjModel.from_xml_path(str(run.scene_xml))
    d, ds = hold_drift_all(scene, scene.key("static").id, HOLD_SECONDS)
    row("scene.xml key 'static' (holding ctrl), key qvel: pelvis / object / any body or site (mm)",
        f"{1000 * d[pelvis]:.1f} / {1000 * d[obj]:.1f} / {1000 * max(d[1:].max(), ds.max()):.1f}", "")


def _scene_static(scene_dir: Path) -> tuple[mujoco.MjModel, mujoco.MjData]:
    scene = mujoco.MjModel.from_xml_path(str(scene_dir / "scene.xml"))
    sd = mujoco.MjData(scene)
    sd.qpos[:] = scene.key("static").qpos
    mujoco.mj_kinematics(scene, sd)
    return scene, sd


def attach(run_dir: Path) -> None:
    scene_dir = run_dir / "scene"
    scene, sd = _scene_static(scene_dir)
    names = [scene.joint(j).name for j in range(scene.njnt)]
    try:
        from dm_control import mjcf

        from anchorhoi_sim.model.attach import attach_free
    except ImportError:
        row("dm_control attach", "not installed", "pip install dm-control")
    else:
        arena = mjcf.RootElement(model="arena")
        arena.worldbody.add("geom", name="ground", type="plane", size=[5, 5, 0.1])
        for _ in range(2):
            attach_free(arena, mjcf.from_path(str(scene_dir / "human.xml")))
        attach_free(arena, mjcf.from_path(str(scene_dir / "object.xml")))
        physics = mjcf.Physics.from_mjcf_model(arena)
        m, d = physics.model.ptr, physics.data.ptr
        for prefix in ("human/", "human_1/"):
            for j, name in enumerate(names):
                if name == "object_root":
                    continue
                a = scene.jnt_qposadr[j]
                b = m.jnt_qposadr[m.joint(prefix if name == "root" else prefix + name).id]
                n = 7 if scene.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else 1
                d.qpos[b:b + n] = sd.qpos[a:a + n]
        d.qpos[m.jnt_qposadr[m.joint("human_1/").id] + 1] += 1.0
        o = scene.jnt_qposadr[scene.joint("object_root").id]
        d.qpos[m.jnt_qposadr[m.joint("object/").id]:][:7] = sd.qpos[o:o + 7]
        mujoco.mj_kinematics(m, d)
        shift = max(np.linalg.norm(d.xpos[m.body(("object/" if scene.body(b).name == "object" else "human/")
                                               + scene.body(b).name).id] - sd.xpos[b]) for b in range(1, scene.nbody))
        physics.step(nstep=500)
        row("dm_control: 2 humans + object attached", f"nq {m.nq}, nu {m.nu}",
            f"1 s stepped, finite: {bool(np.isfinite(d.qpos).all())}")
        row("  root pose shift after attaching (m)", f"{shift:.1e}", "static pose written into the attached joints")
    arena = mujoco.MjSpec()
    arena.worldbody.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1])
    for prefix, y in (("a_", 0.0), ("b_", 1.0)):
        arena.attach(mujoco.MjSpec.from_file(str(scene_dir / "human.xml")), prefix=prefix,
                     frame=arena.worldbody.add_frame(pos=[0, y, 0]))
    arena.attach(mujoco.MjSpec.from_file(str(scene_dir / "object.xml")), prefix="o_", frame=arena.worldbody.add_frame())
    m = arena.compile()
    d = mujoco.MjData(m)
    for j, name in enumerate(names):
        a = scene.jnt_qposadr[j]
        b = m.jnt_qposadr[m.joint(("o_" if name == "object_root" else "a_") + name).id]
        n = 7 if scene.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else 1
        d.qpos[b:b + n] = sd.qpos[a:a + n]
    mujoco.mj_kinematics(m, d)
    shift = max(np.linalg.norm(d.xpos[m.body(("o_" if scene.body(b).name == "object" else "a_")
                                       + scene.body(b).name).id] - sd.xpos[b]) for b in range(1, scene.nbody))
    mujoco.mj_step(m, d, 500)
    row("MjSpec.attach: 2 humans + object", f"nq {m.nq}, nu {m.nu}", f"1 s stepped, finite: {bool(np.isfinite(d.qpos).all())}")
    row("  root pose shift after attaching (m)", f"{shift:.1e}", "")


def start_states(run_dir: Path, model: mujoco.MjModel) -> list[tuple[str, mujoco.MjData]]:
    """The comparison's start states: a standing frame of the motion (both feet down, no seat contact;
    qvel 0, ctrl = its hinge angles) and the scene's seated ``static`` key."""
    run = open_run(run_dir)
    off = ~run.motion.contact_labels.any(axis=1)
    standing = [t for t in range(1, len(off) - 1) if off[t - 1] and off[t] and off[t + 1]]
    out = []
    if standing:
        t = standing[len(standing) // 2]
        d = mujoco.MjData(model)
        d.qpos[:] = run.motion.qpos[t]
        d.ctrl[:] = actuator_targets(model, d.qpos)
        out.append((f"standing frame {t}", d))
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, model.key("static").id)
    out.append(("seated key 'static'", d))
    return out


def _c_rollout(model: mujoco.MjModel, start: mujoco.MjData) -> np.ndarray:
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.ctrl[:] = start.qpos, start.qvel, start.ctrl
    out = []
    for _ in range(STEPS):
        mujoco.mj_step(model, d)
        out.append(d.qpos.copy())
    return np.array(out)


def mjx_numbers(run_dir: Path, float64: bool) -> None:
    try:
        import jax
        from mujoco import mjx
    except ImportError:
        row("MJX", "not installed", 'pip install -e ".[gpu-sim]"')
        return
    if float64:
        jax.config.update("jax_enable_x64", True)
    model = mujoco.MjModel.from_xml_path(str(run_dir / "scene" / "scene_mjx.xml"))
    row("scene_mjx.xml", f"{model.npair} pairs, nconmax {model.nconmax}, njmax {model.njmax}",
        "primitive colliders only (sphere chains against the object)")
    t0 = time.perf_counter()
    mx = mjx.put_model(model)
    states = start_states(run_dir, model)
    dx0 = mjx.put_data(model, states[0][1])
    shapes = jax.eval_shape(mjx.step, mx, dx0)            # the trace alone: its time, and the dtypes it returns
    row("MJX put_model + trace of mjx.step (s)", f"{time.perf_counter() - t0:.0f}", "no XLA compile")
    # under jax_enable_x64 the step returns int64 contact indices where put_data gave int32: feed the
    # compiled step what it returns
    like = lambda d: jax.tree_util.tree_map(lambda x, s: x.astype(s.dtype), d, shapes)  # noqa: E731
    t0 = time.perf_counter()
    step = jax.jit(mjx.step).lower(mx, like(dx0)).compile()
    row("MJX jax.jit(mjx.step) compile (s)", f"{time.perf_counter() - t0:.0f}",
        f"jax {jax.__version__}, CPU, {'float64' if float64 else 'float32'}")
    for label, start in states:
        dx = like(mjx.put_data(model, start))
        got = []
        t0 = time.perf_counter()
        for _ in range(STEPS):
            dx = step(mx, dx)
            got.append(np.asarray(dx.qpos))
        run_s = time.perf_counter() - t0
        err = np.abs(np.array(got) - _c_rollout(model, start)).max(axis=1)
        row(f"MJX vs C MuJoCo from the {label}", f"{err.max():.1e}",
            f"max |qpos| diff over {STEPS} steps (limit 1e-4); after 10 steps {err[9]:.1e}; {run_s:.1f} s")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
    row("MJX peak RSS of this process (GB)", f"{peak:.2f}", "limit 8")


def warp_numbers(run_dir: Path) -> None:
    try:
        import mujoco_warp as mjw
        import warp as wp
    except ImportError:
        row("MuJoCo Warp", "not installed", 'pip install -e ".[gpu-sim]"')
        return
    wp.config.quiet = True
    model = mujoco.MjModel.from_xml_path(str(run_dir / "scene" / "scene_mjx.xml"))
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, model.key("static").id)
    ref = _c_rollout(model, d)
    for label, sizes in (("<size> hints", {"nconmax": model.nconmax, "njmax": model.njmax}), ("default sizes", {})):
        d = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, d, model.key("static").id)
        mujoco.mj_forward(model, d)
        with wp.ScopedDevice("cpu"):
            mw = mjw.put_model(model)
            dw = mjw.put_data(model, d, **sizes)
            flags, ncon, nefc, qpos = 0, 0, 0, []
            for _ in range(STEPS):
                mjw.step(mw, dw)
                flags |= int(dw.overflow.numpy()[0])
                ncon, nefc = max(ncon, int(dw.nacon.numpy()[0])), max(nefc, int(dw.nefc.numpy()[0]))
                qpos.append(dw.qpos.numpy()[0].copy())
        err = np.abs(np.array(qpos) - ref).max()
        over = str(mjw.OverflowType(flags)) if flags else "none"
        row(f"MuJoCo Warp, {label}", f"overflow {over}", f"seated key: peak contacts {ncon}, rows {nefc}; "
            f"max |qpos - C| {err:.1e} over {STEPS} steps")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", nargs="?", default="anchorhoi_demo", help="run directory (default ./anchorhoi_demo)")
    ap.add_argument("--no-mjx", action="store_true", help="leave out the MJX numbers")
    ap.add_argument("--no-warp", action="store_true", help="leave out the MuJoCo Warp numbers")
    ap.add_argument("--float64", action="store_true", help="MJX in float64 (jax_enable_x64; default JAX's float32)")
    args = ap.parse_args(argv)
    run_dir = Path(args.run).absolute()
    if not (run_dir / "exports" / "keyframes.xml").is_file():
        print(f"{run_dir}: no exports/keyframes.xml (run `anchorhoi-sim demo --out {args.run}` first)", file=sys.stderr)
        return 2
    print("| measure | value | note |\n|---|---|---|")
    keys(run_dir)
    attach(run_dir)
    if not args.no_mjx:
        mjx_numbers(run_dir, args.float64)
    if not args.no_warp:
        warp_numbers(run_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
