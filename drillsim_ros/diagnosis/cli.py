"""``python -m drillsim_ros diagnose INPUT [--json FILE] [--report DIR] [--string-config YAML]``.

Diagnoses a measured record (CSV or MCAP): fits the Eq. 11 baseline on the slip phases, tests the
candidate causes on held-out stick-slip cycles, fits the combined extended model and, when the
surface speed and WOB are known and the string config applies, compares simulated with measured
stick-slip. Bad input: a message naming the row/column and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from .fitting import CAUSES
from .io import DiagnosisInputError


def _positive(s: str) -> float:
    try:
        x = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be finite and > 0, got {s}")
    return x


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m drillsim_ros diagnose",
        description=__doc__.split("\n\n")[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "input",
        help="measured record: CSV (time_s, bit_speed_rad_s, bit_torque_nm "
        "[, surface_speed_rad_s, wob_n]) or an MCAP recorded by sim",
    )
    ap.add_argument("--json", metavar="FILE", help="write the diagnosis JSON here ('-' = stdout)")
    ap.add_argument("--report", metavar="DIR", help="write report.md and PNG figures into DIR")
    ap.add_argument(
        "--string-config",
        metavar="YAML",
        help="drill-string config for the simulation level (default: the paper's string)",
    )
    ap.add_argument(
        "--surface-speed-rad-s",
        type=_positive,
        metavar="W",
        help="constant surface (top-drive) speed [rad/s] when the record has no such column",
    )
    ap.add_argument(
        "--wob-n", type=_positive, metavar="N", help="constant WOB [N] when the record has no wob_n column"
    )
    ap.add_argument("--no-simulation", action="store_true", help="skip the simulation level")
    ap.add_argument(
        "--alpha", type=_positive, default=0.01, help="significance level of the held-out test (0.01)"
    )
    ap.add_argument(
        "--min-gain-pct",
        type=float,
        default=0.5,
        help="minimum held-out RMSE gain for a cause to count [%%] (0.5)",
    )
    ap.add_argument(
        "--max-cycles",
        type=int,
        default=40,
        help="at most this many cycles (evenly spread) enter model selection (40)",
    )
    ap.add_argument(
        "--causes", default=",".join(CAUSES), help=f"candidate causes (default {','.join(CAUSES)})"
    )
    return ap


def _summary(res: dict) -> str:
    lines = [
        f"{res['input']['samples']} samples, {res['input']['duration_s']:.1f} s at "
        f"{res['input']['rate_hz']:.4g} Hz, {res['input']['cycles']} stick-slip cycles",
        f"baseline eq11: held-out RMSE {res['baseline']['heldout_rmse_nm']:.4g} N m",
    ]
    if res["causes"]:
        for f in res["findings"]:
            ps = ", ".join(
                f"{k}={v:.3g}"
                for k, v in f["params"].items()
                if v is not None and k in ("b4", "b5", "beta1", "beta2", "tau_s", "b0_cv")
            )
            lines.append(
                f"  cause {f['cause']}: {ps}; held-out RMSE {f['heldout_rmse_before_nm']:.4g} -> "
                f"{f['heldout_rmse_after_nm']:.4g} N m ({f['gain_pct']:.1f} %)"
            )
    else:
        lines.append("  no supported cause: the baseline explains this record")
    for r in res["rejected"]:
        lines.append(f"  rejected {r['cause']}: {r['why']}")
    lines.append(f"final {res['final']['law']}: held-out RMSE {res['final']['heldout_rmse_nm']:.4g} N m")
    sim = res.get("simulation")
    if sim:
        for k in ("measured", "baseline", "extended"):
            f = sim[k].get("stick_slip_hz")
            lines.append(
                f"  {k:9s} stick-slip {(f'{f:.4f} Hz') if f else 'none'}, "
                f"SS {sim[k].get('ss', float('nan')):.3f}"
            )
    else:
        lines.append(f"simulation skipped: {res.get('simulation_skipped')}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    causes = tuple(c.strip() for c in args.causes.split(",") if c.strip())
    bad = [c for c in causes if c not in CAUSES]
    if bad or not causes:
        print(
            "diagnose: error: unknown cause(s) "
            f"{', '.join(bad) or '(none given)'}; choose from {', '.join(CAUSES)}",
            file=sys.stderr,
        )
        return 2
    if args.max_cycles < 8:
        print("diagnose: error: --max-cycles must be >= 8", file=sys.stderr)
        return 2
    if args.string_config and not Path(args.string_config).is_file():
        print(f"diagnose: error: string config {args.string_config} does not exist", file=sys.stderr)
        return 2
    from .core import DiagnoseOptions, diagnose
    from .io import load_record

    try:
        rec = load_record(args.input)
        dg = diagnose(
            rec,
            DiagnoseOptions(
                surface_speed_rad_s=args.surface_speed_rad_s,
                wob_n=args.wob_n,
                string_config=args.string_config,
                simulate=not args.no_simulation,
                alpha=args.alpha,
                min_gain_pct=args.min_gain_pct,
                max_cycles=args.max_cycles,
                candidates=causes,
            ),
        )
    except DiagnosisInputError as exc:
        print(f"diagnose: error: {exc}", file=sys.stderr)
        return 2
    res = dg.result
    if args.report:
        from .report import write_report

        write_report(dg, Path(args.report))
        res["report"] = str(Path(args.report) / "report.md")
    text = json.dumps(res, indent=2, default=lambda o: None)
    if args.json == "-":
        print(text)
    else:
        if args.json:
            Path(args.json).write_text(text + "\n")
        print(_summary(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
