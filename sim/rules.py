"""The reconstructed rules of the automaton, kept as data (docs/model.md rules 5 and 6).

The free-collision table of the paper's Fig. 2 is not available; ``COLLISION_TABLES`` holds
the reconstruction of docs/model.md rule 5 (``"reconstructed"``, the default) and variants. Each
entry of a table is::

    (input moving directions, input rest particles,
     ((output moving directions, output rest particles, a, b), ...))

with the probability of an outcome ``a + b * p``. A site configuration that no entry lists
passes unchanged. ``compile_table`` turns a table into the arrays both kernels read.

The redistribution target rules (docs/model.md rule 6) are named in ``REDISTRIBUTION_RULES``:

``"uniform-free"`` (default)
    the extra particle hops to a neighbour chosen uniformly among the in-box neighbours that
    hold no rest particle; if there is none it hops to a uniformly chosen in-box neighbour
    and tries again from there.
``"free-not-up"``
    as above, but a free neighbour that is not above (k = 0, 3, 4, 5) is preferred; the two
    upper neighbours are chosen only when no other free neighbour exists.
``"free-not-down"``
    as ``"uniform-free"``, but a free neighbour that is not below (k = 0, 1, 2, 3) is
    preferred; the two lower neighbours are chosen only when no other free neighbour exists.
    Motivation: the paper's "redistributed randomly to one of the three empty NN sites" read
    as "the empty sites that are not below the particle". At a kink of a 60° facet (a particle
    sliding along k = 5 on the right side hits the top particle of an incomplete layer) the
    empty neighbours are exactly k = 0, 1, 2 under both this rule and the default, one of which
    (k = 2, on top of the layer) is stable; the rules differ where the hit particle has an
    empty lower neighbour (an unstable heap particle, the heap's foot), where this rule never
    sends the extra down into the gap (gravity, step 2, does that, with probability g/2).
``"blind-walk"``
    the paper's sentence taken literally: "the extra rest particles randomly hop to NN sites
    until they find a site with no rest particle and there they stop". Every hop goes to a
    uniformly chosen in-box neighbour, free or not; the particle stops at the first site
    without a rest particle. At a kink the first hop lands on each of the three empty
    neighbours with probability 1/6 and walks into the heap with probability 1/2, from where
    it comes out at an empty site next to the surface.

The wet-sand blocking rules (docs/model.md rule 10) are named in ``WET_BLOCKING_RULES``. Every
rule keeps docs/model.md's blocking on landing (probability eta); the others add one *event* at
which a particle is blocked with probability ``kappa * eta`` (``SimParams.wet_kappa``, one
dimensionless constant per rule, the same for every eta). Motivation: the paper's argument
for eq. (5), rho0 = c' eta h, needs rho0 ∝ eta Phi, i.e. blocking that acts on the passing
flux Phi. Under ``"landing"`` only particles that hit the heap can be blocked, and a particle
sliding down a 60° facet touches the heap only at kinks (about Phi rho ∝ const such events
per unit height), so rho0 cannot grow with h.

``"landing"`` (default)
    a particle that joins the heap after a heap collision is blocked with probability eta
    when it lands (docs/model.md rule 10 as written). No event, kappa unused.
``"contact"``
    in addition, a moving particle on a site without a rest particle that has a heap
    particle as a lower neighbour (a particle sliding along the heap surface) sticks there
    with probability kappa * eta per step: it stops and joins the heap, blocked. The event is
    a step of sliding contact, so the number of events grows with the path length (∝ Phi).
``"collision"``
    in addition, at each heap collision (a mover enters a site holding a heap particle) the
    heap particle that is hit becomes blocked with probability kappa * eta. The event is the
    collision itself, as for ``"landing"``, but it blocks the surface particle that was hit
    instead of the arriving one.
``"contact-mark"``
    in addition, the slider of ``"contact"`` does not stop: with probability kappa * eta per
    step the heap particles under it (its lower neighbours) become blocked. The event is the
    same step of sliding contact; it blocks surface particles in proportion to the flux that
    passes over them, without adding particles at the surface.

``"hop"``
    in addition, each hop of the redistribution walk of a particle that hit the heap blocks
    it (when it lands) with probability kappa * eta. The event is the hop; with the default
    redistribution a hit particle makes about one hop, so this is blocking on landing with
    the probability scaled by kappa.

``benchmarks/sim_wet.py`` fixes kappa of each event rule on c' = 0.39 at eta = 0.002 and
tests the predictions at paper size (``docs/simulator.md``, "Wet blocking rules acting on
events": none reproduces the paper, so ``"landing"`` stays the default).

``benchmarks/sim_variants.py`` measures the capture probability at an isolated kink and the
tail of paper-size heaps for each rule (``docs/simulator.md``, "Variants closer to the paper").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim._bits import (
    P_STICK,
    R_BLIND_WALK,
    R_FREE_NOT_DOWN,
    R_FREE_NOT_UP,
    R_UNIFORM_FREE,
    REST,
    W_COLLISION,
    W_CONTACT,
    W_CONTACT_MARK,
    W_HOP,
    W_LANDING,
)

__all__ = [
    "COLLISION_TABLES",
    "REDISTRIBUTION_RULES",
    "WET_BLOCKING_RULES",
    "P_STICK",
    "CompiledTable",
    "compile_table",
    "MAX_OUTCOMES",
]

MAX_OUTCOMES = 3
_REST = REST

# fmt: off
_PAIR_AND_TRIPLE = (
    # head-on pair alone: both stop with p, else rotate by +60° or -60°, (1 - p)/2 each
    ((0, 3), 0, (((), 2, 0.0, 1.0), ((1, 4), 0, 0.5, -0.5), ((2, 5), 0, 0.5, -0.5))),
    ((1, 4), 0, (((), 2, 0.0, 1.0), ((2, 5), 0, 0.5, -0.5), ((0, 3), 0, 0.5, -0.5))),
    ((2, 5), 0, (((), 2, 0.0, 1.0), ((0, 3), 0, 0.5, -0.5), ((1, 4), 0, 0.5, -0.5))),
    # symmetric triple alone: rotate by 60° with 1 - p, else unchanged
    ((0, 2, 4), 0, (((1, 3, 5), 0, 1.0, -1.0), ((0, 2, 4), 0, 0.0, 1.0))),
    ((1, 3, 5), 0, (((0, 2, 4), 0, 1.0, -1.0), ((1, 3, 5), 0, 0.0, 1.0))),
)
_MOVER_AND_REST = tuple(
    # one moving particle + a non-heap rest particle: both at rest with p, else unchanged
    ((k,), 1, (((), 2, 0.0, 1.0), ((k,), 1, 1.0, -1.0))) for k in range(6)
)
# fmt: on

#: Free-collision tables by name (docs/model.md rule 5).
COLLISION_TABLES: dict[str, tuple] = {
    "reconstructed": _PAIR_AND_TRIPLE + _MOVER_AND_REST,
    "no-rest-stop": _PAIR_AND_TRIPLE,
    "none": (),
}

#: Redistribution target rules by name -> the code the kernels use.
REDISTRIBUTION_RULES: dict[str, int] = {
    "uniform-free": R_UNIFORM_FREE, "free-not-up": R_FREE_NOT_UP, "free-not-down": R_FREE_NOT_DOWN, "blind-walk": R_BLIND_WALK,
}

#: Wet-sand blocking rules by name -> the code the kernels use.
WET_BLOCKING_RULES: dict[str, int] = {
    "landing": W_LANDING, "contact": W_CONTACT, "collision": W_COLLISION, "contact-mark": W_CONTACT_MARK, "hop": W_HOP,
}


@dataclass(frozen=True)
class CompiledTable:
    """A collision table as arrays indexed by the 7-bit site configuration (0..127).

    Attributes
    ----------
    n_out : int64 (128,)
        Number of outcomes (1 for a configuration that passes unchanged).
    out_cell : uint8 (128, MAX_OUTCOMES)
        Site configuration after the collision (rest bit set if any particle is at rest).
    out_extra : int64 (128, MAX_OUTCOMES)
        Extra rest particles beyond the one the rest bit holds (redistributed in step 6).
    cum : float64 (128, MAX_OUTCOMES)
        Cumulative probabilities; outcome = first index with ``u < cum``. The last used entry
        is ``inf`` so rounding never leaves a gap.
    """

    n_out: np.ndarray
    out_cell: np.ndarray
    out_extra: np.ndarray
    cum: np.ndarray


def _cell(dirs: tuple[int, ...], n_rest: int) -> tuple[int, int]:
    bits = 0
    for k in dirs:
        bits |= 1 << k
    return bits | (_REST if n_rest > 0 else 0), max(n_rest - 1, 0)


def compile_table(name: str, p: float) -> CompiledTable:
    """Compile the collision table *name* for dissipation *p* and check it.

    Checks: every outcome conserves the particle number, probabilities lie in [0, 1] and sum
    to 1, no configuration is listed twice, and configurations without a moving particle pass
    unchanged (the fast kernel relies on it).

    Parameters
    ----------
    name : str
        A key of ``COLLISION_TABLES``.
    p : float
        Dissipation probability in [0, 1].

    Returns
    -------
    CompiledTable

    Raises
    ------
    ValueError
        A table that breaks one of the checks.
    """
    table = COLLISION_TABLES[name]
    n_out = np.ones(128, dtype=np.int64)
    out_cell = np.zeros((128, MAX_OUTCOMES), dtype=np.uint8)
    out_cell[:, 0] = np.arange(128, dtype=np.uint8)
    out_extra = np.zeros((128, MAX_OUTCOMES), dtype=np.int64)
    cum = np.full((128, MAX_OUTCOMES), np.inf)
    seen: set[int] = set()
    for dirs_in, rest_in, outcomes in table:
        c_in, extra_in = _cell(dirs_in, rest_in)
        if extra_in or rest_in > 1:
            raise ValueError(f"table {name!r}: an input holds at most one rest particle")
        if c_in in seen:
            raise ValueError(f"table {name!r}: configuration {c_in:#09b} listed twice")
        if c_in & 63 == 0:
            raise ValueError(f"table {name!r}: configuration {c_in:#09b} has no moving particle")
        if not 1 <= len(outcomes) <= MAX_OUTCOMES:
            raise ValueError(f"table {name!r}: 1..{MAX_OUTCOMES} outcomes per configuration")
        seen.add(c_in)
        n_in = len(dirs_in) + rest_in
        total = 0.0
        for j, (dirs_out, rest_out, a, b) in enumerate(outcomes):
            if len(dirs_out) + rest_out != n_in:
                raise ValueError(f"table {name!r}: outcome {j} of {c_in:#09b} does not conserve particles")
            prob = a + b * p
            if not -1e-12 <= prob <= 1.0 + 1e-12:
                raise ValueError(f"table {name!r}: probability {prob} out of [0, 1]")
            total += prob
            out_cell[c_in, j], out_extra[c_in, j] = _cell(dirs_out, rest_out)
            cum[c_in, j] = total
        if abs(total - 1.0) > 1e-12:
            raise ValueError(f"table {name!r}: probabilities of {c_in:#09b} sum to {total}, not 1")
        n_out[c_in] = len(outcomes)
        cum[c_in, len(outcomes) - 1] = np.inf
    return CompiledTable(n_out=n_out, out_cell=out_cell, out_extra=out_extra, cum=cum)
