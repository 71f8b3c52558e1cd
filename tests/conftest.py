"""Shared fixtures: the shared real recording, one body-model instance per run, quiet XDG dirs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MVHMR_SHARED", REPO.parent / "shared"))
REAL_MCAP = SHARED / "data" / "pose2sim_single_foxglove.mcap"


@pytest.fixture(scope="session")
def real_mcap() -> Path:
    """The shared 4-camera recording; tests using it skip when ../shared is absent."""
    if not REAL_MCAP.is_file():
        pytest.skip(f"shared recording not found at {REAL_MCAP} (needs ../shared/data)")
    return REAL_MCAP


@pytest.fixture(autouse=True, scope="session")
def _quiet_xdg(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep rerun's analytics/config out of the user's home during tests."""
    root = tmp_path_factory.mktemp("xdg")
    os.environ.setdefault("XDG_CONFIG_HOME", str(root / "config"))
    os.environ.setdefault("XDG_DATA_HOME", str(root / "data"))


@pytest.fixture(scope="session")
def anny_body():
    """One embedded Anny body model shared by every test (anny's cache lives in ~/.cache/anny or
    $ANNY_CACHE_DIR and persists between runs; the first build ever takes about a minute)."""
    from mvhmr_logs.body import load_body_model

    return load_body_model("anny")


@pytest.fixture(scope="session")
def anny_proportions_body():
    """Anny whose shape also holds the subject's proportions (``ANNY_PROPORTIONS``), shared likewise."""
    from mvhmr_logs.body import load_body_model

    return load_body_model("anny", proportions=True)
