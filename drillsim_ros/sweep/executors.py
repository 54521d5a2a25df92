"""Executors: split a grid into chunks and run them locally (processes/threads) or on Dask.

* ``process`` (default): a spawn-context process pool, one worker per core, each stepping its
  chunks with the serial kernel; workers run at ``nice`` +10 so a real-time ``sim`` node on the same
  machine keeps its priority.
* ``threads``: a thread pool in this process, one thread per core, serial kernel (it releases the
  GIL, ``nogil=True``), no start-up cost.
* ``serial``: this thread only (debugging, tiny grids).
* Dask: when ``scheduler`` is an address (``tcp://host:port``) the same chunk function runs on that
  cluster's workers.

Every point is independent in the kernel (no cross-point coupling) and the chunk function is the
same everywhere, so all executors return bit-identical maps. Memory: O(chunk) per worker plus the
(n_rpm, n_wob) result arrays.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import worker
from .engine import ChunkResult, SweepCancelled, SweepSpec, run_chunk, unsettled_mask

__all__ = ["EXECUTORS", "StabilityMap", "default_workers", "plan_chunks", "run_map"]

EXECUTORS = ("process", "threads", "serial")
MAX_CHUNK = 64
WORKER_NICE = 10

ProgressFn = Callable[[int, int], None]  # (points done, points total)


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


@dataclass
class StabilityMap:
    """A finished map. ``ss``/``status`` have shape (n_rpm, n_wob): row-major, rpm then wob."""

    spec: SweepSpec
    rpm: np.ndarray
    wob_kn: np.ndarray
    ss: np.ndarray
    ss_first: np.ndarray
    ss_second: np.ndarray
    status: np.ndarray
    wall_s: float
    point_steps: int
    executor: str
    workers: int
    chunks: int

    @property
    def n_points(self) -> int:
        return self.ss.size

    @property
    def failed(self) -> np.ndarray:
        return ~np.isfinite(self.ss)

    @property
    def unsettled(self) -> np.ndarray:
        return unsettled_mask(self.ss_first, self.ss_second)

    @property
    def point_steps_per_s(self) -> float:
        return self.point_steps / self.wall_s if self.wall_s > 0 else math.nan


def plan_chunks(n_points: int, workers: int, chunk_size: int | None = None) -> list[slice]:
    """Contiguous chunks of the flattened grid: >= 4 per worker for balance, <= MAX_CHUNK points."""
    if chunk_size is None:
        chunk_size = max(1, min(MAX_CHUNK, math.ceil(n_points / (4 * max(1, workers)))))
    return [slice(i, min(i + chunk_size, n_points)) for i in range(0, n_points, chunk_size)]


# -- process-pool worker side (set-up in .worker, which imports nothing heavy) --------------------
def _worker_run(spec: SweepSpec, rpm: np.ndarray, wob: np.ndarray) -> ChunkResult:
    return run_chunk(spec, rpm, wob, cancel=worker.cancelled)


def _dask_run(spec: SweepSpec, rpm: np.ndarray, wob: np.ndarray) -> ChunkResult:
    return run_chunk(spec, rpm, wob)


# -- driver ---------------------------------------------------------------------------------------
def run_map(spec: SweepSpec, rpm: np.ndarray, wob_kn: np.ndarray, *, executor: str = "process",
            workers: int | None = None, scheduler: str | None = None, chunk_size: int | None = None,
            progress: ProgressFn | None = None, cancel: threading.Event | None = None,
            nice: int = WORKER_NICE, connect_timeout_s: float = 10.0) -> StabilityMap:
    """Run the (rpm x wob_kn) grid (axes of shape (n_rpm,), (n_wob,)) and return the map.

    Raises SweepCancelled if ``cancel`` is set before the end.
    """
    spec.validate()
    rpm = np.asarray(rpm, dtype=float).ravel()
    wob_kn = np.asarray(wob_kn, dtype=float).ravel()
    R, W = np.meshgrid(rpm, wob_kn, indexing="ij")
    rf, wf = R.ravel(), W.ravel()
    n = rf.size
    scheduler = (scheduler or "").strip() or None
    if scheduler is None and executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    workers = int(workers or default_workers())
    chunks = plan_chunks(n, workers, chunk_size)
    out = {k: np.full(n, np.nan) for k in ("ss", "ss_first", "ss_second")}
    status = np.zeros(n, dtype=np.int64)
    done = 0
    point_steps = 0
    cancel = cancel or threading.Event()

    def collect(sl: slice, res: ChunkResult) -> None:
        nonlocal done, point_steps
        out["ss"][sl], out["ss_first"][sl], out["ss_second"][sl] = res.ss, res.ss_first, res.ss_second
        status[sl] = res.status
        done += sl.stop - sl.start
        point_steps += res.point_steps
        if progress is not None:
            progress(done, n)

    t0 = time.perf_counter()
    if progress is not None:
        progress(0, n)
    if scheduler is not None:
        used = _run_dask(scheduler, spec, rf, wf, chunks, collect, cancel, connect_timeout_s)
        executor, workers = "dask", used
    elif executor == "serial" or (executor == "process" and len(chunks) == 1):  # no pool for one chunk
        executor, workers = "serial", 1
        for sl in chunks:
            collect(sl, run_chunk(spec, rf[sl], wf[sl], cancel=cancel.is_set))
    elif executor == "threads":
        workers = min(workers, len(chunks))
        with cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sweep") as pool:
            futs = {pool.submit(run_chunk, spec, rf[sl], wf[sl], cancel.is_set): sl for sl in chunks}
            _drain(futs, collect, cancel, on_cancel=lambda: None)
    else:
        ctx = mp.get_context("spawn")
        ev = ctx.Event()
        workers = min(workers, len(chunks))
        pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                      initializer=worker.init_worker, initargs=(ev, nice))
        try:
            futs = {pool.submit(_worker_run, spec, rf[sl], wf[sl]): sl for sl in chunks}
            _drain(futs, collect, cancel, on_cancel=ev.set)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    wall = time.perf_counter() - t0
    shape = (rpm.size, wob_kn.size)
    return StabilityMap(spec=spec, rpm=rpm, wob_kn=wob_kn, ss=out["ss"].reshape(shape),
                        ss_first=out["ss_first"].reshape(shape),
                        ss_second=out["ss_second"].reshape(shape), status=status.reshape(shape),
                        wall_s=wall, point_steps=point_steps, executor=executor, workers=workers,
                        chunks=len(chunks))


def _drain(futs: dict, collect, cancel: threading.Event, on_cancel: Callable[[], None]) -> None:
    pending = set(futs)
    try:
        while pending:
            if cancel.is_set():
                raise SweepCancelled("sweep cancelled")
            finished, pending = cf.wait(pending, timeout=0.1, return_when=cf.FIRST_COMPLETED)
            for f in finished:
                collect(futs[f], f.result())  # re-raises SweepCancelled / worker errors
    except BaseException:
        on_cancel()
        for f in pending:
            f.cancel()
        raise


def _run_dask(address: str, spec: SweepSpec, rf: np.ndarray, wf: np.ndarray, chunks: list[slice],
              collect, cancel: threading.Event, timeout_s: float) -> int:
    """Submit the chunks to the Dask scheduler at ``address``; returns the number of workers."""
    from distributed import Client

    with Client(address, timeout=timeout_s, set_as_default=False) as client:
        n_workers = len(client.scheduler_info().get("workers", {})) or 1
        futs = {client.submit(_dask_run, spec, rf[sl], wf[sl], pure=False): sl for sl in chunks}
        pending = set(futs)
        try:
            while pending:
                if cancel.is_set():
                    raise SweepCancelled("sweep cancelled")
                finished = [f for f in pending if f.done()]
                for f in finished:
                    collect(futs[f], f.result())
                    pending.discard(f)
                if not finished:
                    time.sleep(0.05)
        except BaseException:
            client.cancel(list(futs))
            raise
    return n_workers
