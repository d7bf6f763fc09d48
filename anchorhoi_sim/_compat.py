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


def tetrahedralize(vertices, faces, **options):
    """``pytetwild.tetrahedralize`` run in a throw-away working directory.

    fTetWild writes ``__tracked_surface.stl`` into the current directory; a user's directory must not
    collect our scratch files. Returns ``(tet_vertices (N, 3), tets (M, 4))``.
    """
    import os
    import tempfile

    pytetwild = import_pytetwild()
    here = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="anchorhoi_tetwild-") as scratch:
        os.chdir(scratch)
        try:
            return pytetwild.tetrahedralize(vertices, faces, **options)
        finally:
            os.chdir(here)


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
