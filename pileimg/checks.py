"""Rules for the numbers a run is given, written once for the library and the command line.

A rule checks a value passed to a library function (:meth:`Rule.check`, the message names
the parameter) and parses a command-line option (:meth:`Rule.parse`, an ``argparse`` type:
argparse's message names the option), so that both follow the one rule written here. No heavy imports: the command line builds its
parsers from these.

Examples
--------
>>> from pileimg.checks import WORKERS
>>> WORKERS.check(-1, "jobs")
-1
>>> WORKERS.check(0, "jobs")
Traceback (most recent call last):
...
pileimg.errors.InputError: jobs must be a positive number of workers or -1 (all cores), got 0
"""

from __future__ import annotations

import argparse
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pileimg.errors import InputError

__all__ = ["Rule", "FINITE", "POSITIVE", "COUNT", "NON_NEGATIVE", "WORKERS"]

@dataclass(frozen=True)
class Rule:
    """What a number must be: its type, a test and the test in words.

    Parameters
    ----------
    kind : {int, float}
        The type of number (an ``int`` rule refuses 2.5, a ``float`` one takes 2).
    test : callable
        True for an acceptable value.
    text : str
        The rule in words, as it follows "must be" (``"a finite number > 0"``).
    """

    kind: type
    test: Callable[[Any], bool]
    text: str

    def check(self, value: Any, name: str) -> Any:
        """The value, when it follows the rule.

        Parameters
        ----------
        value : int or float
            The value given.
        name : str
            The parameter's name, for the message.

        Returns
        -------
        int or float
            *value*, as the rule's kind.

        Raises
        ------
        InputError
            ``NAME must be TEXT, got VALUE``.
        """
        abstract = numbers.Integral if self.kind is int else numbers.Real
        if isinstance(value, bool) or not isinstance(value, abstract) or not self.test(value):
            raise InputError(f"{name} must be {self.text}, got {value!r}")
        return self.kind(value)

    def parse(self, text: str) -> Any:
        """``argparse`` type: the option's text as a number that follows the rule.

        Parameters
        ----------
        text : str
            The option's value.

        Returns
        -------
        int or float
            The number, as the rule's kind.

        Raises
        ------
        argparse.ArgumentTypeError
            ``must be TEXT, got 'VALUE'`` (argparse puts the option's name before it).
        """
        try:
            value = self.kind(text)
        except ValueError:
            value = None
        if value is None or not self.test(value):
            raise argparse.ArgumentTypeError(f"must be {self.text}, got {text!r}")
        return value


#: A finite number (a height cut).
FINITE = Rule(float, math.isfinite, "a finite number")
#: A finite number > 0 (a bin width, a length).
POSITIVE = Rule(float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")
#: An integer >= 1 (a number of frames or steps between checkpoints, of samples).
COUNT = Rule(int, lambda v: v >= 1, "an integer >= 1")
#: An integer >= 0 (bootstrap resamples, a seed).
NON_NEGATIVE = Rule(int, lambda v: v >= 0, "an integer >= 0")
#: Worker processes: a positive number, or -1 for all cores.
WORKERS = Rule(int, lambda v: v >= 1 or v == -1, "a positive number of workers or -1 (all cores)")
