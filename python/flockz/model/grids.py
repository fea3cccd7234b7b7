"""The gain grids of the paper's simulation campaigns, shared by the campaigns and the benchmarks.

Each value is rounded so that it is the float its decimal literal (0.075, ...) is, as in the
scenarios' decimal ramps: a grid point then names the same scenario whichever module built it.
"""

from __future__ import annotations

from typing import Final

__all__ = ["PHASE_G_ALI", "PHASE_G_ATT", "TRANSECT_G_ALI"]

#: The transect of figure 3: g_att = 0.5, g_ali 0.025 to 0.4 in steps of 0.025.
TRANSECT_G_ALI: Final[tuple[float, ...]] = tuple(round(0.025 * i, 4) for i in range(1, 17))
#: The phase diagram's axes (figure 2, docs/model.md section 8): g_ali 0 to 0.4 in steps of
#: 0.025, g_att 0.2 to 0.8 in steps of 0.05.
PHASE_G_ALI: Final[tuple[float, ...]] = tuple(round(0.025 * i, 4) for i in range(0, 17))
PHASE_G_ATT: Final[tuple[float, ...]] = tuple(round(0.2 + 0.05 * i, 4) for i in range(0, 13))
