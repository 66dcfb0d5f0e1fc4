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


# --- design-based range rules (issue 20): a lightly damped pair and an integrating plant ---

N_D = 10.0          # the tf: channel's derivative_n (tau_d = Kd / N)


def test_a_lightly_damped_pair_gets_the_pair_cancelling_rule():
    # K wn^2 / (s^2 + 2 zeta wn s + wn^2), K 2, wn 10 rad/s, zeta 0.1: the PID's zeros cancel
    # the pair, L = K Ki / (s (1 + tau s)) with tau = Kd/N = Ki/(N wn^2); the technical
    # optimum K Ki tau = 1/2 gives Ki = wn sqrt(N / (2 K)); tops = 2 x the design
    k, wn, zeta = 2.0, 10.0, 0.1
    ch = parse_plant(f"tf:{k * wn ** 2};1,{2 * zeta * wn},{wn ** 2}")
    assert ch.derivative_n == N_D
    ki = wn * (N_D / (2.0 * k)) ** 0.5
    assert 15 * ch.ranges.ki == pytest.approx(2.0 * ki, rel=1e-9)
    assert 15 * ch.ranges.kd == pytest.approx(2.0 * ki / wn ** 2, rel=1e-9)
    assert 15 * ch.ranges.kp == pytest.approx(2.0 * 2.0 * zeta * ki / wn, rel=1e-9)
    assert "pair-cancelling rule" in ch.notes


def test_the_pair_cancelling_rule_counts_the_uncancelled_lag():
    # (s + 1)(s^2 + 0.2 s + 1), issue 20's example: T_rest = 1 s, K = 1, wn = 1:
    # Ki (Ki / N + 1) = 1/2
    ch = parse_plant("tf:1;1,1.2,1.2,1")
    ki = (-1.0 + (1.0 + 2.0 / N_D) ** 0.5) / (2.0 / N_D)
    assert ki * (ki / N_D + 1.0) == pytest.approx(0.5)
    assert 15 * ch.ranges.ki == pytest.approx(2.0 * ki, rel=1e-6)
    assert 15 * ch.ranges.kd == pytest.approx(2.0 * ki, rel=1e-6)
    assert 15 * ch.ranges.kp == pytest.approx(2.0 * 0.2 * ki, rel=1e-6)


def test_an_integrating_plant_gets_the_integrating_pd_rule():
    # K_v / (s (T s + 1)), K_v 2, T 0.5 s: Kd = Kp T puts the derivative's zero on the lag,
    # L = K_v Kp / (s (1 + tau s)) with tau = Kd/N = Kp T/N; the technical optimum
    # K_v Kp tau = 1/2 gives Kp = sqrt(N / (2 K_v T)); Ki = K_v Kp^2 / 4 (SIMC's 4/(K_v Kp))
    kv, t = 2.0, 0.5
    ch = parse_plant(f"tf:{kv};{t},1,0")
    kp = (N_D / (2.0 * kv * t)) ** 0.5
    assert 15 * ch.ranges.kp == pytest.approx(2.0 * kp, rel=1e-9)
    assert 15 * ch.ranges.ki == pytest.approx(2.0 * kv * kp ** 2 / 4.0, rel=1e-9)
    assert 15 * ch.ranges.kd == pytest.approx(2.0 * kp * t, rel=1e-9)
    assert "integrating PD rule" in ch.notes


def test_the_integrating_pd_rule_counts_the_smaller_lags_as_dead_time():
    # K_v / (s (T1 s + 1)(T2 s + 1)): theta = T2; K_v Kp (T1 Kp/N + theta) = 1/2
    kv, t1, t2 = 1.5, 2.0, 0.1
    ch = parse_plant(f"tf:{kv};{t1 * t2},{t1 + t2},1,0")
    assert "integrating PD rule" in ch.notes
    kp = 15 * ch.ranges.kp / 2.0
    assert kv * kp * (t1 * kp / N_D + t2) == pytest.approx(0.5, rel=1e-6)
    assert 15 * ch.ranges.kd == pytest.approx(2.0 * kp * t1, rel=1e-6)


@pytest.mark.parametrize("spec, old", [
    # the rule values before the design-based rules (2 x ZN, Ki = Kp / T_sum): unchanged
    ("tf:1;1,3,3,1", (9.600000000003169, 3.199999999931818, 4.353118474163559)),
    ("tf:2;10,1;delay=0.5", (19.23332789199468, 1.831745513523303, 4.7146836591293715)),
    ("tf:1.5;2,3,1", (16.567829523159553, 5.5226098410531845, 3.2000082387672726)),
    ("tf:1.2;0.5,0.6,1", (8.516280779225182, 2.554884233767555, 1.20213690940821)),
    ("tf:0.01;0.005,0.06,0.1001", (335.4860428508645, 559.7025481561923, 8.973273593320352)),
])
def test_other_plants_keep_the_zn_rule(spec, old):
    ch = parse_plant(spec)
    assert "2 x ZN" in ch.notes
    assert [15 * g for g in (ch.ranges.kp, ch.ranges.ki, ch.ranges.kd)] == pytest.approx(
        old, rel=1e-9)


def _best_robust_iae(ev, ki_code):
    """Smallest small-signal IAE with Ms <= 1.6 over the 256 codes with this Ki code."""
    import numpy as np
    from tb.studies.linear_check import grid_check
    kp, kd = np.meshgrid(np.arange(16), np.arange(16), indexing="ij")
    codes = np.stack([kp.ravel(), np.full(256, ki_code), kd.ravel()], axis=1)
    g = grid_check(ev, codes)
    ok = np.asarray(g["stable"]) & (np.asarray(g["ms"], dtype=float) <= 1.6)
    return float(np.where(ok, np.asarray(g["iae"], dtype=float), np.inf).min())


def test_a_lightly_damped_plants_robust_optimum_is_no_longer_on_the_top_ki_code():
    # K 2, wn 50 rad/s, zeta 0.08 (a family 'light' member's shape). Under the old rule
    # (2 x ZN, Ki = Kp/T_sum; given explicitly) the best code with Ms <= 1.6 sat on the top Ki
    # code ((1, 15, 3) of all 4096). Under the pair-cancelling rule a mid-range Ki code beats
    # every Ki = 15 code (so the optimum is off the top; over all 4096 codes it is (0, 8, 8)),
    # and by far the old optimum.
    from tb.studies.fitness_modes import make_evaluator
    spec = "tf:2;0.0004,0.0032,1"
    old = make_evaluator(spec, kp_max=2.562, ki_max=5.124, kd_max=0.01353)
    new = make_evaluator(spec)
    assert "pair-cancelling rule" in new.channel.notes
    mid = _best_robust_iae(new, 8)
    assert mid < _best_robust_iae(new, 15) and mid < 0.5 * _best_robust_iae(old, 15)
