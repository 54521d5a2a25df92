"""``reproduce`` end to end (fast path): the JSON carries computed numbers meeting the acceptance."""

import json
import subprocess
import sys

import pytest

from conftest import REPO, exe_env

PAPER_HZ = [0.1316, 0.4199, 0.7388, 1.0719, 1.4113]


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    r = subprocess.run([sys.executable, "-m", "drillsim_ros", "reproduce", "--no-maps", "--no-convergence",
                        "--out", str(out), "--json", str(out / "r.json")], cwd=REPO, env=exe_env(),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out, json.loads((out / "r.json").read_text())


def test_json_meets_issue_acceptance(reproduction):
    _, d = reproduction
    assert [round(f, 4) for f in d["natural_frequencies_hz"]] == PAPER_HZ
    f = d["stick_slip_hz"]
    assert abs(f["reversible"] / 0.128 - 1) < 0.02
    assert abs(f["hysteretic_14"] / 0.126 - 1) < 0.08
    assert abs(f["hysteretic_56"] / 0.112 - 1) < 0.08
    assert f["reversible"] > f["hysteretic_14"] > f["hysteretic_56"]
    assert all(r > 2.0 for r in d["max_bit_speed_ratio"].values())
    dflt = d["default_stepper"]
    assert set(dflt) == {"stick_slip_hz", "max_bit_speed_ratio"}
    # the default stepper applies the full hysteresis loop: lower frequency, stronger slip
    assert dflt["stick_slip_hz"]["hysteretic_56"] < f["hysteretic_56"]
    assert dflt["max_bit_speed_ratio"]["hysteretic_56"] > d["max_bit_speed_ratio"]["hysteretic_56"]
    assert abs(dflt["stick_slip_hz"]["reversible"] / f["reversible"] - 1) < 0.01


def test_report_and_figures_written(reproduction):
    out, _ = reproduction
    text = (out / "reproduction.md").read_text()
    assert "0.1316" in text and "(50, 50)" in text
    for png in ("fig11_bit_speed.png", "stick_phase_hysteretic_14.png"):
        assert (out / "figures" / png).stat().st_size > 10_000


def test_bad_string_config_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("sections: []\n")
    r = subprocess.run([sys.executable, "-m", "drillsim_ros", "reproduce", "--string-config", str(bad),
                        "--out", str(tmp_path)], cwd=REPO, env=exe_env(), capture_output=True, text=True)
    assert r.returncode == 2 and "section" in r.stderr
