"""``anchorhoi-sim retarget``: a tracked run onto a robot, the trainers' layouts, bad robot files.

The G1 and InterMimic tests use ``../shared/robots`` and skip cleanly without it; the others write a
tiny humanoid MJCF / URDF of their own."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import mujoco
import numpy as np
import pytest

from anchorhoi_sim.cli import main
from anchorhoi_sim.conventions import quat_wxyz_to_xyzw
from anchorhoi_sim.run_dir import open_run
from tests.runs import make_scripted_run

ROBOTS = Path(__file__).resolve().parents[1].parent / "shared" / "robots"
G1 = ROBOTS / "g1_29dof" / "g1_29dof_with_hand.urdf"
SMPLX = ROBOTS / "intermimic_smplx" / "omomo.xml"

#: A small humanoid: free pelvis, legs (hip, knee, ankle), a torso and arms (shoulder, elbow), capsules.
TINY = """<mujoco model="tiny">
  <compiler angle="radian"/>
  <worldbody>
    <body name="pelvis" pos="0 0 0.9">
      <freejoint name="base"/>
      <geom type="sphere" size="0.09"/>
      {legs}
      <body name="torso" pos="0 0 0.1">
        <joint name="waist" type="hinge" axis="0 1 0" range="-0.5 0.5"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.35" size="0.08"/>
        {arms}
      </body>
    </body>
  </worldbody>
