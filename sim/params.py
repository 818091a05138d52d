"""Parameters of one simulated heap (``SimParams``), validated on construction.

Defaults follow ``docs/model.md``; the reconstructed rules are named options (see ``sim.rules``).
The paper does not state p and g; the defaults p = 0.5, g = 0.5 are our choice (documented
in ``docs/model.md``, "Options and defaults"), they put dissipation and gravity half-way in
their ranges.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sim.errors import ConfigError, InputError

__all__ = ["SimParams", "SIDE_WALLS"]

SIDE_WALLS = ("reflect", "open")


def _check_int(name: str, value: Any, lo: int, hi: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f"{name} must be an integer, got {value!r}")
    if int(value) < lo or (hi is not None and int(value) > hi):  # int() of an Integral is exact
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise InputError(f"{name} must be {rng}, got {value}")


def _check_prob(name: str, value: Any, *, open_low: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    v = float(value)
    if (v <= 0.0 if open_low else v < 0.0) or v > 1.0:
        interval = "(0, 1]" if open_low else "[0, 1]"
        raise InputError(f"{name} must be in {interval}, got {v}")


@dataclass(frozen=True)
class SimParams:
    """All options of one lattice-gas heap run.

    Parameters
    ----------
    L : int
        Box size in sites (L x L), L >= 16. Paper: 512.
    particles : int
        Number N of particles to inject, 0 < N <= L*L // 2 (the 60° triangle filling the box).
    inject_every : int
        One particle every ``inject_every`` steps (paper: 8).
    p : float
        Dissipation probability, 0 <= p <= 1 (free collisions, bottom plate). Default 0.5.
    g : float
        Gravity: a rest particle starts to fall with probability g/2 along each lower direction,
        0 < g <= 1. Default 0.5.
    eta : float
        Wet sand: probability that a particle joining the heap after a heap collision is blocked.
    s : float
        Free-flight steering (reconstructed): a particle in free flight moving down-left/-right
        switches to the other downward direction with probability s per step. Default 0.5.
    g_up : float or None
        Free-flight steering of upward movers into the mirrored downward direction, per step;
        None means the value of g.
    side_walls : {"reflect", "open"}
        Reflecting side walls (default) or open ones that remove particles (counted).
    collision_table : str
        Name of the free-collision table in ``sim.rules.COLLISION_TABLES``.
    redistribution : str
        Name of the redistribution target rule in ``sim.rules.REDISTRIBUTION_RULES``.
    wet_blocking : str
        Name of the wet-sand blocking rule in ``sim.rules.WET_BLOCKING_RULES`` (acts only when
        eta > 0): ``"landing"`` (default, docs/model.md rule 10), ``"contact"``, ``"collision"``,
        ``"contact-mark"`` or ``"hop"``. Every rule keeps the blocking on landing with probability eta;
        the others add one event with probability ``wet_kappa * eta`` (see ``sim.rules``).
    wet_kappa : float
        The one dimensionless constant of the wet rule: its event probability is
        ``wet_kappa * eta`` (<= 1). Default 1; ``"landing"`` has no event and ignores it.
    source_drop : int
        Rows between the top row and the injection site (even, so that the source column's
        x, the origin of the profiles, is unchanged; 0 <= source_drop < L // 2). Default 0:
        the paper's "at the top centre".
    supported_rest_joins_heap : bool
        Reconstructed rule 11: a non-heap rest particle whose two lower neighbours are rest
        particles (or walls), or that lies on the plate, joins the heap.
    max_hops : int
        Cap on the hops of one redistributed particle; hitting it raises ``InputError``.
    max_steps : int or None
        Hard cap on the steps of a run; None gives ``2 * N * inject_every + 100 * L``.
    """

    L: int = 512
    particles: int = 80_000
    inject_every: int = 8
    p: float = 0.5
    g: float = 0.5
    eta: float = 0.0
    s: float = 0.5
    g_up: float | None = None
    side_walls: str = "reflect"
    collision_table: str = "reconstructed"
    redistribution: str = "uniform-free"
    wet_blocking: str = "landing"
    wet_kappa: float = 1.0
    source_drop: int = 0
    supported_rest_joins_heap: bool = True
    max_hops: int = 10**6
    max_steps: int | None = None

    def __post_init__(self) -> None:
        from sim.rules import COLLISION_TABLES, REDISTRIBUTION_RULES, WET_BLOCKING_RULES

        _check_int("L", self.L, 16, 1 << 15)
        _check_int("particles", self.particles, 1)
        cap = self.L * self.L // 2
        if self.particles > cap:
            raise InputError(
                f"particles = {self.particles} do not fit in a {self.L} x {self.L} box (at most L*L // 2 = {cap})"
            )
        _check_int("inject_every", self.inject_every, 1)
        _check_prob("p", self.p)
        _check_prob("g", self.g, open_low=True)
        _check_prob("eta", self.eta)
        _check_prob("s", self.s)
        if self.g_up is not None:
            _check_prob("g_up", self.g_up)
        if self.side_walls not in SIDE_WALLS:
            raise InputError(f"side_walls must be one of {SIDE_WALLS}, got {self.side_walls!r}")
        if self.collision_table not in COLLISION_TABLES:
            raise InputError(
                f"collision_table must be one of {tuple(COLLISION_TABLES)}, got {self.collision_table!r}"
            )
        if self.redistribution not in REDISTRIBUTION_RULES:
            raise InputError(
                f"redistribution must be one of {tuple(REDISTRIBUTION_RULES)}, got {self.redistribution!r}"
            )
        if self.wet_blocking not in WET_BLOCKING_RULES:
            raise InputError(
                f"wet_blocking must be one of {tuple(WET_BLOCKING_RULES)}, got {self.wet_blocking!r}"
            )
        if isinstance(self.wet_kappa, bool) or not isinstance(self.wet_kappa, numbers.Real) or not (
            math.isfinite(float(self.wet_kappa)) and float(self.wet_kappa) >= 0.0
        ):
            raise InputError(f"wet_kappa must be a finite number >= 0, got {self.wet_kappa!r}")
        if self.eta_event > 1.0:
            raise InputError(f"wet_kappa * eta must be <= 1 (a probability), got {self.eta_event}")
        _check_int("source_drop", self.source_drop, 0, self.L // 2 - 1)
        if self.source_drop % 2:
            raise InputError(f"source_drop must be even (keeps the source column's x), got {self.source_drop}")
        if not isinstance(self.supported_rest_joins_heap, bool):
            raise InputError(f"supported_rest_joins_heap must be true or false, got {self.supported_rest_joins_heap!r}")
        _check_int("max_hops", self.max_hops, 1, (1 << 31) - 1)
        if self.max_steps is not None:
            _check_int("max_steps", self.max_steps, 1)

    @property
    def g_up_value(self) -> float:
        """The steering probability of upward movers (g when ``g_up`` is None).

        Returns
        -------
        float
        """
        return float(self.g if self.g_up is None else self.g_up)

    @property
    def eta_event(self) -> float:
        """The wet rule's event probability ``wet_kappa * eta`` (0 for ``"landing"``).

        Returns
        -------
        float
        """
        if self.wet_blocking == "landing":
            return 0.0
        return float(self.wet_kappa) * float(self.eta)

    @property
    def max_steps_value(self) -> int:
        """The step cap of a run (``max_steps`` or the derived ``2 N K + 100 L``).

        Returns
        -------
        int
        """
        if self.max_steps is not None:
            return int(self.max_steps)
        return 2 * self.particles * self.inject_every + 100 * self.L

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-ready dict (``from_dict`` inverts it).

        Returns
        -------
        dict of str to Any
        """
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> SimParams:
        """Build from a mapping; an unknown key is a :class:`ConfigError` naming it.

        Parameters
        ----------
        values : mapping of str to Any
            Field values; missing fields take their defaults.

        Returns
        -------
        SimParams
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"unknown simulation parameter(s): {', '.join(unknown)}")
        return cls(**dict(values))
