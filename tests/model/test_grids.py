"""The campaigns' shared axes (flockz.model.grids): the gain grids are their decimal literals, and
the starting disc keeps the paper's density at every swarm size."""

from __future__ import annotations

import math

import pytest

from flockz.experiments import finite_size
from flockz.model.grids import (
    PAPER_R_INIT,
    PHASE_G_ALI,
    PHASE_G_ATT,
    TRANSECT_G_ALI,
    same_density_r_init,
)


def test_the_gain_grids_are_the_floats_of_their_decimal_literals() -> None:
    assert TRANSECT_G_ALI == tuple(float(f"0.{25 * i:03d}") for i in range(1, 17))
    assert PHASE_G_ALI[0] == 0.0 and PHASE_G_ALI[1:] == TRANSECT_G_ALI
    assert PHASE_G_ATT == (0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8)


@pytest.mark.parametrize("n", [1, 10, 20, 33, 40, 80, 160, 320, 640])
def test_the_starting_disc_holds_every_swarm_at_the_papers_density(n: int) -> None:
    r = same_density_r_init(n)
    assert r == round(r, 3)
    # Agents per square metre as the paper's ten in its 5-m disc, to the rounding of a millimetre.
    assert n / (math.pi * r * r) == pytest.approx(10 / (math.pi * PAPER_R_INIT ** 2), rel=2e-4)


def test_the_paper_swarm_starts_in_the_papers_disc() -> None:
    assert same_density_r_init(10) == PAPER_R_INIT == 5.0
    assert same_density_r_init(40) == 10.0 and same_density_r_init(160) == 20.0


@pytest.mark.parametrize("n", [0, -3])
def test_a_swarm_without_agents_is_refused_by_name_and_value(n: int) -> None:
    with pytest.raises(ValueError, match=f"agents = {n} is out of range"):
        same_density_r_init(n)


def test_the_finite_size_campaign_starts_its_swarms_at_the_papers_density() -> None:
    for n in finite_size.SIZES:
        assert finite_size.scenario(n, 60.0).params["r_init"] == same_density_r_init(n)