</mujoco>"""
LEG = """<body name="{s}_thigh" pos="0 {y} -0.08">
        <joint name="{s}_hip_y" type="hinge" axis="0 1 0" range="-1.5 1.5"/>
        <joint name="{s}_hip_x" type="hinge" axis="1 0 0" range="-0.6 0.6"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.36" size="0.05"/>
        <body name="{s}_shin" pos="0 0 -0.4">
          <joint name="{s}_knee" type="hinge" axis="0 1 0" range="0 2.3"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.34" size="0.04"/>
          <body name="{s}_foot" pos="0 0 -0.38">
            <joint name="{s}_ankle" type="hinge" axis="0 1 0" range="-0.8 0.8"/>
            <geom type="box" pos="0.05 0 -0.03" size="0.09 0.04 0.02"/>
          </body>
        </body>
      </body>"""
ARM = """<body name="{s}_upper" pos="0 {y} 0.32">
          <joint name="{s}_sh_y" type="hinge" axis="0 1 0" range="-2.5 2.5"/>
          <joint name="{s}_sh_x" type="hinge" axis="1 0 0" range="-2.5 2.5"/>
          <joint name="{s}_sh_z" type="hinge" axis="0 0 1" range="-2.5 2.5"/>
          <geom type="capsule" fromto="0 0 0 0 {y2} 0" size="0.035"/>
          <body name="{s}_fore" pos="0 {y2} 0">
            <joint name="{s}_elbow" type="hinge" axis="0 0 1" range="-2.5 2.5"/>
            <geom type="capsule" fromto="0 0 0 0 {y3} 0" size="0.03"/>
            <body name="{s}_hand" pos="0 {y3} 0">
              <geom type="sphere" size="0.04"/>
            </body>
          </body>
        </body>"""


def tiny_mjcf(free: bool = True) -> str:
    legs = "".join(LEG.format(s=s, y=y) for s, y in (("l", 0.09), ("r", -0.09)))
    arms = "".join(ARM.format(s=s, y=y, y2=0.27 * k, y3=0.25 * k) for s, y, k in (("l", 0.17, 1), ("r", -0.17, -1)))
    text = TINY.format(legs=legs, arms=arms)
    return text if free else text.replace('<freejoint name="base"/>', "")


def tiny_map(drop: str | None = None) -> dict:
    bodies = [{"body": "pelvis", "joint": "pelvis", "orientation": 1.0},
              {"body": "torso", "joint": "spine3", "orientation": 0.5}]
    for s, side in (("l", "left"), ("r", "right")):
        bodies += [{"body": f"{s}_thigh", "joint": f"{side}_hip"}, {"body": f"{s}_shin", "joint": f"{side}_knee"},
                   {"body": f"{s}_foot", "joint": f"{side}_ankle", "orientation": 1.0, "foot": side, "toe": side},
                   {"body": f"{s}_upper", "joint": f"{side}_shoulder"}, {"body": f"{s}_fore", "joint": f"{side}_elbow"},
                   {"body": f"{s}_hand", "joint": f"{side}_wrist", "hand": side}]
    return {"name": "tiny", "bodies": [b for b in bodies if b["joint"] != drop]}


@pytest.fixture(scope="module")
def carry_run(tmp_path_factory, hull_cache) -> Path:
    """The scripted carry (tests/runs.py): the mannequin holds the box on its forearms and hands."""
    return make_scripted_run(tmp_path_factory.mktemp("retarget") / "run", hull_cache=hull_cache, frames=24)


def _files(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


def test_a_tiny_mjcf_robot_retargets_into_a_run_that_check_export_and_replay_open(carry_run, tmp_path, monkeypatch):
    (tmp_path / "tiny.xml").write_text(tiny_mjcf())
    (tmp_path / "tiny_map.json").write_text(json.dumps(tiny_map()))
    monkeypatch.chdir(tmp_path)                         # relative paths, as a user types them
    assert main(["retarget", str(carry_run), "--robot", "tiny.xml", "--map", "tiny_map.json", "--out", "robot_run"]) == 0
    run = open_run("robot_run")                         # check/replay/export's own loader
    m = run.motion
    assert m.num_frames == 24 and m.qpos.shape[1] == run.model.nq
    assert run.model.joint(0).name == "root"            # the free root, renamed as in the human scene
    # the object keeps its tracked height and rotation, and its place within the stated tolerance
    human = open_run(carry_run).motion
    np.testing.assert_allclose(m.object_pos[:, 2], human.object_pos[:, 2], atol=1e-9)
    np.testing.assert_allclose(m.object_quat, human.object_quat, atol=1e-9)
    assert np.linalg.norm(m.object_pos - human.object_pos, axis=1).max() <= 0.1 + 1e-9
    # hinges within their ranges on every frame
    for j in range(run.model.njnt):
        if run.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE and run.model.jnt_limited[j]:
            q = m.qpos[:, run.model.jnt_qposadr[j]]
            lo, hi = run.model.jnt_range[j]
            assert q.min() >= lo - 1e-9 and q.max() <= hi + 1e-9
    report = json.loads(Path("robot_run/retarget.json").read_text())
    assert report["metrics"]["joint_limit_violations"] == 0
    assert report["metrics"]["penetration_max_depth_m"] <= 0.01
    gmr = pickle.loads(Path("robot_run/exports/gmr.pkl").read_bytes())
    assert set(gmr) >= {"fps", "root_pos", "root_rot", "dof_pos"}
    np.testing.assert_allclose(gmr["root_rot"], quat_wxyz_to_xyzw(m.qpos[:, 3:7]))
    assert gmr["dof_pos"].shape == (24, 17)            # waist, 2 x (hip 2, knee, ankle), 2 x (shoulder 3, elbow)
    assert main(["export", "robot_run", "--format", "npz", "--out", "motion_export.npz"]) == 0
    # check measures the robot on its collision geoms (it has no skin): robot-object and robot-floor
    # penetration are evaluated (on a skinless scene they were "not evaluated"), and the robot's
    # hands supply the support points that carry the held box
    main(["check", "robot_run"])
    checks = json.loads(Path("robot_run/report.json").read_text())["checks"]
    for name in ("human_object_penetration", "penetration_volume", "human_floor_penetration"):
        assert checks[name]["status"] != "not_evaluated", name
    assert checks["object_residual"]["status"] == "pass"


@pytest.mark.parametrize("case", ["missing_mesh", "no_free_root", "unmapped_joint", "urdf_missing_mesh"])
def test_bad_robot_files_are_one_line_errors_and_write_nothing(case, carry_run, tmp_path, capsys):
    robot = tmp_path / "robot.xml"
    args = []
    if case == "missing_mesh":
        robot.write_text(tiny_mjcf().replace('<geom type="sphere" size="0.09"/>', '<geom type="mesh" mesh="m"/>')
                         .replace("<worldbody>", '<asset><mesh name="m" file="absent.stl"/></asset><worldbody>'))
    elif case == "no_free_root":
        robot.write_text(tiny_mjcf(free=False))
    elif case == "unmapped_joint":
        robot.write_text(tiny_mjcf())
        (tmp_path / "map.json").write_text(json.dumps(tiny_map(drop="left_elbow")))
        args = ["--map", str(tmp_path / "map.json")]
    else:
        robot = tmp_path / "robot.urdf"
        robot.write_text('<robot name="r"><link name="base"><collision><geometry><mesh filename="package://r/meshes/'
                         'base.stl"/></geometry></collision></link></robot>')
    before = _files(tmp_path)
    out = tmp_path / "out"
    code = main(["retarget", str(carry_run), "--robot", str(robot), *args, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    expect = {"missing_mesh": "absent.stl", "no_free_root": "free joint", "unmapped_joint": "left_elbow",
              "urdf_missing_mesh": "base.stl"}[case]
    assert expect in err
    assert not out.exists() and _files(tmp_path) == before


def _shared(path: Path) -> Path:
    if not path.is_file():
        pytest.skip(f"{path} is absent (only on developer machines)")
    return path


@pytest.mark.slow
def test_g1_urdf_retarget_and_the_beyondmimic_csv_as_csv_to_npz_reads_it(carry_run, tmp_path):
    g1 = _shared(G1)
    out = tmp_path / "g1_run"
    assert main(["retarget", str(carry_run), "--robot", str(g1), "--out", str(out)]) == 0
    run = open_run(out)
    m = run.motion
    report = json.loads((out / "retarget.json").read_text())
    assert report["map_name"] == "g1_29dof"
    metrics = report["metrics"]
    assert metrics["contact_gap_m"] <= 0.01 and metrics["penetration_duration"] <= 0.02
    assert metrics["joint_limit_violations"] == 0 and metrics["joint_velocity_violations"] == 0
    # the smaller robot holds the box nearer: moved horizontally within the stated tolerance, no higher
    human = open_run(carry_run).motion
    moved = m.object_pos - human.object_pos
    assert report["object_tolerance_m"] == 0.1 and 0.0 < metrics["object_offset_max_m"] <= 0.1 + 1e-9
    np.testing.assert_allclose(np.linalg.norm(moved, axis=1).max(), metrics["object_offset_max_m"])
    np.testing.assert_allclose(moved[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(m.object_quat, human.object_quat, atol=1e-12)
    # whole_body_tracking scripts/csv_to_npz.py, MotionLoader._load_motion (no frame range):
    #   motion = torch.from_numpy(np.loadtxt(self.motion_file, delimiter=","))
    #   base pos = motion[:, :3]; base rot = motion[:, 3:7][:, [3, 0, 1, 2]] (to w,x,y,z); dof = motion[:, 7:]
    # with the joints in the order of its G1 joint_names list (the map's beyondmimic_joints)
    motion = np.loadtxt(out / "exports" / "beyondmimic.csv", delimiter=",")
    names = json.loads((Path(__file__).resolve().parents[1] / "anchorhoi_sim" / "data" / "retarget_g1_29dof.json")
                       .read_text())["beyondmimic_joints"]
    assert motion.shape == (m.num_frames, 7 + 29)
    np.testing.assert_allclose(motion[:, :3], m.qpos[:, :3], atol=1e-8)
    np.testing.assert_allclose(motion[:, 3:7][:, [3, 0, 1, 2]], m.qpos[:, 3:7], atol=1e-8)
    adr = [run.model.jnt_qposadr[mujoco.mj_name2id(run.model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names]
    np.testing.assert_allclose(motion[:, 7:], m.qpos[:, adr], atol=1e-8)


def test_object_offset_is_carried_not_teleported_and_stays_when_let_go():
    from anchorhoi_sim.retarget.targets import object_offsets

    T = 60
    human = np.zeros((T, 1, 3))
    scaled = np.zeros((T, 1, 3))
    scaled[:, 0, 0] = -0.30                         # the robot's hand would be 30 cm nearer
    held = np.zeros((T, 1), bool)
    held[10:40] = True
    off = object_offsets(scaled, human, held, tolerance=0.1, step=0.005)
    assert not off[:10].any() and not off[:, 2].any()                       # untouched: where it was tracked
    assert np.abs(np.diff(off[:, 0])).max() <= 0.005 + 1e-12                # carried, 5 mm per frame at most
    np.testing.assert_allclose(off[39, 0], -0.1)                            # within the tolerance
    np.testing.assert_allclose(off[40:], np.broadcast_to(off[39], (20, 3)))   # let go: it stays put
    np.testing.assert_allclose(object_offsets(human, human, held), 0.0)     # a robot of the human's size


def _retargeted_tiny(carry_run, tmp_path, monkeypatch):
    """The tiny robot retargeted to the carry: the result and the :class:`Retargeter` that solved it."""
    from anchorhoi_sim.retarget import solve
    from anchorhoi_sim.retarget.run import retarget

    seen = {}
    original = solve.Retargeter.solve

    def keep(self, q_init, progress=None):
        seen["solver"] = self
        return original(self, q_init, progress)

    monkeypatch.setattr(solve.Retargeter, "solve", keep)
    (tmp_path / "tiny.xml").write_text(tiny_mjcf())
    (tmp_path / "tiny_map.json").write_text(json.dumps(tiny_map()))
    res = retarget(carry_run, tmp_path / "tiny.xml", tmp_path / "out", map_file=tmp_path / "tiny_map.json",
                   progress=False)
    return res, seen["solver"]


def test_retarget_jacobian_matches_finite_differences_of_its_rows(carry_run, tmp_path, monkeypatch):
    """The solver's Jacobian (built only for accepted points, from what ``rows`` recorded) is the
    derivative of its rows: body positions and orientations, hand-object contact and penetration."""
    res, s = _retargeted_tiny(carry_run, tmp_path, monkeypatch)
    Q = res.motion.qpos
    t = int(np.flatnonzero(s.tg.engaged.any(axis=1))[len(s.tg.engaged) // 4])
    prev = Q[t - 1]
    q = Q[t].copy()
    q[2] -= 0.07                                            # the feet into the floor: penetration rows
    r, _, meas = s.rows(t, q, prev)
    J, _ = s.jacobian(meas)
    assert meas["gaps"] and len(meas["lin"][2]) > 0         # contact and penetration rows both present
    eps = 1e-6
    fd = np.zeros_like(J)
    for i in range(s.nv):
        dq = np.zeros(s.model.nv)
        dq[i] = eps
        qp, qm = q.copy(), q.copy()
        mujoco.mj_integratePos(s.model, qp, dq, 1.0)
        mujoco.mj_integratePos(s.model, qm, -dq, 1.0)
        rp, rm = s.rows(t, qp, prev)[0], s.rows(t, qm, prev)[0]
        assert len(rp) == len(rm) == len(r)
        fd[:, i] = (rp - rm) / (2 * eps)
    np.testing.assert_allclose(J, fd, atol=1e-4 * max(1.0, np.abs(fd).max()))


def test_a_step_keeps_out_of_a_margin_it_would_have_crossed():
    """A pair 1 cm outside its margin, and a step that wants to go 5 cm towards it: the pair's row
    joins the step's model, which stops near the margin; rows the step does not reach stay out."""
    from anchorhoi_sim.retarget.solve import step_with_switching_rows

    A, b = np.eye(2), np.array([0.05, 0.0])                 # unconstrained: x = (5 cm, 0)
    s = np.sqrt(4000.0)
    Jn = s * np.array([[1.0, 0.0], [0.0, 1.0]])             # rows s (x - 1 cm) and s (y - 1 cm) ...
    rn = s * np.array([-0.01, -0.01])                       # ... both off at x = 0
    x = step_with_switching_rows(A, b, Jn, rn, passes=3)
    assert abs(x[0] - 0.01) < 1e-4 and abs(x[1]) < 1e-12   # at the margin, the other row untouched
    np.testing.assert_allclose(step_with_switching_rows(A, b, Jn, rn, passes=0), [0.05, 0.0])
    np.testing.assert_allclose(step_with_switching_rows(A, b, None, None), [0.05, 0.0])


