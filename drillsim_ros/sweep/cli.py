"""``python -m drillsim_ros stability_map``: offline SS map over a (surface RPM x WOB) grid.

Writes DIR/stability_map.csv (rpm,wob_kn,ss), DIR/stability_map.png and DIR/summary.json.
Exit codes: 0 done, 1 runtime failure, 2 bad arguments, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..model.laws import PAPER
from .engine import SweepCancelled, SweepSpec
from .executors import EXECUTORS, run_map
from .grid import GridError, parse_axis

__all__ = ["build_parser", "main"]

RPM_MAX = 1000.0
WOB_MAX_KN = 5000.0


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse already exits 2; keep the message one clear line
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m drillsim_ros stability_map",
                description="Stick-slip severity map (paper Sec. 4) over surface speed x WOB.",
                epilog="LIST is comma-separated values; START:STOP:STEP includes STOP when it falls on "
                       "the grid. Paper map: --rpm 50:160:5 --wob-kn 22:267:10.208333333333334")
    p.add_argument("--rpm", required=True, help="surface speeds [RPM]: LIST or START:STOP:STEP")
    p.add_argument("--wob-kn", required=True, help="weights on bit [kN]: LIST or START:STOP:STEP")
    p.add_argument("--model", required=True, choices=["reversible", "hysteretic"],
                   help="bit/rock law: paper model 1 (Eq. 12, H=0) or Eq. 12 + Eq. 13")
    p.add_argument("--beta1", type=float, default=0.14, help="Eq. 13 beta1 [-] (default 0.14)")
    p.add_argument("--beta2", type=float, default=PAPER["beta2"],
                   help=f"Eq. 13 beta2 [s^2/rad] (default {PAPER['beta2']})")
    p.add_argument("--sim-time", type=float, default=150.0, help="simulated time per point [s] (150)")
    p.add_argument("--settle", type=float, default=100.0,
                   help="transient discarded before SS is measured [s] (100)")
    p.add_argument("--string-config", default=None, help="drill-string YAML (default: paper string)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:port)")
    p.add_argument("--executor", choices=EXECUTORS, default="process", help="local executor (process)")
    p.add_argument("--workers", type=int, default=None, help="local workers (default: one per core)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rpm = parse_axis(args.rpm, "--rpm", 0.0, RPM_MAX)
        wob = parse_axis(args.wob_kn, "--wob-kn", 0.0, WOB_MAX_KN, min_inclusive=True)
        if rpm.size * wob.size > 1_000_000:
            raise GridError(f"grid of {rpm.size * wob.size} points exceeds 1000000")
        if args.string_config is not None and not Path(args.string_config).is_file():
            raise ValueError(f"--string-config: no such file {args.string_config!r}")
        if args.workers is not None and args.workers < 1:
            raise ValueError("--workers must be >= 1")
        spec = SweepSpec(model=args.model, beta1=args.beta1, beta2=args.beta2, sim_time_s=args.sim_time,
                         settle_time_s=args.settle, string_config=args.string_config).validate()
        if args.string_config is not None:
            from .engine import _rom_and_top_drive

            _rom_and_top_drive(args.string_config)  # bad YAML -> exit 2 here, not in a worker
    except (GridError, ValueError) as e:
        parser.print_usage(sys.stderr)
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"{parser.prog}: error: --out {out}: {e}", file=sys.stderr)
        return 2

    bar = None
    progress = None
    if not args.no_progress and sys.stderr.isatty():
        import shutil

        from tqdm import tqdm

        size = shutil.get_terminal_size()  # falls back to 80 x 24 when a pty reports 0 x 0
        bar = tqdm(total=rpm.size * wob.size, unit="pt", desc="stability map", ncols=size.columns,
                   nrows=size.lines)

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)
    try:
        result = run_map(spec, rpm, wob, executor=args.executor, workers=args.workers,
                         scheduler=args.scheduler, progress=progress)
    except (KeyboardInterrupt, SweepCancelled):
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as e:  # e.g. unreachable Dask scheduler
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 1
    finally:
        if bar is not None:
            bar.close()
    from .output import summary, write_all

    paths = write_all(result, out)
    s = summary(result)
    print(f"{s['grid']['n_points']} points in {result.wall_s:.2f} s "
          f"({result.point_steps_per_s / 1e6:.2f} M point-steps/s, {result.executor} x{result.workers}); "
          f"stable {s['n_stable']}, unstable {s['n_unstable']}, failed {s['n_failed']}, "
          f"unsettled {s['n_unsettled']}")
    for p in paths.values():
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
