"""The executor seam: every per-scene job runs through a ``concurrent.futures.Executor``.

``local`` is a process pool on this machine; ``dask`` is a ``dask.distributed`` client — a
``LocalCluster`` on 127.0.0.1 or an existing scheduler (``--scheduler tcp://host:8786``, which
also covers SLURM/PBS clusters started with dask-jobqueue). ``Client.get_executor()`` is a real
``concurrent.futures.Executor``, so callers never know which one they got.

Workers never outlive the command that started them
---------------------------------------------------
A command killed with SIGKILL (an OOM killer, a cluster scheduler, ``kill -9``) runs no clean-up,
so a plain process pool's workers would live on as orphans: they finish the tasks already handed
to them, then block forever reading a pipe whose write end their siblings hold. Every worker this
module starts (the local pool's and a LocalCluster's) therefore runs :func:`watch_parent`, a
daemon thread that ends the worker (``os._exit``) as soon as the starting process is gone,
however it ended:

- On Linux ≥ 5.3 it opens a **pidfd** of the starting process (``os.pidfd_open``) and blocks in
  ``select`` until the pidfd becomes readable, which the kernel does the moment that process
  exits. It costs nothing while waiting, reacts at once, and cannot be fooled by PID reuse (the
  pidfd names that one process, not a number).
- Elsewhere (or where a sandbox refuses ``pidfd_open``) it polls every 0.5 s: the worker's parent
  PID changing (a forked child is re-parented when its parent dies) or, for workers that are not
  direct children, ``kill(pid, 0)`` failing.

``prctl(PR_SET_PDEATHSIG)`` was not used: it fires when the *thread* that forked the worker ends
(ProcessPoolExecutor may start workers from a helper thread), it is Linux-only, and it is reset
for processes that are not direct children (forkserver, Dask's nanny). Workers of a remote Dask
scheduler are not watched: a cluster's workers are meant to outlive any one client.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any, TypeVar

from graspnet_planar.errors import ConfigError

__all__ = ["EXECUTORS", "InlineExecutor", "make_executor", "watch_parent"]

_T = TypeVar("_T")

log = logging.getLogger(__name__)

EXECUTORS = ("local", "dask")

#: Exit status of a worker that ended because the process that started it is gone.
ORPHAN_EXIT_CODE = 70
_POLL_S = 0.5


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else (a reused PID); treat as alive
        return True
    return True


def _watch(pid: int, parent_at_start: int) -> None:
    fd = None
    with contextlib.suppress(AttributeError, OSError):
        fd = os.pidfd_open(pid)  # type: ignore[attr-defined]
    if fd is None and not _alive(pid):
        os._exit(ORPHAN_EXIT_CODE)
    if fd is not None:
        while True:
            readable, _, _ = select.select([fd], [], [])
            if readable:
                os._exit(ORPHAN_EXIT_CODE)
    while True:
        time.sleep(_POLL_S)
        if (parent_at_start == pid and os.getppid() != pid) or not _alive(pid):
            os._exit(ORPHAN_EXIT_CODE)


def watch_parent(pid: int) -> None:
    """End this process (``os._exit(70)``) when process ``pid`` — the command that started it — is gone.

    Starts a daemon thread and returns at once; used as the pool's ``initializer`` and on every
    worker of a LocalCluster. The mechanisms and why: see the module docstring. If ``pid`` is
    already gone, this process exits now.
    """
    if pid == os.getpid():
        return
    if not _alive(pid):
        os._exit(ORPHAN_EXIT_CODE)
    threading.Thread(target=_watch, args=(pid, os.getppid()), name="watch-parent", daemon=True).start()


class InlineExecutor(Executor):
    """Runs each submitted call at once, in this process (one job at a time without a pool).

    No fork, no pickling, and what a job leaves in the process (the scoring ground-truth cache)
    serves the next job. An exception is kept in the returned future, as a pool's would be.
    """

    def submit(self, fn: Callable[..., _T], /, *args: Any, **kwargs: Any) -> Future[_T]:
        future: Future[_T] = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # KeyboardInterrupt and SystemExit propagate
            future.set_exception(exc)
        return future


@contextlib.contextmanager
def make_executor(kind: str = "local", *, jobs: int = 1, scheduler: str | None = None) -> Iterator[Executor]:
    """An executor for per-scene jobs; shut down (and its cluster closed) on exit.

    Its worker processes end when this process dies, however it dies (see the module docstring).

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
        with ProcessPoolExecutor(max_workers=jobs, initializer=watch_parent, initargs=(os.getpid(),)) as pool:
            yield pool
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise ConfigError("--executor dask needs dask[distributed]: pip install 'graspnet-planar[dask]'") from exc
    cluster = None
    if scheduler is None:
        import dask.config

        # Dask's nannies start workers with MALLOC_TRIM_THRESHOLD_=65536, which also freezes glibc's
        # mmap threshold: every array over 128 KiB is then a fresh mmap and munmap, zeroed pages
        # and all. Scoring allocates such arrays per view, and under it a worker spent as long in
        # the kernel as in Python (2 scenes x 256 views, -j 2: 44 s of CPU against 16 s for the
        # process pool). Workers of this cluster keep glibc's defaults.
        environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {})
        environ.pop("MALLOC_TRIM_THRESHOLD_", None)
        with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
            cluster = LocalCluster(
                n_workers=jobs, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
            )
        client = Client(cluster)
        client.run(watch_parent, os.getpid())  # every worker process (the nannies live in this process)
    else:
        client = Client(scheduler)
    log.info("dask client %s", client)
    try:
        yield client.get_executor()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
