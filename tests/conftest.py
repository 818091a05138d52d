"""Shared fixtures: the ``../shared`` folder (real photos, paper) found relative to the repo."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

REPO = Path(__file__).resolve().parent.parent


def _shared_dir() -> Path | None:
    env = os.environ.get("PILEIMG_SHARED")
    for cand in ([Path(env)] if env else []) + [REPO.parent / "shared", REPO / "shared"]:
        if cand.is_dir():
            return cand
    return None


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The project's ``shared/`` folder; tests that need it skip, with the reason, where it is absent."""
    found = _shared_dir()
    if found is None:
        pytest.skip("../shared is absent (set PILEIMG_SHARED to its path): real photos not available")
    return found
