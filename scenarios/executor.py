"""Where independent runs execute: a Dask cluster, started here or reached by address.

:func:`dask_client` yields a ``distributed.Client``:

- by default an in-process ``LocalCluster`` of one single-threaded worker process per core
  of this machine, started and stopped here (nothing to set up);
- with ``scheduler="tcp://HOST:PORT"``, a client of an existing cluster (its workers need
  only this package installed);
- with ``client=``, the caller's own client, left open.

Tasks are module-level functions of :mod:`scenarios` with every argument explicit (their
generators included), so a result does not depend on which worker ran it or when.

The local cluster is started with :data:`LOCAL_CLUSTER_CONFIG`: Dask's own bookkeeping, with
its defaults, keeps an idle LocalCluster of two workers at 0.17 of a core (the workers'
statistical profiler every 10 ms, an event-loop tick every 20 ms in every process, memory
and system monitors), 8.5% of this 2-core machine taken from the cells; with these settings
0.023 (CPU seconds of the driver and the worker processes over 15 idle seconds, psutil).

Its workers also start without Dask's ``MALLOC_TRIM_THRESHOLD_=65536`` (unless the caller's
environment sets it). That setting makes glibc give freed memory back at once, and it also
turns off glibc's adaptive threshold for ``mmap``. Then every large array a worker allocates
gets fresh pages, which the kernel must fault in and zero. On ``python run.py paper`` this
took the minor page faults from 4.0 to 0.95 million and the system time from 24.4 to 14.1 CPU
seconds (``/usr/bin/time -v``, 2026-12-18). A serial run of the same paper has 0.67 million.
The memory stays with the worker until the worker exits, and the workers of a local cluster
live only as long as the ``with`` block.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import signal
import threading

__all__ = ["dask_client", "default_workers", "warm_workers", "LOCAL_CLUSTER_CONFIG"]

#: Dask settings of the clusters :func:`dask_client` starts (see the module docstring). The
#: workers' profiler feeds only the dashboard's profile page; the tick only detects a blocked
#: event loop; memory limits are still enforced, once a second.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    # None unsets it (the module docstring says why).
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None, client=None):
    """A ``distributed.Client`` for the duration of the block (see the module docstring)."""
    if client is not None:
        yield client
        return
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise ValueError(f"scheduler: expected an address like tcp://HOST:PORT, got "
                             f"{scheduler!r}")
        try:
            remote = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ValueError(f"scheduler: cannot reach {scheduler} ({exc})") from None
        try:
            yield remote
        finally:
            remote.close()
        return
    n = default_workers() if workers is None else workers
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    # Workers started while SIGINT is ignored keep ignoring it: a Ctrl-C is the driver's to
    # handle (it cancels the tasks and closes the cluster), not a traceback in every worker.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if _main_thread() else None
    try:
        # Read when the scheduler, the nannies (for every worker they start) and the client
        # are made: set for their construction only, the caller's configuration is left alone.
        with dask.config.set(LOCAL_CLUSTER_CONFIG):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.ERROR)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        local = Client(cluster)
    try:
        yield local
    finally:
        local.close()
        cluster.close()


def _import_modules(modules) -> None:
    for name in modules:
        importlib.import_module(name)


def warm_workers(client, *modules) -> list:
    """Have each worker of ``client`` import ``modules`` now, in a task pinned to it.

    A worker otherwise imports what a task needs when its first task arrives. Started before
    the caller's own imports, the workers' imports run while the caller's do. On this
    project's 2-core machine, a script that starts a local cluster of 2 workers and imports
    ``scenarios.paper`` had it imported everywhere 3.6 s after its start this way, and 4.3 s
    after with the driver's import first and the workers' on their first task (2026-12-18).
    Returns the tasks' futures; the caller keeps them until it has submitted its own tasks (a
    future dropped earlier may cancel its task).
    """
    # Every worker: some releases of distributed list only the first 5 in scheduler_info().
    workers = list(client.nthreads())
    return [client.submit(_import_modules, tuple(modules), pure=False, workers=[w],
                          allow_other_workers=False) for w in workers]
