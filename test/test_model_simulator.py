"""Stepping kernel: conservation, schemes, batching, the top-drive (Omega') term, health status."""

import numpy as np
import pytest

from drillsim_ros.model import Simulator, build_rom, kernel, paper_string, rpm_to_rad_s
from drillsim_ros.model.analysis import severity, stick_slip_frequency
from drillsim_ros.model.config import TopDriveConfig
from drillsim_ros.model.laws import BitRockLaw, FlexibleLaw, HystereticLaw

OMEGA = rpm_to_rad_s(120.0)
CFG = paper_string()
ROM = build_rom(CFG)
FREE = BitRockLaw(b0=0.0)  # bit torque off


def modal_energy(sim: Simulator) -> float:
    return float(0.5 * np.sum(sim.v**2 + ROM.stiffness * sim.q**2))


@pytest.mark.parametrize("scheme", ["implicit", "paper"])
def test_energy_conserved_without_damping_and_bit_torque(scheme):
    """Symplectic default stepper: energy error bounded (no drift); explicit Euler gains energy."""
    rom = build_rom(CFG.with_(damping_ratios=(0.0,), default_damping_ratio=0.0))
    sim = Simulator(rom, FREE, scheme=scheme)
    sim.reset(OMEGA, 0.0)
    e0 = float(0.5 * np.sum(sim.v**2))
    energies = []
    for _ in range(100):
        sim.advance(2000)  # 100 s in total
        energies.append(float(0.5 * np.sum(sim.v**2 + rom.stiffness * sim.q**2)))
    drift = max(abs(e / e0 - 1) for e in energies)
    if scheme == "implicit":
        assert drift < 5e-3
        assert abs(energies[-1] / e0 - 1) < 5e-3
    else:
        assert energies[-1] / e0 - 1 > 0.05  # explicit Euler is anti-dissipative: the test can tell


def test_damping_dissipates_energy_at_modal_rate():
    """Free decay of mode 1 alone: energy ~ exp(-2 zeta w t)."""
    sim = Simulator(ROM, FREE)
    sim.reset(0.0, 0.0)
    sim.q[0, 0] = 1.0
    e0 = modal_energy(sim)
    sim.advance(20000)  # 10 s
    zeta, w = ROM.damping_ratios[0], ROM.natural_frequencies_rad_s[0]
    # averaged over a period the energy follows exp(-2 zeta w t); instantaneous ratio within 15 %
    assert modal_energy(sim) / e0 == pytest.approx(np.exp(-2 * zeta * w * 10.0), rel=0.15)


def test_batched_step_equals_single_point_steps():
    pts = [(80.0, 100e3), (120.0, 245e3), (160.0, 22e3), (50.0, 267e3)]
    law = HystereticLaw(beta1=0.56)
    batch = Simulator(ROM, law, n_points=len(pts), parallel=True)
    batch.reset(rpm_to_rad_s(np.array([p[0] for p in pts])), np.array([p[1] for p in pts]))
    batch.advance(20000)
    for i, (rpm, wob) in enumerate(pts):
        one = Simulator(ROM, law)
        one.reset(rpm_to_rad_s(rpm), wob)
        one.advance(20000)
        np.testing.assert_array_equal(one.q[0], batch.q[i])
        assert one.bit_torque_nm[0] == batch.bit_torque_nm[i]


def test_chunked_advance_equals_one_call():
    a = Simulator(ROM, HystereticLaw())
    b = Simulator(ROM, HystereticLaw())
    for s in (a, b):
        s.reset(OMEGA, 245e3)
    a.advance(10000)
    for _ in range(100):
        b.advance(100)
    np.testing.assert_array_equal(a.s, b.s)


