"""Rules for the numbers a run is given, written once for the library and the command line.

A rule checks a value passed to a library function (:meth:`IntRule.check`, the message names
the parameter) and parses a command-line option (:meth:`IntRule.parse`, an ``argparse`` type:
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
from typing import Any, ClassVar

from pileimg.errors import InputError

__all__ = ["Rule", "IntRule", "FloatRule", "FINITE", "POSITIVE", "COUNT", "NON_NEGATIVE", "WORKERS"]

@dataclass(frozen=True)
class Rule:
    """What a number must be: a test and the test in words (see :class:`IntRule`, :class:`FloatRule`).

    Parameters
    ----------
    test : callable
        True for an acceptable value.
    text : str
        The rule in words, as it follows "must be" (``"a finite number > 0"``).
    """

    test: Callable[[Any], bool]
    text: str
    #: The number type the rule takes (set by the subclasses).
    kind: ClassVar[type] = float

    def _check(self, value: Any, name: str) -> Any:
        abstract = numbers.Integral if self.kind is int else numbers.Real
        if isinstance(value, bool) or not isinstance(value, abstract) or not self.test(value):
            raise InputError(f"{name} must be {self.text}, got {value!r}")
        return self.kind(value)

    def _parse(self, text: str) -> Any:
        try:
            value = self.kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {self.text}, got {text!r}") from None
        if not self.test(value):
            raise argparse.ArgumentTypeError(f"must be {self.text}, got {text!r}")
        return value


@dataclass(frozen=True)
class IntRule(Rule):
    """A rule for integers.

    Parameters
    ----------
    test : callable
        True for an acceptable value.
    text : str
        The rule in words, as it follows "must be".
    """

    kind: ClassVar[type] = int

    def check(self, value: int, name: str) -> int:
        """The value, when it follows the rule.

        Parameters
        ----------
        value : int
            The value given.
        name : str
            The parameter's name, for the message.

        Returns
        -------
        int
            *value* as an int.

        Raises
        ------
        InputError
            ``NAME must be TEXT, got VALUE``.
        """
        return int(self._check(value, name))

    def parse(self, text: str) -> int:
        """``argparse`` type: the option's text as an integer that follows the rule.

        Parameters
        ----------
        text : str
            The option's value.

        Returns
        -------
        int
            The number.

        Raises
        ------
        argparse.ArgumentTypeError
            ``must be TEXT, got 'VALUE'`` (argparse puts the option's name before it).
        """
        return int(self._parse(text))


@dataclass(frozen=True)
class FloatRule(Rule):
    """A rule for real numbers.

    Parameters
    ----------
    test : callable
        True for an acceptable value.
    text : str
        The rule in words, as it follows "must be".
    """

    kind: ClassVar[type] = float

    def check(self, value: float, name: str) -> float:
        """The value, when it follows the rule.

        Parameters
        ----------
        value : float
            The value given (an int is taken too).
        name : str
            The parameter's name, for the message.

        Returns
        -------
        float
            *value* as a float.

        Raises
        ------
        InputError
            ``NAME must be TEXT, got VALUE``.
        """
        return float(self._check(value, name))

    def parse(self, text: str) -> float:
        """``argparse`` type: the option's text as a number that follows the rule.

        Parameters
        ----------
        text : str
            The option's value.

        Returns
        -------
        float
            The number.

        Raises
        ------
        argparse.ArgumentTypeError
            ``must be TEXT, got 'VALUE'`` (argparse puts the option's name before it).
        """
        return float(self._parse(text))


#: A finite number (a height cut).
FINITE = FloatRule(math.isfinite, "a finite number")
#: A finite number > 0 (a bin width, a length).
POSITIVE = FloatRule(lambda v: math.isfinite(v) and v > 0, "a finite number > 0")
#: An integer >= 1 (a number of frames or steps between checkpoints, of samples).
COUNT = IntRule(lambda v: v >= 1, "an integer >= 1")
#: An integer >= 0 (bootstrap resamples, a seed).
NON_NEGATIVE = IntRule(lambda v: v >= 0, "an integer >= 0")
#: Worker processes: a positive number, or -1 for all cores.
WORKERS = IntRule(lambda v: v >= 1 or v == -1, "a positive number of workers or -1 (all cores)")
