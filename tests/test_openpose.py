"""OpenPose JSON reading/writing, person tracking, robustness fuzzing, and the keypoint/site mapping."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.keypoints.mapping import (
    coco18_from_body25,
    keypoint_names,
    site_definitions,
    site_names,
    site_rest_position,
)
from anchorhoi_sim.keypoints.openpose import KeypointSequence, read_openpose_dir, write_openpose_dir

REAL_KEYPOINTS = Path("/work/shared/real/plasticbox_000/keypoints")
W, H = 640, 480


def person_json(xy: np.ndarray, conf: np.ndarray) -> dict[str, Any]:
    pose = np.concatenate([xy, conf[:, None]], 1).reshape(-1).tolist()
    return {"person_id": [-1], "pose_keypoints_2d": pose, "face_keypoints_2d": [],
            "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": []}


def write_frame(d: Path, stem: str, people: list[Any], **extra) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    p = d / f"{stem}_keypoints.json"
    p.write_text(json.dumps({"version": 1.3, "people": people, **extra}))
    return p


def random_pose(rng: np.random.Generator, K: int = 18, missing: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """OpenPose-like pose: 3-decimal pixels inside a W x H image; missing keypoints are 0, 0, 0."""
    xy = np.round(rng.uniform([10, 10], [W - 10, H - 10], size=(K, 2)), 3)
    conf = np.round(rng.uniform(0.05, 1.0, K), 3)
    miss = rng.random(K) < missing
    xy[miss] = 0.0
    conf[miss] = 0.0
    return xy, conf


# -- real data ------------------------------------------------------------------------------------
def _real() -> KeypointSequence:
    if not REAL_KEYPOINTS.is_dir():
        pytest.skip(f"{REAL_KEYPOINTS} not present")
    return read_openpose_dir(REAL_KEYPOINTS, width=1280, height=720)


def test_real_sequence() -> None:
    seq = _real()
    assert seq.format == "COCO18" and seq.names == keypoint_names("COCO18")
    assert seq.num_frames == 144 and seq.xy.shape == (144, 18, 2) and seq.conf.shape == (144, 18)
    assert seq.frame_names[0] == "frame_000000000000" and seq.frame_names[-1] == "frame_000000000143"
    assert ((seq.conf >= 0) & (seq.conf <= 1)).all()
    assert (seq.xy[seq.conf == 0] == 0).all()
    assert seq.valid.mean() > 0.9
    first = json.loads((REAL_KEYPOINTS / "frame_000000000000_keypoints.json").read_text())
    raw = np.reshape(first["people"][0]["pose_keypoints_2d"], (-1, 3))
    np.testing.assert_array_equal(seq.xy[0], raw[:, :2])
    np.testing.assert_array_equal(seq.conf[0], raw[:, 2])


def test_real_round_trip(tmp_path: Path) -> None:
    seq = _real()
    write_openpose_dir(seq, tmp_path / "out")
    back = read_openpose_dir(tmp_path / "out", width=1280, height=720)
    assert back.frame_names == seq.frame_names and back.format == seq.format
    np.testing.assert_array_equal(back.xy, seq.xy)
    np.testing.assert_array_equal(back.conf, seq.conf)


# -- writing --------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["COCO18", "BODY25"])
def test_write_read_round_trip_exact(tmp_path: Path, fmt: str) -> None:
    rng = np.random.default_rng(3)
    T, K = 12, len(keypoint_names(fmt))
    xy = rng.uniform(0, [W - 1, H - 1], size=(T, K, 2))  # full float64 precision
    conf = rng.uniform(0, 1, size=(T, K))
    conf[rng.random((T, K)) < 0.2] = 0.0
    conf[5] = 0.0  # an empty frame
    xy[conf == 0] = 0.0
    seq = KeypointSequence(fmt, keypoint_names(fmt), xy, conf, tuple(f"f_{t}" for t in range(T)), [])
    write_openpose_dir(seq, tmp_path)
    files = sorted(p.name for p in tmp_path.iterdir())
    assert len(files) == T and all(f.endswith("_keypoints.json") for f in files)
    empty = json.loads((tmp_path / "f_5_keypoints.json").read_text())
    assert empty == {"version": 1.3, "people": []}
    full = json.loads((tmp_path / "f_0_keypoints.json").read_text())
    person = full["people"][0]
    assert full["version"] == 1.3 and person["person_id"] == [-1]
    assert len(person["pose_keypoints_2d"]) == 3 * K
    for key in ("face_keypoints_2d", "hand_left_keypoints_2d", "hand_right_keypoints_2d"):
        assert person[key] == []
    back = read_openpose_dir(tmp_path, width=W, height=H)
    assert back.format == fmt and back.frame_names == seq.frame_names  # f_10 sorts after f_9
    np.testing.assert_array_equal(back.xy, xy)
    np.testing.assert_array_equal(back.conf, conf)
    assert any("f_5" in w and "nobody" in w for w in back.warnings)


def test_write_rejects_bad_sequences(tmp_path: Path) -> None:
    names = keypoint_names("COCO18")
    xy, conf = np.zeros((2, 18, 2)), np.ones((2, 18))
    with pytest.raises(ValueError):
        write_openpose_dir(KeypointSequence("COCO18", names, xy, conf, ("a", "a")), tmp_path)
    xy[0, 0] = np.nan
    with pytest.raises(ValueError):
        write_openpose_dir(KeypointSequence("COCO18", names, xy, conf, ("a", "b")), tmp_path)
    with pytest.raises(ValueError):
        KeypointSequence("COCO18", names, np.zeros((2, 17, 2)), conf, ("a", "b"))


# -- reading: paths, sorting, formats -------------------------------------------------------------
def test_natural_sort_and_single_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    poses = {}
    for n in (10, 2, 1, 100):
        poses[n] = random_pose(rng)
        write_frame(tmp_path, f"frame_{n}", [person_json(*poses[n])])
    (tmp_path / "notes.txt").write_text("ignored")
    seq = read_openpose_dir(tmp_path)
    # frame numbers are honoured, counted from the first (1): 100 frames, the 96 without a file dropped
    assert seq.num_frames == 100 and seq.first_number == 1
    assert [seq.frame_names[i] for i in (0, 1, 9, 99)] == ["frame_1", "frame_2", "frame_10", "frame_100"]
    np.testing.assert_array_equal(seq.xy[9], poses[10][0])
    assert not seq.conf[2:9].any() and not seq.conf[10:99].any()
    assert any("96 dropped frame(s)" in w for w in seq.warnings)
    one = read_openpose_dir(tmp_path / "frame_10_keypoints.json")
    assert one.frame_names == ("frame_10",) and one.num_frames == 1
    np.testing.assert_array_equal(one.conf[0], poses[10][1])


def test_whole_input_errors(tmp_path: Path) -> None:
    def err(path, **kw) -> str:
        with pytest.raises(InputError) as info:
            read_openpose_dir(path, **kw)
        msg = str(info.value)
        assert "\n" not in msg
        return msg

    assert "does not exist" in err(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    assert "empty" in err(tmp_path / "empty")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "a.json").write_text("{}")
    assert "no *_keypoints.json" in err(tmp_path / "other")
    # every file unparseable
    bad = tmp_path / "bad"
    bad.mkdir()
    for i in range(3):
        (bad / f"f{i}_keypoints.json").write_bytes(b"\x00\x01garbage")
    assert "f0_keypoints.json" in err(bad)
    # one truncated file among good ones -> InputError naming that file
    mixed = tmp_path / "mixed"
    rng = np.random.default_rng(5)
    for i in range(3):
        write_frame(mixed, f"f{i}", [person_json(*random_pose(rng))])
    (mixed / "f1_keypoints.json").write_text((mixed / "f1_keypoints.json").read_text()[:-7])
    msg = err(mixed)
    assert msg.startswith(str(mixed / "f1_keypoints.json")) and "JSON" in msg
    # not an OpenPose file at all
    notop = tmp_path / "notop"
    write_frame(notop, "a", [person_json(*random_pose(rng))])
    (notop / "b_keypoints.json").write_text(json.dumps({"frames": [1, 2, 3]}))
    assert "not an OpenPose keypoint file" in err(notop)
    # mixed 18 / 25 keypoint counts
    mix = tmp_path / "mix"
    write_frame(mix, "a", [person_json(*random_pose(rng, 18))])
    write_frame(mix, "b", [person_json(*random_pose(rng, 25))])
    assert "differs" in err(mix)
    # nobody anywhere: no format unless fmt= given
    nobody = tmp_path / "nobody"
    for i in range(2):
        write_frame(nobody, f"n{i}", [])
    assert "format" in err(nobody)
    seq = read_openpose_dir(nobody, fmt="BODY25")
    assert seq.conf.shape == (2, 25) and not seq.conf.any() and len(seq.warnings) == 2
    # fmt disagreeing with the data, unknown fmt, bad sizes
    assert "BODY25" in err(mix / "a_keypoints.json", fmt="BODY25")
    assert "unknown" in err(mix / "a_keypoints.json", fmt="COCO19")
    assert "width" in err(mix / "a_keypoints.json", width=640)
    assert "positive" in err(mix / "a_keypoints.json", width=0, height=480)


def test_partly_bad_values(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    xy, conf = random_pose(rng, missing=0.0)
    pose = person_json(xy, conf)["pose_keypoints_2d"]
    pose[0:3] = [float("nan"), 5.0, 0.5]      # NaN -> 0
    pose[3:6] = [10.0, 10.0, -0.3]            # negative conf -> 0
    pose[6:9] = [10.0, 10.0, 1.7]             # conf > 1 -> clipped to 1
    pose[9:12] = [700.0, 10.0, 0.9]           # outside 640 x 480 -> 0
    pose[12:15] = ["x", None, 0.9]            # wrong types -> 0
    pose[15:18] = [1e400, 10.0, 0.9]          # inf -> 0
    write_frame(tmp_path, "a", [{"pose_keypoints_2d": pose}])
    text = (tmp_path / "a_keypoints.json").read_text()
    assert "NaN" in text and "Infinity" in text
    seq = read_openpose_dir(tmp_path, width=W, height=H)
    np.testing.assert_array_equal(seq.conf[0, [0, 1, 3, 4, 5]], 0.0)
    np.testing.assert_array_equal(seq.xy[0, [0, 1, 3, 4, 5]], 0.0)
    assert seq.conf[0, 2] == 1.0 and tuple(seq.xy[0, 2]) == (10.0, 10.0)
    np.testing.assert_array_equal(seq.conf[0, 6:], conf[6:])
    joined = "\n".join(seq.warnings)
    for needle in ("NaN", "negative", "clipped", "outside"):
        assert needle in joined
    # without the image size, 700 px is plausible and kept
    seq2 = read_openpose_dir(tmp_path)
    assert seq2.conf[0, 3] == 0.9


# -- person tracking ------------------------------------------------------------------------------
def _two_people(T: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Two walkers, A on the left moving right and B on the right moving left (never crossing)."""
    base = rng.uniform([-40, -60], [40, 60], size=(18, 2))
    t = np.arange(T)[:, None, None]
    a = base + np.array([150.0, 240.0]) + t * np.array([2.0, 0.3])
    b = base[::-1] + np.array([470.0, 240.0]) - t * np.array([2.0, -0.3])
    return np.round(a, 3), np.round(b, 3)


