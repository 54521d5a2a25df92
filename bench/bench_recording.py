"""Recording benchmark: write cost, and log-time-ordered reading of a 2 kHz recording.

    python bench/bench_recording.py [--seconds 20] [--old-commit 01cbd06]

Writes a sim-like recording (7 topics at 2000 Hz: 4 Float64, Clock, JointState, plus 10 Hz
diagnostics) and times:
- ``McapRecorder.write`` per message (caller's thread) and the writer thread's CPU;
- reading every message in log-time order with ``mcap``'s ``SeekingReader.iter_messages``
  (what ``read_raw`` uses now), with ``read_raw`` itself, and with the hand-written indexed reader
  this package had before (``_read_raw_chunked``, loaded from git commit ``--old-commit``).
"""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from machine import machine  # noqa: E402


def _write(path: Path, seconds: float) -> tuple[int, float, float]:
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from drillsim_ros.recording import McapRecorder

    rec = McapRecorder(path, flush_interval_s=1.0)
    q = QoSProfile(depth=10)
    f64 = ["/bit/speed", "/bit/torque", "/top_drive/torque", "/stick_slip_severity"]
    for t in f64:
        rec.add_topic(t, "std_msgs/msg/Float64", q)
    rec.add_topic("/clock", "rosgraph_msgs/msg/Clock", q)
    rec.add_topic("/joint_states", "sensor_msgs/msg/JointState", q)
    n = int(seconds * 2000)
    js = JointState(name=["top_drive", "bit"], position=[0.0, 0.0], velocity=[12.0, 1.0], effort=[1e4, 2e4])
    c = Clock()
    cpu_thread0 = time.thread_time()
    t0 = time.process_time()
    count = 0
    for i in range(n):
        t = i * 500_000
        for k, topic in enumerate(f64):
            rec.write(topic, Float64(data=i * 0.001 + k), t)
        c.clock.sec, c.clock.nanosec = divmod(t, 1_000_000_000)
        rec.write("/clock", c, t)
        js.header.stamp.sec, js.header.stamp.nanosec = c.clock.sec, c.clock.nanosec
        rec.write("/joint_states", js, t)
        count += 6
    caller = time.thread_time() - cpu_thread0
    rec.close()
    total = time.process_time() - t0
    return count, caller / count, total - caller


def _old_reader(commit: str, tmp: Path):
    """The pre-mcap hand-written reader module from git (``drillsim_ros.recording.reader`` at ``commit``)."""
    pkg = tmp / "old_recording"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in ("reader.py", "mcap_format.py", "schemas.py"):
        text = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:drillsim_ros/recording/{name}"],
                              check=True, capture_output=True, text=True).stdout
        (pkg / name).write_text(text)
    sys.path.insert(0, str(tmp))
    return importlib.import_module("old_recording.reader")


def _time(label: str, fn, repeat: int = 3) -> float:
    best = float("inf")
    n = 0
    for _ in range(repeat):
        t = time.perf_counter()
        n = fn()
        best = min(best, time.perf_counter() - t)
    print(f"  {label:<46s} {best:7.3f} s  ({n} messages, {best / max(n, 1) * 1e6:.2f} µs/message)")
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="recorded seconds at 2000 Hz")
    ap.add_argument("--old-commit", default="01cbd06", help="commit with the pre-mcap reader")
    a = ap.parse_args()
    print(machine())
    from mcap.reader import make_reader

    from drillsim_ros.recording import read_raw

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        path = tmp / "bench.mcap"
        n, per_write, writer_cpu = _write(path, a.seconds)
        size = path.stat().st_size
        print(f"wrote {n} messages ({a.seconds:.0f} s at 2 kHz, 6 topics): {per_write * 1e6:.2f} µs/message "
              f"in the caller, writer thread {writer_cpu / a.seconds * 100:.1f} % of a core, "
              f"{size / 1e6:.1f} MB ({size / n:.1f} B/message)")

        def lib() -> int:
            with open(path, "rb") as fh:
                return sum(1 for _ in make_reader(fh).iter_messages(log_time_order=True))

        def ours_now() -> int:
            return sum(1 for _ in read_raw(path))

        print("log-time-ordered read of every message (best of 3):")
        t_lib = _time("mcap SeekingReader.iter_messages", lib)
        t_ours = _time("drillsim read_raw (_read_raw_chunked, on mcap records)", ours_now)
        print(f"library / read_raw time: {t_lib / t_ours:.1f}x")
        try:
            old = _old_reader(a.old_commit, tmp)
        except (subprocess.CalledProcessError, FileNotFoundError, ImportError) as exc:
            print(f"  (old reader not available: {exc})")
            return
        t_old = _time(f"pre-mcap _read_raw_chunked ({a.old_commit})",
                      lambda: sum(1 for _ in old._read_raw_chunked(path, None)))
        print(f"pre-mcap hand-written / read_raw time: {t_old / t_ours:.2f}")


if __name__ == "__main__":
    main()
