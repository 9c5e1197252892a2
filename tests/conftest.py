"""Shared fixtures: the template, the shared dev data (skipped when absent), tiny meshes."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared"
DEV_DATA = SHARED / "data" / "stereo_dev"


def pytest_configure(config):
    """The derived-data cache (workbench.cache) of a test run lives in the run's temporary
    folder, not in the user's ~/.cache (subprocesses inherit it)."""
    import os
    import tempfile

    if "WORKBENCH_CACHE_DIR" not in os.environ:
        config._workbench_cache = os.environ["WORKBENCH_CACHE_DIR"] = tempfile.mkdtemp(prefix="workbench-test-cache-")


def pytest_unconfigure(config):
    import shutil

    if getattr(config, "_workbench_cache", None):
        shutil.rmtree(config._workbench_cache, ignore_errors=True)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def dev_data() -> Path:
    if not DEV_DATA.is_dir():
        pytest.skip(f"shared dev data not found at {DEV_DATA} (only present beside the team's checkouts)")
    return DEV_DATA


@pytest.fixture(scope="session")
def template():
    from workbench.template import load_template

    return load_template("full")


@pytest.fixture(scope="session")
def paper_template():
    from workbench.template import load_template

    return load_template("paper")


@pytest.fixture
def tiny_mesh():
    """One regular tetrahedron: (4, 3) vertices, (4, 3) outward-wound faces."""
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    f = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    return v, f
