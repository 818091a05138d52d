"""One rule per number, for the library (the parameter named) and the command line (the option named)."""

from __future__ import annotations

import argparse
import re
import contextlib
import io

import numpy as np
import pytest

from pileimg.checks import COUNT, FINITE, NON_NEGATIVE, POSITIVE, WORKERS
from pileimg.errors import InputError


@pytest.mark.parametrize("rule, good, bad", [
    (POSITIVE, [0.5, 2, np.float64(1e-3)], [0, -1.0, float("inf"), float("nan"), True, "1"]),
    (FINITE, [-3.0, 0, 7], [float("inf"), float("nan"), None]),
    (COUNT, [1, 5, np.int64(3)], [0, -2, 1.0, 2.5, True]),
    (NON_NEGATIVE, [0, 9], [-1, 0.0]),
    (WORKERS, [1, 8, -1], [0, -2, 1.5]),
])
def test_rule_checks_values_and_names_the_parameter(rule, good, bad):
    for v in good:
        assert rule.check(v, "p") == v
    for v in bad:
        with pytest.raises(InputError, match=rf"^p must be {re.escape(rule.text)}, got "):
            rule.check(v, "p")


def test_the_same_rule_parses_an_option_and_argparse_names_it():
    parser = argparse.ArgumentParser(prog="x", exit_on_error=False)
    parser.add_argument("--jobs", type=WORKERS.parse)
    parser.add_argument("--bin-width", type=POSITIVE.parse)
    assert parser.parse_args(["--jobs", "-1", "--bin-width", "0.25"]) == argparse.Namespace(jobs=-1, bin_width=0.25)
    for argv, text in ((["--jobs", "0"], WORKERS.text), (["--jobs", "two"], WORKERS.text),
                       (["--bin-width", "-1"], POSITIVE.text), (["--bin-width", "nan"], POSITIVE.text)):
        with pytest.raises(argparse.ArgumentError) as exc:
            parser.parse_args(argv)
        assert str(exc.value).startswith(f"argument {argv[0]}: must be {text}, got {argv[1]!r}")


def test_the_command_line_refuses_in_one_line_naming_the_option(capsys):
    from pileimg.cli import main

    for argv, option in ((["profiles", "x.avi", "--scene", "s.toml", "--out", "o", "--jobs", "0"], "--jobs"),
                         (["analyze", "x.avi", "--scene", "s.toml", "--out", "o", "--bin-width", "-1"], "--bin-width"),
                         (["simulate", "--out", "o", "--checkpoint-every", "0"], "--checkpoint-every")):
        with contextlib.redirect_stdout(io.StringIO()), pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"argument {option}: must be" in err[0]
