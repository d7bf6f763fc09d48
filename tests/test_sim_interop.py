"""What a robotics user loads works unmodified: keys that hold, attachable MJCF, GPU-simulator scenes.

The run is the scripted ``sit`` scenario's ground truth (20 frames: seated, standing, seated again)
saved as a run directory; scripting it solves the ground truth by IK, so the module is in the slow
lane (about 30 s). The MJX / MuJoCo Warp tests need the ``gpu-sim`` extra (in the ``test`` extra;
skipped without it). They check that both simulators take the exported scene, and that MJX under
``jax.jit`` follows C MuJoCo over 100 steps from the seated key (its XLA compile takes about 30 s on a
CPU). MuJoCo Warp's first-run kernel compile takes minutes on a CPU, so its 100-step run is measured by
``examples/sim_interop.py``, not here.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest

from anchorhoi_sim.export import export_run, read_export
from anchorhoi_sim.model.keyframes import actuator_targets, hold_drift, hold_drift_all, holding_ctrl
from anchorhoi_sim.run_dir import open_run
from runs import assert_keys_follow_motion, save_run

pytestmark = pytest.mark.slow

#: m: how far a seated key's bodies and sites may move in 2 s of simulation from the key.
HOLD_TOL = 0.010


def _at_rest(model: mujoco.MjModel) -> mujoco.MjModel:
    """``model`` with every key's qvel zeroed: the key's pose held, not its motion continued."""
    model.key_qvel[:] = 0.0
    return model


def _worst(model: mujoco.MjModel, key: int) -> float:
    """m: the largest body-origin or site drift in 2 s from keyframe ``key``."""
    bodies, sites = hold_drift_all(model, key, 2.0)
    return float(max(bodies[1:].max(), sites.max()))


@pytest.fixture(scope="module")
def sit_run(tmp_path_factory, scenario) -> Path:
    """``RUN/`` (scene + motion of the scripted sit) with ``RUN/exports/keyframes.xml``."""
    sc = scenario("sit", 20)
    run = tmp_path_factory.mktemp("interop") / "run"
    shutil.copytree(sc.scene_dir, run / "scene")
    save_run(run, sc.model, sc.qpos, sc.fps, sc.groups, sc.labels)
    (run / "exports").mkdir()
    export_run(open_run(run), "mjcf-keyframes", run / "exports" / "keyframes.xml")
    return run


def _seated_frames(labels: np.ndarray) -> list[int]:
    """Frames seated throughout: every contact group engaged at the frame and at both neighbours."""
    on = labels.all(axis=1)
    return [t for t in range(1, len(on) - 1) if on[t - 1] and on[t] and on[t + 1]]


def test_scene_static_key_carries_holding_ctrl(sit_run):
    model = mujoco.MjModel.from_xml_path(str(sit_run / "scene" / "scene.xml"))
    k = model.key("static").id
    q = model.key_qpos[k]
    assert np.abs(q[model.jnt_qposadr[model.actuator_trnid[:, 0]]]).max() > 0.5    # a seated pose, not the rest pose
    np.testing.assert_allclose(model.key_ctrl[k], holding_ctrl(sit_run / "scene" / "scene.xml", q)[0], atol=1e-7)
    drift = hold_drift(model, k, 2.0)
    assert drift[model.body("pelvis").id] < HOLD_TOL and drift[model.body("object").id] < HOLD_TOL
    # every body and site holds, where the hinge angles as setpoints let the arms and head sag
    held = _worst(_at_rest(model), k)
    model.key_ctrl[k] = actuator_targets(model, q)
    assert held < HOLD_TOL < _worst(model, k)


def test_exported_keyframes_load_from_another_directory_and_hold(sit_run, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    model = mujoco.MjModel.from_xml_path(str(sit_run / "exports" / "keyframes.xml"))
    run = open_run(sit_run)
    T = run.motion.num_frames
    assert model.nkey == T and model.key(0).name == "frame_00000"
    assert_keys_follow_motion(model, model.key_qpos, run.motion.qpos)
    got = read_export("mjcf-keyframes", sit_run / "exports" / "keyframes.xml")
    assert got["ctrl"].shape == (T, model.nu)
    np.testing.assert_allclose(got["ctrl"], model.key_ctrl, atol=1e-12)
    seated = _seated_frames(run.motion.contact_labels)
    assert len(seated) >= 3
    for t in seated:                                   # reset to the key (its qvel too) and step
        drift = hold_drift(model, t, 2.0)
        assert drift[model.body("pelvis").id] < HOLD_TOL, t
        assert drift[model.body("object").id] < HOLD_TOL, t
    rest = _at_rest(mujoco.MjModel.from_xml_path(str(sit_run / "exports" / "keyframes.xml")))
    worst = {t: _worst(rest, t) for t in seated}       # the key's pose held: every body and site
    print({t: round(1000 * v, 1) for t, v in worst.items()})
    assert max(worst.values()) < HOLD_TOL, worst


def test_keys_of_a_pose_floating_above_the_seat_are_written_at_rest(sit_run, tmp_path):
    """A tracked seated pose may float millimetres above the colliders: its key is where the locked
    human comes to rest (hinges as tracked, qvel 0), so stepping from it with its qvel holds every body
    and site, where the tracked root would first drop onto the seat and tip the upper body."""
    run = open_run(sit_run)
    seated = _seated_frames(run.motion.contact_labels)
    qpos = run.motion.qpos.copy()
    qpos[:, run.model.joint("root").qposadr[0] + 2] += 0.008              # the whole motion 8 mm higher (Z up)
    floating = tmp_path / "run"
    shutil.copytree(sit_run / "scene", floating / "scene")
    save_run(floating, run.model, qpos, run.motion.fps, run.motion.contact_names, run.motion.contact_labels)
    out = export_run(open_run(floating), "mjcf-keyframes", tmp_path / "keys.xml")
    model = mujoco.MjModel.from_xml_path(str(out))
    assert_keys_follow_motion(model, model.key_qpos, qpos)
    root_z = model.jnt_qposadr[model.joint("root").id] + 2
    for t in seated:
        assert qpos[t, root_z] - model.key_qpos[t, root_z] > 0.004, t           # settled onto the seat
        assert not model.key_qvel[t].any() and _worst(model, t) < HOLD_TOL, t
    as_tracked = mujoco.MjModel.from_xml_path(str(out))
    as_tracked.key_qpos[:] = qpos
    assert max(_worst(_at_rest(as_tracked), t) for t in seated) > HOLD_TOL      # the drop the settle removes


def test_keyframes_from_a_relative_run_path(sit_run, tmp_path, monkeypatch):
    monkeypatch.chdir(sit_run.parent)
    out = Path("run") / "exports" / "again.xml"
    export_run(open_run("run"), "mjcf-keyframes", out)
    monkeypatch.chdir(tmp_path)
    model = mujoco.MjModel.from_xml_path(str(sit_run / "exports" / "again.xml"))
    assert model.nmesh > 0 and model.nkey == open_run(sit_run).motion.num_frames


def test_compose_rewrite_of_the_static_key_updates_ctrl(sit_run, tmp_path):
    from anchorhoi_sim.compose import set_static_keyframe

    scene = tmp_path / "scene"
    shutil.copytree(sit_run / "scene", scene)
    q = open_run(sit_run).motion.qpos[10]                               # a standing frame
    set_static_keyframe(scene, q)
    model = mujoco.MjModel.from_xml_path(str(scene / "scene.xml"))
    np.testing.assert_allclose(model.key_ctrl[0], holding_ctrl(scene / "scene.xml", q)[0], atol=1e-7)
    assert np.abs(model.key_ctrl[0] - actuator_targets(model, q)).max() > 1e-3     # not the bare hinge angles


def test_free_joints_are_freejoint_elements(sit_run):
    for name in ("human.xml", "object.xml"):
        text = (sit_run / "scene" / name).read_text()
        assert "<freejoint" in text and 'type="free"' not in text and 'class="main"' not in text
    scene = mujoco.MjModel.from_xml_path(str(sit_run / "scene" / "scene.xml"))
    free = [j for j in range(scene.njnt) if scene.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    for j in free:                                     # no hinge defaults leak into the free joints
        a = scene.jnt_dofadr[j]
        assert not scene.dof_damping[a:a + 6].any() and not scene.dof_armature[a:a + 6].any()


def test_dm_control_attaches_two_humans_and_the_object(sit_run):
    mjcf = pytest.importorskip("dm_control.mjcf")
    from anchorhoi_sim.model.attach import attach_free

    scene_dir = sit_run / "scene"
    arena = mjcf.RootElement(model="arena")
    arena.worldbody.add("geom", name="ground", type="plane", size=[5, 5, 0.1])
    frames = [attach_free(arena, mjcf.from_path(str(scene_dir / "human.xml"))) for _ in range(2)]
    attach_free(arena, mjcf.from_path(str(scene_dir / "object.xml")))
    physics = mjcf.Physics.from_mjcf_model(arena)
    m, d = physics.model.ptr, physics.data.ptr
    scene = mujoco.MjModel.from_xml_path(str(scene_dir / "scene.xml"))
    sd = mujoco.MjData(scene)
    sd.qpos[:] = scene.key("static").qpos
    mujoco.mj_kinematics(scene, sd)
    # the scene's static pose, written into the attached humans' and object's joints, lands where the
    # scene puts it (the second human 1 m to the side): the root pose is not shifted by attaching
    names = [scene.joint(j).name for j in range(scene.njnt)]
    for prefix, shift in (("human/", 0.0), ("human_1/", 1.0)):
        for j, name in enumerate(names):
            if name == "object_root":
                continue
            full = prefix if name == "root" else prefix + name
            a, b = scene.jnt_qposadr[j], m.jnt_qposadr[m.joint(full).id]
            n = 7 if scene.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else 1
            d.qpos[b:b + n] = sd.qpos[a:a + n]
        d.qpos[m.jnt_qposadr[m.joint(prefix).id] + 1] += shift
    o = m.jnt_qposadr[m.joint("object/").id]
    d.qpos[o:o + 7] = sd.qpos[scene.jnt_qposadr[scene.joint("object_root").id]:][:7]
    mujoco.mj_kinematics(m, d)
    for b in range(1, scene.nbody):
        name = scene.body(b).name
        if name == "object":
            np.testing.assert_allclose(d.xpos[m.body("object/object").id], sd.xpos[b], atol=1e-9)
            continue
        np.testing.assert_allclose(d.xpos[m.body(f"human/{name}").id], sd.xpos[b], atol=1e-9)
        np.testing.assert_allclose(d.xpos[m.body(f"human_1/{name}").id] - [0, 1.0, 0], sd.xpos[b], atol=1e-9)
    assert [f.freejoint is not None for f in frames] == [True, True]
    physics.step(nstep=100)
    assert np.all(np.isfinite(d.qpos))


def test_mjspec_attaches_two_humans_and_the_object(sit_run):
    scene_dir = sit_run / "scene"
    arena = mujoco.MjSpec()
    arena.worldbody.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1])
    for prefix, y in (("a_", 0.0), ("b_", 1.0)):
        arena.attach(mujoco.MjSpec.from_file(str(scene_dir / "human.xml")), prefix=prefix,
                     frame=arena.worldbody.add_frame(pos=[0, y, 0]))
    arena.attach(mujoco.MjSpec.from_file(str(scene_dir / "object.xml")), prefix="o_",
                 frame=arena.worldbody.add_frame())
    m = arena.compile()
    scene = mujoco.MjModel.from_xml_path(str(scene_dir / "scene.xml"))
    # qpos0 of each root is the file's own root pose (plus the frame's offset)
    np.testing.assert_allclose(m.qpos0[m.joint("a_root").qposadr[0]:][:7], scene.qpos0[:7], atol=1e-12)
    b = m.joint("b_root").qposadr[0]
    np.testing.assert_allclose(m.qpos0[b:b + 7], scene.qpos0[:7] + [0, 1.0, 0, 0, 0, 0, 0], atol=1e-12)
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, 100)
    assert np.all(np.isfinite(d.qpos))


def test_mjx_scene_collides_through_primitive_pairs(sit_run):
    model = mujoco.MjModel.from_xml_path(str(sit_run / "scene" / "scene_mjx.xml"))
    assert not model.geom_contype.any() and not model.geom_conaffinity.any()
    colliding = sorted(set(model.pair_geom1) | set(model.pair_geom2))
    primitive = {mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE,
                 mujoco.mjtGeom.mjGEOM_BOX}
    assert all(mujoco.mjtGeom(int(model.geom_type[g])) in primitive for g in colliding)
    names = [model.geom(g).name for g in colliding]
    n_human = sum(1 for n in names if n.endswith("_col"))
    n_chain = sum(1 for n in names if "_ball_" in n)
    n_object = sum(1 for n in names if n.startswith("object_box_"))
    assert n_human == 22 and 1 <= n_object <= 16 and n_human + n_chain + n_object + 1 == len(colliding)
    assert model.npair <= n_human + n_object + (n_human + n_chain) * n_object + n_human * (n_human - 1) // 2
    assert model.nconmax >= 4 * (n_human + n_object + 1) + n_chain and model.njmax >= 4 * model.nconmax
    # against the object a capsule collides through its sphere chain (MJX's capsule-box differs from C's)
    capsule, box = int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_BOX)
    obj = model.body("object").id
    for g1, g2 in zip(model.pair_geom1, model.pair_geom2):
        types = {int(model.geom_type[g1]), int(model.geom_type[g2])}
        assert not (types == {capsule, box} and obj in (model.geom_bodyid[g1], model.geom_bodyid[g2]))
    scene = mujoco.MjModel.from_xml_path(str(sit_run / "scene" / "scene.xml"))
    np.testing.assert_allclose(model.body_mass, scene.body_mass)              # colliders only changed
    k = model.key("static").id                            # its ctrl holds the key on these colliders
    np.testing.assert_allclose(model.key_ctrl[k], holding_ctrl(sit_run / "scene" / "scene_mjx.xml",
                                                               model.key_qpos[k])[0], atol=1e-7)
    # the primitives sit inside the skin, so the seated human settles onto them, by centimetres at most
    drift = hold_drift(model, model.key("static").id, 1.0)
    assert drift[model.body("pelvis").id] < 0.03 and drift[model.body("object").id] < HOLD_TOL


def _static_state(model: mujoco.MjModel) -> mujoco.MjData:
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, model.key("static").id)
    return d


def test_mjx_follows_c_mujoco_from_the_seated_key(sit_run):
    """MJX takes ``scene_mjx.xml`` as exported (``put_model`` rejects options and geoms it lacks), and
    ``jax.jit(mjx.step)`` on it (JAX's default float32) stays within 1e-4 of C MuJoCo's qpos for 100
    steps from the seated key, where the human settles onto the seat."""
    jax = pytest.importorskip("jax")
    mjx = pytest.importorskip("mujoco.mjx")
    model = mujoco.MjModel.from_xml_path(str(sit_run / "scene" / "scene_mjx.xml"))
    d = _static_state(model)
    mx, dx = mjx.put_model(model), mjx.put_data(model, d)
    step = jax.jit(mjx.step)
    out = step(mx, dx)
    assert out.qpos.shape == (model.nq,) and out.qvel.shape == (model.nv,) and out.qpos.dtype == dx.qpos.dtype
    err = 0.0
    for _ in range(100):
        dx = step(mx, dx)
        mujoco.mj_step(model, d)
        err = max(err, float(np.abs(np.asarray(dx.qpos) - d.qpos).max()))
    assert any(model.geom_bodyid[c.geom2] == model.body("object").id and model.geom_bodyid[c.geom1] > 0
               or model.geom_bodyid[c.geom1] == model.body("object").id and model.geom_bodyid[c.geom2] > 0
               for c in d.contact[:d.ncon])                 # the human sits on the object: a contact test
    assert err < 1e-4


def test_mujoco_warp_takes_the_scene_with_its_size_hints(sit_run):
    """MuJoCo Warp takes ``scene_mjx.xml`` and its ``<size>`` hints, and the hints hold every contact
    and constraint row C MuJoCo makes over 100 steps from the seated key (MuJoCo Warp ports C's
    collision and counts the same; its kernels' first compile takes minutes on a CPU, so the
    100-step run under Warp is ``examples/sim_interop.py``'s)."""
    wp = pytest.importorskip("warp")
    mjw = pytest.importorskip("mujoco_warp")
    model = mujoco.MjModel.from_xml_path(str(sit_run / "scene" / "scene_mjx.xml"))
    d = _static_state(model)
    mujoco.mj_forward(model, d)
    with wp.ScopedDevice("cpu"):
        mjw.put_model(model)
        dw = mjw.put_data(model, d, nconmax=model.nconmax, njmax=model.njmax)
    assert dw.qpos.shape == (1, model.nq)
    ncon, nefc = 0, 0
    for _ in range(100):
        mujoco.mj_step(model, d)
        ncon, nefc = max(ncon, d.ncon), max(nefc, d.nefc)
    assert 0 < ncon <= model.nconmax and 0 < nefc <= model.njmax
