"""Contact keypoints: sitting on a box seat, holding a box, far away; the normal test; contacts.json."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
import trimesh

from anchorhoi_sim import contacts as C
from anchorhoi_sim.avatar.mannequin import mannequin
from anchorhoi_sim.compose import build_scene_model
from anchorhoi_sim.demo import bundled_object
from anchorhoi_sim.errors import InputError
from anchorhoi_sim.model.human import contact_region_vertices
from anchorhoi_sim.objects import load_object

SEAT = (0.45, 0.50, 0.40)   # box seat extents, metres (x depth, y width, z height)


def _set(model: mujoco.MjModel, q: np.ndarray, values: dict[str, float]) -> None:
    for name, v in values.items():
        q[model.jnt_qposadr[model.joint(name).id]] = v


def _surface(model, q, avatar):
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    return C.posed_human_surface(model, d, avatar)


@pytest.fixture(scope="module")
def avatar():
    return mannequin(1.75)


@pytest.fixture(scope="module")
def seat(tmp_path_factory, hull_cache):
    path = tmp_path_factory.mktemp("seat") / "seat.obj"
    trimesh.creation.box(SEAT).export(path)
    return load_object(path, density=300.0, cache_dir=hull_cache)


@pytest.fixture(scope="module")
def box(hull_cache):
    return load_object(bundled_object("box"), density=500.0, cache_dir=hull_cache)


@pytest.fixture(scope="module")
def sitting(avatar, seat):
    """Sitting: hips flexed 90 deg, knees 90 deg; the seat's top face 3 mm into the lowest buttock vertex."""
    model = build_scene_model(avatar, seat)
    q = model.key_qpos[0].copy()
    _set(model, q, {"left_hip_y": -np.pi / 2, "right_hip_y": -np.pi / 2,
                    "left_knee_y": np.pi / 2, "right_knee_y": np.pi / 2})
    q[2] = 0.62
    verts, _ = _surface(model, q, avatar)
    regions = contact_region_vertices(avatar)
    seated = np.concatenate([regions["buttocks"], regions["thighs"]])
    top = verts[seated, 2].min() + 0.003
    q[-7:] = [q[0] + 0.10, 0.0, top - SEAT[2] / 2, 1, 0, 0, 0]
    return model, q


@pytest.fixture(scope="module")
def holding(avatar, box):
    """Both arms forward, palms facing each other, the bundled box (0.32 m wide) between the palms."""
    model = build_scene_model(avatar, box)
    q = model.key_qpos[0].copy()
    _set(model, q, {"left_shoulder_x": np.pi / 2, "left_shoulder_z": -np.pi / 2,
                    "right_shoulder_x": -np.pi / 2, "right_shoulder_z": np.pi / 2})
    verts, _ = _surface(model, q, avatar)
    regions = contact_region_vertices(avatar)
    lh, rh = verts[regions["left_hand"]], verts[regions["right_hand"]]
    width = lh[:, 1].min() - rh[:, 1].max()          # gap between the palms
    assert 0.30 < width < 0.34
    center = np.array([0.5 * (lh[:, 0].mean() + rh[:, 0].mean()), 0.5 * (lh[:, 1].min() + rh[:, 1].max()),
                       0.5 * (lh[:, 2].mean() + rh[:, 2].mean())])
    # The box's 0.32 m side (y) spans the palms' gap; the tests scale it to the gap + 2 mm squeeze.
    s = (width + 0.002) / 0.32
    q[-7:] = np.concatenate([center + [0.03, 0, 0], [1.0, 0, 0, 0]])
    return model, q, s


def _world_normals(model, q, cs):
    d = mujoco.MjData(model)
    d.qpos[:] = q
    mujoco.mj_kinematics(model, d)
    obj = model.body("object").id
    Ro = d.xmat[obj].reshape(3, 3)
    n_o = np.array([Ro @ p.object_normal for p in cs.pairs])
    n_h = np.array([d.xmat[model.body(p.body).id].reshape(3, 3) @ p.human_normal for p in cs.pairs])
    p_o = np.array([Ro @ p.object_point + d.xpos[obj] for p in cs.pairs])
    p_h = np.array([d.xmat[model.body(p.body).id].reshape(3, 3) @ p.human_point + d.xpos[model.body(p.body).id]
                    for p in cs.pairs])
    return n_o, n_h, p_o, p_h


