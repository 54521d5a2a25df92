"""Superseded by bench/bench_kernel.py (issue 11), which prints the same figures and more.

    python bench/bench_core.py [bench_kernel.py options]
"""

from __future__ import annotations

import runpy
from pathlib import Path

if __name__ == "__main__":
    runpy.run_path(str(Path(__file__).with_name("bench_kernel.py")), run_name="__main__")
