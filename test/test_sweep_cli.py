"""``python -m drillsim_ros stability_map``: exit codes, files, CSV layout, summary contract."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import pytest

from drillsim_ros.sweep.cli import main

from conftest import REPO, exe_env

BASE = ["--rpm", "60:160:100", "--wob-kn", "22,267", "--model", "hysteretic", "--sim-time", "30",
        "--settle", "20"]


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "--wob-kn" in capsys.readouterr().out


@pytest.mark.parametrize("bad", [
    ["--rpm", "abc"], ["--rpm", "160:50:5"], ["--rpm", "0,60"], ["--wob-kn", "1:2"], ["--wob-kn", "-5,5"],
    ["--model", "linear"], ["--sim-time", "10", "--settle", "10"], ["--settle", "-1"], ["--beta1", "1.5"],
    ["--sim-time", "nan"], ["--string-config", "/nonexistent.yaml"], ["--workers", "0"],
])
def test_bad_arguments_exit_2_with_message(bad, tmp_path, capsys):
    args = list(BASE)
    for k in range(0, len(bad), 2):  # override the option in BASE or append it
        if bad[k] in args:
            args[args.index(bad[k]) + 1] = bad[k + 1]
        else:
            args += bad[k:k + 2]
    with pytest.raises(SystemExit) as e:
        rc = main([*args, "--out", str(tmp_path / "o")])
        raise SystemExit(rc)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "error:" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "summary.json").exists()


def test_missing_required_exits_2(tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["--rpm", "60", "--wob-kn", "22", "--model", "reversible"])  # no --out
    assert e.value.code == 2


def test_cli_subprocess_writes_three_files(tmp_path):
    out = tmp_path / "map"
    p = subprocess.run([sys.executable, "-m", "drillsim_ros", "stability_map", *BASE, "--out", str(out)],
                       cwd=REPO, env=exe_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr  # no progress bar when stderr is not a terminal
    rows = list(csv.DictReader((out / "stability_map.csv").open()))
    assert list(rows[0]) == ["rpm", "wob_kn", "ss"]
    assert [(float(r["rpm"]), float(r["wob_kn"])) for r in rows] == [(60, 22), (60, 267), (160, 22),
                                                                     (160, 267)]
    ss = {(float(r["rpm"]), float(r["wob_kn"])): float(r["ss"]) for r in rows}
    assert ss[(160, 22)] < 0.5 < 1.0 < ss[(60, 267)]
    s = json.loads((out / "summary.json").read_text())
    assert s["grid"]["rpm"] == [60.0, 160.0] and s["grid"]["wob_kn"] == [22.0, 267.0]
    assert s["model"]["name"] == "hysteretic" and s["model"]["beta1"] == 0.14
    assert s["wall_s"] > 0 and s["point_steps"] == 4 * 60000
    assert math.isclose(s["point_steps_per_s"], s["point_steps"] / s["wall_s"], rel_tol=1e-3)
    assert s["n_failed"] == 0
    png = (out / "stability_map.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_cli_bad_args_subprocess_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "drillsim_ros", "stability_map", "--rpm", "5:1:1",
                        "--wob-kn", "22", "--model", "reversible", "--out", str(tmp_path)],
                       cwd=REPO, env=exe_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "--rpm" in p.stderr and "Traceback" not in p.stderr