def test_sitting_pairs_are_on_buttocks_thighs_and_the_seat_top(sitting, avatar, seat):
    model, q = sitting
    cs = C.extract_contacts(model, q, avatar, seat.mesh, interaction="sit")
    assert len(cs.pairs) >= 10
    assert set(cs.regions) == {"buttocks", "thighs", "back"}
    assert {p.region for p in cs.pairs} <= {"buttocks", "thighs"}
    assert {p.body for p in cs.pairs} <= {"pelvis", "left_hip", "right_hip"}
    top = SEAT[2] / 2
    for p in cs.pairs:
        assert abs(p.object_point[2] - top) < 1e-9              # on the top face (object frame)
        assert np.allclose(p.object_normal, [0, 0, 1])
        assert p.distance < C.max_contact_distance()
    n_o, n_h, p_o, p_h = _world_normals(model, q, cs)
    assert np.all(1 + np.einsum("ij,ij->i", n_o, n_h) < cs.tau_n)
    assert np.allclose(np.linalg.norm(p_h - p_o, axis=1), [p.distance for p in cs.pairs])
    # The seed's test as printed (1 - n_o.n_h < tau_n) rejects every one of these real contacts.
    assert not C.seed_printed_normal_test(n_o, n_h, cs.tau_n).any()
    assert C.antiparallel_normal_test(n_o, n_h, cs.tau_n).all()


def test_holding_pairs_are_only_on_the_hands(holding, avatar, box):
    model, q, squeeze = holding
    mesh = box.mesh.copy()
    mesh.apply_scale(squeeze)       # the box exactly spans the palms' gap (2 mm squeeze)
    cs = C.extract_contacts(model, q, avatar, mesh, interaction="hold")
    assert {p.region for p in cs.pairs} == {"left_hand", "right_hand"}
    assert {p.body for p in cs.pairs} == {"left_wrist", "right_wrist"}
    # With every region as a candidate, geometry alone still finds contact only on the hands.
    every = tuple(C.load_contact_table()["regions"])
    cs_all = C.extract_contacts(model, q, avatar, mesh, interaction=None, regions=every)
    assert len(cs_all.pairs) >= len(cs.pairs) > 4
    assert {p.body for p in cs_all.pairs} == {"left_wrist", "right_wrist"}
    n_o, n_h, _, _ = _world_normals(model, q, cs_all)
    assert np.all(1 + np.einsum("ij,ij->i", n_o, n_h) < cs.tau_n)
    assert np.all(np.abs(n_o[:, 1]) > 0.99)        # the box's side faces, toward the palms


def test_ten_centimetres_away_gives_no_pairs(sitting, holding, avatar, seat, box):
    model, q = sitting
    up = q.copy()
    up[2] += 0.10                                  # the human 10 cm above the seat
    assert len(C.extract_contacts(model, up, avatar, seat.mesh, interaction="sit").pairs) == 0
    model, q, _ = holding
    every = tuple(C.load_contact_table()["regions"])
    verts, _ = _surface(model, q, avatar)
    far = q.copy()
    far[-7] = verts[:, 0].max() + 0.10 + 0.225      # the box's near face 10 cm beyond the fingertips
    assert len(C.extract_contacts(model, far, avatar, box.mesh, interaction=None, regions=every).pairs) == 0


def test_a_hand_short_of_the_object_gets_the_pairs_of_a_touching_hand_when_moved_onto_it(holding, avatar, box):
    """``shift`` pairs the surface as if moved: with the box 30 cm beyond the hands they have no pairs;
    moved the 30 cm onto it they get the touching hands' pairs, the human points still on the (unmoved) skin."""
    model, q, s = holding
    mesh = box.mesh.copy()
    mesh.apply_scale(s)
    touching = C.extract_contacts(model, q, avatar, mesh, interaction="hold")
    short = q.copy()
    short[-7] += 0.30                              # the box 30 cm farther forward: past the fingertips
    assert len(C.extract_contacts(model, short, avatar, mesh, interaction="hold").pairs) == 0
    moved = C.extract_contacts(model, short, avatar, mesh, interaction="hold", shift=[0.30, 0.0, 0.0])
    assert [p.object_index for p in moved.pairs] == [p.object_index for p in touching.pairs]
    for a, b in zip(moved.pairs, touching.pairs):
        np.testing.assert_allclose(a.human_point, b.human_point, atol=1e-12)
        assert a.distance == pytest.approx(b.distance, abs=1e-9)


