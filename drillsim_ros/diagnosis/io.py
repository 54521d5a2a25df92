"""Measured-record input for the diagnosis: CSV (any rate) and sim/rosbag2 MCAP recordings.

Every problem with the input is raised as :class:`DiagnosisInputError` with a message that names
the file line / column (CSV) or topic (MCAP); the CLI prints it and exits with code 2.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "DiagnosisInputError",
    "Record",
    "load_csv",
    "load_mcap",
    "load_record",
    "validate_record",
]

REQUIRED_COLUMNS = ("time_s", "bit_speed_rad_s", "bit_torque_nm")
OPTIONAL_COLUMNS = ("surface_speed_rad_s", "wob_n")
MIN_SAMPLES = 50


class DiagnosisInputError(ValueError):
    """The measured record cannot be diagnosed; the message says where and why."""


@dataclass
class Record:
    """A measured record, SI units; all arrays have shape (n,).

    ``surface_speed_rad_s`` / ``wob_n`` are None when not measured (the CLI may supply constants).
    """

    time_s: np.ndarray
    bit_speed_rad_s: np.ndarray
    bit_torque_nm: np.ndarray
    surface_speed_rad_s: np.ndarray | None = None
    wob_n: np.ndarray | None = None
    source: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return int(self.time_s.size)

    @property
    def dt_s(self) -> float:
        return float(np.median(np.diff(self.time_s)))

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.dt_s

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])

    def slice(self, i0: int, i1: int) -> Record:
        """Samples [i0, i1) as a new record (views)."""
        opt = {k: (None if getattr(self, k) is None else getattr(self, k)[i0:i1]) for k in OPTIONAL_COLUMNS}
        return Record(
            self.time_s[i0:i1],
            self.bit_speed_rad_s[i0:i1],
            self.bit_torque_nm[i0:i1],
            source=self.source,
            notes=list(self.notes),
            **opt,
        )


def _line(row: int) -> int:
    """File line (1-based, header = line 1) of data row ``row`` (0-based)."""
    return row + 2


def validate_record(rec: Record, where: str = "row") -> Record:
    """Check finiteness, strictly increasing time, uniform sampling, WOB > 0; return ``rec``.

    ``where`` = "row" gives CSV line numbers in messages; anything else gives sample indices.
    """

    def loc(i: int) -> str:
        return f"line {_line(i)} (data row {i + 1})" if where == "row" else f"sample {i}"

    if rec.n < MIN_SAMPLES:
        raise DiagnosisInputError(f"{rec.source}: only {rec.n} samples; need at least {MIN_SAMPLES}")
    cols = {
        "time_s": rec.time_s,
        "bit_speed_rad_s": rec.bit_speed_rad_s,
        "bit_torque_nm": rec.bit_torque_nm,
        "surface_speed_rad_s": rec.surface_speed_rad_s,
        "wob_n": rec.wob_n,
    }
    for name, x in cols.items():
        if x is None:
            continue
        bad = ~np.isfinite(x)
        if bad.any():
            i = int(np.argmax(bad))
            raise DiagnosisInputError(
                f"{rec.source}: column '{name}' has a missing/NaN/inf value at {loc(i)} "
                f"({int(bad.sum())} such rows in all); remove or fill those rows"
            )
    d = np.diff(rec.time_s)
    if (d <= 0).any():
        i = int(np.argmax(d <= 0)) + 1
        raise DiagnosisInputError(
            f"{rec.source}: column 'time_s' is not strictly increasing at {loc(i)} "
            f"(t = {rec.time_s[i]:.9g} s after {rec.time_s[i - 1]:.9g} s)"
        )
    med = float(np.median(d))
    irregular = np.abs(d - med) > 0.25 * med
    if irregular.mean() > 0.01 or (d > 3.0 * med).any():
        i = int(np.argmax(np.abs(d - med) > 0.25 * med)) + 1
        raise DiagnosisInputError(
            f"{rec.source}: sampling is not uniform (median step {med:.6g} s, step "
            f"{d[i - 1]:.6g} s at {loc(i)}); resample the record to a constant rate first"
        )
    if rec.wob_n is not None and (rec.wob_n <= 0).any():
        i = int(np.argmax(rec.wob_n <= 0))
        raise DiagnosisInputError(f"{rec.source}: column 'wob_n' must be > 0 N; {rec.wob_n[i]:g} at {loc(i)}")
    return rec


def load_csv(path: str | Path) -> Record:
    """Read a CSV with a header row (columns: see REQUIRED_COLUMNS / OPTIONAL_COLUMNS; others ignored)."""
    p = Path(path)
    try:
        fh = p.open(newline="")
    except OSError as exc:
        raise DiagnosisInputError(f"cannot read {p}: {exc.strerror}") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DiagnosisInputError(f"{p}: empty file (expected a header row)") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise DiagnosisInputError(f"{p}: cannot parse the header row: {exc}") from None
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise DiagnosisInputError(
                f"{p}: missing required column(s) {', '.join(missing)} in the header "
                f"(found: {', '.join(header) or 'nothing'}); required: {', '.join(REQUIRED_COLUMNS)}"
            )
        wanted = [c for c in (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS) if c in header]
        idx = [header.index(c) for c in wanted]
        rows: list[list[float]] = []
        try:
            for r, row in enumerate(reader):
                if not row or all(not c.strip() for c in row):
                    raise DiagnosisInputError(f"{p}: empty line {_line(r)} (data row {r + 1})")
                vals = []
                for c, j in zip(wanted, idx):
                    try:
                        s = row[j].strip()
                        v = float(s) if s else math.nan
                    except IndexError:
                        raise DiagnosisInputError(
                            f"{p}: line {_line(r)} (data row {r + 1}) has {len(row)} fields; "
                            f"column '{c}' (field {j + 1}) is missing"
                        ) from None
                    except ValueError:
                        raise DiagnosisInputError(
                            f"{p}: line {_line(r)} (data row {r + 1}), column '{c}': "
                            f"{row[j]!r} is not a number"
                        ) from None
                    vals.append(v)
                rows.append(vals)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise DiagnosisInputError(f"{p}: cannot parse CSV near line {reader.line_num}: {exc}") from None
    if not rows:
        raise DiagnosisInputError(f"{p}: no data rows after the header")
    a = np.asarray(rows, dtype=float)
    col = {c: a[:, k].copy() for k, c in enumerate(wanted)}
    rec = Record(
        col["time_s"],
        col["bit_speed_rad_s"],
        col["bit_torque_nm"],
        col.get("surface_speed_rad_s"),
        col.get("wob_n"),
        source=str(p),
    )
    return validate_record(rec)


def load_mcap(path: str | Path) -> Record:
    """Record from an MCAP written by ``sim`` (or any rosbag2 MCAP with the same topics).

    Topics: /bit/speed, /bit/torque (std_msgs/Float64, required), the surface speed from
    /joint_states (velocity of joint ``top_drive``) or else /top_drive/speed_setpoint, and
    /wob_setpoint (held between messages). Time = log time [s]. Torque is resampled onto the
    bit-speed time stamps (nearest preceding message); both are published together by ``sim``.
    """
    from .mcap_input import read_mcap_record  # isolated: depends on drillsim_ros.recording

    rec = read_mcap_record(Path(path))
    return validate_record(rec, where="sample")


def load_record(path: str | Path) -> Record:
    """CSV or MCAP by file suffix (``.mcap`` → MCAP; anything else is read as CSV)."""
    p = Path(path)
    if not p.exists():
        raise DiagnosisInputError(f"input file {p} does not exist")
    if p.suffix.lower() == ".mcap":
        return load_mcap(p)
    return load_csv(p)
