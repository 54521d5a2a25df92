"""Stability-sweep benchmark: project kernel vs a plain numpy-batched implicit step, executors,
memory, and the paper's three full maps.

    python bench/bench_sweep.py [--numpy-steps 2000] [--kernel-seconds 10] [--no-maps] [--out DIR]

Prints the machine and load, then
1. equality check: the numpy baseline and the kernel give the same numbers on a short run;
2. ns per point-step on the paper grid (23 x 25 = 575 points, hysteretic beta1 = 0.14) for the
   numpy baseline (1 core) and the kernel (1 core, serial), same points, same steps, same run;
3. executors on a full-size grid: process pool (default) vs threads vs one parallel Simulator;
4. memory: peak Python allocation vs grid size (flat apart from the result);
5. the paper's three full maps (150 s each, settle 100 s) with the default executor, wall time.

The numpy baseline is the one allowed second implementation of the step and lives here only:
arrays over points, one numpy expression per operation, the kernel's implicit scheme and
safeguarded Newton (drillsim_ros/model/kernel.py docstring) transcribed line by line.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import threading
import time
import tracemalloc
from pathlib import Path

import numpy as np

from drillsim_ros.model import Simulator, build_rom, kernel, load_string_config, rpm_to_rad_s
from drillsim_ros.sweep import SweepSpec, run_map
from drillsim_ros.sweep.grid import parse_axis

PAPER_RPM = "50:160:5"
PAPER_WOB = "22:267:10.208333333333334"


def machine() -> str:
    cpu = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return (f"{cpu}, {os.cpu_count()} cores (affinity {len(os.sched_getaffinity(0))}), "
            f"{platform.system()} {platform.release()}, Python {platform.python_version()}, "
            f"numpy {np.__version__}")


def load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


# -- numpy baseline --------------------------------------------------------------------------------
class NumpyBatched:
    """Implicit-bit step of kernel.py over P points with numpy arrays (P,) and (P, m)."""

    def __init__(self, sim: Simulator) -> None:
        rom, p = sim.rom, sim.law.packed()
        self.dt = sim.dt
        self.kk, self.dd, self.phib, self.r = rom.stiffness, rom.damping, rom.phi_bit, rom.rigid_load
        self.inv = 1.0 / (1.0 + self.dt * self.dd)
        self.c = 0.0
        for j in range(self.phib.size):  # same summation order as the kernel
            self.c += self.dt * self.phib[j] * self.phib[j] * self.inv[j]
        self.dphib_inv = self.dt * self.phib * self.inv
        self.p = p
        self.tau, self.amax = sim.top_drive.time_constant_s, sim.top_drive.max_acceleration_rad_s2
        # state copied from the Simulator (same initial condition)
        self.q, self.v, s = sim.q.copy(), sim.v.copy(), sim.s
        self.om, self.om_set, self.wob = (s[:, kernel.S_OMEGA_TOP].copy(), s[:, kernel.S_OMEGA_SET].copy(),
                                          s[:, kernel.S_WOB].copy())
        self.w, self.torque = s[:, kernel.S_BIT_SPEED].copy(), s[:, kernel.S_BIT_TORQUE].copy()
        n = self.w.size
        self.wmin, self.wmax = np.full(n, np.inf), np.full(n, -np.inf)
        self.ok = np.ones(n, dtype=bool)
        self.newton_iterations = 0   # total over points and steps (kernel algorithm, same start)
        self.newton_sweeps = 0       # numpy passes (max over points, per step)

    def law_with_slope(self, w, a):
        p, inv_dt = self.p, 1.0 / self.dt
        x = p[kernel.LAW_SPEED_SCALE] * w
        y = np.abs(x)
        s = np.sign(x)
        pos = y > 0.0
        ly = np.log(np.where(pos, y, 1.0))
        yb4 = np.exp(p[kernel.LAW_B4] * ly)
        b3yb5 = p[kernel.LAW_B3] * np.exp(p[kernel.LAW_B5] * ly)
        den = 1.0 + b3yb5
        frac = np.where(pos, p[kernel.LAW_B2] * yb4 / den, 0.0)
        ysafe = np.where(pos, y, 1.0)
        dfrac = np.where(pos, frac * (p[kernel.LAW_B4] / ysafe - p[kernel.LAW_B5] * b3yb5 / (ysafe * den)),
                         0.0)
        k = self.wob / p[kernel.LAW_WOB_REF] * p[kernel.LAW_B0]
        th = np.tanh(p[kernel.LAW_B1] * x)
        ka = p[kernel.LAW_BETA2] * p[kernel.LAW_ACCEL_SCALE]
        ta = np.tanh(ka * a)
        h = p[kernel.LAW_BETA1] * ta * s
        torque = k * (th + s * frac * (1.0 + h))
        dtorque = k * p[kernel.LAW_SPEED_SCALE] * (p[kernel.LAW_B1] * (1.0 - th * th) + dfrac * (1.0 + h))
        dtorque = dtorque + k * frac * p[kernel.LAW_BETA1] * ka * (1.0 - ta * ta) * inv_dt
        return torque, dtorque

    def solve(self, w_star, w_prev):
        c, dt = self.c, self.dt
        tb = self.p[kernel.LAW_TMAX_PER_N] * self.wob
        lo, hi = w_star - c * tb, w_star + c * tb
        w = np.minimum(np.maximum(w_star - c * self.torque, lo), hi)
        tol = 1e-12 * (1.0 + np.abs(w_star))
        active = self.ok.copy()
        w_out, t_out = w.copy(), self.torque.copy()
        for _ in range(80):
            if not active.any():
                break
            self.newton_sweeps += 1
            self.newton_iterations += int(active.sum())
            t, dtdw = self.law_with_slope(w, (w - w_prev) / dt)
            f = w + c * t - w_star
            conv = active & (np.abs(f) <= tol)
            w_out = np.where(conv, w, w_out)
            t_out = np.where(conv, t, t_out)
            active = active & ~conv
            hi = np.where(f > 0.0, w, hi)
            lo = np.where(f > 0.0, lo, w)
            slope = 1.0 + c * dtdw
            w_new = np.where(slope > 0.0, w - f / np.where(slope > 0.0, slope, 1.0), 0.5 * (lo + hi))
            w_new = np.where((lo < w_new) & (w_new < hi), w_new, 0.5 * (lo + hi))
            brk = active & (hi - lo <= 4e-16 * (1.0 + np.abs(w)))
            if brk.any():
                tb_, _ = self.law_with_slope(w_new, (w_new - w_prev) / dt)
                w_out = np.where(brk, w_new, w_out)
                t_out = np.where(brk, tb_, t_out)
                active = active & ~brk
            w = np.where(active, w_new, w)
        if active.any():  # not converged: the kernel flags STATUS_NO_ROOT and freezes the point
            self.ok &= ~active
        return w_out, t_out

    def advance(self, steps: int) -> None:
        dt = self.dt
        for _ in range(steps):
            om_dot = np.clip((self.om_set - self.om) / max(self.tau, dt), -self.amax, self.amax)
            om_new = self.om + dt * om_dot
            v = (self.v - dt * (self.kk * self.q + self.r * om_dot[:, None])) * self.inv
            w_star = om_new.copy()
            for j in range(self.phib.size):  # the kernel's summation order (not BLAS's)
                w_star += self.phib[j] * v[:, j]
            w_new, torque = self.solve(w_star, self.w)
            v = v - self.dphib_inv * torque[:, None]
            q = self.q + dt * v
            keep = self.ok[:, None]
            self.v, self.q = np.where(keep, v, self.v), np.where(keep, q, self.q)
            self.w, self.torque = np.where(self.ok, w_new, self.w), np.where(self.ok, torque, self.torque)
            self.om = np.where(self.ok, om_new, self.om)
            self.wmin = np.where(self.ok, np.minimum(self.wmin, self.w), self.wmin)
            self.wmax = np.where(self.ok, np.maximum(self.wmax, self.w), self.wmax)


def paper_points(model_beta1: float = 0.14):
    rpm, wob = parse_axis(PAPER_RPM, "rpm", 0, 1e3), parse_axis(PAPER_WOB, "wob", 0, 1e4)
    R, W = np.meshgrid(rpm, wob, indexing="ij")
    return rpm, wob, R.ravel(), W.ravel()


def make_sim(spec: SweepSpec, rpm: np.ndarray, wob_kn: np.ndarray, parallel: bool = False) -> Simulator:
    cfg = load_string_config(None)
    sim = Simulator(build_rom(cfg), spec.law(), top_drive=cfg.top_drive, n_points=rpm.size, parallel=parallel)
    sim.reset(rpm_to_rad_s(rpm), wob_kn * 1e3)
    return sim


# -- sections --------------------------------------------------------------------------------------
def check_equal(spec: SweepSpec, steps: int) -> None:
    rng = np.random.default_rng(1)
    rpm, wob = rng.uniform(50, 160, 24), rng.uniform(22, 267, 24)
    sim = make_sim(spec, rpm, wob)
    base = NumpyBatched(sim)
    sim.advance(steps)
    base.advance(steps)
    both = sim.ok & base.ok
    dw = np.max(np.abs(sim.bit_speed_rad_s[both] - base.w[both]))
    dq = np.max(np.abs(sim.q[both] - base.q[both]))
    dt_ = np.max(np.abs(sim.bit_torque_nm[both] - base.torque[both]))
    ss_k = sim.severity()[both]
    ss_n = ((base.wmax - base.wmin) / (2 * np.abs(base.om_set)))[both]
    dss = np.max(np.abs(ss_k - ss_n))
    # Same numbers up to the kernel's own Newton tolerance (|F| <= 1e-12 (1 + |w*|), i.e. ~1e-11 rad/s
    # per step) and libm-vs-numpy ulps in exp/log/tanh, which the stiff stick phase carries along.
    ok = dw < 1e-8 and dt_ < 1e-2 and dss < 1e-8
    print(f"  equality after {steps} steps ({steps * spec.dt_s:g} s), {both.sum()}/{rpm.size} points ok in "
          f"both: max|dw| {dw:.1e} rad/s, max|dq| {dq:.1e}, max|dT| {dt_:.1e} N m, max|dSS| {dss:.1e} "
          f"(limits 1e-8 rad/s, 1e-2 N m, 1e-8) -> {'SAME' if ok else 'DIFFERENT'}")
    if (sim.ok != base.ok).any():
        print(f"  note: status differs at {np.sum(sim.ok != base.ok)} points (kernel {np.sum(~sim.ok)} "
              f"failed, numpy {np.sum(~base.ok)} not converged)")
    if not ok:
        raise SystemExit("numpy baseline and kernel disagree")


def speed(spec: SweepSpec, numpy_steps: int, kernel_seconds: float) -> tuple[float, float]:
    _, _, rf, wf = paper_points()
    P = rf.size
    sim = make_sim(spec, rf, wf)
    base = NumpyBatched(sim)
    sim.advance(2)  # compiled/loaded
    sim = make_sim(spec, rf, wf)
    t0 = time.perf_counter()
    base.advance(numpy_steps)
    t_np = (time.perf_counter() - t0) / (numpy_steps * P)
    t0 = time.perf_counter()
    sim.advance(numpy_steps)
    t_k_same = (time.perf_counter() - t0) / (numpy_steps * P)
    k_steps = round(kernel_seconds / spec.dt_s)
    t0 = time.perf_counter()
    sim.advance(k_steps)
    t_k = (time.perf_counter() - t0) / (k_steps * P)
    its = base.newton_iterations / max(1, int(base.ok.sum()) * numpy_steps)
    print(f"  numpy baseline, 1 core : {t_np * 1e9:8.1f} ns/point-step  ({numpy_steps} steps x {P} points "
          f"from reset; {its:.2f} Newton iterations/point-step, "
          f"{base.newton_sweeps / numpy_steps:.1f} numpy passes/step)")
    print(f"  kernel serial, 1 core  : {t_k_same * 1e9:8.1f} ns/point-step  (same points, same steps) -> "
          f"{t_np / t_k_same:.1f}x numpy")
    print(f"  kernel serial, 1 core  : {t_k * 1e9:8.1f} ns/point-step  "
          f"(next {kernel_seconds:g} s of the runs)")
    print(f"  kernel failed points after {numpy_steps + k_steps} steps: {int(np.sum(~sim.ok))} "
          f"(status {np.bincount(sim.status, minlength=4).tolist()})")
    return t_np, t_k


def executors(spec: SweepSpec, t_np: float) -> None:
    rpm, wob, rf, wf = paper_points()
    short = SweepSpec(model=spec.model, beta1=spec.beta1, sim_time_s=10.0, settle_time_s=5.0)
    res = {}
    for ex in ("process", "threads"):
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        s0 = resource.getrusage(resource.RUSAGE_SELF)
        m = run_map(short, rpm, wob, executor=ex)
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        s1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu = (c1.ru_utime - c0.ru_utime + s1.ru_utime - s0.ru_utime + c1.ru_stime - c0.ru_stime
               + s1.ru_stime - s0.ru_stime)
        res[ex] = m.ss
        ns = m.wall_s / m.point_steps * 1e9
        print(f"  {ex:8s} x{m.workers}: wall {m.wall_s:6.2f} s, {ns:6.1f} ns/point-step wall "
              f"({t_np * 1e9 / ns:.1f}x numpy 1-core), CPU {cpu:.1f} s "
              f"({cpu / m.wall_s:.2f} cores busy)")
    sim = make_sim(short, rf, wf, parallel=True)
    t0, c0 = time.perf_counter(), time.process_time()
    sim.advance(short.total_steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ns = wall / (short.total_steps * rf.size) * 1e9
    print(f"  Simulator(n_points={rf.size}, parallel=True) in one thread: wall {wall:6.2f} s, {ns:6.1f} "
          f"ns/point-step, {cpu / wall:.2f} cores busy")
    same = np.array_equal(res["process"], res["threads"], equal_nan=True)
    print(f"  process and threads maps bit-identical: {same}")


def memory(spec: SweepSpec) -> None:
    short = SweepSpec(model=spec.model, beta1=spec.beta1, sim_time_s=0.5, settle_time_s=0.25)
    for n_rpm, n_wob in ((8, 8), (48, 48)):
        tracemalloc.start()
        run_map(short, np.linspace(50, 160, n_rpm), np.linspace(22, 267, n_wob), executor="threads")
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        n = n_rpm * n_wob
        print(f"  grid {n:5d} points: peak Python allocation {peak / 1e6:6.2f} MB ({peak / n:6.0f} B/point; "
              f"result arrays 4 x 8 B/point + chunk state)")


def full_maps(out: Path | None) -> float:
    rpm, wob, _, _ = paper_points()
    total = 0.0
    for name, model, beta1 in (("reversible", "reversible", 0.0), ("hysteretic_14", "hysteretic", 0.14),
                               ("hysteretic_56", "hysteretic", 0.56)):
        spec = SweepSpec(model=model, beta1=beta1, sim_time_s=150.0, settle_time_s=100.0)
        print(f"  {name:14s} ... ", end="", flush=True)
        m = run_map(spec, rpm, wob)
        total += m.wall_s
        print(f"wall {m.wall_s:6.1f} s, {m.wall_s / m.point_steps * 1e9:6.1f} ns/point-step wall, "
              f"{m.executor} x{m.workers}; failed {int(m.failed.sum())}, unsettled {int(m.unsettled.sum())}, "
              f"stable {int(np.sum(m.ss < 0.5))}/{m.n_points}; {load()}")
        if out is not None:
            from drillsim_ros.sweep.output import write_all

            write_all(m, out / name)
    print(f"  three paper maps: {total:.1f} s wall in all")
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--numpy-steps", type=int, default=2000, help="steps timed for the numpy baseline")
    ap.add_argument("--kernel-seconds", type=float, default=10.0,
                    help="extra simulated s timed for the kernel")
    ap.add_argument("--no-maps", action="store_true", help="skip the paper's three full maps")
    ap.add_argument("--out", type=Path, default=None, help="write the three maps' files under DIR/<model>")
    args = ap.parse_args()
    spec = SweepSpec(model="hysteretic", beta1=0.14)
    print(f"machine: {machine()}")
    print(f"start: {load()} (the machine may be shared: compare load with 2 cores)")
    print("1. numpy baseline vs kernel: same numbers on a short run")
    check_equal(spec, 2000)
    print("2. ns per point-step, paper grid 23 x 25, hysteretic beta1 = 0.14, m = 10")
    t_np, _ = speed(spec, args.numpy_steps, args.kernel_seconds)
    print("3. executors, paper grid, 10 s per point")
    executors(spec, t_np)
    print("4. memory vs grid size")
    memory(spec)
    if not args.no_maps:
        print("5. the paper's three full maps: 23 RPM x 25 WOB, 150 s each (settle 100 s)")
        full_maps(args.out)
    print(f"end: {load()}")


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
