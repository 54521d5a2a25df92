"""Scale-out: the chunks run on a Dask LocalCluster on loopback and give the local result exactly."""

from __future__ import annotations

import numpy as np
import pytest

from drillsim_ros.sweep import SweepSpec, run_map

distributed = pytest.importorskip("distributed")


def test_dask_result_equals_local_result():
    spec = SweepSpec(model="hysteretic", beta1=0.14, sim_time_s=8.0, settle_time_s=4.0)
    rpm, wob = np.array([50.0, 105.0, 160.0]), np.array([22.0, 144.5, 267.0])
    local = run_map(spec, rpm, wob)  # default executor: local process pool
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0") as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        seen = []
        remote = run_map(spec, rpm, wob, scheduler=cluster.scheduler_address, chunk_size=2,
                         progress=lambda d, n: seen.append(d))
    assert remote.executor == "dask" and remote.workers == 2 and remote.chunks == 5
    np.testing.assert_array_equal(remote.ss, local.ss)
    np.testing.assert_array_equal(remote.status, local.status)
    assert seen[0] == 0 and seen[-1] == 9 and seen == sorted(seen)
    assert remote.point_steps == local.point_steps


def test_unreachable_scheduler_is_an_error():
    spec = SweepSpec(model="reversible", sim_time_s=2.0, settle_time_s=1.0)
    with pytest.raises(OSError):
        run_map(spec, np.array([60.0]), np.array([100.0]), scheduler="tcp://127.0.0.1:9",
                connect_timeout_s=2.0)