def test_a_foot_the_human_slides_along_the_floor_is_lifted_off_it():
    from anchorhoi_sim.retarget.targets import PLANT_HEIGHT, shuffling, sticking

    T = 30
    toes = np.zeros((T, 2, 3))
    toes[:, :, 2] = 0.03
    toes[10:20, 0, 0] = 0.03 * np.arange(10)                # the left toe slides 3 cm per frame (frames 11-19)
    toes[20:, 0, 0] = toes[19, 0, 0]
    toes[5:15, 1, 2] = 0.03 + 2 * PLANT_HEIGHT              # the right one steps up and back: in the air
    stick = sticking(toes)
    lift = shuffling(toes, stick)
    assert lift[10:21, 0].all()                                     # the slide and a frame either side
    assert not lift[:10, 0].any() and not lift[21:, 0].any()        # planted before and after: not lifted
    assert not lift[6:14, 1].any()                                  # a foot in the air is not sliding


def test_a_lifted_foot_clears_its_rest_height_even_where_the_human_foot_sank():
    from anchorhoi_sim.retarget.targets import SHUFFLE_CLEARANCE, lifted_heights

    rest = 0.05
    z = np.array([0.05, 0.035, 0.035, 0.09, 0.05])               # frames 1-2: the tracked foot 15 mm sunk
    lift = np.array([False, True, True, True, False])
    out = lifted_heights(z, rest, lift)
    np.testing.assert_allclose(out, [0.05, rest + SHUFFLE_CLEARANCE, rest + SHUFFLE_CLEARANCE,
                                     0.09 + SHUFFLE_CLEARANCE, 0.05])
    np.testing.assert_array_equal(z, [0.05, 0.035, 0.035, 0.09, 0.05])      # the input is left as it is


