"""Import-time guards for third-party packages.

pytetwild 0.3-0.4.2 imports ``pyvista`` at import time without declaring it as a dependency. We pin
0.2.3, but a user's environment may hold a newer build; :func:`import_pytetwild` makes the import work
either way by providing an inert ``pyvista`` module when the real one is absent (we only call the
numpy-level ``tetrahedralize`` entry point, which never touches pyvista).
"""

from __future__ import annotations

import importlib
import sys
import types
from types import ModuleType


def import_pytetwild() -> ModuleType:
    """Import pytetwild whether or not pyvista is installed (or importable)."""
    try:
        return importlib.import_module("pytetwild")
    except ImportError as exc:
        if "pyvista" not in str(exc) and getattr(exc, "name", None) != "pyvista":
            raise
    previous = sys.modules.get("pyvista", _MISSING)
    placeholder = types.ModuleType("pyvista")
    placeholder.__doc__ = "absent: inserted by anchorhoi_sim so pytetwild imports without pyvista"
    placeholder.PolyData = type("PolyData", (), {})  # type: ignore[attr-defined]
    placeholder.UnstructuredGrid = type("UnstructuredGrid", (), {})  # type: ignore[attr-defined]
    sys.modules["pyvista"] = placeholder
    for name in [m for m in sys.modules if m == "pytetwild" or m.startswith("pytetwild.")]:
        del sys.modules[name]
    try:
        return importlib.import_module("pytetwild")
    finally:
        if previous is _MISSING:
            sys.modules.pop("pyvista", None)
        else:
            sys.modules["pyvista"] = previous  # type: ignore[assignment]


_MISSING = object()


class TetwildTimeout(Exception):
    """pytetwild did not finish within its time budget (the process was stopped)."""


#: Prefix of the scratch directories fTetWild runs in (under the system temp directory).
SCRATCH_PREFIX = "anchorhoi_tetwild-"


def _clean_stale_scratch(tmp: str) -> None:
    """Remove scratch directories left by processes that no longer run (killed with SIGKILL)."""
    import os
    import re
    import shutil

    try:
        names = os.listdir(tmp)
    except OSError:
        return
    for name in names:
        m = re.fullmatch(rf"{SCRATCH_PREFIX}(\d+)-[0-9a-z_]+", name)
        if not m or int(m.group(1)) == os.getpid():
            continue
        try:
            os.kill(int(m.group(1)), 0)
        except ProcessLookupError:
            shutil.rmtree(os.path.join(tmp, name), ignore_errors=True)
        except OSError:
            pass


def tetrahedralize(vertices, faces, *, budget_s: float | None = None, progress=None, **options):
    """``pytetwild.tetrahedralize`` in a child process whose working directory is a scratch directory.

    fTetWild writes ``__tracked_surface.stl`` into the current directory: a user's directory must not
    collect our scratch files, and changing this process's directory would change what relative paths
    mean. The child is stopped after ``budget_s`` seconds (:class:`TetwildTimeout`); the scratch
    directory (``$TMPDIR/anchorhoi_tetwild-PID-*``) is removed on every exit path, and ones left by
    killed processes are removed by the next call. ``progress(elapsed_s)`` is called about once a second.
    Returns ``(tet_vertices (N, 3), tets (M, 4))``.
    """
    import os
    import subprocess
    import sys
    import tempfile
    import time

    import numpy as np

    tmp = tempfile.gettempdir()
    _clean_stale_scratch(tmp)
    with tempfile.TemporaryDirectory(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-", dir=tmp) as scratch:
        np.savez(os.path.join(scratch, "input.npz"), vertices=np.asarray(vertices, dtype=np.float64),
                 faces=np.asarray(faces, dtype=np.int32))
        with open(os.path.join(scratch, "options.json"), "w", encoding="utf-8") as fh:
            import json

            json.dump(options, fh)
        child = subprocess.Popen([sys.executable, "-c", _CHILD], cwd=scratch, stdin=subprocess.DEVNULL,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        start = time.monotonic()
        try:
            while True:
                try:
                    _, err = child.communicate(timeout=1.0)
                    break
                except subprocess.TimeoutExpired:
                    elapsed = time.monotonic() - start
                    if progress is not None:
                        progress(elapsed)
                    if budget_s is not None and elapsed > budget_s:
                        raise TetwildTimeout(f"stopped after {elapsed:.0f} s") from None
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        if child.returncode != 0:
            last = (err or b"").decode("utf-8", "replace").strip().splitlines()[-1:] or [f"exit {child.returncode}"]
            raise RuntimeError(f"pytetwild failed: {last[0]}")
        with np.load(os.path.join(scratch, "output.npz"), allow_pickle=False) as out:
            return np.array(out["points"]), np.array(out["tets"])


_CHILD = """
import json, numpy as np
from anchorhoi_sim._compat import import_pytetwild
with np.load("input.npz", allow_pickle=False) as z:
    v, f = z["vertices"], z["faces"]
with open("options.json", encoding="utf-8") as fh:
    options = json.load(fh)
points, tets = import_pytetwild().tetrahedralize(v, f, **options)
np.savez("output.npz", points=np.asarray(points, dtype=np.float64), tets=np.asarray(tets, dtype=np.int64))
"""


def choose_gl_backend() -> str | None:
    """Pick MuJoCo's OpenGL backend for offscreen rendering, when the user has not.

    Without a display, MuJoCo's default (GLFW) cannot render offscreen; prefer EGL, then OSMesa, as
    far as their libraries are installed. An explicit ``MUJOCO_GL`` is always respected. Called by
    :func:`anchorhoi_sim.viewer.replay.make_renderer` just before a GL context is made (never on
    import), which then uses the backend whether or not ``mujoco`` was imported before. Returns the
    backend set, or ``None`` if nothing was changed.
    """
    import ctypes.util
    import os

    if os.environ.get("MUJOCO_GL") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    return None
