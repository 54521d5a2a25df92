"""Reference controllers (soft torque, Z-torque): tuning, filters, and their effect on the paper's rig.

The closed-loop tests run the controller around ``model.Simulator`` at the sim's 100 Hz control
period (controllers/loop.py), the loop the lock-step sim runs over ROS; test_evaluate.py runs the same
controllers as nodes against the sim over real DDS.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from drillsim_ros.controllers import (
    SoftTorqueController,
    SoftTorqueSettings,
    ZTorqueController,
    ZTorqueSettings,
    first_natural_frequency_hz,
    pipe_impedance_nm_s_rad,
    run_closed_loop,
)
from drillsim_ros.controllers.filters import SampleFilter, bandpass_s, lead_s, to_sos

from conftest import REPO, exe_env

DT = 0.01
CONTROLLERS = {
    "soft_torque": lambda: SoftTorqueController(SoftTorqueSettings.for_string()),
    "ztorque": lambda: ZTorqueController(ZTorqueSettings.for_string()),
}


def test_tuning_from_the_paper_string():
    assert first_natural_frequency_hz() == pytest.approx(0.1316, abs=5e-5)  # paper Sec. 4
    # Z = J_p sqrt(G rho) of the drill pipe, by hand: OD 0.140 m, ID 0.119 m, E 220 GPa, nu 0.29
    jp = math.pi / 32 * (0.140**4 - 0.119**4)
    g = 220e9 / (2 * 1.29)
    assert pipe_impedance_nm_s_rad() == pytest.approx(jp * math.sqrt(g * 7800.0), rel=1e-12)
    assert pipe_impedance_nm_s_rad() == pytest.approx(464.93, abs=0.01)
    s = SoftTorqueSettings.for_string()
    assert s.gain_rad_s_per_nm == pytest.approx(1.0 / 464.93, rel=1e-4)
    assert s.top_drive_time_constant_s == 0.2
    z = ZTorqueSettings.for_string()
    assert z.highpass_hz == pytest.approx(0.25 * 0.13159, rel=1e-3)


def test_bandpass_unit_gain_zero_phase_at_centre_and_edges_at_minus_3db():
    f1, r = 0.1316, 3.0
    f = SampleFilter(to_sos([bandpass_s(f1, r)], 1.0, DT))
    h = f.frequency_response(np.array([f1, f1 / r, f1 * r, 1e-4, 10.0]), DT)
    assert abs(h[0]) == pytest.approx(1.0, abs=2e-3) and abs(np.angle(h[0])) < 0.01
    assert abs(h[1]) == pytest.approx(2**-0.5, abs=5e-3) and abs(h[2]) == pytest.approx(2**-0.5, abs=5e-3)
    assert abs(h[3]) < 3e-3 and abs(f.dc_gain) < 1e-9          # mean torque not fed back
    assert abs(h[4]) < 0.05                                     # higher modes barely touched


def test_lead_undoes_the_top_drive_lag_around_the_first_mode():
    tau, w = 0.2, 2 * math.pi * 0.1316
    lead = SampleFilter(to_sos([lead_s(tau)], 1.0, DT)).frequency_response(np.array([0.1316]), DT)[0]
    drive = 1.0 / (1j * w * tau + 1.0)           # TopDriveConfig: first-order speed loop
    assert abs(lead * drive) == pytest.approx(1.0, abs=0.01)
    assert abs(np.angle(lead * drive)) < math.radians(1.5)   # vs 9.4 deg lag uncompensated
    assert abs(np.angle(drive)) > math.radians(9.0)


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_disabled_passes_reference_and_switch_on_is_bumpless(name):
    c = CONTROLLERS[name]()
    torque = 8000.0 + 3000.0 * np.sin(2 * np.pi * 0.12 * DT * np.arange(3000))
    c.enabled = False
    outs = [c.update(t, 12.5) for t in torque[:2000]]
    assert outs == [12.5] * 2000                                 # exactly the reference
    c.enabled = True
    first = c.update(torque[2000], 12.5)
    assert abs(first - 12.5) > 0.1 and first == 12.5 + c.correction_rad_s  # acts at once, running state
    on = [first, *(c.update(t, 12.5) for t in torque[2001:])]
    assert max(abs(np.diff(on))) < 0.2                           # no jump at switch-on
    assert abs(np.mean(on) - 12.5) < 0.5                         # mean speed kept (zero DC gain)


def test_nonfinite_input_holds_the_last_correction_and_limits_hold():
    c = ZTorqueController(ZTorqueSettings.for_string(max_correction_rad_s=2.0, max_setpoint_rad_s=14.0))
    for k in range(300):
        u = c.update(8000.0 + 5000.0 * math.sin(0.8 * k * DT), 12.5)
        assert 10.5 - 1e-12 <= u <= 14.0
    last = c.correction_rad_s
    assert c.update(math.nan, 12.5) == 12.5 and c.rejected == 1 and c.correction_rad_s == last
    assert math.isnan(c.update(8000.0, math.inf))
    # a NaN torque used to answer the bare reference even above max_setpoint_rad_s
    assert c.update(math.nan, 20.0) == 14.0 and c.update(math.inf, -3.0) == 0.0


@pytest.mark.parametrize("bad", [dict(gain_rad_s_per_nm=-1.0), dict(gain_rad_s_per_nm=math.nan),
                                 dict(center_frequency_hz=30.0), dict(bandwidth_ratio=1.0)])
def test_soft_torque_refuses_bad_settings(bad):
    with pytest.raises(ValueError):
        SoftTorqueController(SoftTorqueSettings.for_string(**bad))


def test_ztorque_refuses_bad_settings():
    for bad in (dict(impedance_factor=0.0), dict(highpass_hz=0.0), dict(impedance_nm_s_rad=-5.0)):
        with pytest.raises(ValueError):
            ZTorqueController(ZTorqueSettings.for_string(**bad))


@pytest.mark.parametrize("law", ["reversible", "h014"])
@pytest.mark.parametrize("name", [*sorted(CONTROLLERS), None])
def test_closed_loop_on_the_paper_rig(name, law):
    """120 RPM, 245 kN: SS > 1 open loop; each controller brings it below 0.3 within 60 s (SS over
    the last 30 s of the 60 s), and without a controller it stays > 1."""
    model, beta1 = ("reversible", 0.0) if law == "reversible" else ("hysteretic", 0.14)
    c = CONTROLLERS[name]() if name else None
    r = run_closed_loop(c, off_s=20.0, on_s=60.0, model=model, beta1=beta1)
    t = r.time_s
    assert r.severity((t > 10.0) & (t <= 20.0)) > 1.0
    ss = r.severity(t > 50.0)
    if name is None:
        assert ss > 1.0
    else:
        assert ss < 0.3
        assert abs(np.mean(r.top_speed_rad_s[t > 50.0]) - 4 * np.pi) < 0.05 * 4 * np.pi  # mean kept


# -- the nodes, across processes over real DDS ------------------------------------------------------
@pytest.mark.parametrize("exe", ["soft_torque", "ztorque"])
def test_node_answers_every_torque_and_enabled_switches_at_runtime(start_exe, exe):
    """One setpoint per torque message (a lock-step controller); the reference topic is tracked;
    ``enabled`` false (set at runtime over the parameter service) passes the reference through."""
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_msgs.msg import Float64

    from conftest import wait_for

    start_exe(exe)
    rclpy.init()
    node = rclpy.create_node("test_ctl_client")
    got: list[float] = []
    try:
        pub_t = node.create_publisher(Float64, "top_drive/torque", 10)
        pub_r = node.create_publisher(Float64, "top_drive/speed_reference", 10)
        node.create_subscription(Float64, "top_drive/speed_setpoint", lambda m: got.append(m.data), 10)
        spin = lambda: rclpy.spin_once(node, timeout_sec=0.02)  # noqa: E731

        def connected():
            spin()
            return (pub_t.get_subscription_count() > 0
                    and node.count_publishers("top_drive/speed_setpoint") > 0)
        assert wait_for(connected, 30.0), "controller node did not come up"

        def exchange(torques, ref):
            n0 = len(got)
            for k, t in enumerate(torques):
                pub_r.publish(Float64(data=ref))
                pub_t.publish(Float64(data=float(t)))
                assert wait_for(lambda k=k: (spin(), len(got) >= n0 + k + 1)[1], 10.0)
            return got[n0:]

        torque = 8000.0 + 3000.0 * np.sin(2 * np.pi * 0.13 * DT * np.arange(150))
        on = exchange(torque, 10.0)
        assert len(on) == 150                                   # one answer per state message
        assert max(abs(np.array(on) - 10.0)) > 0.5              # it acts, around the reference
        cli = node.create_client(SetParameters, f"/{exe}/set_parameters")
        assert cli.wait_for_service(timeout_sec=10.0)
        fut = cli.call_async(SetParameters.Request(parameters=[Parameter(
            name="enabled", value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=False))]))
        assert wait_for(lambda: (spin(), fut.done())[1], 10.0) and fut.result().results[0].successful
        off = exchange(torque[:50], 11.0)
        assert off == [11.0] * 50                               # reference passed through, still answering
        bad = cli.call_async(SetParameters.Request(parameters=[Parameter(
            name="max_setpoint_rad_s", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                            double_value=-1.0))]))
        assert wait_for(lambda: (spin(), bad.done())[1], 10.0)
        assert not bad.result().results[0].successful          # refused with a reason, node keeps running
        assert exchange(torque[:5], 11.0) == [11.0] * 5
    finally:
        node.destroy_node()
        rclpy.shutdown()


@pytest.mark.parametrize("exe", ["soft_torque", "ztorque"])
def test_node_refuses_a_bad_parameter_at_start(exe):
    r = subprocess.run([sys.executable, "-m", "drillsim_ros", exe, "--ros-args", "-p",
                        "string_config:=/nonexistent.yaml"], cwd=REPO, env=exe_env(),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "nonexistent" in (r.stdout + r.stderr)


def test_sample_filter_equals_scipy_sosfilt():
    """The per-sample recursion is scipy's (sosfilt with carried state), to the last bit, also after
    a steady-state reset."""
    from scipy import signal

    sos = to_sos([bandpass_s(0.13, 3.0), lead_s(0.2)], 1.0 / 465.0, DT)
    x = 8000.0 + np.random.default_rng(3).normal(0.0, 2000.0, 3000)
    f = SampleFilter(sos)
    f.reset(x[0])
    got = np.array([f.step(v) for v in x])
    want, _ = signal.sosfilt(sos, x, zi=signal.sosfilt_zi(sos) * x[0])
    assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want))
