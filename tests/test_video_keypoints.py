"""Anchor keypoints from a video: MediaPipe landmarks -> OpenPose, the JSON a user's track reads, the
consistency filter, the detector's sites, and the command's errors (``anchorhoi-sim keypoints``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from anchorhoi_sim.cli import main
from anchorhoi_sim.keypoints.consistency import filter_keypoints
from anchorhoi_sim.keypoints.detect import DETECTOR, frame_json, keypoints_detector
from anchorhoi_sim.keypoints.landmarks import MEDIAPIPE_POSE, hand_to_openpose, to_openpose
from anchorhoi_sim.keypoints.mapping import keypoint_names
from anchorhoi_sim.keypoints.openpose import KeypointSequence, read_openpose_dir

W, H = 640, 480


def _landmarks(rng: np.random.Generator) -> np.ndarray:
    """(33, 3) normalised landmarks inside the image with visibilities in (0.5, 1)."""
    lm = np.zeros((33, 3))
    lm[:, 0] = rng.uniform(0.2, 0.8, 33)
    lm[:, 1] = rng.uniform(0.2, 0.8, 33)
    lm[:, 2] = rng.uniform(0.5, 1.0, 33)
    return lm


def _px(lm: np.ndarray, name: str) -> np.ndarray:
    i = MEDIAPIPE_POSE.index(name)
    return lm[i, :2] * [W, H] - 0.5


@pytest.mark.parametrize("fmt", ["COCO18", "BODY25"])
def test_landmarks_map_to_openpose_keypoints(fmt):
    lm = _landmarks(np.random.default_rng(1))
    lm[MEDIAPIPE_POSE.index("left_ear")] = [1.3, 0.5, 0.9]          # outside the image
    xy, conf = to_openpose(lm, W, H, fmt)
    names = keypoint_names(fmt)
    assert xy.shape == (len(names), 2) and conf.shape == (len(names),)
    k = {n: i for i, n in enumerate(names)}
    sh = ("left_shoulder", "right_shoulder")
    np.testing.assert_allclose(xy[k["neck"]], (_px(lm, sh[0]) + _px(lm, sh[1])) / 2)
    assert conf[k["neck"]] == pytest.approx(min(lm[MEDIAPIPE_POSE.index(s), 2] for s in sh))
    # the person's own left and right
    np.testing.assert_allclose(xy[k["lwrist"]], _px(lm, "left_wrist"))
    np.testing.assert_allclose(xy[k["rknee"]], _px(lm, "right_knee"))
    np.testing.assert_allclose(xy[k["reye"]], _px(lm, "right_eye"))
    assert conf[k["lear"]] == 0 and not xy[k["lear"]].any()
    if fmt == "BODY25":
        hips = (_px(lm, "left_hip") + _px(lm, "right_hip")) / 2
        np.testing.assert_allclose(xy[k["midhip"]], hips)
        np.testing.assert_allclose(xy[k["lbigtoe"]], _px(lm, "left_foot_index"))
        np.testing.assert_allclose(xy[k["rheel"]], _px(lm, "right_heel"))
        assert conf[k["lsmalltoe"]] == 0 and conf[k["rsmalltoe"]] == 0
    with pytest.raises(ValueError):
        to_openpose(lm[:20], W, H, fmt)


def test_hands_drop_points_outside_the_image():
    pts = np.tile([[0.5, 0.5]], (21, 1))
    pts[3] = [-0.2, 0.5]
    h = hand_to_openpose(pts, 0.8, W, H)
    assert h.shape == (21, 3)
    assert h[3].tolist() == [0, 0, 0] and h[0, 2] == pytest.approx(0.8)


def test_written_frames_read_back_by_our_reader(tmp_path):
    """The JSON layout track reads: one file per frame, OpenPose naming, frames without a person empty,
    hands in OpenPose's 21 x (u, v, c) arrays, the detector named in the metadata."""
    rng = np.random.default_rng(2)
    out = tmp_path / "kp"
    out.mkdir()
    xys, confs = [], []
    for t in range(4):
        xy, conf = to_openpose(_landmarks(rng), W, H, "BODY25")
        if t == 2:
            conf[:] = 0
        hands = np.stack([hand_to_openpose(rng.uniform(0.3, 0.7, (21, 2)), 0.9, W, H)] * 2)
        (out / f"clip_{t:012d}_keypoints.json").write_text(json.dumps(frame_json(xy, conf, hands)))
        xys.append(np.where(conf[:, None] > 0, xy, 0))
        confs.append(conf)
    (out / "anchorhoi_sim.json").write_text(json.dumps({"kind": "keypoints", "detector": DETECTOR}))
    seq = read_openpose_dir(out, width=W, height=H)
    assert seq.format == "BODY25" and seq.num_frames == 4
    np.testing.assert_allclose(seq.xy, np.array(xys))
    np.testing.assert_allclose(seq.conf, np.array(confs))
    assert seq.frame_names[0] == "clip_000000000000"
    person = json.loads((out / "clip_000000000000_keypoints.json").read_text())["people"][0]
    assert len(person["hand_left_keypoints_2d"]) == 63 and len(person["pose_keypoints_2d"]) == 75
    assert json.loads((out / "clip_000000000002_keypoints.json").read_text())["people"] == []
    assert keypoints_detector(out) == DETECTOR
    assert keypoints_detector(tmp_path) is None


