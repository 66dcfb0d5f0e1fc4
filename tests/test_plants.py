"""Default gain ranges of ``tf:`` plants (tb/studies/plants.py)."""

import pytest

from tb.studies.plants import parse_plant


@pytest.mark.parametrize("spec", ["tf:0.268858;1.7629,1", "tf:1;1,1", "tf:3.7;0.002,1"])
def test_a_first_order_lag_gets_kuhns_rule_not_a_rounding_dead_time(spec):
    # A first-order lag has no dead time; the tangent construction's ~1e-19 s of rounding
    # once made ZN's reaction-curve rule give kp_max ~1e19. Kuhn's rule: kp_max = 2 x 2/K.
    ch = parse_plant(spec)
    num, den = spec[3:].split(";")
    k_dc = float(num) / float(den.split(",")[-1])
    assert "Kuhn" in ch.notes
    assert ch.ranges.kp * 15 == pytest.approx(4.0 / k_dc, rel=1e-9)
