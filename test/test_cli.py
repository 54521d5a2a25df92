"""Every executable runs as ``python -m drillsim_ros <exe> --help``; unknown ones exit 2."""

import subprocess
import sys

import pytest

from drillsim_ros.__main__ import EXECUTABLES

from conftest import REPO, exe_env


@pytest.mark.parametrize("exe", sorted(EXECUTABLES))
def test_help(exe):
    r = subprocess.run([sys.executable, "-m", "drillsim_ros", exe, "--help"], cwd=REPO, env=exe_env(),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "usage" in r.stdout.lower()


def test_unknown_executable_exits_2():
    r = subprocess.run([sys.executable, "-m", "drillsim_ros", "drill_faster"], cwd=REPO, env=exe_env(),
                       capture_output=True, text=True)
    assert r.returncode == 2 and "unknown executable" in r.stderr


def test_setup_py_lists_every_executable():
    text = (REPO / "setup.py").read_text()
    for exe in EXECUTABLES:
        assert f'"{exe}"' in text
