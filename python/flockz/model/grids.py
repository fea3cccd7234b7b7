"""The axes of the paper's simulation campaigns, shared by the campaigns and the benchmarks: the
gain grids, and the starting disc that keeps the paper's density at any swarm size.

Each value is rounded so that it is the float its decimal literal (0.075, ...) is, as in the
scenarios' decimal ramps: a grid point then names the same scenario whichever module built it.
"""

from __future__ import annotations

import math
from typing import Final

__all__ = ["PAPER_R_INIT", "PHASE_G_ALI", "PHASE_G_ATT", "TRANSECT_G_ALI", "same_density_r_init"]

#: The transect of figure 3: g_att = 0.5, g_ali 0.025 to 0.4 in steps of 0.025.
TRANSECT_G_ALI: Final[tuple[float, ...]] = tuple(round(0.025 * i, 4) for i in range(1, 17))
#: The phase diagram's axes (figure 2, docs/model.md section 8): g_ali 0 to 0.4 in steps of
#: 0.025, g_att 0.2 to 0.8 in steps of 0.05.
PHASE_G_ALI: Final[tuple[float, ...]] = tuple(round(0.025 * i, 4) for i in range(0, 17))
PHASE_G_ATT: Final[tuple[float, ...]] = tuple(round(0.2 + 0.05 * i, 4) for i in range(0, 13))

#: The radius of the paper's starting disc, for its swarm of ten (m).
PAPER_R_INIT: Final[float] = 5.0


def same_density_r_init(n: int) -> float:
    """The radius of the starting disc (m) that holds ``n`` agents at the density of the paper's
    ten in its disc of PAPER_R_INIT: ``5 m sqrt(n / 10)``, to the millimetre (the finite-size
    campaign's swarms and the benchmarks that time them)."""
    if n < 1:
        raise ValueError(f"agents = {n} is out of range: need at least 1")
    return round(PAPER_R_INIT * math.sqrt(n / 10.0), 3)