def _walking_figure(T: int = 60) -> KeypointSequence:
    """A stick figure (COCO18) walking across the image with swinging arms and legs: smooth motion."""
    names = keypoint_names("COCO18")
    base = {"nose": (0, -160), "neck": (0, -130), "rshoulder": (-25, -128), "relbow": (-30, -90),
            "rwrist": (-32, -55), "lshoulder": (25, -128), "lelbow": (30, -90), "lwrist": (32, -55),
            "rhip": (-15, -30), "rknee": (-17, 20), "rankle": (-18, 70), "lhip": (15, -30), "lknee": (17, 20),
            "lankle": (18, 70), "reye": (-6, -166), "leye": (6, -166), "rear": (-12, -162), "lear": (12, -162)}
    t = np.arange(T)
    xy = np.zeros((T, len(names), 2))
    for k, n in enumerate(names):
        swing = 8 * np.sin(2 * np.pi * t / 30) * (1 if n[0] == "l" else -1) * (n[1:] in ("wrist", "ankle", "knee"))
        xy[:, k, 0] = 200 + 3 * t + base[n][0] + swing
        xy[:, k, 1] = 300 + base[n][1]
    conf = np.full((T, len(names)), 0.9)
    return KeypointSequence("COCO18", names, xy, conf, tuple(f"f{t}" for t in range(T)))


def test_consistency_filter_drops_planted_outliers():
    seq = _walking_figure()
    clean = filter_keypoints(seq)
    assert clean.counts[0] == 0                     # a smooth, consistent body loses nothing
    names = seq.names
    bad = seq.xy.copy()
    planted = [(10, names.index("lwrist"), (90, 60)), (25, names.index("nose"), (0, 110)),   # head on the chest
               (40, names.index("rknee"), (-70, -40)), (41, names.index("rknee"), (-70, -40))]
    for t, k, d in planted:
        bad[t, k] += d
    noisy = KeypointSequence("COCO18", names, bad, seq.conf.copy(), seq.frame_names)
    res = filter_keypoints(noisy)
    for t, k, _ in planted:
        assert res.dropped[t, k] and res.seq.conf[t, k] == 0
    dropped, _ = res.counts
    assert dropped <= len(planted) + 4              # the rest of the body is left alone
    assert "dropped" in res.note()
    assert np.array_equal(res.seq.conf > 0, noisy.conf * ~res.dropped > 0)


def test_consistency_filter_catches_a_long_wrong_stretch():
    """A wrist put on the other side of the body for 20 frames: temporally smooth, kinematically not."""
    seq = _walking_figure()
    bad = seq.xy.copy()
    k = seq.names.index("rwrist")
    bad[20:40, k] += (140, 0)
    res = filter_keypoints(KeypointSequence("COCO18", seq.names, bad, seq.conf.copy(), seq.frame_names))
    assert res.dropped[20:40, k].mean() >= 0.9


@pytest.mark.slow
def test_detector_sites_move_the_scene_sites(scenario):
    """(slow lane: shares the scripted push scenario with tests/test_bench.py)"""
    from anchorhoi_sim.keypoints.detector_sites import apply_detector_sites, detector_offsets, known_detectors

    assert DETECTOR in known_detectors()
    offsets = detector_offsets(DETECTOR)
    m = mujoco.MjModel.from_xml_path(str(Path(scenario("push", 20).scene_dir) / "scene.xml"))
    before = m.site_pos.copy()
    moved = apply_detector_sites(m, DETECTOR)
    assert moved == sum(bool(np.any(v)) for v in offsets.values()) > 0
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "kp_lhip")
    from anchorhoi_sim.keypoints.detector_sites import noise_weights

    w = noise_weights(DETECTOR, keypoint_names("BODY25"))
    assert ((w > 0) & (w <= 1)).all() and w.min() < 1       # noisier keypoints than the projected ones weigh less
    assert np.linalg.norm(m.site_pos[sid] - before[sid]) == pytest.approx(np.linalg.norm(offsets["lhip"]), rel=0.2)