def test_multi_person_tracking_is_consistent(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    T = 40
    a, b = _two_people(T, rng)
    ca = np.full((T, 18), 0.9)
    cb = np.full((T, 18), 0.6)
    ca[0] = 0.95  # A is the most confident in the first frame ...
    cb[1:] = 0.99  # ... but B is more confident afterwards: tracking must not switch.
    ca[10, :9] = 0.0  # A half occluded in frame 10
    swaps = rng.random(T) < 0.5
    swaps[:2] = [False, True]
    for t in range(T):
        pa, pb = person_json(a[t] * (ca[t] > 0)[:, None], ca[t]), person_json(b[t], cb[t])
        people = [pb, pa] if swaps[t] else [pa, pb]
        if t == 20:
            people = []  # nobody
        if t == 30:
            people = [pb]  # only the other person: the gate must reject B, not switch to it
        write_frame(tmp_path, f"frame_{t:04d}", people)
    seq = read_openpose_dir(tmp_path, width=W, height=H)
    for t in range(T):
        if t == 20:
            assert not seq.conf[t].any()
        elif t == 30:
            assert not seq.conf[t].any()
        else:
            ok = ca[t] > 0
            np.testing.assert_array_equal(seq.xy[t][ok], a[t][ok], err_msg=f"frame {t}")
            np.testing.assert_array_equal(seq.conf[t], ca[t])
    assert any("frame_0030" in w and "tracked person not found" in w for w in seq.warnings)
    assert any("frame_0020" in w and "nobody" in w for w in seq.warnings)
    assert any("2 people; tracking person 1" in w for w in seq.warnings)
    # person= overrides: index 1 in every file
    forced = read_openpose_dir(tmp_path, width=W, height=H, person=1)
    for t in (0, 1, 5):
        expect = a[t] if swaps[t] else b[t]
        ok = (ca[t] > 0) if swaps[t] else np.ones(18, bool)
        np.testing.assert_array_equal(forced.xy[t][ok], expect[ok])
    assert not forced.conf[30].any()
    assert any("frame_0030" in w and "person 1 not present" in w for w in forced.warnings)


def test_tracking_many_people_random_order(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    T, P = 25, 4
    base = rng.uniform([-30, -100], [30, 100], size=(P, 18, 2))
    centres = np.array([[80.0, 240.0], [240.0, 240.0], [400.0, 240.0], [560.0, 240.0]])
    conf = np.array([0.7, 0.99, 0.8, 0.6])  # person 1 is the most confident in frame 0
    for t in range(T):
        order = rng.permutation(P)
        drift = rng.normal(0, 2.0, size=(P, 1, 2))
        people = [person_json(np.round(base[i] + centres[i] + drift[i], 3), np.full(18, conf[i] if t == 0 else
                                                                                    rng.uniform(0.3, 1)))
                  for i in order]
        write_frame(tmp_path, f"{t}", people)
    seq = read_openpose_dir(tmp_path, width=W, height=H)
    mean_x = seq.xy[..., 0].mean(1)
    assert np.all(np.abs(mean_x - (centres[1, 0] + base[1, :, 0].mean())) < 10)


# -- fuzzing --------------------------------------------------------------------------------------
FUZZ_CASES = 1200
_KINDS = (
    "clean", "nan", "inf", "huge_xy", "huge_int", "clip_conf", "negative_conf", "out_of_image",
    "value_types", "nested_values", "pose_length", "pose_body25", "pose_type", "person_type",
    "missing_pose", "missing_people", "people_type", "top_type", "empty_people", "random_bytes",
    "truncated", "deep_nesting", "garbage_json", "extra_garbage_person", "all_empty", "single_file",
    "random_json_person",
)


_NO_DOC = object()


def _garbage(rng: np.random.Generator, depth: int = 0) -> Any:
    r = rng.integers(0, 9 if depth < 4 else 6)
    if r == 0:
        return None
    if r == 1:
        return bool(rng.integers(2))
    if r == 2:
        return float(rng.normal() * 10 ** rng.integers(0, 300))
    if r == 3:
        return int(rng.integers(-1 << 62, 1 << 62)) * 10 ** int(rng.integers(0, 30))
    if r == 4:
        return "".join(chr(int(c)) for c in rng.integers(32, 0x3000, size=rng.integers(0, 8)))
    if r == 5:
        return float(["nan", "inf", "-inf"][rng.integers(3)])
    if r in (6, 7):
        return [_garbage(rng, depth + 1) for _ in range(rng.integers(0, 6))]
    return {str(_garbage(rng, 9))[:8]: _garbage(rng, depth + 1) for _ in range(rng.integers(0, 4))}


def _make_case(rng: np.random.Generator, kind: str, d: Path) -> tuple[Path, str, np.ndarray | None]:
    """Write a 3-frame case into ``d``; frame 1 is mutated according to ``kind``.

    Returns (path to read, expected outcome in {"error", "degraded", "clean", "any"}, expected
    zero-confidence mask of frame 1 for value-level mutations (None otherwise)).
    """
    poses = [random_pose(rng) for _ in range(3)]
    people = [[person_json(*p)] for p in poses]
    files = [f"f{i}" for i in range(3)]
    mask = None
    expect = "clean"
    raw: bytes | None = None
    doc: Any = _NO_DOC
    pose = people[1][0]["pose_keypoints_2d"]
    xy1, c1 = poses[1]
    live = np.flatnonzero(c1 > 0)
    pick = rng.choice(live, size=int(rng.integers(1, min(5, len(live)) + 1)), replace=False)
    mask = np.zeros(18, bool)

    def set_values(fn):
        for k in pick:
            fn(k)
        mask[pick] = True

    if kind == "clean":
        mask = None
    elif kind == "nan":
        set_values(lambda k: pose.__setitem__(3 * k + int(rng.integers(3)), float("nan")))
        expect = "degraded"
    elif kind == "inf":
        set_values(lambda k: pose.__setitem__(3 * k + int(rng.integers(3)), float(rng.choice([-1, 1])) * math.inf))
        expect = "degraded"
    elif kind == "huge_xy":
        set_values(lambda k: pose.__setitem__(3 * k + int(rng.integers(2)), float(rng.choice([1e300, -1e12, 1e7]))))
        expect = "degraded"
    elif kind == "huge_int":
        set_values(lambda k: pose.__setitem__(3 * k + int(rng.integers(2)), 10 ** int(rng.integers(20, 400))))
        expect = "degraded"
    elif kind == "negative_conf":
        set_values(lambda k: pose.__setitem__(3 * k + 2, -float(rng.uniform(1e-6, 1e6))))
        expect = "degraded"
    elif kind == "out_of_image":
        set_values(lambda k: pose.__setitem__(3 * k + int(rng.integers(2)),
                                              float(rng.choice([-3.0, W + 1.0, H + 50.0, 1e5]))))
        # y = W + 1 or H + 50 is outside; x = H + 50 = 530 is inside -> exclude ambiguous values
        for k in pick:
            x, y = pose[3 * k], pose[3 * k + 1]
            if -0.5 <= x <= W - 0.5 and -0.5 <= y <= H - 0.5:
                pose[3 * k] = W + 1.0
        expect = "degraded"
    elif kind == "clip_conf":
        for k in pick:
            pose[3 * k + 2] = float(rng.uniform(1.0001, 1e9))
        mask = np.zeros(18, bool)
        expect = "clean"  # conf clipped to 1, nothing lost
    elif kind == "value_types":
        set_values(lambda k: pose.__setitem__(3 * k + int(rng.integers(3)),
                                              [None, True, "1.0", {}, [], [1.0]][int(rng.integers(6))]))
        expect = "degraded"
    elif kind == "nested_values":
        def nest(k):
            v: Any = 1.0
            for _ in range(int(rng.integers(1, 6))):
                v = [v]
            pose[3 * k + int(rng.integers(3))] = v
        set_values(nest)
        expect = "degraded"
    elif kind == "pose_length":
        n = int(rng.choice([0, 1, 17, 19, 25, 51, 53, 57, 60, 74, 76]))  # values, or 17/19 keypoints
        n = n * 3 if n in (17, 19) and rng.random() < 0.5 else n
        people[1][0]["pose_keypoints_2d"] = (pose * 3)[:n]
        mask = np.ones(18, bool)
        expect = "degraded"
    elif kind == "pose_body25":
        people[1][0]["pose_keypoints_2d"] = person_json(*random_pose(rng, 25))["pose_keypoints_2d"]
        mask = None
        expect = "error"  # mixed 18/25 across frames
    elif kind == "pose_type":
        people[1][0]["pose_keypoints_2d"] = [None, "abc", 3.5, {"a": 1}, True][int(rng.integers(5))]
        mask = np.ones(18, bool)
        expect = "degraded"
    elif kind == "person_type":
        people[1] = [[1, 2, 3], "person", 7, None, True][int(rng.integers(5))]
        people[1] = [people[1]]
        mask = np.ones(18, bool)
        expect = "degraded"
    elif kind == "missing_pose":
        del people[1][0]["pose_keypoints_2d"]
        mask = np.ones(18, bool)
        expect = "degraded"
    elif kind == "missing_people":
        doc = {"version": 1.3}
        mask, expect = None, "error"
    elif kind == "people_type":
        doc = {"version": 1.3, "people": [{"a": 1}, "x", 5, None, True][int(rng.integers(5))]}
        mask, expect = None, "error"
    elif kind == "top_type":
        doc = [[], "people", 3, None, [people[1]]][int(rng.integers(5))]
        mask, expect = None, "error"
    elif kind == "empty_people":
        people[1] = []
        mask = np.ones(18, bool)
        expect = "degraded"
    elif kind == "random_bytes":
        raw = rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
        mask, expect = None, "error"
    elif kind == "truncated":
        text = json.dumps({"version": 1.3, "people": people[1]})
        raw = text[: int(rng.integers(0, len(text)))].encode()
        mask, expect = None, "error"
    elif kind == "deep_nesting":
        depth = int(rng.integers(50_000, 200_000))
        raw = (b"[" * depth) + (b"]" * depth if rng.random() < 0.5 else b"")
        mask, expect = None, "error"
    elif kind == "garbage_json":
        doc = _garbage(rng)
        if isinstance(doc, dict) and isinstance(doc.get("people"), list):  # pragma: no cover - unlikely
            expect = "any"
        else:
            expect = "error"
        mask = None
    elif kind == "extra_garbage_person":
        people[1].insert(int(rng.integers(2)), _garbage(rng))
        mask = None
        expect = "any"  # garbage may even look like a person; must never crash
    elif kind == "random_json_person":
        people[1] = [{"pose_keypoints_2d": [_garbage(rng) for _ in range(54)]}]
        mask = None
        expect = "any"
    elif kind == "all_empty":
        people = [[], [], []]
        mask, expect = None, "error"
    elif kind == "single_file":
        files = ["only"]
        people = [people[1]]
        mask = None
    else:  # pragma: no cover
        raise AssertionError(kind)

    d.mkdir(parents=True)
    for i, stem in enumerate(files):
        p = d / f"{stem}_keypoints.json"
        if i == 1 and raw is not None:
            p.write_bytes(raw)
        elif i == 1 and doc is not _NO_DOC:
            p.write_text(json.dumps(doc))
        else:
            p.write_text(json.dumps({"version": 1.3, "people": people[i]}))
    target = d / "only_keypoints.json" if kind == "single_file" else d
    return target, expect, (mask if expect == "degraded" else None)


def run_fuzz(root: Path, n: int = FUZZ_CASES, seed: int = 12345) -> dict[str, int]:
    """Run ``n`` fuzz cases; returns outcome counts. Asserts the reading contract on each case."""
    rng = np.random.default_rng(seed)
    counts = {"InputError": 0, "zero-conf": 0, "clean": 0}
    for i in range(n):
        kind = _KINDS[i % len(_KINDS)]
        case_rng = np.random.default_rng(rng.integers(1 << 63))
        path, expect, mask = _make_case(case_rng, kind, root / f"case{i:05d}")
        # the reference: frames as written, when clean
        try:
            seq = read_openpose_dir(path, width=W, height=H)
        except InputError as exc:
            msg = str(exc)
            assert "\n" not in msg and msg.startswith(str(path)), (kind, msg)
            assert expect in ("error", "any"), (i, kind, msg)
            counts["InputError"] += 1
            continue
        except Exception as exc:  # noqa: BLE001 - the contract under test
            raise AssertionError(f"case {i} ({kind}) raised {type(exc).__name__}: {exc}") from exc
        assert expect != "error", (i, kind, "expected InputError")
        assert np.isfinite(seq.xy).all() and np.isfinite(seq.conf).all()
        assert ((seq.conf >= 0) & (seq.conf <= 1)).all()
        assert (seq.xy[seq.conf == 0] == 0).all()
        lost = False
        if mask is not None:
            f1 = 0 if kind == "single_file" else 1
            assert (seq.conf[f1][mask] == 0).all(), (i, kind)
            assert seq.warnings, (i, kind)
            lost = bool(mask.any())
        if kind not in ("single_file",) and seq.num_frames == 3:
            # untouched frames are read back exactly
            for t in (0, 2):
                raw = json.loads((path / f"f{t}_keypoints.json").read_text())["people"][0]["pose_keypoints_2d"]
                raw = np.reshape(raw, (-1, 3))
                np.testing.assert_array_equal(seq.conf[t], raw[:, 2])
                np.testing.assert_array_equal(seq.xy[t], raw[:, :2])
        if expect == "clean":
            assert not any("zero confidence" in w for w in seq.warnings), (i, kind, seq.warnings)
        counts["zero-conf" if lost else "clean"] += 1
    return counts


def test_fuzz_never_crashes(tmp_path: Path) -> None:
    counts = run_fuzz(tmp_path)
    assert sum(counts.values()) == FUZZ_CASES >= 1000
    assert counts["InputError"] > 100 and counts["zero-conf"] > 300 and counts["clean"] > 50, counts


def test_clip_conf_is_one(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    xy, conf = random_pose(rng, missing=0.0)
    conf = conf.copy()
    data = person_json(xy, conf)
    data["pose_keypoints_2d"][2] = 3.5
    write_frame(tmp_path, "a", [data])
    seq = read_openpose_dir(tmp_path, width=W, height=H)
    assert seq.conf[0, 0] == 1.0 and any("clipped" in w for w in seq.warnings)


# -- mapping --------------------------------------------------------------------------------------
def test_mapping_tables() -> None:
    assert len(keypoint_names("COCO18")) == 18 and len(keypoint_names("body25")) == 25
    assert site_names("COCO18")[0] == "kp_nose"
    defs = site_definitions()
    assert set(keypoint_names("BODY25")) <= set(defs)
    for d in defs.values():
        assert d.offset.shape == (3,) and abs(sum(d.joints.values()) - 1.0) < 1e-9
    neck = defs["neck"]
    rest = {"left_shoulder": np.array([0.0, 0.2, 1.4]), "right_shoulder": np.array([0.0, -0.2, 1.4])}
    np.testing.assert_allclose(site_rest_position(neck, rest, 1.0), [0.0, 0.0, 1.4])
    nose = defs["nose"]
    np.testing.assert_allclose(site_rest_position(nose, {"head": np.zeros(3)}, 2.0), 2.0 * nose.offset)
    with pytest.raises(KeyError):
        site_rest_position(nose, {}, 1.0)
    with pytest.raises(ValueError):
        keypoint_names("COCO17")


def test_openpose_neck_and_midhip_are_midpoints_of_their_keypoints() -> None:
    from anchorhoi_sim.keypoints.mapping import blend_keypoints, keypoint_blends

    names = keypoint_names("BODY25")
    blends = {names[b.index]: sorted(names[k] for k in b.of) for b in keypoint_blends(names)}
    assert blends == {"neck": ["lshoulder", "rshoulder"], "midhip": ["lhip", "rhip"]}
    assert keypoint_blends(("nose", "neck", "rshoulder")) == ()      # a source missing: the site stands
    pts = np.random.default_rng(0).normal(size=(2, 25, 3))
    out = blend_keypoints(pts, keypoint_blends(names))
    n = names.index
    np.testing.assert_allclose(out[:, n("neck")], 0.5 * (pts[:, n("lshoulder")] + pts[:, n("rshoulder")]))
    untouched = [k for k in range(25) if names[k] not in blends]
    np.testing.assert_array_equal(out[:, untouched], pts[:, untouched])


def test_coco18_from_body25() -> None:
    rng = np.random.default_rng(10)
    T = 4
    xy = rng.uniform(0, 100, (T, 25, 2))
    conf = rng.uniform(0, 1, (T, 25))
    seq = KeypointSequence("BODY25", keypoint_names("BODY25"), xy, conf, tuple("abcd"), ["w"])
    coco = coco18_from_body25(seq)
    assert coco.format == "COCO18" and coco.names == keypoint_names("COCO18") and coco.xy.shape == (T, 18, 2)
    b25 = list(keypoint_names("BODY25"))
    for j, name in enumerate(coco.names):
        np.testing.assert_array_equal(coco.xy[:, j], xy[:, b25.index(name)])
        np.testing.assert_array_equal(coco.conf[:, j], conf[:, b25.index(name)])
    assert coco.warnings == ["w"] and coco.frame_names == seq.frame_names
    assert coco18_from_body25(coco).format == "COCO18"


def test_frame_numbers_with_a_gap_become_dropped_frames_as_masks_count_them(tmp_path: Path) -> None:
    """Frames 0-49 and 100-149 are 150 frames with 50 dropped, not 100 consecutive ones (object masks
    use the same numbers); two files of one frame number are refused, naming the file."""
    rng = np.random.default_rng(5)
    pose = random_pose(rng)
    for n in list(range(0, 50)) + list(range(100, 150)):
        write_frame(tmp_path, f"clip_{n:012d}", [person_json(*pose)])
    seq = read_openpose_dir(tmp_path)
    assert seq.num_frames == 150
    assert seq.conf[:50].any(axis=1).all() and not seq.conf[50:100].any() and seq.conf[100:].any(axis=1).all()
    assert seq.frame_names[100] == "clip_000000000100"
    assert any("50..99" in w and "50 dropped frame(s)" in w for w in seq.warnings)
    write_frame(tmp_path, "other_000000000007", [person_json(*pose)])
    with pytest.raises(InputError, match="other_000000000007_keypoints.json.*frame number 7"):
        read_openpose_dir(tmp_path)
