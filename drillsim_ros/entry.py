"""console_scripts targets: each executable is ``python -m drillsim_ros <exe>`` under another name."""

import sys

from .__main__ import main


def _run(name: str) -> None:
    sys.exit(main([name, *sys.argv[1:]]))


def sim() -> None:
    _run("sim")


def replay() -> None:
    _run("replay")


def sweep() -> None:
    _run("sweep")


def stability_map() -> None:
    _run("stability_map")


def diagnose() -> None:
    _run("diagnose")


def reproduce() -> None:
    _run("reproduce")