def test_geman_mcclure_thresholds_are_documented():
    d = C.max_contact_distance()
    assert 0.02 <= d <= 0.03
    assert C.geman_mcclure(d * 0.999, C.DEFAULT_SIGMA) < C.DEFAULT_TAU_D < C.geman_mcclure(d * 1.001, C.DEFAULT_SIGMA)
    # tau_n: normals 45 degrees off antiparallel pass, 55 degrees off do not.
    n_o = np.array([[0, 0, 1.0]] * 2)
    n_h = np.array([[np.sin(a), 0, -np.cos(a)] for a in np.deg2rad([45, 55])])
    assert C.antiparallel_normal_test(n_o, n_h).tolist() == [True, False]


def test_object_samples_are_farthest_points_with_outward_normals(seat):
    pts, nrm = C.sample_object_surface(seat.mesh, 256, seed=3)
    assert pts.shape == nrm.shape == (256, 3)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1)
    assert np.all(np.einsum("ij,ij->i", pts - seat.mesh.centroid, nrm) > 0)       # outward
    assert np.allclose(np.max(np.abs(pts) / (np.array(SEAT) / 2), axis=1), 1.0)          # on the box faces
    # FPS covers the surface better than the same number of random samples (covering radius).
    dense, _ = trimesh.sample.sample_surface(seat.mesh, 20000, seed=11)
    from scipy.spatial import cKDTree

    rnd = np.asarray(dense)[np.random.default_rng(0).choice(20000, 256, replace=False)]
    cover = lambda s: cKDTree(s).query(np.asarray(dense))[0].max()  # noqa: E731
    assert cover(pts) < 0.8 * cover(rnd)
    again, _ = C.sample_object_surface(seat.mesh, 256, seed=3)
    assert np.array_equal(pts, again)


def test_contacts_file_is_deterministic_and_round_trips(sitting, avatar, seat, tmp_path):
    model, q = sitting
    a = C.extract_contacts(model, q, avatar, seat.mesh, interaction="sit", seed=5)
    b = C.extract_contacts(model, q, avatar, seat.mesh, interaction="sit", seed=5)
    c = C.extract_contacts(model, q, avatar, seat.mesh, interaction="sit", seed=6)
    C.write_contacts(a, tmp_path / "a.json")
    C.write_contacts(b, tmp_path / "b.json")
    C.write_contacts(c, tmp_path / "c.json")
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert (tmp_path / "a.json").read_bytes() != (tmp_path / "c.json").read_bytes()
    back = C.read_contacts(tmp_path / "a.json")
    assert back.bodies == a.bodies and back.regions == a.regions and back.seed == 5
    for x, y in zip(back.pairs, a.pairs):
        assert x.body == y.body and np.array_equal(x.human_point, y.human_point)
        assert np.array_equal(x.object_point, y.object_point) and x.distance == y.distance
    data = json.loads((tmp_path / "a.json").read_text())
    assert data["interaction"] == "sit" and data["num_object_points"] == 512
    assert data["tau_n"] == C.DEFAULT_TAU_N and data["normal_test"] == "1 + n_o.n_h < tau_n"
    with pytest.raises(InputError, match="already exists"):
        C.write_contacts(a, tmp_path / "a.json")
    C.write_contacts(c, tmp_path / "a.json", overwrite=True)
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "c.json").read_bytes()
    assert not list(tmp_path.glob(".*partial*"))


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d.update(format="something"), "not a contacts file"),
    (lambda d: d.pop("pairs"), "missing key 'pairs'"),
    (lambda d: d["pairs"][0].update(body="tail"), "unknown body"),
    (lambda d: d["pairs"][0].update(human_point=[0, 1]), "human_point must be a list of 3"),
    (lambda d: d["pairs"][0].update(object_normal=[0, 0, 2.0]), "unit vector"),
    (lambda d: d["pairs"][0].update(distance=float("nan")), "finite"),
    (lambda d: d.update(tau_d=1.5), "tau_d"),
    (lambda d: d.update(regions=["elbows"]), "regions"),
])
def test_read_contacts_rejects_bad_files(sitting, avatar, seat, tmp_path, mutate, words):
    model, q = sitting
    cs = C.extract_contacts(model, q, avatar, seat.mesh, interaction="sit", num_object_points=128)
    data = C.contacts_to_dict(cs)
    assert data["pairs"]
    mutate(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError) as info:
        C.read_contacts(path)
    msg = str(info.value)
    assert str(path) in msg and words in msg and "\n" not in msg


