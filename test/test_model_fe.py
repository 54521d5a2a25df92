"""FE assembly, normal modes and ROM projection against analytic and paper references."""

import math

import numpy as np
import pytest

from drillsim_ros.model import build_rom, load_string_config, paper_string
from drillsim_ros.model.config import ConfigError, Section, StringConfig
from drillsim_ros.model.fe import assemble, normal_modes

PAPER_HZ = [0.1316, 0.4199, 0.7388, 1.0719, 1.4113]


def uniform_bar(n_el: int, length: float = 1000.0) -> StringConfig:
    return StringConfig(sections=(Section("bar", length, 0.14, 0.1, n_el),), rom_modes=5)


def test_uniform_bar_matches_fixed_free_analytic_frequencies():
    """f_k = (2k - 1) c / (4 L), c = sqrt(G / rho); consistent-mass FE converges as h^2."""
    cfg = uniform_bar(200)
    c = math.sqrt(cfg.material.shear_modulus_pa / cfg.material.density_kg_m3)
    exact = np.array([(2 * k - 1) * c / (4 * 1000.0) for k in range(1, 6)])
    f = build_rom(cfg).natural_frequencies_hz
    np.testing.assert_allclose(f, exact, rtol=3e-4)
    assert abs(f[0] / exact[0] - 1) < 1e-5
    err = [abs(build_rom(uniform_bar(n)).natural_frequencies_hz[2] / exact[2] - 1) for n in (25, 50)]
    assert 3.5 < err[0] / err[1] < 4.5  # second-order convergence
    assert np.all(build_rom(uniform_bar(25)).natural_frequencies_hz > exact)  # consistent mass: from above


def test_paper_string_frequencies_to_four_decimals():
    f = build_rom(load_string_config(), 5).natural_frequencies_hz
    assert list(np.round(f, 4)) == PAPER_HZ


def test_file_and_code_configs_agree():
    a, b = load_string_config(), paper_string()
    np.testing.assert_allclose(build_rom(a).stiffness, build_rom(b).stiffness)


def test_modes_are_mass_normalised_and_rom_is_diagonal():
    fe = assemble(paper_string())
    w, phi = normal_modes(fe, 10)
    np.testing.assert_allclose(phi.T @ fe.mass @ phi, np.eye(10), atol=1e-9)
    np.testing.assert_allclose(phi.T @ fe.stiffness @ phi, np.diag(w**2), rtol=1e-9, atol=1e-9)


def test_eq10_initial_condition_is_string_at_rest():
    """Eq. 10 with all modes: Phi q'(0) = -Omega 1 exactly (absolute speed zero everywhere)."""
    cfg = paper_string()
    fe = assemble(cfg)
    rom = build_rom(cfg, fe.n_dof)
    _, phi = normal_modes(fe)
    qdot = rom.initial_modal_velocity(3.0)
    np.testing.assert_allclose(phi @ qdot, -3.0 * np.ones(fe.n_dof), atol=1e-9)
    rom10 = build_rom(cfg)
    assert abs(3.0 + rom10.phi_bit @ rom10.initial_modal_velocity(3.0)) < 0.2  # truncated: close


def test_surface_static_correction_makes_static_torque_exact():
    """A constant bit torque T in static equilibrium gives surface torque T for any m."""
    cfg = paper_string()
    fe = assemble(cfg)
    for m in (2, 10):
        rom = build_rom(cfg, m)
        f = np.zeros(fe.n_dof)
        f[-1] = -5000.0  # bit torque 5 kN m resisting rotation
        u = np.linalg.solve(fe.stiffness, f)
        _, phi = normal_modes(fe, m)
        q = phi.T @ fe.mass @ u  # modal content of the static shape
        assert rom.surface_torque(q, 5000.0) == pytest.approx(5000.0, rel=1e-9)


@pytest.mark.parametrize("bad", [
    {"sections": []},
    {"sections": [{"length_m": -1, "outer_diameter_m": 0.1, "elements": 3}]},
    {"sections": [{"length_m": 10, "outer_diameter_m": 0.1, "inner_diameter_m": 0.2, "elements": 3}]},
    {"sections": [{"length_m": 10, "outer_diameter_m": 0.1}]},
    {"sections": [{"length_m": 10, "outer_diameter_m": 0.1, "elements": 3}], "rom_modes": 5},
    {"sections": [{"length_m": 10, "outer_diameter_m": 0.1, "elements": 3}], "material": {"poisson": 1}},
])
def test_bad_config_is_rejected_with_a_message(bad):
    with pytest.raises(ConfigError) as exc:
        StringConfig.from_mapping(bad)
    assert str(exc.value)


def test_missing_config_file_names_it(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.yaml"):
        load_string_config(tmp_path / "nope.yaml")
