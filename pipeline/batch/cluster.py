"""The Dask cluster a batch runs on: a local cluster of single-threaded workers, or an existing scheduler."""

from __future__ import annotations

import contextlib
import logging

import click

from stages.blocks import cores


def default_workers() -> int:
    """One worker per core this process may run on."""
    return cores()


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None, *, quiet_logs: bool = True):
    """A ``distributed.Client``: to ``scheduler`` (``tcp://HOST:PORT``), or to a new LocalCluster of ``workers``
    single-threaded processes (``None`` or ``"local"``)."""
    import dask
    from distributed import Client, LocalCluster

    level = logging.ERROR if quiet_logs else logging.WARNING
    if scheduler in (None, "local"):
        # a scan that kills its worker twice is reported as failed instead of being retried three times
        with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
            cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=level)
        try:
            with Client(cluster) as client:
                yield client
        finally:
            with contextlib.suppress(Exception):
                cluster.close(timeout=10)
    else:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, ValueError, TypeError) as err:  # unreachable, refused, a malformed address, a timeout
            raise click.BadParameter(f"cannot connect to the dask scheduler at {scheduler} "
                                     f"({' '.join(str(err).split())[:200]})", param_hint="'--scheduler'") from None
        with client:
            yield client


def _threads(client) -> int:
    with contextlib.suppress(Exception):
        n = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
        if n:
            return n
    return 1
