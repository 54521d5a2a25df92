"""Benchmark of the stepping kernel: single-point steps/s and batched point-steps/s.

    python bench/bench_core.py [--seconds 20] [--modes 10]

Prints the machine, then steps/s for P = 1 (the real-time node's case) and point-steps/s and
ns/point-step for P = 1, 100, 1000 (serial and parallel kernels), default and paper schemes.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drillsim_ros.model import Simulator, build_rom, kernel, load_string_config, rpm_to_rad_s
from drillsim_ros.model.laws import HystereticLaw

from machine import machine


def bench(rom, n_points: int, scheme: str, parallel: bool, sim_seconds: float) -> tuple[float, float]:
    """(wall s per point-step, Newton law evaluations per point-step)."""
    sim = Simulator(rom, HystereticLaw(beta1=0.14), scheme=scheme, n_points=n_points, parallel=parallel)
    rng = np.random.default_rng(0)
    sim.reset(rpm_to_rad_s(rng.uniform(50, 160, n_points)), rng.uniform(22e3, 267e3, n_points))
    sim.advance(200)  # compile / warm up
    sim.reset_stats()
    steps = max(1, round(sim_seconds / sim.dt))
    t0 = time.perf_counter()
    sim.advance(steps)
    wall = time.perf_counter() - t0
    assert sim.ok.all()
    evals = float(np.mean(sim.stats[:, kernel.ST_SOLVER_ITERATIONS])) / steps
    return wall / (steps * n_points), evals


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per case (P=1)")
    ap.add_argument("--modes", type=int, default=10)
    args = ap.parse_args()
    rom = build_rom(load_string_config(), args.modes)
    print(f"machine: {machine()}")
    print(f"ROM modes m = {rom.n_modes}, dt = 5e-4 s, hysteretic law beta1 = 0.14, random grid points")
    print(f"{'scheme':9s} {'P':>6s} {'kernel':9s} {'ns/point-step':>14s} {'point-steps/s':>14s} "
          f"{'x real time (P=1)':>18s} {'law evals/step':>15s}")
    for scheme in ("implicit", "paper"):
        for n_points, parallel in ((1, False), (100, False), (100, True), (1000, False), (1000, True)):
            sim_s = args.seconds / max(1, n_points / 10)
            sec, evals = bench(rom, n_points, scheme, parallel, sim_s)
            rt = f"{5e-4 / sec:18.0f}" if n_points == 1 else f"{'':18s}"
            ev = f"{evals:15.2f}" if scheme == "implicit" else f"{1.0:15.2f}"
            print(f"{scheme:9s} {n_points:6d} {'parallel' if parallel else 'serial':9s} "
                  f"{sec * 1e9:14.1f} {1 / sec:14.3g} {rt} {ev}")


if __name__ == "__main__":
    main()
