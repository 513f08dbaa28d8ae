"""Where independent runs execute: a Dask cluster, started here or reached by address.

:func:`dask_client` yields a ``distributed.Client``:

- by default an in-process ``LocalCluster`` of one single-threaded worker process per core
  of this machine, started and stopped here (nothing to set up);
- with ``scheduler="tcp://HOST:PORT"``, a client of an existing cluster (its workers need
  only this package installed);
- with ``client=``, the caller's own client, left open.

Tasks are module-level functions of :mod:`scenarios` with every argument explicit (their
generators included), so a result does not depend on which worker ran it or when.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading

__all__ = ["dask_client", "default_workers"]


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
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    local = Client(cluster)
    try:
        yield local
    finally:
        local.close()
        cluster.close()
