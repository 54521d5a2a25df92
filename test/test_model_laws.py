"""Bit/rock laws (Eq. 11-13) at hand-computed points, WOB scaling, symmetry and bounds."""

import math

import numpy as np
import pytest

from drillsim_ros.model.laws import BitRockLaw, FlexibleLaw, HystereticLaw, ReversibleLaw, make_law

RPM = 60 / (2 * math.pi)


def hand_eq12(w_rad_s, a_rad_s2, beta1, b4=0.78, b5=1.1, wob=245e3):
    """Eq. 12/13 written out independently with the paper's numbers (speed in RPM)."""
    x = w_rad_s * RPM
    h = beta1 * math.tanh(10.6 * a_rad_s2) * math.copysign(1, x)
    frac = 2.56 * abs(x) ** b4 * math.copysign(1, x) / (1 + 0.38 * abs(x) ** b5)
    return wob / 245e3 * 3478 * (math.tanh(938 * x) + frac * (1 + h))


@pytest.mark.parametrize("w", [1e-5, 1e-3, 0.05, 1.0, 12.566, 40.0])
@pytest.mark.parametrize("a", [-3.0, -0.01, 0.0, 0.02, 5.0])
def test_hysteretic_law_matches_hand_computation(w, a):
    assert HystereticLaw(beta1=0.56).torque(w, a) == pytest.approx(hand_eq12(w, a, 0.56), rel=1e-12)


def test_known_values():
    # 120 RPM, no acceleration: 3478 (1 + 2.56 120^0.78 / (1 + 0.38 120^1.1))
    t = FlexibleLaw().torque(120 / RPM)
    assert t == pytest.approx(3478 * (1 + 2.56 * 120**0.78 / (1 + 0.38 * 120**1.1)), rel=1e-12)
    assert 8400 < t < 8500
    assert ReversibleLaw().torque(10 / RPM) == pytest.approx(3478 * (1 + 25.6 / 39.0), rel=1e-12)


def test_eq12_reduces_to_eq11():
    w = np.linspace(-5, 30, 101)
    np.testing.assert_allclose(FlexibleLaw(b4=1.0, b5=2.0).torque(w), ReversibleLaw().torque(w), rtol=1e-13)


def test_wob_scaling_is_linear_with_paper_example():
    law = HystereticLaw()
    assert law.torque(5.0, 0.3, 200e3) / law.torque(5.0, 0.3, 245e3) == pytest.approx(200 / 245)
    # Sec. 4's example: at 200 kN the torque is 0.816 times the calibrated one
    assert law.torque(2.0, -0.1, 200e3) == pytest.approx(0.816 * law.torque(2.0, -0.1, 245e3), rel=1e-3)


def test_hysteresis_bounds_and_direction():
    law = HystereticLaw(beta1=0.14)
    rev = FlexibleLaw()
    w = 3.0
    frac_part = rev.torque(w) - 3478 * math.tanh(938 * w * RPM)
    up, down = law.torque(w, 100.0), law.torque(w, -100.0)
    assert up > rev.torque(w) > down  # accelerating path above (Fig. 3, 7)
    assert up - rev.torque(w) == pytest.approx(0.14 * frac_part, rel=1e-9)  # (1 + beta1) bound
    # loop thickness shrinks with speed (fraction term dies out)
    thick = [law.torque(v, 100.0) - law.torque(v, -100.0) for v in (2.0, 20.0, 200.0)]
    assert thick[0] > thick[1] > thick[2]


def test_negative_speed_is_odd_extension():
    law = HystereticLaw(beta1=0.3)
    for w, a in [(0.5, 2.0), (3.0, -1.0), (1e-4, 0.0)]:
        assert law.torque(-w, -a) == pytest.approx(-law.torque(w, a), rel=1e-13)
    assert law.torque(0.0, 5.0) == 0.0


def test_max_torque_bounds_the_law():
    law = HystereticLaw(beta1=0.56)
    w = np.linspace(-50, 50, 20001)
    a = np.where(w > 0, 1e3, -1e3)
    assert np.max(np.abs(law.torque(w, a))) <= law.max_torque_nm() * (1 + 1e-12)
    assert np.max(np.abs(law.torque(w, a))) > 0.99 * law.max_torque_nm()


@pytest.mark.parametrize("kw", [{"b4": 1.2, "b5": 1.1}, {"beta1": 1.5}, {"b0": float("nan")}])
def test_invalid_parameters_rejected(kw):
    with pytest.raises(ValueError):
        HystereticLaw(**kw)


def test_eq11_from_friction_coefficient():
    """b0 = mu W r (Eq. 11): mu 0.3, r 0.108 m at 245 kN gives b0 = 7938 N m."""
    law = ReversibleLaw.from_friction(0.3, 0.108)
    assert law.b0 == pytest.approx(0.3 * 245e3 * 0.108)
    assert law.torque(50.0) == pytest.approx(law.b0 * (1 + 2.56 * 50 * RPM / (1 + 0.38 * (50 * RPM) ** 2)))


def test_make_law_names():
    assert isinstance(make_law("reversible"), FlexibleLaw)
    assert make_law("hysteretic", beta1=0.56).beta1 == 0.56
    assert isinstance(make_law("eq11"), ReversibleLaw)
    with pytest.raises(ValueError, match="unknown model"):
        make_law("coulomb")
    assert isinstance(HystereticLaw(), BitRockLaw)