@pytest.mark.slow
def test_intermimic_tensor_sliced_as_intermimics_load_motion(carry_run, tmp_path):
    smplx = _shared(SMPLX)
    out = tmp_path / "smplx_run"
    assert main(["retarget", str(carry_run), "--robot", str(smplx), "--out", str(out), "--pt",
                 "--intermimic-name", "sub3_largebox_012"]) == 0
    run = open_run(out)
    m = run.motion
    hoi = np.load(out / "exports" / "intermimic.npy")
    assert hoi.dtype == np.float32 and hoi.shape == (m.num_frames, 591)
    # InterMimic intermimic/env/tasks/intermimic.py, InterMimic._load_motion (Sirui-Xu/InterMimic at
    # 6d618d3, lines ~101-147): root_pos 0:3, root_rot 3:7, dof_pos 9:9+153, body_pos 162:162+52*3,
    # obj_pos 318:321, obj_rot 321:325, contact_obj round(330:331), contact_human round(331:331+52),
    # body_rot 331+52:331+52+52*4
    d = {"root_pos": hoi[:, 0:3], "root_rot": hoi[:, 3:7], "dof_pos": hoi[:, 9:9 + 153],
         "body_pos": hoi[:, 162:162 + 52 * 3], "obj_pos": hoi[:, 318:321], "obj_rot": hoi[:, 321:325],
         "contact_obj": np.round(hoi[:, 330:331]), "contact_human": np.round(hoi[:, 331:331 + 52]),
         "body_rot": hoi[:, 331 + 52:331 + 52 + 52 * 4]}
    f = dict(atol=1e-5)
    np.testing.assert_allclose(d["root_pos"], m.qpos[:, :3], **f)
    np.testing.assert_allclose(d["root_rot"], quat_wxyz_to_xyzw(m.qpos[:, 3:7]), **f)
    hinges = [run.model.jnt_qposadr[j] for j in range(run.model.njnt)
              if run.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    np.testing.assert_allclose(d["dof_pos"], m.qpos[:, hinges], **f)
    np.testing.assert_allclose(d["body_pos"].reshape(-1, 52, 3), m.body_pos, **f)
    np.testing.assert_allclose(d["obj_pos"], m.object_pos, **f)
    np.testing.assert_allclose(d["obj_rot"], quat_wxyz_to_xyzw(m.object_quat), **f)
    np.testing.assert_allclose(d["body_rot"].reshape(-1, 52, 4), quat_wxyz_to_xyzw(m.body_quat), **f)
    assert list(m.body_names[:3]) == ["Pelvis", "L_Hip", "L_Knee"]     # the humanoid's MJCF body order
    assert (d["contact_obj"][:, 0] == 1).all()                           # the carry holds the box throughout
    engaged = {m.body_names.index(g) for g in m.contact_names}
    assert engaged == {m.body_names.index(b) for b in ("L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist")}
    assert set(np.flatnonzero(d["contact_human"][0])) == engaged
    metrics = json.loads((out / "retarget.json").read_text())["metrics"]
    assert metrics["contact_gap_m"] <= 0.01 and metrics["joint_limit_violations"] == 0
    # the .pt: the bytes of the writer test_pt_loads_as_intermimics_load_motion loads with torch
    from anchorhoi_sim.retarget.torch_file import write_tensor_pt

    write_tensor_pt(tmp_path / "sub3_largebox_012.pt", hoi)
    assert (out / "exports" / "sub3_largebox_012.pt").read_bytes() == (tmp_path / "sub3_largebox_012.pt").read_bytes()


def test_pt_for_a_robot_that_is_not_intermimics_humanoid_is_a_one_line_error(carry_run, tmp_path, capsys,
                                                                             monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "torch", None)          # writing the .pt needs no torch
    (tmp_path / "tiny.xml").write_text(tiny_mjcf())
    (tmp_path / "tiny_map.json").write_text(json.dumps(tiny_map()))
    out = tmp_path / "out"
    code = main(["retarget", str(carry_run), "--robot", str(tmp_path / "tiny.xml"), "--map",
                 str(tmp_path / "tiny_map.json"), "--pt", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "52-body" in err
    assert not out.exists()


def test_pt_loads_as_intermimics_load_motion(tmp_path):
    """The .pt writer (``retarget --pt``, no torch needed) under torch, read as InterMimic reads its clips:
    ``torch.load(data_path)[startk:]`` and its column slices (tests/consumers/intermimic_load_motion.py
    cites the lines), the clip's object and dataset index from its file name."""
    import subprocess

    from trainer_checks import torch_python

    from anchorhoi_sim.retarget.torch_file import write_tensor_pt

    python = torch_python()
    if python is None:
        pytest.skip("no interpreter with torch (Debian: apt-get install python3-torch python3-joblib python3-scipy)")
    hoi = np.random.default_rng(3).normal(size=(6, 591)).astype(np.float32)
    hoi[:, 330:383] = np.random.default_rng(4).uniform(0, 1, (6, 53)) > 0.5
    clips = tmp_path / "intermimic_motions"                 # InterMimic's motion_file directory
    clips.mkdir()
    write_tensor_pt(clips / "sub3_largebox_012.pt", hoi)
    write_tensor_pt(clips / "sub9_other_000.pt", hoi[:2])    # filtered out by dataSub
    got = tmp_path / "loaded.npz"
    consumer = Path(__file__).resolve().parent / "consumers" / "intermimic_load_motion.py"
    r = subprocess.run([python, str(consumer), str(clips), "sub3", str(got)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    d = np.load(got)
    assert list(d["files"]) == ["sub3_largebox_012.pt"] and str(d["object_name"]) == "largebox"
    assert int(d["dataset_index"]) == 3 and str(d["type"]) == "Tensor" and str(d["dtype"]) == "torch.float32"
    assert bool(d["weights_only_equal"])                     # torch's restricted loader reads it too
    for key, (a, b) in {"root_pos": (0, 3), "root_rot": (3, 7), "dof_pos": (9, 162), "body_pos": (162, 318),
                        "obj_pos": (318, 321), "obj_rot": (321, 325), "body_rot": (383, 591)}.items():
        np.testing.assert_array_equal(d[key], hoi[:, a:b], err_msg=key)
    np.testing.assert_array_equal(d["contact_obj"], hoi[:, 330:331])
    np.testing.assert_array_equal(d["contact_human"], hoi[:, 331:383])


def test_urdf_mesh_paths_resolve_as_the_urdf_means_them(tmp_path):
    """``package://NAME/...`` from the ancestor directory NAME, relative paths from the URDF's own
    directory, a <mujoco> meshdir that would double them ignored; the root link floats; velocity limits
    are read from the URDF."""
    from anchorhoi_sim.retarget.robot import load_robot

    cube = "".join(f"v {x} {y} {z}\n" for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05))
    cube += "f 1 2 4 3\nf 5 7 8 6\nf 1 5 6 2\nf 3 4 8 7\nf 1 3 7 5\nf 2 6 8 4\n"
    pkg = tmp_path / "my_robot"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    (pkg / "meshes" / "base.obj").write_text(cube)
    (pkg / "urdf" / "arm.obj").write_text(cube)
    urdf = pkg / "urdf" / "robot.urdf"
    urdf.write_text(
        '<robot name="r"><mujoco><compiler meshdir="meshes"/></mujoco>'
        '<link name="base"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>'
        '</inertial><collision><geometry><mesh filename="package://my_robot/meshes/base.obj"/></geometry></collision></link>'
        '<link name="arm"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>'
        '</inertial><collision><geometry><mesh filename="arm.obj"/></geometry></collision></link>'
        '<joint name="elbow" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 1 0"/>'
        '<limit lower="-1" upper="1" effort="10" velocity="7.5"/></joint></robot>')
    robot = load_robot(urdf)
    m = robot.model
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE and m.joint(0).name == "root"
    assert m.nmesh == 2 and robot.velocity_limits == {"elbow": 7.5}
    files = sorted(Path(mesh.file).resolve() for mesh in robot.spec.meshes)
    assert files == sorted([(pkg / "meshes" / "base.obj").resolve(), (pkg / "urdf" / "arm.obj").resolve()])


def test_the_repair_pass_mends_a_first_frame_left_penetrating(carry_run, tmp_path, monkeypatch):
    """Frame 0 is solved from the robot's rest pose and can settle with a hand inside the object
    (the SMPL-X humanoid, 16 mm into largebox_001_seed's box); the repair pass re-solves it too, from
    its own pose and the next frame's, as it does every later frame left penetrating."""
    from anchorhoi_sim.retarget import solve

    res, s = _retargeted_tiny(carry_run, tmp_path, monkeypatch)
    Q = res.motion.qpos.copy()
    T = len(Q)
    Q[0, 2] -= 0.05                                         # frame 0's feet 5 cm into the floor
    metas = []
    for t in range(T):
        _, cost, meas = s.rows(t, Q[t], None if t == 0 else Q[t - 1])
        metas.append({**meas, "cost": cost})
    assert metas[0]["deepest"] > solve.VIOLATION
    stats = solve.SolveStats(frames=T)
    stats.log = [{} for _ in range(T)]
    assert s.repair(Q, [{} for _ in range(T)], metas, stats) >= 1
    assert stats.log[0].get("repaired") and metas[0]["deepest"] <= solve.VIOLATION
