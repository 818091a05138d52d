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


@pytest.fixture(autouse=True)
def _library_logging_restored():
    """Undo what an in-process ``pileimg.cli.main`` does to the library's loggers (its own handler, no
    propagation), so that a later test's ``caplog`` sees the library's records whatever ran before."""
    import logging

    saved = {n: (lg.handlers[:], lg.level, lg.propagate) for n in ("pileimg", "sim") for lg in [logging.getLogger(n)]}
    yield
    for n, (handlers, level, propagate) in saved.items():
        lg = logging.getLogger(n)
        lg.handlers[:], lg.level, lg.propagate = handlers, level, propagate
