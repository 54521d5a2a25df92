"""The diagnosis finds a hidden effect: generator (Simulator + 50 Hz measurement chain) -> CSV ->
diagnose. Asserts the named causes, parameter recovery, held-out gain and the simulation level.

Runtime: each case simulates ~150 s of drill string (< 0.1 s) and diagnoses ~110 s of 50 Hz data
(1-6 s); the whole file takes about a minute on 2 cores (first run adds numba compilation).
Seeds 0-2 of every effect (the first ones, not a picked subset); docs/diagnosis.md reports 0-5.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from drillsim_ros.diagnosis import diagnose, load_csv
from drillsim_ros.diagnosis.cli import main
from drillsim_ros.diagnosis.synthetic import generate, write_csv

EFFECTS = ("none", "shape", "hysteresis", "shape+hysteresis", "sensor_lag", "rock_variability")
CASES = [(effect, seed) for effect in EFFECTS for seed in (0, 1, 2)]  # the first seeds, not picked


def _far(f: float | None, ref: float) -> float:
    return math.inf if f is None else abs(f - ref)


@pytest.mark.parametrize(("effect", "seed"), CASES)
def test_hidden_effect_is_found(effect: str, seed: int, tmp_path: Path) -> None:
    syn = generate(seed, effect)
    rec = load_csv(write_csv(syn.record, tmp_path / "rec.csv"))
    res = diagnose(rec).result
    assert sorted(res["causes"]) == sorted(syn.causes), (res["causes"], res["rejected"])
    assert res["input"]["cycles"] >= 8
    base = res["baseline"]["heldout_rmse_nm"]
    if not syn.causes:
        assert res["findings"] == [] and res["final"]["law"] == "eq11"
        assert res["final"]["heldout_rmse_nm"] == pytest.approx(base)
        return
    assert res["final"]["heldout_rmse_nm"] < base
    params = {}
    for f in res["findings"]:
        assert f["gain_pct"] > 0 and f["heldout_rmse_after_nm"] < f["heldout_rmse_before_nm"]
        assert f["statistic"]["p_value"] < 0.01
        params.update(f["params"])
    truth = syn.truth
    if "beta1" in truth and "hysteresis" in syn.causes:
        assert params["beta1"] == pytest.approx(truth["beta1"], rel=0.3)
    if "tau_s" in truth:
        assert params["tau_s"] == pytest.approx(truth["tau_s"], rel=0.3)
    if "b0_cv_realised" in truth:
        assert params["b0_cv"] == pytest.approx(truth["b0_cv_realised"], rel=0.3)
    sim = res["simulation"]
    assert sim is not None, res.get("simulation_skipped")
    if effect in ("shape", "hysteresis", "shape+hysteresis", "sensor_lag"):
        fm = sim["measured"]["stick_slip_hz"]
        assert _far(sim["extended"]["stick_slip_hz"], fm) < _far(sim["baseline"]["stick_slip_hz"], fm), sim


def test_cli_json_and_report(tmp_path: Path) -> None:
    syn = generate(0, "hysteresis")
    csv = write_csv(syn.record, tmp_path / "h.csv")
    out = tmp_path / "d.json"
    assert main([str(csv), "--json", str(out), "--report", str(tmp_path / "rep")]) == 0
    res = json.loads(out.read_text())
    for key in ("input", "baseline", "causes", "findings", "rejected", "final", "simulation"):
        assert key in res
    assert set(res["input"]) >= {"samples", "duration_s", "rate_hz", "cycles"}
    assert res["baseline"]["law"] == "eq11" and set(res["baseline"]["params"]) >= {"b0", "b1", "b2", "b3"}
    assert res["causes"] == ["hysteresis"]
    f = res["findings"][0]
    assert set(f) == {
        "cause",
        "evidence",
        "statistic",
        "params",
        "heldout_rmse_before_nm",
        "heldout_rmse_after_nm",
        "gain_pct",
    }
    assert {r["cause"] for r in res["rejected"]} == {"shape", "sensor_lag", "rock_variability"}
    assert {"stick_slip_hz", "ss"} <= set(res["simulation"]["extended"])
    for name in ("report.md", "torque_vs_speed.png", "residuals.png", "bit_speed_sim_vs_measured.png"):
        assert (tmp_path / "rep" / name).stat().st_size > 1000


def test_constant_inputs_from_arguments(tmp_path: Path) -> None:
    """Without surface-speed / WOB columns the simulation level needs them as arguments."""
    syn = generate(1, "none")
    r = syn.record
    r.surface_speed_rad_s = None
    r.wob_n = None
    csv = write_csv(r, tmp_path / "c.csv")
    out = tmp_path / "c.json"
    assert main([str(csv), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["simulation"] is None and "surface speed" in res["simulation_skipped"]
    assert (
        main(
            [
                str(csv),
                "--json",
                str(out),
                "--surface-speed-rad-s",
                f"{syn.surface_rpm * math.pi / 30:.6f}",
                "--wob-n",
                f"{syn.wob_n:.1f}",
            ]
        )
        == 0
    )
    res = json.loads(out.read_text())
    assert res["causes"] == [] and res["simulation"] is not None
