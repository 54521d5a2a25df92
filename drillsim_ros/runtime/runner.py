"""The stepping loop: a thread that advances a :class:`RigSession` paced by a :class:`Pacer`
and hands samples, applied inputs and diagnostics to callbacks (no rclpy; the node supplies them).

Per publish period of ``k`` steps the loop normally makes ONE ``Simulator.advance(k)`` call, once
the whole period is due (so the published state is current, never ahead of real time). A setpoint
arriving mid-period wakes the loop (:meth:`RigRunner.notify`): the steps due so far are computed
with the old setpoint, then the new one acts from the next step on. At real-time factor 0 the loop
runs flat out and applies setpoints at the next period boundary (every ``k`` steps).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from .pacer import Pacer
from .session import RigSample, RigSession, law_label

__all__ = ["DiagnosticsSnapshot", "RigRunner", "steps_per_period"]

OK, WARN, ERROR = 0, 1, 2


def steps_per_period(publish_rate_hz: float, dt_s: float) -> int:
    """Steps per publish period, k = round(1 / (rate dt)) >= 1 (the effective rate is 1/(k dt))."""
    if not (math.isfinite(publish_rate_hz) and publish_rate_hz > 0.0):
        raise ValueError(f"publish_rate_hz must be finite and > 0, got {publish_rate_hz}")
    return max(1, round(1.0 / (publish_rate_hz * dt_s)))


class _Wakeup:
    """Auto-reset wake-up signal: a held lock that ``set`` releases and ``wait`` re-acquires.

    ``threading.Event.wait`` builds a Condition waiter per call and costs ~4x the CPU of a
    plain timed lock acquire at 2 kHz; this is as cheap as ``time.sleep`` but can be interrupted.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lock.acquire()

    def set(self) -> None:
        try:
            self._lock.release()
        except RuntimeError:  # already signalled
            pass

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to ``timeout_s``; True if woken by ``set`` (the signal is consumed)."""
        return self._lock.acquire(timeout=max(timeout_s, 0.0))


@dataclass(frozen=True)
class DiagnosticsSnapshot:
    """Level (0 OK, 1 WARN, 2 ERROR), one-line message and key/value pairs (strings)."""

    level: int
    message: str
    values: dict[str, str]
    time_ns: int


class RigRunner:
    """Owns the stepping thread. Callbacks run in that thread:

    ``on_sample(sample)`` once per publish period with a healthy sample; ``on_inputs(tags,
    time_ns)`` with the tags of setpoints taken at sim time ``time_ns``; ``on_diagnostics(snap)``
    every ``diagnostics_period_s`` of wall time (and soon after :meth:`request_diagnostics`).
    Exceptions in callbacks are caught and passed to ``on_error`` (default: re-raise).
    """

    def __init__(self, session: RigSession, pacer: Pacer, publish_every_steps: int,
                 on_sample: Callable[[RigSample], None],
                 on_inputs: Callable[[list, int], None] | None = None,
                 on_diagnostics: Callable[[DiagnosticsSnapshot], None] | None = None,
                 diagnostics_period_s: float = 1.0,
                 on_error: Callable[[BaseException], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if publish_every_steps < 1:
            raise ValueError("publish_every_steps must be >= 1")
        self.session = session
        self.pacer = pacer
        self.k = int(publish_every_steps)
        self.on_sample = on_sample
        self.on_inputs = on_inputs
        self.on_diagnostics = on_diagnostics
        self.diagnostics_period_s = float(diagnostics_period_s)
        self.on_error = on_error
        self._clock = clock
        self._stop = threading.Event()
        self._wake = _Wakeup()
        self._requests: deque[Callable[[], None]] = deque()
        self._diag_requested = False
        self._thread: threading.Thread | None = None
        self._win_overruns = 0
        self._win_drops = 0
        self._win_rejected = 0
        self.published = 0
        self.failed_periods = 0

    # -- control (any thread) ------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="drillsim-stepper", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def notify(self) -> None:
        """Wake the loop (a setpoint was submitted)."""
        self._wake.set()

    def request_diagnostics(self) -> None:
        self._diag_requested = True
        self._wake.set()

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` in the stepping thread before the next chunk (configuration changes)."""
        self._requests.append(fn)
        self._wake.set()

    def set_publish_every(self, k: int) -> None:
        if k < 1:
            raise ValueError("publish_every_steps must be >= 1")
        self.call_soon(lambda: setattr(self, "k", int(k)))

    def set_real_time_factor(self, rtf: float) -> None:
        Pacer._check_rtf(rtf)
        self.call_soon(lambda: self.pacer.set_real_time_factor(rtf))

    # -- the loop (stepping thread) ----------------------------------------------------------
    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # pragma: no cover - reported, not swallowed silently
            if self.on_error is None:
                raise
            self.on_error(exc)

    def _run(self) -> None:
        p, s = self.pacer, self.session
        clock = self._clock
        p.start()
        next_pub = p.steps + self.k
        next_diag = clock() + self.diagnostics_period_s
        last_forced_diag = -math.inf
        while not self._stop.is_set():
            while self._requests:
                self._requests.popleft()()
                next_pub = min(next_pub, p.steps + self.k)
            now = clock()
            n = p.due_steps(now, limit=next_pub - p.steps)
            if n > 0:
                tags = s.take_pending()
                if tags and self.on_inputs is not None:
                    self.on_inputs(tags, s.time_ns)
                sample = s.advance(n)
                p.mark_done(n)
                if p.steps >= next_pub:
                    if p.period_done(self.k):
                        self._win_overruns += 1
                    next_pub = p.steps + self.k
                    if sample is not None:
                        self.on_sample(sample)
                        self.published += 1
                    else:
                        self.failed_periods += 1
                if sample is None:  # numerical failure: report at once
                    self._diag_requested = True
            now = clock()
            if self._diag_requested and now - last_forced_diag >= 0.1:
                self._diag_requested = False
                last_forced_diag = now
                self._emit_diagnostics(now)
            if now >= next_diag:
                self._emit_diagnostics(now)
                next_diag = max(next_diag + self.diagnostics_period_s, now)
            if not p.as_fast_as_possible:
                wait = min(p.deadline(next_pub), next_diag) - clock()
                if wait > 0.0:
                    self._wake.wait(wait)
        # final diagnostics so the last state (counters) is visible
        self._emit_diagnostics(clock())

    def _emit_diagnostics(self, now: float) -> None:
        if self.on_diagnostics is not None:
            self.on_diagnostics(self.snapshot(now))

    def snapshot(self, now: float | None = None) -> DiagnosticsSnapshot:
        """Diagnostics for the window since the previous snapshot (stepping thread)."""
        now = self._clock() if now is None else now
        s, p = self.session, self.pacer
        st = p.stats(now)
        drops = st.catchup_drops - self._win_drops
        self._win_drops = st.catchup_drops
        overruns = self._win_overruns
        self._win_overruns = 0
        rejected = s.rejected_total - self._win_rejected
        self._win_rejected = s.rejected_total
        ss = s.severity()
        state = s.stick_slip_state()
        problems = []
        level = OK
        if s.health_error():
            level = ERROR
            problems.append(f"numerical failure: {s.health.last_error}; state reset")
        if drops:
            level = max(level, WARN)
            problems.append("simulation cannot keep real time (catch-up capped)")
        elif overruns:
            level = max(level, WARN)
            problems.append(f"{overruns} overrun(s)")
        if rejected:
            level = max(level, WARN)
            problems.append(f"{rejected} setpoint(s) rejected: {s.last_rejection}")
        message = "; ".join(problems) if problems else f"running, {state}"
        h = s.health
        values = {
            "sim_time_s": f"{st.sim_time_s:.4f}",
            "real_time_factor_target": f"{p.real_time_factor:g}",
            "real_time_factor_achieved": f"{st.rtf_window:.5f}",
            "real_time_factor_achieved_total": f"{st.rtf_total:.5f}",
            "lag_s": f"{st.lag_s:.6f}",
            "overruns": str(st.overruns),
            "publish_periods": str(st.periods),
            "catchup_drops": str(st.catchup_drops),
            "dropped_wall_time_s": f"{st.dropped_wall_s:.6f}",
            "stick_slip_state": state,
            "bit_sticking": str(s.sticking).lower(),
            "stick_slip_severity": "n/a" if ss is None else f"{ss:.4f}",
            "stick_events": str(s.stick_count),
            "stick_slip_frequency_hz": f"{s.stick_slip_frequency_hz():.5f}",
            "ss_window_s": f"{s.cfg.ss_window_s:g}",
            "speed_setpoint_rad_s": f"{s.speed_setpoint_rad_s:.6g}",
            "wob_setpoint_n": f"{s.wob_setpoint_n:.6g}",
            "rejected_inputs": str(s.rejected_total),
            "rejected_speed_setpoints": str(s.rejected["speed"]),
            "rejected_wob_setpoints": str(s.rejected["wob"]),
            "last_rejection": s.last_rejection,
            "numerical_health": "ERROR" if s.health_error() else "OK",
            "numerical_failures": str(h.failures),
            "last_numerical_error": h.last_error,
            "model": law_label(s.cfg),
            "publish_rate_hz": f"{1.0 / (self.k * s.dt_s):g}",
        }
        return DiagnosticsSnapshot(level, message, values, s.time_ns)
