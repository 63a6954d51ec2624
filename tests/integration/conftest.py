"""Integration fixtures.

``dask_scheduler``: a real dask.distributed cluster for the tests that hand ``fleet`` a
``--scheduler`` address (test_sweep_dask.py, test_tune_dask.py): a scheduler and two worker
processes (a LocalCluster of processes, used only through its address, as a lab's cluster would
be), shut down whatever the tests did; the teardown then checks that no worker is left.
"""

from __future__ import annotations

import logging
import os

import pytest

WORKERS = 2
"""Worker processes of the cluster, one thread each (test_tune_dask.py checks the study saw 2)."""


@pytest.fixture(scope="module")
def dask_scheduler(tmp_path_factory):
    """The scheduler's address; the cluster is closed after the module, failure or not."""
    from dask.distributed import Client, LocalCluster

    cluster = LocalCluster(
        n_workers=WORKERS,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        silence_logs=logging.ERROR,
        local_directory=str(tmp_path_factory.mktemp("dask")),
    )  # a failure while starting closes what it started (SpecCluster._start)
    pids: list[int] = []
    try:
        with Client(cluster) as client:
            client.wait_for_workers(WORKERS, timeout=60)
            pids = list(client.run(os.getpid).values())
        assert len(pids) == WORKERS and os.getpid() not in pids  # separate processes
        yield cluster.scheduler_address
    finally:
        cluster.close()
        _assert_gone(pids)


def _assert_gone(pids: list[int]) -> None:
    """A worker process that outlived ``close`` would hold a core for the next tests."""
    alive = []
    for pid in pids:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        alive.append(pid)
    assert not alive, f"dask worker processes left running: {alive}"