def test_top_drive_acceleration_term_rigid_body():
    """Ramp the top drive at a constant rate a with no bit torque: after the transient the bit
    accelerates at a and the surface torque is the torque that accelerates the whole string, J a."""
    a = 0.5
    td = TopDriveConfig(time_constant_s=0.0, max_acceleration_rad_s2=a)
    rom = build_rom(CFG.with_(damping_ratios=(0.5,), default_damping_ratio=0.5))  # quick settle
    sim = Simulator(rom, FREE, top_drive=td)
    sim.reset(0.0, 0.0)
    sim.set_setpoints(omega_set_rad_s=100.0)  # far away: the drive ramps at a_max all the time
    tr = sim.advance(60000, record_every=1)  # 30 s
    late = tr.time_s[:, 0] > 20.0
    assert np.mean(tr.bit_accel_rad_s2[late, 0]) == pytest.approx(a, rel=0.01)
    assert tr.top_speed_rad_s[-1, 0] == pytest.approx(a * 30.0, rel=1e-3)
    assert np.mean(tr.surface_torque_nm[late, 0]) == pytest.approx(rom.total_inertia_kg_m2 * a, rel=0.02)
    # and without the Omega' term the string would not follow: check it is really the term at work
    assert np.std(tr.bit_speed_rad_s[late, 0] - tr.top_speed_rad_s[late, 0]) < 0.1


def test_setpoint_step_goes_through_top_drive_model():
    td = TopDriveConfig(time_constant_s=0.2, max_acceleration_rad_s2=5.0)
    sim = Simulator(ROM, FlexibleLaw(), top_drive=td)
    sim.reset(5.0, 20e3)
    sim.set_setpoints(omega_set_rad_s=10.0)
    tr = sim.advance(400, record_every=1)  # 0.2 s
    dw = np.diff(tr.top_speed_rad_s[:, 0]) / sim.dt
    assert np.max(dw) <= 5.0 + 1e-9  # rate limited
    assert tr.top_speed_rad_s[-1, 0] == pytest.approx(6.0, abs=1e-6)  # 0.2 s at 5 rad/s^2


def test_time_step_convergence_of_default_stepper():
    """First-order in dt: halving dt halves the trajectory difference (reversible law, 4 s)."""
    def run(dt):
        sim = Simulator(ROM, FlexibleLaw(), dt=dt)
        sim.reset(OMEGA, 245e3)
        every = round(1e-2 / dt)
        return sim.advance(round(4.0 / dt), record_every=every).bit_speed_rad_s[:, 0]

    w1, w2, w4 = run(4e-4), run(2e-4), run(1e-4)
    e1, e2 = np.max(np.abs(w1 - w4)), np.max(np.abs(w2 - w4))
    assert e2 < e1
    assert 1.5 < e1 / e2 < 4.5  # first order: e(dt) - e(dt/4) scales 3 : 1 between dt and dt/2


def test_fig11_paper_scheme_acceptance_numbers():
    """Issue acceptance with the paper's scheme: f_rev within 2 % of 0.128 Hz, hysteretic within
    8 %, f_rev > f_14 > f_56, max bit speed > 2 Omega."""
    out = {}
    for key, law, ref in (("rev", FlexibleLaw(), 0.128), ("h14", HystereticLaw(beta1=0.14), 0.126),
                          ("h56", HystereticLaw(beta1=0.56), 0.112)):
        sim = Simulator(ROM, law, scheme="paper")
        sim.reset(OMEGA, 245e3)
        tr = sim.advance(300000, record_every=1)
        keep = tr.time_s[:, 0] >= 50
        w = tr.bit_speed_rad_s[keep, 0]
        out[key] = stick_slip_frequency(tr.time_s[keep, 0], w, OMEGA)
        assert abs(out[key] / ref - 1) < (0.02 if key == "rev" else 0.08)
        assert w.max() > 2 * OMEGA
        assert severity(w, OMEGA) > 1.0
    assert out["rev"] > out["h14"] > out["h56"]


def run_trace(law, scheme, seconds=80.0):
    sim = Simulator(ROM, law, scheme=scheme)
    sim.reset(OMEGA, 245e3)
    tr = sim.advance(round(seconds / sim.dt), record_every=1)
    keep = tr.time_s[:, 0] >= 40
    return tr.bit_speed_rad_s[keep, 0], tr.bit_torque_nm[keep, 0], tr.surface_torque_nm[keep, 0]


