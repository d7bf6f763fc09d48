"""Packaging: the import works without pyvista, and the dependency pins are what we promise."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from importlib import metadata


def _run(code: str, extra_path: str = "") -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": extra_path}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, env=env)


def test_import_without_pyvista():
    out = _run("import sys; sys.modules['pyvista'] = None\n"
               "import anchorhoi_sim, anchorhoi_sim.objects, anchorhoi_sim.model.scene, anchorhoi_sim.cli\n"
               "from anchorhoi_sim._compat import import_pytetwild; import_pytetwild(); print('ok')")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_newer_pytetwild_that_imports_pyvista_still_imports(tmp_path):
    """pytetwild 0.3-0.4.2 import pyvista at import time without declaring it."""
    pkg = tmp_path / "pytetwild"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent("""
        import pyvista as pv   # what 0.3-0.4.2 do
        def tetrahedralize(v, f, **kw):
            return "tets"
    """))
    out = _run("import sys; sys.modules['pyvista'] = None\n"
               "from anchorhoi_sim._compat import import_pytetwild\n"
               "m = import_pytetwild(); assert m.tetrahedralize(0, 0) == 'tets'\n"
               "assert sys.modules.get('pyvista') is None, 'the placeholder must not leak'\n"
               "print('ok')", extra_path=str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


def test_declared_dependencies():
    reqs = metadata.requires("anchorhoi-sim") or []
    names = {r.split(";")[0].strip() for r in reqs}
    assert "pytetwild==0.2.3" in names
    for dep in ("mujoco>=4.0", "trimesh", "manifold3d", "opencv-contrib-python-headless", "warp-lang"):
        assert any(n.startswith(dep.split(">=")[0]) for n in names), dep


def test_tetrahedralize_leaves_no_scratch_files(tmp_path, monkeypatch):
    import trimesh

    from anchorhoi_sim._compat import tetrahedralize

    monkeypatch.chdir(tmp_path)
    sphere = trimesh.creation.icosphere(1)
    verts, tets = tetrahedralize(sphere.vertices, sphere.faces, edge_length_fac=0.3)
    assert len(verts) > 0 and tets.shape[1] == 4
    assert list(tmp_path.iterdir()) == []


def test_cli_runs_single_threaded_blas_unless_the_user_chose():
    code = "import os, anchorhoi_sim.cli, numpy; print(os.environ['OMP_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"
    out = subprocess.run([sys.executable, "-c", code], env={**env, "OMP_NUM_THREADS": "2"}, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "2"
