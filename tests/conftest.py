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


def _logger_state() -> dict:
    import logging

    return {n: (lg.handlers[:], lg.level, lg.propagate) for n in ("pileimg", "sim") for lg in [logging.getLogger(n)]}


_PRISTINE_LOGGING = _logger_state()  # before any test: the library's own configuration (a NullHandler)


@pytest.fixture(autouse=True)
def _library_logging_restored():
    """Every test starts and ends with the library's loggers as the library leaves them: an in-process
    ``pileimg.cli.main`` (in a test, or in a module-scoped fixture before it) gives them its own
    handler and stops their propagation, which would hide their records from a later ``caplog``."""
    import logging

    def restore() -> None:
        for n, (handlers, level, propagate) in _PRISTINE_LOGGING.items():
            lg = logging.getLogger(n)
            lg.handlers[:], lg.level, lg.propagate = handlers, level, propagate

    restore()
    yield
    restore()
