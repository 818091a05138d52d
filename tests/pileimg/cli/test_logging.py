"""The command line's log handler: each distinct warning once, info lines as they come."""

from __future__ import annotations

import io
import logging

from pileimg.cli import _OnceFilter


def test_a_repeated_warning_is_shown_once() -> None:
    out = io.StringIO()
    handler = logging.StreamHandler(out)
    handler.addFilter(_OnceFilter())
    log = logging.getLogger("pileimg.tests.once")
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False
    try:
        for _ in range(3):
            log.warning("the scene contradicts the container: %s", "16:15")
            log.info("a stage ran")
        log.warning("another warning")
    finally:
        log.removeHandler(handler)
    lines = out.getvalue().splitlines()
    assert lines.count("the scene contradicts the container: 16:15") == 1
    assert lines.count("a stage ran") == 3
    assert "another warning" in lines


def test_the_cli_handler_carries_the_once_filter() -> None:
    import argparse

    from pileimg.cli import _configure_logging

    saved = {n: (lg.handlers[:], lg.level, lg.propagate) for n in ("pileimg", "sim") for lg in [logging.getLogger(n)]}
    try:
        _configure_logging(argparse.Namespace(quiet=False, verbose=0))
        for name in ("pileimg", "sim"):
            (handler,) = logging.getLogger(name).handlers
            assert any(isinstance(f, _OnceFilter) for f in handler.filters)
    finally:
        for n, (handlers, level, propagate) in saved.items():
            lg = logging.getLogger(n)
            lg.handlers[:], lg.level, lg.propagate = handlers, level, propagate
