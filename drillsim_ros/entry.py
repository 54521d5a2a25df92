"""console_scripts target: ``<exe>`` (as ``ros2 run drillsim_ros <exe>`` starts it) is
``python -m drillsim_ros <exe>``; the executable's name is taken from argv[0]."""

import os
import sys

from .__main__ import main as dispatch


def main() -> None:
    name = os.path.basename(sys.argv[0])
    if name.endswith(".py"):
        name = name[:-3]
    sys.exit(dispatch([name, *sys.argv[1:]]))
