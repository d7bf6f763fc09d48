"""Scene builder acceptance: the default mannequin scene, its physics sanity, and strict parsing."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from anchorhoi_sim.avatar.mannequin import mannequin
from anchorhoi_sim.avatar.skeleton import BODY_JOINT_NAMES, BODY_PARENTS
from anchorhoi_sim.demo import bundled_object
from anchorhoi_sim.model.joints import JOINT_SPECS
from anchorhoi_sim.model.scene import write_scene
from anchorhoi_sim.model.validate import check_scene
from anchorhoi_sim.objects import load_object


@pytest.fixture(scope="module")
def default_scene(tmp_path_factory, hull_cache) -> Path:
    out = tmp_path_factory.mktemp("scenes") / "default"
    asset = load_object(bundled_object("box"), density=500.0, cache_dir=hull_cache)
    write_scene(mannequin(1.75), asset, out)
    return out


def test_default_scene_loads_from_any_cwd_and_steps(default_scene, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    report = check_scene(default_scene / "scene.xml", steps=1000)
    assert report.finite_after_steps
    assert 55.0 <= report.human_mass_kg <= 90.0
    assert report.self_contacts_not_excluded == 0
    assert report.max_floor_penetration_mm <= 1.0
    assert report.human_object_contacts == 0


def test_bundle_layout_is_menagerie_style(default_scene):
    scene = (default_scene / "scene.xml").read_text()
    assert '<include file="human.xml"' in scene and '<include file="object.xml"' in scene
    assert '<key name="static"' in scene
    human = (default_scene / "human.xml").read_text()
    assert 'class="visual"' in human and 'class="collision"' in human
    assert any((default_scene / "assets").glob("*.obj"))
    assert (default_scene / "anchorhoi_sim.json").is_file()


def test_kinematic_tree_is_smplx_with_anatomical_limits(default_scene):
    model = mujoco.MjModel.from_xml_path(str(default_scene / "scene.xml"))
    for j, name in enumerate(BODY_JOINT_NAMES):
        body = model.body(name)
        parent = model.body(int(body.parentid[0])).name
        assert parent == ("world" if BODY_PARENTS[j] < 0 else BODY_JOINT_NAMES[BODY_PARENTS[j]])
    assert model.jnt_type[model.joint("root").id] == mujoco.mjtJoint.mjJNT_FREE
    hinge = model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
    assert hinge.sum() == 3 * 21
    assert np.all(model.jnt_limited[hinge])
    width = np.rad2deg(model.jnt_range[hinge, 1] - model.jnt_range[hinge, 0])
    assert width.max() < 360.0 - 1.0, "no joint may be +-180 degrees"
    knee = model.joint("left_knee_y")
    assert np.allclose(np.rad2deg(knee.range), JOINT_SPECS["left_knee"].range_deg["y"])
    # Actuators keep their gains in actuator attributes.
    act = model.actuator("left_knee_y")
    assert act.gainprm[0] == pytest.approx(JOINT_SPECS["left_knee"].kp)


def test_sites_for_openpose_and_contact_regions(default_scene):
    model = mujoco.MjModel.from_xml_path(str(default_scene / "scene.xml"))
    names = {model.site(i).name for i in range(model.nsite)}
    for kp in ("nose", "neck", "midhip", "lbigtoe", "rheel", "lear", "rwrist"):
        assert f"kp_{kp}" in names
    for region in ("left_hand", "right_hand", "left_foot", "right_foot", "buttocks", "back"):
        assert f"contact_{region}" in names


def test_self_collision_filter_follows_skeleton(default_scene):
    model = mujoco.MjModel.from_xml_path(str(default_scene / "scene.xml"))
    pairs = {(model.body(int(a)).name, model.body(int(b)).name) for a, b in
             ((s >> 16, s & 0xFFFF) for s in model.exclude_signature)}
    pairs |= {(b, a) for a, b in pairs}
    assert ("left_hip", "left_knee") in pairs          # parent/child
    assert ("left_hip", "right_hip") in pairs          # siblings
    assert ("left_knee", "right_knee") not in pairs    # far apart in the tree: must collide


def test_round_trip_xml_load(default_scene, tmp_path):
    model = mujoco.MjModel.from_xml_path(str(default_scene / "scene.xml"))
    again = tmp_path / "again.xml"
    spec = mujoco.MjSpec.from_file(str(default_scene / "scene.xml"))
    again.write_text(spec.to_xml())
    (tmp_path / "assets").symlink_to(default_scene / "assets")
    model2 = mujoco.MjModel.from_xml_path(str(again))
    assert (model.nq, model.nv, model.nbody) == (model2.nq, model2.nv, model2.nbody)
    assert [model.body(i).name for i in range(model.nbody)] == [model2.body(i).name for i in range(model2.nbody)]


def test_mjx_variant_uses_explicit_pairs_only(default_scene):
    model = mujoco.MjModel.from_xml_path(str(default_scene / "scene_mjx.xml"))
    assert model.npair > 0
    assert not np.any(model.geom_contype) and not np.any(model.geom_conaffinity)
    mesh_geoms = model.geom_type == mujoco.mjtGeom.mjGEOM_MESH
    colliding = set(model.pair_geom1) | set(model.pair_geom2)
    for g in colliding:
        if mesh_geoms[g]:
            assert model.mesh_vertnum[model.geom_dataid[g]] <= 64


def test_dm_control_parses_scene(default_scene):
    mjcf = pytest.importorskip("dm_control.mjcf")
    root = mjcf.from_path(str(default_scene / "scene.xml"))
    assert root.find("body", "pelvis") is not None


def test_total_mass_option(tmp_path, hull_cache):
    asset = load_object(bundled_object("box"), density=500.0, cache_dir=hull_cache)
    info = write_scene(mannequin(1.75), asset, tmp_path / "heavy", total_mass=80.0)
    assert info.human_mass == pytest.approx(80.0, rel=1e-6)


def test_smplx_scene_has_smplx_tree(tmp_path):
    """A scene from a (synthesised, official-layout) SMPL-X file: the tree, joints and physics."""
    from smplx_synth import synth_model, write_npz

    from anchorhoi_sim.avatar.smplx import load_smplx_model, shaped_rest, smplx_avatar
    from anchorhoi_sim.cli import main
    from anchorhoi_sim.conventions import yup_to_zup

    path = write_npz(tmp_path / "SMPLX_NEUTRAL.npz", synth_model(S=10))
    betas = "0.8,-0.5,0.2"
    out = tmp_path / "scene"
    assert main(["build", "--avatar", "smplx", "--smplx-model", str(path), "--betas", betas,
                 "--object", str(bundled_object("box")), "--out", str(out)]) == 0
    model = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    for j, name in enumerate(BODY_JOINT_NAMES):
        parent = model.body(int(model.body(name).parentid[0])).name
        assert parent == ("world" if BODY_PARENTS[j] < 0 else BODY_JOINT_NAMES[BODY_PARENTS[j]])
    # Body rest offsets are the regressed SMPL-X joints of the shaped template.
    _, joints_yup = shaped_rest(load_smplx_model(path), [0.8, -0.5, 0.2])
    joints = yup_to_zup(joints_yup[:22])
    for j, name in enumerate(BODY_JOINT_NAMES[1:], start=1):
        expect = joints[j] - joints[BODY_PARENTS[j]]
        assert np.allclose(model.body(name).pos, expect, atol=1e-6)
    avatar = smplx_avatar(path, [0.8, -0.5, 0.2])
    assert np.allclose(avatar.joints - avatar.joints[0], joints - joints[0], atol=1e-9)
    report = check_scene(out / "scene.xml", steps=200)
    assert report.finite_after_steps and report.max_floor_penetration_mm <= 1.0


def test_hull_collision_follows_the_skin(tmp_path, hull_cache):
    """Convex hulls per body: small, loadable, no rest contacts, and the skin stays on their surface."""
    import trimesh

    avatar = mannequin(1.75)
    asset = load_object(bundled_object("box"), density=500.0, cache_dir=hull_cache)
    info = write_scene(avatar, asset, tmp_path / "hull", collision="hull")
    report = check_scene(info.scene_xml, steps=200)
    assert report.finite_after_steps and report.self_contacts_not_excluded == 0
    assert report.max_floor_penetration_mm <= 1.0
    model = mujoco.MjModel.from_xml_path(str(info.scene_xml))
    cols = [g for g in range(model.ngeom) if model.geom(g).name.endswith("_col")]
    assert all(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH for g in cols)
    assert max(model.mesh_vertnum[model.geom_dataid[g]] for g in cols) <= 48
    # At rest every skin vertex lies within 1.5 cm outside its body's hull (a capsule leaves up to 5 cm).
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    shift = data.xpos[model.body("pelvis").id] - avatar.joints[0]
    part = avatar.partition()
    worst = 0.0
    for j, name in enumerate(avatar.joint_names):
        g = model.geom(f"{name}_col").id
        mid = model.geom_dataid[g]
        v = model.mesh_vert[model.mesh_vertadr[mid]:model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
        hull = trimesh.convex.convex_hull(v @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
        pts = avatar.vertices[part == j] + shift
        plane = np.einsum("fi,fi->f", hull.face_normals, hull.triangles[:, 0])
        outside = (pts @ hull.face_normals.T - plane).max(axis=1)
        worst = max(worst, float(outside.max()))
    assert worst <= 0.015


def test_flat_body_inertia_survives_mjcf_rounding():
    """A flat plate's moments sit on the triangle inequality (A + B = C); written to MJCF (6 significant
    digits) and read back, the model must still compile with the plate's mass and moments (< 0.1 %),
    also when its COM is exactly at the body origin (which MuJoCo's writer would leave out)."""
    from anchorhoi_sim.model.bodyfit import set_explicit_inertial

    a, b, m = 0.31, 0.0731, 3.48661
    plate = m / 12.0 * np.diag([b * b, a * a, a * a + b * b])   # thin in z: I_zz = I_xx + I_yy
    rot = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    for com in ([0.02, -0.01, 0.0], [0.0, 0.0, 0.0]):
        spec = mujoco.MjSpec()
        body = spec.worldbody.add_body(name="plate")
        body.add_freejoint()
        body.add_geom(size=[0.05, 0, 0])
        set_explicit_inertial(body, m, np.array(com), rot @ plate @ rot.T)
        model = mujoco.MjModel.from_xml_string(spec.to_xml())
        assert model.body_mass[1] == pytest.approx(m)
        assert np.allclose(np.sort(model.body_inertia[1]), np.sort(np.diag(plate)), rtol=1e-3)