def test_default_stepper_has_no_step_rate_torque_oscillation():
    """Explicit scheme: kN m period-2 torque in stick and slip (beta1 = 0.56); default: none."""
    for scheme, limit in (("paper", None), ("implicit", 50.0)):
        w, t, _ = run_trace(HystereticLaw(beta1=0.56), scheme)
        d2 = np.abs(np.diff(t, 2))
        slip = w[1:-1] > 0.3 * OMEGA
        stick = w[1:-1] < 0.05 * OMEGA
        if limit is None:
            assert np.percentile(d2[slip], 90) > 1000.0 and np.max(d2[stick]) > 1000.0
        else:
            assert np.max(d2[slip]) < limit and np.max(d2[stick]) < limit


def test_implicit_bit_equation_is_solved():
    """The published torque satisfies the law at the published speed and acceleration."""
    law = HystereticLaw(beta1=0.14)
    sim = Simulator(ROM, law)
    sim.reset(OMEGA, 245e3)
    for _ in range(50):
        sim.advance(997)
        t = law.torque(sim.bit_speed_rad_s[0], sim.bit_accel_rad_s2[0], 245e3)
        assert sim.bit_torque_nm[0] == pytest.approx(float(t), rel=1e-12, abs=1e-9)


def test_mean_surface_torque_equals_mean_bit_torque_over_whole_cycles():
    w, t, s = run_trace(HystereticLaw(beta1=0.14), "implicit", seconds=120.0)
    from drillsim_ros.model.analysis import stick_onsets
    on = stick_onsets(w, OMEGA)
    sl = slice(on[0], on[-1])
    assert np.mean(s[sl]) == pytest.approx(np.mean(t[sl]), rel=0.01)


def test_blow_up_is_reported_not_raised():
    """Explicit Euler with 40 modes is unstable at this dt (w_40 > 2 zeta / dt)."""
    sim = Simulator(build_rom(CFG, 40), FlexibleLaw(), scheme="paper")
    sim.reset(OMEGA, 245e3)
    sim.advance(200000)
    assert not sim.ok[0]
    assert sim.status[0] in (kernel.STATUS_RUNAWAY, kernel.STATUS_NONFINITE)
    frozen = sim.s.copy()
    sim.advance(100)  # a failed point does not move
    np.testing.assert_array_equal(frozen, sim.s)


def test_stats_severity_matches_trace():
    sim = Simulator(ROM, FlexibleLaw())
    sim.reset(OMEGA, 245e3)
    sim.advance(40000)
    sim.reset_stats()
    tr = sim.advance(40000, record_every=1)
    assert sim.severity()[0] == pytest.approx(float(severity(tr.bit_speed_rad_s[:, 0], OMEGA)))
    assert sim.mean_bit_torque_nm()[0] == pytest.approx(float(np.mean(tr.bit_torque_nm)), rel=1e-12)


def test_invalid_simulator_arguments():
    with pytest.raises(ValueError):
        Simulator(ROM, FlexibleLaw(), scheme="rk4")
    with pytest.raises(ValueError):
        Simulator(ROM, FlexibleLaw(), dt=-1.0)


def test_rom_converges_to_full_fe_reference():
    """Bit speed over the first 8 s (first stick-slip) against the full FE model (Radau)."""
    from drillsim_ros.model.reference import simulate_full_fe

    law = FlexibleLaw()
    ref = simulate_full_fe(CFG, law, OMEGA, 245e3, 8.0, sample_dt_s=0.01)
    assert ref.success
    errs = []
    for m in (3, 10, 30):
        sim = Simulator(build_rom(CFG, m), law, dt=1e-4)
        sim.reset(OMEGA, 245e3)
        w = sim.advance(80000, record_every=100).bit_speed_rad_s[:, 0]
        errs.append(np.sqrt(np.mean((w - ref.bit_speed_rad_s[1:]) ** 2)) / OMEGA)
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.035  # 2.6 % RMS of Omega at m = 30 (dt = 1e-4 s)


@pytest.mark.parametrize("beta1", [0.14, 0.56])
def test_every_grid_point_stays_healthy(beta1):
    """The implicit bit solve converges everywhere on the paper's map range (incl. start-up)."""
    rpm, wob = np.meshgrid(np.linspace(50, 160, 8), np.linspace(22e3, 267e3, 8))
    sim = Simulator(ROM, HystereticLaw(beta1=beta1), n_points=rpm.size)
    sim.reset(rpm_to_rad_s(rpm.ravel()), wob.ravel())
    sim.advance(40000)
    assert sim.ok.all(), sim.status