def test_read_contacts_not_json(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"format": "anchorhoi_sim.contacts", "pairs": [')
    with pytest.raises(InputError, match="not valid JSON"):
        C.read_contacts(path)
    with pytest.raises(InputError, match="not found"):
        C.read_contacts(tmp_path / "missing.json")


def test_unknown_interaction_and_region():
    with pytest.raises(InputError, match="unknown interaction 'juggle'"):
        C.regions_for("juggle")
    with pytest.raises(InputError, match="unknown region"):
        C.regions_for("hold", ["left_hand", "tail"])
    assert C.regions_for("ride") == ("left_foot", "right_foot", "buttocks", "thighs")
    assert C.regions_for("hold", ["back"]) == ("back",)


def _cli(argv):
    import anchorhoi_sim.cli as cli

    return cli.main(argv)


def test_cli_contacts(sitting, avatar, seat, tmp_path, capsys):
    from anchorhoi_sim.model.scene import write_scene

    model, q = sitting
    scene = tmp_path / "scene"
    write_scene(avatar, seat, scene, human_qpos=q[:-7], object_pose=(q[-7:-4], q[-4:]))
    out = tmp_path / "contacts.json"
    assert _cli(["contacts", "--scene", str(scene), "--interaction", "sit", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    cs = C.read_contacts(out)
    assert len(cs.pairs) >= 10 and f"{len(cs.pairs)} contact pairs" in printed
    direct = C.extract_contacts(model, q, avatar, C.scene_object_mesh(scene), interaction="sit")
    assert len(direct.pairs) == len(cs.pairs)
    before = out.read_bytes()
    # Refuses to overwrite, and bad input is one line with exit status 2; nothing is written.
    assert _cli(["contacts", "--scene", str(scene), "--interaction", "sit", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.read_bytes() == before
    bad = tmp_path / "bad.json"
    assert _cli(["contacts", "--scene", str(scene), "--interaction", "juggle", "--out", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown interaction" in err and not bad.exists()
    assert _cli(["contacts", "--scene", str(tmp_path), "--interaction", "sit", "--out", str(bad)]) == 2
    assert "no scene.xml" in capsys.readouterr().err and not bad.exists()
    # A scene built from another avatar is refused rather than paired against the wrong surface.
    assert _cli(["contacts", "--scene", str(scene), "--interaction", "sit", "--avatar",
                              "mannequin:height=1.6", "--out", str(bad)]) == 2
    assert "differs from the avatar" in capsys.readouterr().err and not bad.exists()
    assert _cli(["contacts", "--help"]) == 0
    text = capsys.readouterr().out
    for option in ("--scene", "--interaction", "--regions", "--num-object-points", "--seed", "--tau-d",
                   "--tau-n", "--sigma", "--out", "--overwrite"):
        assert option in text


def test_open_badly_wound_visual_mesh_gets_outward_normals(seat):
    mesh = seat.mesh.copy()
    keep = np.ones(len(mesh.faces), bool)
    keep[0] = False                                   # an open mesh ...
    faces = np.asarray(mesh.faces)[keep].copy()
    faces[::3] = faces[::3, ::-1]                     # ... with a third of its faces wound inward
    broken = trimesh.Trimesh(mesh.vertices, faces, process=False)
    fixed = C.orient_faces_outward(broken, seat.hulls)
    outward = np.einsum("ij,ij->i", fixed.triangles_center - seat.mesh.centroid, fixed.face_normals)
    assert np.all(outward > 0)
    pts, nrm = C.sample_object_surface(fixed, 64)
    assert np.all(np.einsum("ij,ij->i", pts - seat.mesh.centroid, nrm) > 0)