# -- the command ------------------------------------------------------------------------------------
def test_unreadable_video_is_one_line_exit_2_nothing_written(tmp_path, capsys):
    pytest.importorskip("mediapipe")
    import cv2

    fake = tmp_path / "clip.mp4"
    fake.write_text("not a video")
    empty = tmp_path / "no_frames.mp4"                  # a container with no frame in it
    cv2.VideoWriter(str(empty), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48)).release()
    for video in (fake, empty, tmp_path / "missing.mp4"):
        out = tmp_path / "kp"
        assert main(["keypoints", str(video), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and str(video) in err
        assert not out.exists() and not any(p.name.startswith(".kp") for p in tmp_path.iterdir())


def test_without_mediapipe_the_error_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"")
    assert main(["keypoints", str(video), "--out", str(tmp_path / "kp")]) == 2
    err = capsys.readouterr().err
    assert "anchorhoi-sim[video]" in err and err.count("\n") == 1
    assert not (tmp_path / "kp").exists()


def _write_video(path: Path, frames: list[np.ndarray], fps: float = 30.0) -> Path:
    import cv2

    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for f in frames:
        vw.write(f)
    vw.release()
    return path


def test_video_without_a_person_is_an_error(tmp_path, capsys):
    pytest.importorskip("mediapipe")
    video = _write_video(tmp_path / "empty_room.mp4", [np.full((240, 320, 3), 90, np.uint8)] * 5)
    out = tmp_path / "kp"
    assert main(["keypoints", str(video), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no person found on any of its 5 frames" in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.slow
def test_detection_on_a_rendered_clip(scenario, tmp_path, monkeypatch):
    """MediaPipe finds the rendered mannequin on (nearly) every frame near the truth; a person lost on some
    frames (blank frames spliced in) gives zero-confidence frames, not an error; track reads the result."""
    pytest.importorskip("mediapipe")
    import cv2

    from anchorhoi_sim.bench.video import pck, projected_sites, render_clip
    from anchorhoi_sim.keypoints.detector_sites import adapt_to_detector

    sc = scenario("push", 20)
    render_clip(sc.model, sc.qpos[:12], tmp_path / "r.mp4", width=640, height=360)
    cap = cv2.VideoCapture(str(tmp_path / "r.mp4"))
    frames = []
    while (ok := cap.read())[0]:
        frames.append(ok[1])
    frames[9] = np.zeros_like(frames[9])                       # the person is lost on one frame
    video = _write_video(tmp_path / "push.mp4", frames)
    monkeypatch.chdir(tmp_path)
    assert main(["keypoints", "push.mp4", "--out", "kp", "--format", "body25", "--hands"]) == 0
    seq = read_openpose_dir(tmp_path / "kp", width=640, height=360)
    found = (seq.conf > 0).any(axis=1)
    assert seq.num_frames == 12 and seq.format == "BODY25" and not found[9]
    assert found.sum() >= 10
    truth = projected_sites(sc.model, sc.qpos[:12], sc.camera, "BODY25") / 2.0 - 0.25   # half-size render
    assert pck(seq.xy[found], seq.conf[found], truth[found], type("C", (), {"width": 640, "height": 360}),
               threshold_px=10.0) >= 50.0
    meta = json.loads((tmp_path / "kp" / "anchorhoi_sim.json").read_text())
    assert meta["detector"] == DETECTOR and meta["frames"] == 12 and meta["hands"] is True
    twist = meta["torso_twist_deg"]                           # the 3D torso twist per frame, null where nobody
    assert len(twist) == 12 and twist[9] is None and all(isinstance(v, float) for v in twist[:9])
    assert video.is_file()
    m = mujoco.MjModel.from_xml_path(str(Path(sc.scene_dir) / "scene.xml"))
    seq2, notes = adapt_to_detector(m, tmp_path / "kp", seq)
    assert seq2.num_frames == 12 and any("keypoint consistency" in n for n in notes)
    assert (seq2.conf <= seq.conf).all() and not (seq2.conf[9] > 0).any()


@pytest.mark.slow
def test_static_check_drops_a_detector_run_that_starts_wrong(scenario, tmp_path):
    """The static frame's detection against the static HOI's projection: a right one is kept whole; a run
    that starts half a body off is dropped up to the frame where the detector lost the person; a wrong run
    covering most of the clip keeps all but the static frame. (slow lane: shares the push scenario.)"""
    from anchorhoi_sim.bench.video import projected_sites
    from anchorhoi_sim.keypoints.detector_sites import apply_detector_sites
    from anchorhoi_sim.keypoints.static_check import check_static_frame

    sc = scenario("push", 20)
    m = mujoco.MjModel.from_xml_path(str(Path(sc.scene_dir) / "scene.xml"))
    apply_detector_sites(m, DETECTOR)
    xy = projected_sites(m, sc.qpos, sc.camera)
    names = keypoint_names("COCO18")
    T = len(xy)

    def seq_of(xy, conf):
        return KeypointSequence("COCO18", names, xy, conf, tuple(f"f{t}" for t in range(T)))

    good = check_static_frame(seq_of(xy + 4.0, np.full((T, len(names)), 0.9)), m, sc.camera)
    assert good.error < 0.05 and good.frames is None and good.dropped == 0 and good.note() is None
    size = float(np.ptp(xy[0], axis=0).max())
    bad, conf = xy.copy(), np.full((T, len(names)), 0.9)
    bad[:6] += (0.45 * size, 0.0)                   # the detector starts on the wrong pose ...
    conf[6] = 0.0                                   # ... until it loses the person and searches afresh
    res = check_static_frame(seq_of(bad, conf), m, sc.camera)
    assert res.frames == (0, 5) and res.dropped == 6 * len(names) and res.error > 0.4
    assert not (res.seq.conf[:7] > 0).any() and np.array_equal(res.seq.conf[7:], conf[7:])
    assert "frames 0..5" in res.note()
    conf[6] = 0.9                                   # no gap: the run is the whole clip
    long = check_static_frame(seq_of(bad, conf), m, sc.camera)
    assert long.kept_long_run and long.dropped == len(names) and (long.seq.conf[1:] > 0).all()
    assert not (long.seq.conf[0] > 0).any()
    from anchorhoi_sim.keypoints.detector_sites import adapt_to_detector   # what track does with a detector's keypoints
    from anchorhoi_sim.keypoints.openpose import write_openpose_dir

    conf[6] = 0.0
    write_openpose_dir(seq_of(bad, conf), tmp_path / "kp")
    (tmp_path / "kp" / "anchorhoi_sim.json").write_text(json.dumps({"detector": DETECTOR}))
    fresh = mujoco.MjModel.from_xml_path(str(Path(sc.scene_dir) / "scene.xml"))
    seq2, notes = adapt_to_detector(fresh, tmp_path / "kp", seq_of(bad, conf), sc.camera)
    assert not (seq2.conf[:7] > 0).any() and any("frames 0..5" in n for n in notes)


def test_twist_check_drops_the_arms_where_the_detectors_3d_torso_turns_too_far():
    from anchorhoi_sim.keypoints.detect import torso_twist
    from anchorhoi_sim.keypoints.twist_check import ARM_POINTS, check_twist, twist_from_metadata

    world = np.zeros((33, 3))
    for side, x in (("left", 0.18), ("right", -0.18)):        # hips along x; shoulders turned 60 degrees about y
        world[MEDIAPIPE_POSE.index(f"{side}_hip"), :] = (x * 0.6, 0.0, 0.0)
        world[MEDIAPIPE_POSE.index(f"{side}_shoulder"), :] = (x * np.cos(np.radians(60)), -0.5,
                                                             x * np.sin(np.radians(60)))
    assert torso_twist(world) == pytest.approx(60.0)
    seq = _walking_figure(20)
    twist = np.zeros(20)
    twist[[5, 6]] = (55.0, -70.0)
    twist[9] = np.nan                                           # no 3D on that frame: nothing to say
    res = check_twist(seq, twist)
    arms = [seq.names.index(n) for n in ARM_POINTS]
    legs = [k for k in range(len(seq.names)) if k not in arms]
    assert list(res.frames) == [5, 6] and res.dropped == 2 * len(arms)
    assert not (res.seq.conf[5:7][:, arms] > 0).any() and (res.seq.conf[5:7][:, legs] > 0).all()
    assert np.array_equal(np.delete(res.seq.conf, [5, 6], axis=0), np.delete(seq.conf, [5, 6], axis=0))
    assert "2 frame(s)" in res.note() and check_twist(seq, np.zeros(20)).note() is None
    meta = {"torso_twist_deg": [None if not np.isfinite(v) else float(v) for v in twist]}
    assert np.array_equal(np.isnan(twist_from_metadata(meta, 20)), np.isnan(twist))
    assert twist_from_metadata(meta, 21) is None and twist_from_metadata({}, 20) is None
    assert twist_from_metadata({"torso_twist_deg": ["x"] * 20}, 20) is None
