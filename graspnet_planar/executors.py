"""The executor seam: every per-scene job runs through a ``concurrent.futures.Executor``.

``local`` is a process pool on this machine; ``dask`` is a ``dask.distributed`` client — a
``LocalCluster`` on 127.0.0.1 or an existing scheduler (``--scheduler tcp://host:8786``, which
also covers SLURM/PBS clusters started with dask-jobqueue). ``Client.get_executor()`` is a real
``concurrent.futures.Executor``, so callers never know which one they got.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor

from graspnet_planar.errors import ConfigError

__all__ = ["EXECUTORS", "make_executor"]

log = logging.getLogger(__name__)

EXECUTORS = ("local", "dask")


@contextlib.contextmanager
def make_executor(kind: str = "local", *, jobs: int = 1, scheduler: str | None = None) -> Iterator[Executor]:
    """An executor for per-scene jobs; shut down (and its cluster closed) on exit.

    Parameters
    ----------
    kind : {"local", "dask"}
    jobs : int
        Worker processes (local pool, or the LocalCluster's workers).
    scheduler : str, optional
        Address of a running Dask scheduler; without it a LocalCluster is started on 127.0.0.1.
    """
    if kind not in EXECUTORS:
        raise ConfigError(f"unknown executor {kind!r}; expected one of {EXECUTORS}")
    if jobs < 1:
        raise ConfigError(f"jobs must be at least 1, got {jobs}")
    if kind == "local":
        if scheduler is not None:
            raise ConfigError("--scheduler needs --executor dask")
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            yield pool
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise ConfigError("--executor dask needs dask[distributed]: pip install 'graspnet-planar[dask]'") from exc
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=jobs, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        )
        client = Client(cluster)
    else:
        client = Client(scheduler)
    log.info("dask client %s", client)
    try:
        yield client.get_executor()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
