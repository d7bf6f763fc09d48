"""Shared fixtures. Tests never need ../shared; those that use ../shared/real skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
SHARED_REAL = REPO.parent / "shared" / "real" / "plasticbox_000"


@pytest.fixture(scope="session")
def real_dir() -> Path:
    """The real captured interaction, or a clean skip when ../shared is absent."""
    if not (SHARED_REAL / "camera.json").is_file():
        pytest.skip("../shared/real/plasticbox_000 is absent (only on developer machines)")
    return SHARED_REAL


@pytest.fixture(scope="session", autouse=True)
def cache_home(tmp_path_factory) -> Path:
    """``XDG_CACHE_HOME`` for the whole session, set before any test runs: every command a test runs
    (in this process, in a worker or in a subprocess) shares one object cache, and the user's
    ``~/.cache`` is never touched."""
    home = tmp_path_factory.mktemp("cache_home")
    saved = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(home)
    yield home
    if saved is None:
        os.environ.pop("XDG_CACHE_HOME", None)
    else:
        os.environ["XDG_CACHE_HOME"] = saved


@pytest.fixture(scope="session")
def hull_cache(cache_home) -> Path:
    """The session's convex-decomposition cache: the directory the commands use under
    :func:`cache_home` (``anchorhoi_sim.objects.cache.default_cache_dir``), so a mesh decomposed by a
    test calling ``load_object(cache_dir=hull_cache)`` is a cache hit for a command, and back."""
    from anchorhoi_sim.objects.cache import default_cache_dir

    path = default_cache_dir()
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.fixture(scope="session")
def scenario(tmp_path_factory, hull_cache):
    """``scenario(name, frames)``: the scripted benchmark scenario (:func:`make_scenario`), built once
    per session and shared by every test that asks for the same name and length. Scripting a
    150-frame scenario solves its ground truth by IK, so building it once per test would dominate
    those tests. Its ground-truth qpos and labels are read-only, so no test can change what another
    one sees."""
    from anchorhoi_sim.bench.scenarios import make_scenario

    built = {}

    def get(name: str, frames: int = 150):
        key = (name, int(frames))
        if key not in built:
            out = tmp_path_factory.mktemp(f"scenario_{name}_{frames}") / "scene"
            sc = make_scenario(name, out, frames=frames, cache_dir=hull_cache)
            sc.qpos.flags.writeable = False
            sc.labels.flags.writeable = False
            built[key] = sc
        return built[key]

    return get


@pytest.fixture(scope="session")
def scripted_run_dir(tmp_path_factory, hull_cache) -> Path:
    """The clean scripted carry (:func:`runs.make_scripted_run`, 12 frames at 30 fps, with anchor
    contacts), built once per session for tests that read a run; copy it before writing into it."""
    from runs import add_contacts, make_scripted_run

    run = make_scripted_run(tmp_path_factory.mktemp("scripted_run") / "run", hull_cache=hull_cache, frames=12)
    add_contacts(run)
    return run


@pytest.fixture(scope="session")
def checked_run_dir(tmp_path_factory, scripted_run_dir) -> tuple[Path, int]:
    """A copy of :func:`scripted_run_dir` after ``anchorhoi-sim check RUN --video`` (report.json,
    report.html, replay.mp4), and that command's exit status. Read it, do not write into it."""
    import shutil

    import anchorhoi_sim.cli as cli

    run = tmp_path_factory.mktemp("checked_run") / "run"
    shutil.copytree(scripted_run_dir, run)
    return run, cli.main(["check", str(run), "--video"])


@pytest.fixture(scope="session")
def hostile_kit(tmp_path_factory, hull_cache):
    """Valid inputs (scene, 4-frame run, camera, keypoints, contacts, static HOI) that the hostile-input
    tests vary one at a time (:func:`anchorhoi_sim.bench.hostile.make_kit`); read-only."""
    from anchorhoi_sim.bench.hostile import make_kit

    return make_kit(tmp_path_factory.mktemp("hostile_kit"), cache_dir=hull_cache)
