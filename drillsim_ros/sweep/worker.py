"""Process-pool worker set-up, kept free of heavy imports.

The pool's initializer is unpickled in a fresh (spawned) interpreter before any task; because
this module (and the lazy ``drillsim_ros.sweep`` package) imports nothing but ``os``, the worker
lowers its CPU priority *before* numpy/numba/scipy are imported for the first task, so even the
start-up burst yields to a real-time ``sim`` node on the same machine.
"""

from __future__ import annotations

import os

__all__ = ["cancelled", "init_worker"]

_cancel_event = None


def init_worker(cancel_event, nice: int) -> None:
    """Pool initializer: keep the shared cancel event and raise the nice value by ``nice``."""
    global _cancel_event
    _cancel_event = cancel_event
    if nice:
        try:
            os.nice(nice)
        except OSError:  # pragma: no cover - not permitted: run at normal priority
            pass


def cancelled() -> bool:
    """True once the driver has set the shared cancel event."""
    ev = _cancel_event
    return ev is not None and ev.is_set()
