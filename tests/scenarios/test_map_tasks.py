"""``scenarios.common.map_tasks``: results in the order of the arguments, wherever they ran;
on Dask, the queue ordered by each task's priority."""

import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from scenarios.common import map_tasks


def _started(x):
    start = time.perf_counter_ns()
    time.sleep(0.05)
    return x, start


def _hold(seconds):
    time.sleep(seconds)
    return None, time.perf_counter_ns()


def test_results_come_back_in_argument_order_here_and_on_an_executor():
    args = [(j,) for j in range(6)]
    here = map_tasks(None, _started, args)
    with ThreadPoolExecutor(3) as ex:
        there = map_tasks(ex, _started, args, priority=[5, 0, 1, 2, 3, 4])
    assert [x for x, _ in here] == [x for x, _ in there] == list(range(6))


def test_a_priority_list_of_the_wrong_length_is_refused():
    with pytest.raises(ValueError, match="priority: expected one int or one per task"):
        map_tasks(None, _started, [(1,), (2,)], priority=[1])


def test_on_dask_each_task_carries_its_priority_and_queued_ones_start_in_its_order():
    import threading

    import dask
    import distributed  # noqa: F401

    # distributed puts its defaults in dask's configuration when it is first imported. Were
    # that inside the `dask.config.set` below, leaving the block would remove them again.
    from scenarios.executor import dask_client

    def pending(dask_scheduler):
        return {ts.priority[0]: ts.state for ts in dask_scheduler.tasks.values()
                if str(ts.key).startswith("single_threaded")}

    priorities = [0, 7, 3, 9, 1, 5]
    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}), \
            dask_client(workers=1) as client:
        client.submit(_hold, 0.0, pure=False).result()  # the worker is up and warm
        # The one worker is held while the tasks arrive behind it.
        blocker = client.submit(_hold, 4.0, pure=False, priority=100)
        time.sleep(0.3)
        done = []
        mapper = threading.Thread(target=lambda: done.extend(
            map_tasks(client, _started, [(j,) for j in range(6)], priority=priorities)))
        mapper.start()
        time.sleep(1.0)  # well inside the blocker's 4 s, on a slow machine too
        states = client.run_on_scheduler(pending)
        mapper.join()
        blocker.result()
    assert [x for x, _ in done] == list(range(6))
    # Dask's priority is minus the user's: every task reached the scheduler with its own.
    assert sorted(-p for p in states) == sorted(priorities)
    # Those the scheduler queued (not yet sent to the worker) started highest first.
    queued = [j for j, p in enumerate(priorities) if states[-p] == "queued"]
    assert len(queued) >= 3, states
    by_start = [j for j, _ in sorted(done, key=lambda d: d[1]) if j in queued]
    assert by_start == sorted(queued, key=lambda j: -priorities[j])


def _imported(name):
    import sys

    return name in sys.modules


def test_warm_workers_has_every_worker_import_the_modules():
    from scenarios.executor import dask_client, warm_workers

    module = "xml.dom.minidom"  # imported by nothing in a Dask worker or in this package
    with dask_client(workers=2) as client:
        workers = sorted(client.scheduler_info()["workers"])
        assert len(workers) == 2
        assert not any(client.run(_imported, module).values())
        futures = warm_workers(client, module)
        assert len(futures) == 2
        for future in futures:
            assert future.result() is None
        assert client.run(_imported, module) == {w: True for w in workers}
