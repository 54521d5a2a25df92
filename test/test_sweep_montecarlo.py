"""Monte Carlo stability maps: the random-rock process, zero variance = deterministic map, a
brute-force reference run by run through Simulator, reproducibility, CLI contract."""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import numpy as np
import pytest

from drillsim_ros.model import Simulator, build_rom, load_string_config, make_law, rpm_to_rad_s
from drillsim_ros.sweep import SweepSpec, run_map
from drillsim_ros.sweep.executors import run_mc_map
from drillsim_ros.sweep.montecarlo import MonteCarloSpec, rock_factors, wilson_interval

from conftest import REPO, exe_env

SHORT = SweepSpec(model="hysteretic", beta1=0.14, sim_time_s=8.0, settle_time_s=4.0)
RPM, WOB = np.array([70.0, 120.0, 160.0]), np.array([60.0, 150.0, 267.0])


def test_rock_process_is_lognormal_ou_with_requested_cv_and_correlation():
    mc = MonteCarloSpec(n_samples=1, b0_cv=0.3, b0_corr_s=2.0)
    hold = 0.1
    f = rock_factors(mc, np.arange(3000), 0, 200, hold)  # 3000 independent streams x 200 holds
    assert np.all(f > 0)
    assert f.mean() == pytest.approx(1.0, abs=0.01)           # mean 1
    assert f.std() / f.mean() == pytest.approx(0.3, rel=0.03)  # CV
    x = np.log(f)
    s2 = math.log1p(0.3**2)
    assert x[:, 0].var() == pytest.approx(s2, rel=0.08)        # stationary from t = 0
    for lag in (1, 10, 20):  # exp(-lag hold / T)
        c = np.mean((x[:, lag:] - x.mean()) * (x[:, :-lag] - x.mean())) / x.var()
        assert c == pytest.approx(math.exp(-lag * hold / 2.0), abs=0.02)
    assert np.all(rock_factors(MonteCarloSpec(b0_cv=0.0), np.arange(5), 3, 50, hold) == 1.0)
    frozen = rock_factors(MonteCarloSpec(b0_cv=0.2, b0_corr_s=math.inf), np.arange(5), 0, 30, hold)
    assert np.all(frozen == frozen[:, :1]) and np.ptp(frozen[:, 0]) > 0  # constant per run


def test_zero_cv_reproduces_the_deterministic_map_exactly():
    det = run_map(SHORT, RPM, WOB, executor="serial")
    mc = run_mc_map(SHORT, MonteCarloSpec(n_samples=3, b0_cv=0.0, seed=5), RPM, WOB, executor="threads")
    st = mc.stats()
    assert set(np.unique(st["p_stick_slip"])) <= {0.0, 1.0}
    np.testing.assert_array_equal(st["p_stick_slip"] == 1.0, det.ss >= 0.5)
    for k in range(3):  # every run is the deterministic run, bit for bit: the factor is exactly 1
        np.testing.assert_array_equal(mc.ss[:, :, k], det.ss)
    np.testing.assert_allclose(st["ss_mean"], det.ss, rtol=1e-15)  # (a + a + a) / 3 may round
    np.testing.assert_array_equal(st["ss_p10"], det.ss)
    assert 0 < np.sum(det.ss >= 0.5) < det.ss.size       # the grid straddles the boundary


def _reference_run(spec: SweepSpec, seed: int, i: int, j: int, rpm: float, wob_kn: float, cv: float,
                   corr_s: float, beta1_cv: float) -> float:
    """One run from scratch: the documented streams, OU recursion and beta1 draw, one Simulator(1)."""
    hold_steps = round(min(0.1, corr_s / 20) / spec.dt_s)
    n_holds = math.ceil(spec.total_steps / hold_steps)
    z = np.random.default_rng(np.random.SeedSequence([seed, i, j])).standard_normal(n_holds)
    s = math.sqrt(math.log(1 + cv * cv))
    a = math.exp(-hold_steps * spec.dt_s / corr_s)
    x = [-s * s / 2 + s * z[0]]
    for k in range(1, n_holds):
        x.append(-s * s / 2 + a * (x[-1] + s * s / 2) + s * math.sqrt(1 - a * a) * z[k])
    sb = math.sqrt(math.log(1 + beta1_cv**2))
    zb = np.random.default_rng(np.random.SeedSequence([seed, 2**32 - 1, j])).standard_normal()
    beta1 = min(max(spec.beta1 * math.exp(sb * zb - sb * sb / 2), 0.0), 0.99)
    cfg = load_string_config(None)
    sim = Simulator(build_rom(cfg), make_law("hysteretic", beta1=beta1, beta2=spec.beta2),
                    top_drive=cfg.top_drive, n_points=1)
    sim.reset(rpm_to_rad_s(rpm), wob_kn * 1e3)
    assert spec.settle_steps % hold_steps == 0
    for k in range(n_holds):
        if k * hold_steps == spec.settle_steps:
            sim.reset_stats()
        sim.set_rock_factor(math.exp(x[k]))
        sim.advance(min(hold_steps, spec.total_steps - k * hold_steps))
    assert sim.ok[0]
    return float(sim.severity()[0])


