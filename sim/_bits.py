"""Bit layout, random-number purposes and counter slots shared by every kernel (dependency-free).

One definition for ``sim.lattice``, ``sim.rng``, ``sim.rules``, the dense reference and the numba
kernels (numba freezes imported module globals at compile time, so the kernels can import them).
"""

from __future__ import annotations

__all__ = [
    "REST", "MOVING_MASK", "HEAP", "BLOCKED", "BOTTOM",
    "P_GRAVITY", "P_STEER", "P_COLLIDE", "P_PLATE", "P_REDIST", "P_BLOCK", "P_STICK", "P_EVENT",
    "COUNTERS", "C_INJECTED", "C_REMOVED", "C_WAITS", "C_HOPS", "C_HEAPCOLL", "C_FREESTOP",
    "C_PLATESTOP", "C_BLOCKED", "C_GRAVITY", "STATUS_OK", "STATUS_MAX_HOPS",
    "K_HEAPCOLL", "K_FREE", "K_PLATE",
    "R_UNIFORM_FREE", "R_FREE_NOT_UP", "R_FREE_NOT_DOWN", "R_BLIND_WALK",
    "W_LANDING", "W_CONTACT", "W_COLLISION", "W_CONTACT_MARK", "W_HOP",
]

# cell bits: 0..5 a particle moving along k, 6 a rest particle
REST = 64
MOVING_MASK = 63
# flag bits of a site's rest particle
HEAP = 1
BLOCKED = 2
BOTTOM = 4

# random-number purposes: small codes; the redistribution and blocking numbers carry
# (extra index, hop) above bit 8, so every low byte below is distinct from theirs
P_GRAVITY = 1
P_STEER = 2  # + k, k = 0..5
P_COLLIDE = 8
P_PLATE = 9  # + (k - 4), k = 4, 5
P_REDIST = 16
P_BLOCK = 17
P_STICK = 18  # wet "contact"/"contact-path": one draw per site and step
P_EVENT = 19  # wet event rules ("collision", "hop", "release"): + (index << 8)

#: Names of ``SimState.counters``, in order.
COUNTERS = (
    "injected",
    "removed",
    "injection_waits",
    "hops",
    "heap_collisions",
    "free_stops",
    "plate_stops",
    "blocked",
    "gravity_releases",
)
C_INJECTED, C_REMOVED, C_WAITS, C_HOPS, C_HEAPCOLL, C_FREESTOP, C_PLATESTOP, C_BLOCKED, C_GRAVITY = range(9)

STATUS_OK = 0
STATUS_MAX_HOPS = -1

# what made an extra rest particle (redistributed in step 6)
K_HEAPCOLL, K_FREE, K_PLATE = 0, 1, 2

# redistribution target rules (codes of sim.rules.REDISTRIBUTION_RULES)
R_UNIFORM_FREE, R_FREE_NOT_UP, R_FREE_NOT_DOWN, R_BLIND_WALK = 0, 1, 2, 3

# wet blocking rules (codes of sim.rules.WET_BLOCKING_RULES)
W_LANDING, W_CONTACT, W_COLLISION, W_CONTACT_MARK, W_HOP = 0, 1, 2, 3, 4
