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


@pytest.fixture(scope="session")
def hull_cache(tmp_path_factory) -> Path:
    """One convex-decomposition cache for the whole session (keeps the user's ~/.cache untouched)."""
    return tmp_path_factory.mktemp("hull_cache")
