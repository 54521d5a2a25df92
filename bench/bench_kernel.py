"""Benchmark of the stepping kernel (issue 11): ns per point-step against a numpy-batched reference.

    python bench/bench_kernel.py [--point-steps 3e5] [--quick]

Prints the machine and the ISA copy in use, then one line per configuration

    ns_per_point_step P=<P> threads=<t> scheme=<implicit|paper> <X>

for P = 1, 64, 1000, 10000 on 1 and 2 threads (X: wall clock, best of several short repeats, so
a shared machine's other jobs inflate it least; ``cpu_ns_per_point_step`` lines give the CPU time,
summed over the threads for 2: on a busy machine wall / CPU shows how much of the cores it got),
the numpy-batched reference of the same implicit step
(``bench_sweep.NumpyBatched``: vectorised over points, safeguarded Newton on the whole batch with
masking) and the ratio, every ISA copy at P = 1000, the sim node's case (P = 1, 1 to 20 steps
per call, including ``reset_stats`` + ``advance`` call overhead), and threads inside the kernel
against Python threads over the GIL-free call for small jobs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent), str(HERE)]  # this checkout's package (and its built kernel), machine.py

from drillsim_ros.model import Simulator, build_rom, kernel, load_string_config, rpm_to_rad_s  # noqa: E402
from drillsim_ros.model.laws import HystereticLaw  # noqa: E402

from machine import machine  # noqa: E402

CFG = load_string_config()
LAW = HystereticLaw(beta1=0.14)


def make_sim(rom, n_points: int, scheme: str, threads: int, seed: int = 0) -> Simulator:
    sim = Simulator(rom, LAW, scheme=scheme, top_drive=CFG.top_drive, n_points=n_points,
                    parallel=threads > 1, threads=threads)
    rng = np.random.default_rng(seed)
    sim.reset(rpm_to_rad_s(rng.uniform(50, 160, n_points)), rng.uniform(22e3, 267e3, n_points))
    return sim


def best_of(fn, repeats: int, cpu: bool | str = False) -> float:
    clock = time.process_time if cpu == "process" else time.thread_time if cpu else time.perf_counter
    best = np.inf
    for _ in range(repeats):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def kernel_ns(rom, n_points: int, scheme: str, threads: int,
              point_steps: float) -> tuple[float, float, float]:
    """(wall ns, thread-CPU ns per point-step, Newton evaluations per point-step)."""
    sim = make_sim(rom, n_points, scheme, threads)
    sim.advance(400)  # out of the start transient
    steps = max(20, int(point_steps / n_points))
    sim.reset_stats()
    wall = best_of(lambda: sim.advance(steps), 9)
    cpu = best_of(lambda: sim.advance(steps), 9, cpu=True) if threads == 1 else np.nan
    if threads > 1:  # CPU of all threads: shows the split costs nothing even when the cores are busy
        cpu = best_of(lambda: sim.advance(steps), 5, cpu="process")
    assert sim.ok.all(), sim.status
    st = sim.stats
    evals = float(st[:, kernel.ST_SOLVER_ITERATIONS].sum() / max(1.0, st[:, kernel.ST_STEPS].sum()))
    n = steps * n_points
    return wall / n * 1e9, cpu / n * 1e9, evals


def numpy_ns(rom, n_points: int, steps: int) -> tuple[float, float]:
    """(wall ns per point-step of the numpy reference, max |dw| against the kernel after the run)."""
    from bench_sweep import NumpyBatched

    sim = make_sim(rom, n_points, "implicit", 1)
    sim.advance(400)
    ref = NumpyBatched(sim)
    t0 = time.perf_counter()
    ref.advance(steps)
    wall = time.perf_counter() - t0
    sim.advance(steps)
    ok = sim.ok & ref.ok
    return wall / (steps * n_points) * 1e9, float(np.max(np.abs(sim.bit_speed_rad_s[ok] - ref.w[ok])))


def node_case(rom, steps_per_call: int, scheme: str, total_steps: int = 20000) -> tuple[float, float]:
    """(wall, thread CPU) ns per step for P = 1 as the sim node calls it: reset_stats() +
    advance(k) per chunk."""
    sim = make_sim(rom, 1, scheme, 1)
    sim.advance(4000)
    calls = max(1, total_steps // steps_per_call)

    def run():
        for _ in range(calls):
            sim.reset_stats()
            sim.advance(steps_per_call)

    n = calls * steps_per_call
    return best_of(run, 5) / n * 1e9, best_of(run, 5, cpu=True) / n * 1e9


def small_job_threads(rom, n_points: int, steps: int) -> tuple[float, float, float]:
    """Wall s for one job of n_points x steps: 1 thread, 2 threads in C, 2 Python threads."""
    one = make_sim(rom, n_points, "implicit", 1)
    two = make_sim(rom, n_points, "implicit", 2)
    halves = [make_sim(rom, n_points // 2, "implicit", 1, seed=s) for s in (0, 1)]
    pool = ThreadPoolExecutor(2)
    t_one = best_of(lambda: one.advance(steps), 5)
    t_c = best_of(lambda: two.advance(steps), 5)
    t_py = best_of(lambda: list(pool.map(lambda s: s.advance(steps), halves)), 5)
    pool.shutdown()
    return t_one, t_c, t_py


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--point-steps", type=float, default=3e5, help="point-steps per timed repeat")
    ap.add_argument("--quick", action="store_true", help="fewer configurations (smoke run)")
    args = ap.parse_args()
    rom = build_rom(CFG, 10)
    print(f"machine: {machine()}")
    print(f"kernel: isa={kernel.isa()} (supported: {', '.join(kernel.supported_isas())}; calls with <= 4 "
          f"points use the 4-lane copy), tile {kernel.TILE_POINTS} points; m = {rom.n_modes}, dt = 5e-4 s, "
          f"hysteretic beta1 = 0.14, random points 50-160 RPM x 22-267 kN")
    sizes = (1, 64, 1000) if args.quick else (1, 64, 1000, 10000)
    results: dict[tuple[int, int, str], float] = {}
    for scheme in ("implicit", "paper"):
        for n_points in sizes:
            for threads in (1, 2):
                ps = args.point_steps if n_points > 1 else args.point_steps / 20
                wall, cpu, evals = kernel_ns(rom, n_points, scheme, threads, ps)
                results[(n_points, threads, scheme)] = wall
                print(f"ns_per_point_step P={n_points} threads={threads} scheme={scheme} {wall:.1f}")
                extra = f" law_evals_per_step={evals:.3f}" if scheme == "implicit" and threads == 1 else ""
                print(f"cpu_ns_per_point_step P={n_points} threads={threads} scheme={scheme} "
                      f"{cpu:.1f}{extra}")
    print("numpy-batched reference of the same implicit step (1 thread), and kernel speed-up:")
    for n_points in (64, 1000) if args.quick else (64, 1000, 10000):
        steps = max(20, int(2e5 / n_points)) if n_points < 10000 else 20
        ns, dw = numpy_ns(rom, n_points, steps)
        k = results[(n_points, 1, "implicit")]
        print(f"numpy_ns_per_point_step P={n_points} threads=1 scheme=implicit {ns:.1f}")
        print(f"ratio_numpy_over_kernel P={n_points} threads=1 scheme=implicit {ns / k:.1f} "
              f"(max |dw| kernel vs numpy after {steps} steps: {dw:.1e} rad/s)")
    print("every ISA copy (bit-identical results), P = 1000, 1 thread:")
    for isa in kernel.supported_isas():
        kernel.set_isa(isa)
        for scheme in ("implicit", "paper"):
            wall, cpu, _ = kernel_ns(rom, 1000, scheme, 1, args.point_steps / 2)
            print(f"ns_per_point_step P=1000 threads=1 scheme={scheme} isa={isa} {wall:.1f} (cpu {cpu:.1f})")
    kernel.set_isa("auto")
    print("sim node case, P = 1, reset_stats() + advance(k) per call (k = 20 at 100 Hz publishing):")
    for scheme in ("implicit", "paper"):
        for k in (1, 5, 20, 2000):
            wall, cpu = node_case(rom, k, scheme)
            print(f"ns_per_step_node P=1 steps_per_call={k} scheme={scheme} {wall:.1f} (cpu {cpu:.1f})")
    print("small jobs on 2 threads: threads inside the kernel vs 2 Python threads over the GIL-free call:")
    for n_points, steps in ((64, 200), (1000, 200), (1000, 2000)):
        t1, tc, tp = small_job_threads(rom, n_points, steps)
        print(f"  P={n_points} x {steps} steps: 1 thread {t1 * 1e3:.2f} ms, C threads {tc * 1e3:.2f} ms, "
              f"Python threads {tp * 1e3:.2f} ms")
    print(f"load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
