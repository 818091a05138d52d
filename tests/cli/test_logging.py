"""The command line's log handler: each distinct warning once, info lines as they come."""

from __future__ import annotations

import argparse
import logging

import pytest

from pileimg.cli import _configure_logging


@pytest.fixture
def cli_logging():
    saved = {name: (lg.handlers[:], lg.level, lg.propagate)
             for name in ("pileimg", "sim") for lg in [logging.getLogger(name)]}
    _configure_logging(argparse.Namespace(quiet=False, verbose=1))
    yield
    for name, (handlers, level, propagate) in saved.items():
        lg = logging.getLogger(name)
        lg.handlers[:], lg.level, lg.propagate = handlers, level, propagate


def test_a_repeated_warning_is_shown_once(cli_logging, capsys: pytest.CaptureFixture[str]) -> None:
    log = logging.getLogger("pileimg.some_stage")
    for _ in range(3):
        log.warning("the scene contradicts the container: %s", "16:15")
        log.info("a stage ran")
    log.warning("another warning")
    err = capsys.readouterr().err.splitlines()
    assert err.count("pileimg: the scene contradicts the container: 16:15") == 1
    assert err.count("pileimg: a stage ran") == 3
    assert "pileimg: another warning" in err
