"""Presets for the paper's figures: the model and ensemble size the docs argue for, by name.

``pileimg simulate --preset NAME`` (or ``get_preset(NAME).params``) sets the box L, the
particle count N, the injection rate, eta, the wet rule and its constant. The reasons are in
``docs/simulator.md`` ("Presets for the paper's figures"); in short:

``"fig3"``
    The paper's Fig. 3 as its caption states it: L = 512, 80 000 particles, one every 8 steps,
    dry sand, 16 samples.
``"fig4-eta0.002"``, ``"fig4-eta0.005"``
    The paper's Fig. 4, whose heap size the paper does not state: L = 512, 20 000 particles
    (the size its own eq. (6) allows, pre-registered), one every 8 steps, eta = 0.002 or
    0.005, wet rule ``"collision"`` with kappa = 180.4. **No rule passed the pre-registered
    test** (``docs/simulator.md``, "Heap size: which heap is the paper's Fig. 4?"); this is
    the rule whose eq.-(6) shape came closest (r near 0.35 at both eta, c' = 0.39 at
    eta = 0.002 by construction but about 0.49 at eta = 0.005), and its blocked surface
    density is 3-4 times the paper's 0.28. ``Preset.reproduces`` is False.

Every other field of :class:`sim.params.SimParams` keeps its default. ``Preset.scaled`` gives
the same rules on a smaller box and heap (for tests: the dense reference kernel cannot run a
paper-size heap).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from sim.errors import InputError
from sim.params import SimParams

__all__ = ["Preset", "PRESETS", "PRESET_NAMES", "get_preset"]


@dataclass(frozen=True)
class Preset:
    """A named model for one of the paper's figures.

    Attributes
    ----------
    name : str
        The name ``--preset`` takes.
    figure : str
        The paper's figure it stands for.
    params : SimParams
        The model (L, N, injection rate, eta, wet rule and constant; the rest default).
    samples : int
        Samples the paper averages (16).
    reason : str
        One sentence: why these values (the docs give the numbers).
    reproduces : bool
        Whether the docs' test found this preset to reproduce the paper's figure.
    """

    name: str
    figure: str
    params: SimParams
    samples: int
    reason: str
    reproduces: bool

    def scaled(self, *, L: int, particles: int) -> SimParams:
        """The same rules on an ``L x L`` box with *particles* particles (a small version).

        Parameters
        ----------
        L : int
            Box size (sites per side).
        particles : int
            Particles to inject.

        Returns
        -------
        SimParams
            ``params`` with ``L`` and ``particles`` replaced (validated as usual).
        """
        return dataclasses.replace(self.params, L=L, particles=particles)

    def to_dict(self) -> dict[str, Any]:
        """The preset as a JSON-ready dict (``run.json`` records it).

        Returns
        -------
        dict of str to Any
        """
        return {"name": self.name, "figure": self.figure, "samples": self.samples, "reason": self.reason,
                "reproduces": self.reproduces, "params": self.params.to_dict()}


# docs/simulator.md, "Heap size: which heap is the paper's Fig. 4?": N pre-registered; no rule
# passed the test, so the rule whose eq.-(6) shape came closest, with kappa recalibrated there
_FIG4_N = 20_000
_FIG4_RULE = "collision"
_FIG4_KAPPA = 180.4

PRESETS: dict[str, Preset] = {
    "fig3": Preset(
        name="fig3", figure="Fig. 3 (dry)",
        params=SimParams(L=512, particles=80_000, inject_every=8),
        samples=16,
        reason="the caption's heap: 80 000 particles, one every 8 steps, L = 512, dry",
        reproduces=False,
    ),
    **{
        f"fig4-eta{eta}": Preset(
            name=f"fig4-eta{eta}", figure=f"Fig. 4 (wet, eta = {eta})",
            params=SimParams(L=512, particles=_FIG4_N, inject_every=8, eta=eta, wet_blocking=_FIG4_RULE,
                             wet_kappa=_FIG4_KAPPA),
            samples=16,
            reason="N = 20 000: the largest scanned heap whose profile the paper's eq. (6) with c' = 0.39 allows at "
                   "eta = 0.005 (pre-registered); rule 'collision' with kappa = 180.4 (c' = 0.39 at eta = 0.002): of the "
                   "rules, none of which passed the test, the one whose eq.-(6) shape came closest; it does not reproduce "
                   "the paper's rho0",
            reproduces=False,
        )
        for eta in (0.002, 0.005)
    },
}

#: The names ``--preset`` accepts.
PRESET_NAMES: tuple[str, ...] = tuple(PRESETS)


def get_preset(name: str) -> Preset:
    """The preset called *name*.

    Parameters
    ----------
    name : str
        One of :data:`PRESET_NAMES`.

    Returns
    -------
    Preset

    Raises
    ------
    InputError
        An unknown name (the message lists the known ones).
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown preset {name!r}; known: {', '.join(PRESET_NAMES)}") from None
