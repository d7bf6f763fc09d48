"""Tests for the object pipeline (anchorhoi_sim.objects): small meshes, hull cache in tmp_path."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import manifold3d
import numpy as np
import pytest
import trimesh

from anchorhoi_sim.errors import InputError
from anchorhoi_sim.objects import ObjectAsset, load_object, mass_properties, read_mesh, repair_mesh, visual_mesh
from anchorhoi_sim.objects.decompose import _hull, _merge_to, limit_vertices

REPO = Path(__file__).resolve().parents[1]
REAL_SCAN = REPO.parent / "shared" / "real" / "plasticbox_000" / "object.obj"


# ------------------------------------------------------------------------------------------ helpers
def box_manifold(size, center) -> manifold3d.Manifold:
    return manifold3d.Manifold.cube(size, center=True).translate(center)


def chair_mesh() -> trimesh.Trimesh:
    """Seat, back and four legs (m), unioned by manifold3d: a concave, watertight chair."""
    parts = [box_manifold((0.45, 0.45, 0.05), (0, 0, 0.45)), box_manifold((0.45, 0.05, 0.5), (0, 0.2, 0.725))]
    for sx in (-0.2, 0.2):
        for sy in (-0.2, 0.2):
            parts.append(box_manifold((0.05, 0.05, 0.45), (sx, sy, 0.2125)))
    mesh = manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add).to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), process=False)


def union_volume(hulls: list[trimesh.Trimesh]) -> float:
    mans = []
    for h in hulls:
        m = manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(h.vertices, dtype=np.float32),
                                                tri_verts=np.asarray(h.faces, dtype=np.uint32)))
        assert m.status() == manifold3d.Error.NoError
        mans.append(m)
    return manifold3d.Manifold.batch_boolean(mans, manifold3d.OpType.Add).volume()


def write_obj(path: Path, vertices, faces) -> Path:
    """OBJ writer that keeps every vertex and face exactly as given (no merging)."""
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in np.asarray(vertices, dtype=float)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces, dtype=int)]
    path.write_text("\n".join(lines) + "\n")
    return path


def assert_one_line(err: InputError, path: Path) -> None:
    text = str(err)
    assert "\n" not in text
    assert text.startswith(f"{path}: ")


@pytest.fixture()
def box_file(tmp_path: Path) -> Path:
    mesh = trimesh.creation.box((0.4, 0.3, 0.2))
    mesh.apply_translation((0.1, -0.2, 0.3))
    return write_obj(tmp_path / "box.obj", mesh.vertices, mesh.faces)


@pytest.fixture()
def chair_file(tmp_path: Path) -> Path:
    mesh = chair_mesh()
    return write_obj(tmp_path / "chair.obj", mesh.vertices, mesh.faces)


# ------------------------------------------------------------------------------------ mass properties
def test_box_mass_and_inertia_match_analytic(box_file: Path, tmp_path: Path) -> None:
    asset = load_object(box_file, cache_dir=tmp_path / "cache")
    a, b, c = 0.4, 0.3, 0.2
    m = 500.0 * a * b * c
    assert asset.mass == pytest.approx(12.0, rel=1e-2)
    assert asset.mass == pytest.approx(m, rel=1e-2)
    expected = np.diag([m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12])
    np.testing.assert_allclose(np.diag(asset.inertia), np.diag(expected), rtol=1e-2)
    assert np.abs(asset.inertia - np.diag(np.diag(asset.inertia))).max() < 1e-2 * np.diag(expected).min()
    np.testing.assert_allclose(asset.com, [0.1, -0.2, 0.3], atol=1e-6)  # object frame is the file's frame
    assert asset.mesh.is_watertight and asset.mesh.volume > 0
    assert len(asset.hulls) == 1 and asset.source["hull_method"] == "convex"
    assert asset.source["sha256"] and asset.source["scale"] == 1.0
    assert asset.name == "box"


def test_mass_and_density_overrides(box_file: Path, tmp_path: Path) -> None:
    heavy = load_object(box_file, mass=3.0, cache_dir=tmp_path)
    assert heavy.mass == pytest.approx(3.0)
    # inertia scales with mass at fixed shape
    ref = load_object(box_file, cache_dir=tmp_path)
    np.testing.assert_allclose(heavy.inertia, ref.inertia * 3.0 / ref.mass, rtol=1e-9, atol=1e-12)
    dense = load_object(box_file, density=1000.0, cache_dir=tmp_path)
    assert dense.mass == pytest.approx(24.0, rel=1e-2)
    with pytest.raises(InputError) as err:
        load_object(box_file, mass=1.0, density=100.0, cache_dir=tmp_path)
    assert_one_line(err.value, box_file)
    with pytest.raises(InputError):
        load_object(box_file, mass=-1.0, cache_dir=tmp_path)


def test_mass_properties_unit() -> None:
    mesh = trimesh.creation.box((0.4, 0.3, 0.2))
    props = mass_properties(mesh, density=500.0)
    assert props.volume == pytest.approx(0.024)
    assert props.density == 500.0
    with pytest.raises(ValueError):
        mass_properties(mesh, density=1.0, mass=1.0)


# ------------------------------------------------------------------------------------- decomposition
def test_chair_decomposes_into_tight_hulls(chair_file: Path, tmp_path: Path) -> None:
    max_hulls, max_verts = 16, 64
    asset = load_object(chair_file, max_hulls=max_hulls, max_hull_vertices=max_verts, cache_dir=tmp_path)
    assert asset.source["hull_method"] == "coacd"
    assert 3 <= len(asset.hulls) <= max_hulls
    assert all(len(h.vertices) <= max_verts for h in asset.hulls)
    assert all(h.is_watertight and h.volume > 0 for h in asset.hulls)
    vol = asset.mesh.volume
    assert vol == pytest.approx(chair_mesh().volume, rel=1e-6)
    assert abs(union_volume(asset.hulls) - vol) / vol < 0.15
    assert asset.source["hull_count"] == len(asset.hulls)


def test_hull_caps_are_enforced(chair_file: Path, tmp_path: Path) -> None:
    asset = load_object(chair_file, max_hulls=3, max_hull_vertices=8, cache_dir=tmp_path)
    assert 1 <= len(asset.hulls) <= 3
    assert all(4 <= len(h.vertices) <= 8 for h in asset.hulls)


def test_limit_vertices_and_merge() -> None:
    sphere = _hull(trimesh.creation.icosphere(3, radius=0.1).vertices)
    assert len(sphere.vertices) > 100
    small = limit_vertices(sphere, 20)
    assert 4 <= len(small.vertices) <= 20
    assert small.volume > 0.65 * sphere.volume and small.is_watertight  # 20-vertex optimum is ~75%
    cubes = []
    for x in range(5):
        cube = trimesh.creation.box((0.1, 0.1, 0.1))
        cube.apply_translation((0.12 * x, 0, 0))
        cubes.append(_hull(cube.vertices))
    merged = _merge_to(cubes, 2, 64)
    assert len(merged) == 2
    assert sum(h.volume for h in merged) >= 5 * 0.001 * 0.999


def test_convex_mesh_skips_coacd(box_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import coacd

    monkeypatch.setattr(coacd, "run_coacd", lambda *a, **k: pytest.fail("CoACD ran on a convex mesh"))
    asset = load_object(box_file, cache_dir=tmp_path)
    assert len(asset.hulls) == 1 and len(asset.hulls[0].vertices) == 8


# ------------------------------------------------------------------------------------------- cache
def test_hull_cache_hit_and_corruption(chair_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import coacd

    cache_dir = tmp_path / "hulls"
    first = load_object(chair_file, cache_dir=cache_dir)
    assert first.source["hulls_from_cache"] is False
    cache_file = Path(first.source["hull_cache"])
    assert cache_file.is_file() and cache_file.parent == cache_dir
    assert not list(cache_dir.glob("*.tmp"))  # atomic write left no temporary file

    real_run = coacd.run_coacd
    calls = []

    def counting_run(*args, **kwargs):
        calls.append(1)
        return real_run(*args, **kwargs)

    monkeypatch.setattr(coacd, "run_coacd", counting_run)
    second = load_object(chair_file, cache_dir=cache_dir)
    assert second.source["hulls_from_cache"] is True
    assert second.source["repair_from_cache"] is True
    assert not calls
    assert len(second.hulls) == len(first.hulls)
    for a, b in zip(first.hulls, second.hulls):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)

    cache_file.write_bytes(b"this is not an npz file")
    third = load_object(chair_file, cache_dir=cache_dir)
    assert third.source["hulls_from_cache"] is False
    assert len(calls) == 1
    for a, b in zip(first.hulls, third.hulls):  # CoACD is deterministic (fixed seed)
        np.testing.assert_allclose(a.vertices, b.vertices)
    fourth = load_object(chair_file, cache_dir=cache_dir)
    assert fourth.source["hulls_from_cache"] is True  # the corrupt file was replaced


def test_repaired_mesh_cache(tmp_path: Path) -> None:
    verts, faces, ideal = broken_sphere()
    path = write_obj(tmp_path / "broken.obj", verts, faces)
    cache_dir = tmp_path / "cache"
    first = load_object(path, cache_dir=cache_dir)
    assert first.source["repair_from_cache"] is False
    second = load_object(path, cache_dir=cache_dir)
    assert second.source["repair_from_cache"] is True
    assert second.source["repairs"] == first.source["repairs"]
    np.testing.assert_array_equal(second.mesh.vertices, first.mesh.vertices)
    np.testing.assert_array_equal(second.mesh.faces, first.mesh.faces)
    Path(second.source["repair_cache"]).write_bytes(b"PK\x03\x04 truncated zip")
    third = load_object(path, cache_dir=cache_dir)
    assert third.source["repair_from_cache"] is False
    assert third.mesh.volume == pytest.approx(first.mesh.volume)
    # a different scale is a different repaired mesh
    scaled = load_object(path, scale=2.0, cache_dir=cache_dir)
    assert scaled.source["repair_from_cache"] is False
    assert scaled.mesh.volume == pytest.approx(8 * first.mesh.volume, rel=1e-6)


def test_cache_key_depends_on_parameters(chair_file: Path, tmp_path: Path) -> None:
    a = load_object(chair_file, cache_dir=tmp_path, max_hulls=16)
    b = load_object(chair_file, cache_dir=tmp_path, max_hulls=4)
    assert a.source["hull_cache"] != b.source["hull_cache"]
    assert b.source["hulls_from_cache"] is False


def test_default_cache_dir_honours_xdg(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from anchorhoi_sim.objects import default_cache_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "anchorhoi_sim" / "hulls"


# ------------------------------------------------------------------------------------------ repair
def broken_sphere() -> tuple[np.ndarray, np.ndarray, float]:
    """A sphere as a triangle soup (every face has its own vertices), with holes, flipped faces,
    degenerate faces and duplicated faces. Returns vertices, faces and the intact volume (m^3)."""
    sphere = trimesh.creation.icosphere(3, radius=0.1)
    rng = np.random.default_rng(0)
    faces = np.array(sphere.faces)
    flip = rng.random(len(faces)) < 0.3
    faces[flip] = faces[flip][:, ::-1]
    faces = np.delete(faces, rng.choice(len(faces), 5, replace=False), axis=0)  # holes
    soup_v = sphere.vertices[faces].reshape(-1, 3)  # duplicate vertices everywhere
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    degenerate = np.array([[0, 0, 1], [5, 5, 5], [0, 1, 1]])
    duplicate = soup_f[:4]
    return soup_v, np.vstack([soup_f, degenerate, duplicate]), float(sphere.volume)


def test_broken_mesh_is_repaired(tmp_path: Path) -> None:
    verts, faces, ideal = broken_sphere()
    path = write_obj(tmp_path / "broken sphere.obj", verts, faces)
    assert not trimesh.Trimesh(verts, faces, process=False).is_watertight
    asset = load_object(path, cache_dir=tmp_path)
    assert asset.mesh.is_watertight and asset.mesh.is_winding_consistent
    assert asset.mesh.volume > 0
    assert asset.mesh.volume == pytest.approx(ideal, rel=0.02)
    repairs = " | ".join(asset.source["repairs"])
    for word in ("duplicate vertices", "degenerate", "duplicate faces", "holes"):
        assert word in repairs
    assert asset.name == "broken_sphere"
    assert asset.visual.faces.shape == (len(faces), 3)  # the visual keeps the original surface


def test_overlapping_and_nested_pieces_do_not_double_count() -> None:
    a = trimesh.creation.box((0.2, 0.2, 0.2))
    b = trimesh.creation.box((0.2, 0.2, 0.2))
    b.apply_translation((0.1, 0, 0))
    overlap = repair_mesh(trimesh.util.concatenate([a, b]), "overlap.obj")
    assert overlap.mesh.volume == pytest.approx(0.2 * 0.2 * 0.3, rel=1e-6)
    inner = trimesh.creation.box((0.1, 0.1, 0.1))
    for cavity in (inner, trimesh.Trimesh(inner.vertices, inner.faces[:, ::-1])):
        hollow = repair_mesh(trimesh.util.concatenate([a, cavity]), "hollow.obj")
        assert hollow.mesh.volume == pytest.approx(0.008 - 0.001, rel=1e-6)
        assert hollow.mesh.is_watertight


def test_to_manifold_refuses_open_and_non_manifold_meshes() -> None:
    """manifold3d < 4 returns an empty Manifold with a status, 4.x raises: either way the answer is None."""
    from anchorhoi_sim.objects.meshops import to_manifold

    cube = trimesh.creation.box((0.2, 0.2, 0.2))
    man = to_manifold(cube.vertices, cube.faces)
    assert man is not None and man.volume() == pytest.approx(0.008, rel=1e-9)
    fin_v = np.vstack([cube.vertices, [[0.5, 0.5, 0.5]]])   # a third face on one of the cube's edges
    fin_f = np.vstack([cube.faces, [[cube.faces[0][0], cube.faces[0][1], len(fin_v) - 1]]])
    assert to_manifold(fin_v, fin_f) is None
    assert to_manifold(cube.vertices, cube.faces[1:]) is None   # one face missing: open


def test_small_open_debris_is_dropped() -> None:
    body = trimesh.creation.box((0.2, 0.2, 0.2))
    speck = trimesh.Trimesh([[1.0, 1.0, 1.0], [1.01, 1.0, 1.0], [1.0, 1.01, 1.0]], [[0, 1, 2]])
    repaired = repair_mesh(trimesh.util.concatenate([body, speck]), "debris.obj")
    assert repaired.mesh.volume == pytest.approx(0.008, rel=1e-6)
    assert any("open fragments" in r for r in repaired.repairs)


def test_open_box_goes_through_pytetwild(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    cube = trimesh.creation.box((0.2, 0.2, 0.2)).subdivide()
    keep = cube.triangles_center[:, 2] < 0.099  # no lid: a hole far too big to fan-fill
    repaired = repair_mesh(trimesh.Trimesh(cube.vertices, cube.faces[keep], process=False), "open.obj")
    assert repaired.method == "pytetwild"
    assert repaired.mesh.is_watertight and repaired.mesh.volume > 0
    assert list(tmp_path.iterdir()) == []  # fTetWild's stray __tracked_surface.stl is not left behind


def test_double_sided_sheet_is_solidified() -> None:
    verts = [[0, 0, 0], [0.3, 0, 0], [0.3, 0.3, 0], [0, 0.3, 0]]
    faces = [[0, 1, 2], [0, 2, 3], [2, 1, 0], [3, 2, 0]]
    repaired = repair_mesh(trimesh.Trimesh(verts, faces, process=False), "sheet.obj")
    assert repaired.method == "solidify"
    mesh = repaired.mesh
    assert mesh.is_watertight and mesh.volume > 0
    thickness = np.ptp(mesh.vertices[:, 2])
    assert 1e-3 < thickness < 0.02
    assert any("pytetwild" in r for r in repaired.repairs)


def test_unrepairable_mesh_is_rejected(tmp_path: Path) -> None:
    # every face collapses: nothing is left to repair
    path = write_obj(tmp_path / "flat.obj", [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.1, 0.1, 0]],
                     [[0, 1, 2], [0, 0, 3]])
    with pytest.raises(InputError) as err:
        load_object(path, cache_dir=tmp_path)
    assert_one_line(err.value, path)


# ------------------------------------------------------------------------------------------- units
def test_millimetre_mesh_is_caught(tmp_path: Path) -> None:
    mesh = trimesh.creation.box((400.0, 300.0, 200.0))
    path = write_obj(tmp_path / "box_mm.obj", mesh.vertices, mesh.faces)
    with pytest.raises(InputError) as err:
        load_object(path, cache_dir=tmp_path)
    assert_one_line(err.value, path)
    assert "millimetres" in str(err.value) and "400 x 300 x 200" in str(err.value)
    assert "--scale 0.001" in str(err.value)
    asset = load_object(path, scale=0.001, cache_dir=tmp_path)
    assert asset.mass == pytest.approx(12.0, rel=1e-2)
    np.testing.assert_allclose(asset.mesh.extents, [0.4, 0.3, 0.2], rtol=1e-6)
    assert asset.source["scale"] == 0.001


def test_tiny_mesh_is_caught(tmp_path: Path) -> None:
    mesh = trimesh.creation.box((4e-4, 3e-4, 2e-4))
    path = write_obj(tmp_path / "speck.obj", mesh.vertices, mesh.faces)
    with pytest.raises(InputError) as err:
        load_object(path, cache_dir=tmp_path)
    assert_one_line(err.value, path)
    assert "1 mm" in str(err.value)


# ------------------------------------------------------------------------------------- bad files
def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.obj"
    with pytest.raises(InputError) as err:
        load_object(path)
    assert_one_line(err.value, path)
    assert "not found" in str(err.value)


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("empty.obj", b""),
        ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"),
        ("garbage.ply", b"\x00\x01\x02 definitely not a ply file \xff" * 20),
        ("garbage.glb", b"glTF but not really" * 10),
        ("garbage.stl", b"solid x\n facet normal 0 0\n endsolid\n"),
        ("nan.obj", b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"),
        ("inf.obj", b"v 0 0 0\nv inf 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n"),
        ("mesh.xyz", b"0 0 0\n"),
    ],
)
def test_bad_files_raise_input_error(tmp_path: Path, name: str, content: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputError) as err:
        load_object(path, cache_dir=tmp_path)
    assert_one_line(err.value, path)


def test_unreadable_file(tmp_path: Path) -> None:
    import os

    path = tmp_path / "locked.obj"
    path.write_text("v 0 0 0\n")
    path.chmod(0)
    try:
        if os.access(path, os.R_OK):  # running as root: permissions are not enforced
            pytest.skip("file permissions are not enforced for this user")
        with pytest.raises(InputError) as err:
            read_mesh(path)
        assert_one_line(err.value, path)
    finally:
        path.chmod(0o644)


def test_directory_is_not_a_mesh(tmp_path: Path) -> None:
    with pytest.raises(InputError):
        load_object(tmp_path)


# ------------------------------------------------------------------------------------ misc / API
def test_glb_scene_is_merged(tmp_path: Path) -> None:
    a = trimesh.creation.box((0.1, 0.1, 0.1))
    b = trimesh.creation.box((0.1, 0.1, 0.1))
    scene = trimesh.Scene()
    scene.add_geometry(a, node_name="a")
    scene.add_geometry(b, node_name="b", transform=trimesh.transformations.translation_matrix((0.3, 0, 0)))
    path = tmp_path / "two-boxes.glb"
    path.write_bytes(scene.export(file_type="glb"))
    asset = load_object(path, cache_dir=tmp_path)
    assert asset.name == "two_boxes"
    assert asset.mesh.volume == pytest.approx(0.002, rel=1e-4)
    assert asset.mesh.bounds[1, 0] == pytest.approx(0.35, abs=1e-6)  # node transforms applied
    assert len(asset.hulls) >= 2


def test_visual_mesh_is_decimated_when_huge(tmp_path: Path) -> None:
    sphere = trimesh.creation.icosphere(5, radius=0.1)  # 20480 faces
    visual, info = visual_mesh(sphere, max_faces=2000)
    assert info["decimated"] is True
    assert 500 < len(visual.faces) <= 2000
    np.testing.assert_allclose(visual.bounds, sphere.bounds, atol=0.01)
    same, info = visual_mesh(sphere, max_faces=30000)
    assert same is sphere and info["decimated"] is False
    path = write_obj(tmp_path / "ball.obj", sphere.vertices, sphere.faces)
    asset = load_object(path, max_visual_faces=5000, cache_dir=tmp_path)
    assert len(asset.visual.faces) <= 5000
    assert len(asset.hulls) == 1  # a sphere is convex


def test_asset_is_frozen_and_progress_goes_to_stderr(box_file: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("ANCHORHOI_PROGRESS", "1")  # bars are drawn on terminals only, unless forced
    asset = load_object(box_file, cache_dir=tmp_path, progress=True)
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "box.obj" in captured.err
    assert isinstance(asset, ObjectAsset)
    with pytest.raises(dataclasses.FrozenInstanceError):
        asset.mass = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        asset.com[0] = 1.0
    assert set(asset.source["timings"]) >= {"load", "repair", "decompose", "total"}


@pytest.mark.slow
@pytest.mark.skipif(not REAL_SCAN.is_file(), reason="real scan ../shared/real is not present")
def test_real_scan_is_made_watertight() -> None:
    """The 68k-face scan (double-sided, non-manifold) comes out watertight with plausible mass.

    The full build with CoACD is timed by examples/object_numbers.py; this checks repair only.
    """
    raw, _ = read_mesh(REAL_SCAN)
    repaired = repair_mesh(raw, REAL_SCAN)
    mesh = repaired.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    np.testing.assert_allclose(mesh.extents, raw.extents, atol=0.02)
    props = mass_properties(mesh, density=500.0)
    assert 0.5 < props.mass < 25.0  # a thin-walled box, not a solid block (0.055 m^3 hull)
    assert np.all(np.linalg.eigvalsh(props.inertia) > 0)
    visual, info = visual_mesh(raw, 20000)
    assert info["decimated"] and len(visual.faces) <= 20000
