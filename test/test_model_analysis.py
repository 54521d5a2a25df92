"""Stick-slip severity and frequency estimators on signals with known answers."""

import numpy as np
import pytest

from drillsim_ros.model.analysis import severity, stick_onsets, stick_slip_frequency


def stick_slip_signal(f_hz=0.13, omega=12.0, t_end=60.0, dt=1e-3, noise=0.0, seed=0):
    t = np.arange(0, t_end, dt)
    phase = (t * f_hz) % 1.0
    w = np.where(phase < 0.4, 0.0, 2.4 * omega * np.sin(np.pi * (phase - 0.4) / 0.6))
    w = w + noise * np.random.default_rng(seed).standard_normal(t.size)
    return t, w


def test_frequency_of_synthetic_stick_slip():
    t, w = stick_slip_signal()
    assert stick_slip_frequency(t, w, 12.0) == pytest.approx(0.13, rel=2e-3)


def test_noise_does_not_add_cycles():
    t, w = stick_slip_signal(noise=0.4)  # noise crosses the stick threshold many times
    assert stick_slip_frequency(t, w, 12.0) == pytest.approx(0.13, rel=5e-3)


def test_no_stick_slip_gives_nan():
    t = np.linspace(0, 30, 3000)
    assert np.isnan(stick_slip_frequency(t, 12 + np.sin(t), 12.0))
    assert len(stick_onsets(12 + np.sin(t), 12.0)) == 0


def test_severity_definition():
    _, w = stick_slip_signal()
    assert severity(w, 12.0) == pytest.approx(1.2, rel=1e-3)  # (2.4 Omega - 0) / (2 Omega)
    assert severity(12 + 0.5 * np.sin(np.linspace(0, 20, 999)), 12.0) == pytest.approx(0.5 / 12, rel=1e-3)
