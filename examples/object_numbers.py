"""Numbers for the object pipeline: analytic box, concave chair, and (when present) the real box scan.

    python examples/object_numbers.py [path/to/scan.obj]

The scan defaults to ``../shared/real/plasticbox_000/object.obj`` relative to the repository root.
The first scan build uses a fresh, empty cache directory; the second build reuses it (repaired mesh and
hulls come from the cache). Acceptance on the 2-core reference machine: first build < 60 s, cached
build < 5 s.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import manifold3d
import numpy as np
import trimesh

from anchorhoi_sim.objects import load_object

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SCAN = REPO / ".." / "shared" / "real" / "plasticbox_000" / "object.obj"


def _write_obj(path: Path, mesh: trimesh.Trimesh) -> Path:
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in np.asarray(mesh.vertices)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(mesh.faces)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _chair() -> trimesh.Trimesh:
    def box(size, center):
        return manifold3d.Manifold.cube(size, center=True).translate(center)

    parts = [box((0.45, 0.45, 0.05), (0, 0, 0.45)), box((0.45, 0.05, 0.5), (0, 0.2, 0.725))]
    parts += [box((0.05, 0.05, 0.45), (sx, sy, 0.2125)) for sx in (-0.2, 0.2) for sy in (-0.2, 0.2)]
    m = manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add).to_mesh()
    return trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts), process=False)


def union_volume(hulls: list[trimesh.Trimesh]) -> float:
    """Volume (m^3) of the union of convex hulls, by manifold3d."""
    mans = [manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(h.vertices, dtype=np.float32),
                                                tri_verts=np.asarray(h.faces, dtype=np.uint32))) for h in hulls]
    return manifold3d.Manifold.batch_boolean(mans, manifold3d.OpType.Add).volume()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scan", nargs="?", default=str(DEFAULT_SCAN), help="real scan mesh (default: %(default)s)")
    args = parser.parse_args(argv)
    rows: list[tuple[str, str]] = []

    with tempfile.TemporaryDirectory(prefix="anchorhoi_objects_") as tmp:
        tmpdir = Path(tmp)
        # --- analytic box
        a, b, c = 0.4, 0.3, 0.2
        box = load_object(_write_obj(tmpdir / "box.obj", trimesh.creation.box((a, b, c))), cache_dir=tmpdir / "c0")
        m = 500.0 * a * b * c
        ref = np.array([m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b)]) / 12.0
        rows.append(("box 0.4x0.3x0.2 m @ 500 kg/m^3: mass error", f"{100 * abs(box.mass - m) / m:.4f} %"))
        rows.append(("box: inertia error (max over Ixx, Iyy, Izz)",
                     f"{100 * np.max(np.abs(np.diag(box.inertia) - ref) / ref):.4f} %"))
        rows.append(("box: hull count", str(len(box.hulls))))

        # --- concave chair
        chair_mesh = _chair()
        chair = load_object(_write_obj(tmpdir / "chair.obj", chair_mesh), cache_dir=tmpdir / "c1")
        vol = chair.mesh.volume
        rows.append(("chair: hull count", str(len(chair.hulls))))
        rows.append(("chair: hull vertices (max)", str(max(len(h.vertices) for h in chair.hulls))))
        rows.append(("chair: union-of-hulls volume error", f"{100 * (union_volume(chair.hulls) - vol) / vol:+.2f} %"))
        rows.append(("chair: build time", f"{chair.source['timings']['total']:.2f} s"))

        # --- real scan
        scan = Path(args.scan)
        if scan.is_file():
            cache = tmpdir / "scan-cache"
            t0 = time.perf_counter()
            first = load_object(scan, cache_dir=cache)
            t_first = time.perf_counter() - t0
            t0 = time.perf_counter()
            second = load_object(scan, cache_dir=cache)
            t_second = time.perf_counter() - t0
            vol = first.mesh.volume
            same = all(np.array_equal(h1.vertices, h2.vertices) for h1, h2 in zip(first.hulls, second.hulls))
            tm = first.source["timings"]
            rows += [
                ("scan: input faces", str(first.source["input_faces"])),
                ("scan: repair method", first.source["repair_method"]),
                ("scan: watertight faces / volume", f"{first.source['watertight_faces']} / {vol * 1e3:.3f} L"),
                ("scan: mass @ 500 kg/m^3", f"{first.mass:.3f} kg"),
                ("scan: hull count", str(len(first.hulls))),
                ("scan: union-of-hulls volume error", f"{100 * (union_volume(first.hulls) - vol) / vol:+.1f} %"),
                ("scan: visual faces", str(len(first.visual.faces))),
                ("scan: first build", f"{t_first:.2f} s  (load {tm['load']:.2f}, repair {tm['repair']:.2f}, "
                                      f"decompose {tm['decompose']:.2f}, visual {tm['visual']:.2f})"),
                ("scan: second (cached) build", f"{t_second:.2f} s  (repair from cache: "
                                                f"{second.source['repair_from_cache']}, hulls from cache: "
                                                f"{second.source['hulls_from_cache']}, identical hulls: {same})"),
            ]
        else:
            rows.append(("scan", f"skipped: {scan} not found"))

    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:<{width}}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