def test_probability_matches_brute_force_reference():
    spec = SweepSpec(model="hysteretic", beta1=0.14, sim_time_s=8.0, settle_time_s=4.0)
    rpm, wob = np.array([90.0, 130.0]), np.array([120.0])
    mc = MonteCarloSpec(n_samples=8, b0_cv=0.4, b0_corr_s=1.0, beta1_cv=0.3, seed=11)
    m = run_mc_map(spec, mc, rpm, wob, executor="threads", workers=2)
    st = m.stats()
    for i, r in enumerate(rpm):
        ref = np.array([_reference_run(spec, 11, i, j, r, wob[0], 0.4, 1.0, 0.3) for j in range(8)])
        # same runs to rounding: the reference's OU recursion rounds differently (1e-16 in the
        # factor), which the stick-slip dynamics carry to ~1e-10 in SS
        np.testing.assert_allclose(m.ss[i, 0], ref, rtol=1e-8)
        k = int(np.sum(ref >= 0.5))
        p = k / 8
        assert st["p_stick_slip"][i, 0] == p
        zz = 1.959963984540054**2  # Wilson score interval, by hand
        centre = (p + zz / 16) / (1 + zz / 8)
        half = math.sqrt(zz) * math.sqrt(p * (1 - p) / 8 + zz / 256) / (1 + zz / 8)
        assert st["p_lo"][i, 0] == pytest.approx(max(0.0, centre - half), abs=1e-12)
        assert st["p_hi"][i, 0] == pytest.approx(min(1.0, centre + half), abs=1e-12)
        assert st["ss_mean"][i, 0] == pytest.approx(ref.mean(), rel=1e-8)
        assert st["ss_p10"][i, 0] == pytest.approx(np.quantile(ref, 0.1), rel=1e-8)
    assert 0.0 < st["p_stick_slip"][0, 0] < 1.0 or 0.0 < st["p_stick_slip"][1, 0] < 1.0  # truly random
    assert len(set(m.beta1)) == 8


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(np.array([0, 5, 10]), np.array([10, 10, 10]))
    e = 1.959963984540054**2 / 10
    top = e / (1 + e)  # closed form of the upper end at k = 0 (and 1 - lower end at k = n)
    np.testing.assert_allclose(lo, [0.0, 0.2365931, 1 - top], atol=1e-7)
    np.testing.assert_allclose(hi, [top, 0.7634069, 1.0], atol=1e-7)
    assert top == pytest.approx(0.27754, abs=1e-5)


def test_independent_of_chunking_and_executor():
    mc = MonteCarloSpec(n_samples=3, b0_cv=0.3, b0_corr_s=2.0, seed=3)
    a = run_mc_map(SHORT, mc, RPM, WOB, executor="serial")
    b = run_mc_map(SHORT, mc, RPM, WOB, executor="threads", workers=2, chunk_size=2)
    np.testing.assert_array_equal(a.ss, b.ss)
    c = run_mc_map(SHORT, MonteCarloSpec(n_samples=3, b0_cv=0.3, b0_corr_s=2.0, seed=4), RPM, WOB)
    assert not np.array_equal(a.ss, c.ss)


def test_cli_monte_carlo_contract_and_same_seed_same_file(tmp_path):
    args = [sys.executable, "-m", "drillsim_ros", "stability_map", "--rpm", "80,160", "--wob-kn", "60,267",
            "--model", "hysteretic", "--sim-time", "17", "--settle", "1", "--monte-carlo", "4",
            "--b0-cv", "0.2", "--b0-corr-s", "3", "--beta1-cv", "0.1", "--seed", "7", "--no-progress"]
    texts = []
    for k in range(2):
        out = tmp_path / f"m{k}"
        p = subprocess.run([*args, "--out", str(out)] + (["--no-png"] if k else []), cwd=REPO, env=exe_env(),
                           capture_output=True, text=True, timeout=180)
        assert p.returncode == 0, p.stderr
        texts.append((out / "stability_map.csv").read_text())
    assert texts[0] == texts[1]
    rows = list(csv.DictReader(texts[0].splitlines()))
    assert list(rows[0]) == ["rpm", "wob_kn", "p_stick_slip", "p_lo", "p_hi", "ss_mean", "ss_p10", "ss_p90"]
    assert len(rows) == 4
    for r in rows:
        p, lo, hi = float(r["p_stick_slip"]), float(r["p_lo"]), float(r["p_hi"])
        assert p in (0.0, 0.25, 0.5, 0.75, 1.0) and lo <= p <= hi
        assert float(r["ss_p10"]) <= float(r["ss_mean"]) <= float(r["ss_p90"]) or p in (0.0, 1.0)
    png = (tmp_path / "m0" / "stability_map.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_failed_runs_are_excluded_and_counted_never_numbers():
    from drillsim_ros.sweep.montecarlo import aggregate

    ss = np.array([[0.2, 0.7, np.nan, 0.9], [np.nan] * 4, [0.1, 0.2, 0.3, 0.4]])
    a = aggregate(ss)
    assert a["n_valid"].tolist() == [3, 0, 4]
    assert a["p_stick_slip"][0] == pytest.approx(2 / 3) and a["p_stick_slip"][2] == 0.0
    assert a["ss_mean"][0] == pytest.approx(0.6) and a["ss_p90"][2] == pytest.approx(0.37)
    assert all(np.isnan(a[k][1]) for k in ("p_stick_slip", "p_lo", "p_hi", "ss_mean", "ss_p10", "ss_p90"))
