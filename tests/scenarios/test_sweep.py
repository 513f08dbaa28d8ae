"""Sweeps on real Dask clusters: equal to a serial run, resumable after SIGKILL, clear errors.

Every cluster here is real: a ``LocalCluster`` of worker processes, or a ``dask scheduler``
and a ``dask worker`` started as separate processes on 127.0.0.1. Tables are compared without
the columns that say where and how long a cell ran.
"""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

from scenarios.sweep import SweepSpec, cells_of, load_spec, load_table, run_cell, run_sweep

ROOT = Path(__file__).resolve().parents[2]
WHERE = ["worker", "seconds"]

SMALL = dict(
    base={"value_investors": 50, "trend_followers": 50, "activity": 0.05, "lag": "1:10"},
    grid={"capital": [0.05, 0.1], "activity": [0.02, 0.05]},
    seeds=2, seed=7, steps=2000,
    measures={"lyapunov": {"steps": 2000}, "tail_index": {"k": 50}, "acf": {"lags": [1, 2]},
              "variance": {}, "kurtosis": {}},
    name="small",
)


def _same(a: pd.DataFrame, b: pd.DataFrame):
    a = a.drop(columns=WHERE).reset_index(drop=True)
    b = b.drop(columns=WHERE).reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def _serial(spec):
    rows = [run_cell(spec.to_dict(), *cell) for cell in cells_of(spec)]
    return pd.DataFrame(rows).sort_values("cell").reset_index(drop=True)


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as lc, Client(lc) as client:
        yield client


def test_sweep_on_two_workers_equals_the_serial_sweep_to_the_bit(cluster, tmp_path):
    spec = SweepSpec(**SMALL)
    table = run_sweep(spec, tmp_path / "sweep", client=cluster, progress=False)
    assert len(table) == 8 and set(table["status"]) == {"ok"}
    assert table["worker"].str.startswith("tcp://127.0.0.1:").all()
    _same(table, _serial(spec).reindex(columns=table.columns))
    on_disk = pd.read_parquet(tmp_path / "sweep" / "table.parquet")
    _same(on_disk, table)


def _models_alive() -> int:
    """FarmerModel objects alive in this process after a full collection."""
    import gc

    from market import FarmerModel

    gc.collect()
    return sum(isinstance(o, FarmerModel) for o in gc.get_objects())


def test_the_workers_keep_no_model_after_their_cells(cluster, tmp_path):
    # Mesa 3.3 keeps every model in Agent._ids for the life of the process: a worker's
    # memory grew by each cell's model, series included.
    run_sweep(SweepSpec(**SMALL), tmp_path, client=cluster, progress=False)
    assert set(cluster.run(_models_alive).values()) == {0}
    before = _models_alive()
    _serial(SweepSpec(**SMALL))
    assert _models_alive() == before


def test_a_cell_does_not_depend_on_the_other_cells():
    spec = SweepSpec(**SMALL)
    more = SweepSpec(**{**SMALL, "seeds": 3})
    cell = cells_of(spec)[1]
    assert cell[0] == cells_of(more)[1][0]
    a, b = run_cell(spec.to_dict(), *cell), run_cell(more.to_dict(), *cell)
    assert {k: v for k, v in a.items() if k not in WHERE} == \
        {k: v for k, v in b.items() if k not in WHERE}


def test_rerun_skips_finished_cells_and_another_spec_is_refused(cluster, tmp_path):
    spec = SweepSpec(**SMALL)
    first = run_sweep(spec, tmp_path, client=cluster, progress=False)
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "cells").iterdir()}
    again = run_sweep(spec, tmp_path, client=cluster, progress=False)
    assert stamps == {p.name: p.stat().st_mtime_ns for p in (tmp_path / "cells").iterdir()}
    pd.testing.assert_frame_equal(first, again)
    with pytest.raises(ValueError, match="out: .* holds another sweep"):
        run_sweep(SweepSpec(**{**SMALL, "steps": 3000}), tmp_path, client=cluster)


def test_a_measure_that_raises_is_a_failed_cell_not_a_stopped_sweep(cluster, tmp_path):
    spec = SweepSpec(**{**SMALL, "measures": {
        "variance": {}, "bad": {"function": "tests.scenarios.sweep_measures:broken"}}})
    table = run_sweep(spec, tmp_path, client=cluster, progress=False)
    assert len(table) == 8 and set(table["status"]) == {"failed"}
    assert table["error"].str.contains("RuntimeError: this measure always fails").all()


@pytest.mark.parametrize("change, match", [
    ({"base": {"bogus": 1}}, r"base: unknown parameter 'bogus'"),
    ({"grid": {}}, r"grid: empty"),
    ({"grid": {"capital": []}}, r"grid.capital: expected a non-empty list"),
    ({"grid": {"capital": ["lots"]}}, r"point 0 .*capital"),
    ({"grid": {"capital": [-0.1]}}, r"point 0 .*capital"),
    ({"seeds": 0}, r"seeds: expected an integer >= 1"),
    ({"steps": 1.5}, r"steps: expected an integer"),
    ({"engine": "fast"}, r"engine: expected one of"),
    ({"measures": {"nonesuch": {}}}, r"measures.nonesuch: unknown measure"),
    ({"measures": {"x": {"function": "no.such.module:f"}}}, r"measures.x: cannot import"),
    ({"steps": 0}, r"measures.tail_index: needs a simulated series"),
])
def test_a_bad_specification_names_its_field_before_any_work(change, match):
    with pytest.raises(ValueError, match=match):
        SweepSpec(**{**SMALL, **change})


SPEC_TOML = """
[sweep]
name = "cli"
seeds = 2
seed = 3
steps = 2000

[base]
value_investors = 50
trend_followers = 50
activity = 0.05
lag = "1:10"

[grid]
capital = [0.05, 0.1, 0.15]

[measures]
variance = {}
slow = { function = "tests.scenarios.sweep_measures:slow_mean", seconds = %s }
"""


def _spec_file(tmp_path, seconds=0.0) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(SPEC_TOML % seconds)
    return path


def _run_py(*argv, timeout=300, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, str(ROOT / "run.py"), *map(str, argv)], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout, **kw)


def test_bad_toml_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\ncapital = [0.1]\n[base]\nlag = 2.5\n")
    proc = _run_py("sweep", bad, "--out", tmp_path / "out", timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "lag" in proc.stderr
    assert load_spec(_spec_file(tmp_path)).seeds == 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def scheduler_and_worker(tmp_path):
    """A ``dask scheduler`` and a ``dask worker`` as separate processes on 127.0.0.1."""
    port = _free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    bindir = Path(sys.executable).parent
    sched = subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1",
                              "--port", str(port), "--no-dashboard"], cwd=ROOT, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    address = f"tcp://127.0.0.1:{port}"
    worker = subprocess.Popen([str(bindir / "dask"), "worker", address, "--nthreads", "1",
                               "--host", "127.0.0.1", "--no-dashboard", "--name", "tester"],
                              cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        from distributed import Client

        with Client(address, timeout="60s") as c:
            c.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for proc in (worker, sched):
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_run_py_sweep_on_a_scheduler_started_by_hand(scheduler_and_worker, tmp_path):
    out = tmp_path / "out"
    proc = _run_py("sweep", _spec_file(tmp_path), "--out", out, "--scheduler",
                   scheduler_and_worker, "--quiet")
    assert proc.returncode == 0, proc.stderr
    table = load_table(out)
    assert len(table) == 6 and set(table["status"]) == {"ok"}
    assert set(table["worker"]) == {table["worker"].iloc[0]}
    assert table["worker"].iloc[0].startswith("tcp://127.0.0.1:")
    spec = load_spec(_spec_file(tmp_path))
    _same(table, _serial(spec).reindex(columns=table.columns))


def test_driver_killed_mid_sweep_resumes_with_nothing_lost_or_twice(tmp_path):
    spec_path = _spec_file(tmp_path, seconds=1.0)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, str(ROOT / "run.py"), "sweep", str(spec_path),
                             "--out", str(out), "--workers", "1", "--quiet"], cwd=ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if len(list((out / "cells").glob("*.parquet"))) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its local cluster, at once
    proc.wait(timeout=30)
    finished = {p.name for p in (out / "cells").glob("*.parquet")}
    assert 2 <= len(finished) < 6
    again = _run_py("sweep", spec_path, "--out", out, "--workers", "1", "--quiet")
    assert again.returncode == 0, again.stderr
    table = load_table(out)
    assert sorted(table["cell"]) == [c[0] for c in cells_of(load_spec(spec_path))]
    assert table["cell"].is_unique
    spec = load_spec(spec_path)
    _same(table, _serial(spec).reindex(columns=table.columns))


def test_a_worker_killed_mid_cell_is_replaced_and_the_cell_retried(tmp_path):
    from distributed import Client, LocalCluster

    spec = SweepSpec(**{**SMALL, "grid": {"capital": [0.05, 0.1]}, "seeds": 2, "measures": {
        "slow": {"function": "tests.scenarios.sweep_measures:slow_mean", "seconds": 2.0}}})
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as lc, Client(lc) as client:
        pids = client.run(os.getpid)
        result = {}
        thread = threading.Thread(target=lambda: result.update(
            table=run_sweep(spec, tmp_path, client=client, progress=False)))
        thread.start()
        victim = None
        deadline = time.time() + 60
        while victim is None and time.time() < deadline:
            busy = [w for w, tasks in client.processing().items() if tasks]
            victim = busy[0] if busy else None
            time.sleep(0.05)
        assert victim is not None
        time.sleep(0.5)  # inside the cell's sleep
        os.kill(pids[victim], signal.SIGKILL)
        thread.join(timeout=240)
        assert not thread.is_alive()
    table = result["table"]
    assert len(table) == 4 and set(table["status"]) == {"ok"}
    _same(table, _serial(spec).reindex(columns=table.columns))


def test_a_grid_mixing_forms_of_a_parameter_still_writes_its_table(cluster, tmp_path):
    spec = SweepSpec(**{**SMALL, "grid": {"lag": [5, "1:10"]}, "seeds": 1})
    table = run_sweep(spec, tmp_path, client=cluster, progress=False)
    assert len(table) == 2 and set(table["status"]) == {"ok"}
    assert len(pd.read_parquet(tmp_path / "table.parquet")) == 2


def test_an_unreadable_cell_file_is_computed_again(cluster, tmp_path):
    spec = SweepSpec(**SMALL)
    first = run_sweep(spec, tmp_path, client=cluster, progress=False)
    torn = sorted((tmp_path / "cells").glob("*.parquet"))[0]  # an ensemble's, 2 cells
    assert torn.name.endswith("+2.parquet")
    torn.write_bytes(b"")  # as a crash between the write and the disk could leave it
    again = run_sweep(spec, tmp_path, client=cluster, progress=False)
    _same(again, first)
    assert not torn.exists()  # removed, and its two cells computed again, one a task
    on_disk = pd.concat([pd.read_parquet(f) for f in (tmp_path / "cells").glob("*.parquet")])
    assert sorted(on_disk["cell"]) == sorted(first["cell"])


def test_spec_errors_name_the_file_and_field_not_a_flag(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep]\nseeds = 0\n[grid]\ncapital = [0.1]\n")
    proc = _run_py("sweep", bad, "--out", tmp_path / "out", timeout=120)
    assert proc.returncode == 2
    assert "bad.toml: seeds: expected an integer >= 1" in proc.stderr
    assert "--seeds" not in proc.stderr
    proc = _run_py("sweep", _spec_file(tmp_path), "--out", tmp_path / "out2", "--scheduler",
                   "foo", timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "--scheduler: cannot reach foo" in proc.stderr


SEEDED = dict(base={"value_investors": 60, "trend_followers": 60, "capital": 0.1,
                    "activity": 0.05, "lag": "1:10"},
              grid={"capital": [0.05, 0.1]}, seeds=3, seed=2024, steps=3000,
              measures={"variance": {}, "draw": {
                  "function": "tests.scenarios.sweep_measures:slow_mean"}}, name="seeded")


def test_every_replicate_is_seeded_as_documented_and_they_differ():
    """Cell (point i, replicate j) is SeedSequence(seed, spawn_key=(i, j)), split in two."""
    import numpy as np

    from market import FarmerModel
    from scenarios.sweep import run_cells

    spec = SweepSpec(**SEEDED)
    rows = run_cells(spec.to_dict(), cells_of(spec))  # one ensemble task of all six cells
    assert [(r["point"], r["replicate"]) for r in rows] == [(i, j) for i in (0, 1)
                                                              for j in (0, 1, 2)]
    for row in rows:
        model_ss, measure_ss = np.random.SeedSequence(
            2024, spawn_key=(row["point"], row["replicate"])).spawn(2)
        model = FarmerModel(60, 60, capital=[0.05, 0.1][row["point"]], activity=0.05,
                            lag=(1, 10), rng=np.random.default_rng(model_ss))
        model.run(3000, progress=False)
        ret = model.results()["ret"].to_numpy()
        assert row["status"] == "ok"
        assert row["variance"] == float(np.var(ret))
        assert row["mean_return"] == float(ret.mean())
        assert row["draw"] == float(np.random.default_rng(measure_ss).random())
    for point in (0, 1):
        variances = [r["variance"] for r in rows if r["point"] == point]
        draws = [r["draw"] for r in rows if r["point"] == point]
        assert len(set(variances)) == 3 and len(set(draws)) == 3


def test_ensembles_keep_cell_order_and_shrink_to_one_cell_at_the_end():
    from scenarios.sweep import ensembles

    cells = list(range(100))
    for steps, workers in [(100_000, 2), (10, 2), (10**7, 2), (0, 1), (1000, 64), (10**5, 3)]:
        groups = ensembles(cells, steps, workers, task_steps=2_000_000)
        sizes = [len(g) for g in groups]
        assert [c for g in groups for c in g] == cells
        assert max(sizes) <= max(1, 2_000_000 // max(steps, 1))
        assert sizes == sorted(sizes, reverse=True)
        # A round of one task a worker takes half of what is left, at most.
        assert sizes[0] == max(1, min(2_000_000 // max(steps, 1), -(-100 // (2 * workers))))
        assert sizes[-min(workers, len(sizes)):] == [1] * min(workers, len(sizes))
    assert [len(g) for g in ensembles(cells, 100_000, 2)] == [20, 20, 15, 15, 8, 8, 4, 4, 2, 2,
                                                             1, 1]
    assert [len(g) for g in ensembles(list(range(32)), 100_000, 2)] == [8, 8, 4, 4, 2, 2, 1, 1,
                                                                       1, 1]
    assert ensembles([], 10, 2) == []


def test_ensembles_on_two_workers_equal_the_serial_sweep_one_row_a_cell(cluster, tmp_path):
    spec = SweepSpec(**{**SMALL, "seeds": 6, "measures": {"variance": {}, "kurtosis": {}}})
    table = run_sweep(spec, tmp_path, client=cluster, progress=False)
    from scenarios.sweep import ensembles

    files = sorted(p.name for p in (tmp_path / "cells").glob("*.parquet"))
    groups = ensembles(cells_of(spec), spec.steps, 2)
    assert [len(g) for g in groups] == [6, 6, 3, 3, 2, 2, 1, 1]
    assert files == sorted(g[0][0] + (f"+{len(g)}" if len(g) > 1 else "") + ".parquet"
                           for g in groups)
    assert len(table) == 24
    assert table["cell"].is_unique and set(table["worker"].str[:16]) == {"tcp://127.0.0.1:"}
    _same(table, _serial(spec).reindex(columns=table.columns))


def test_retried_failures_replace_their_rows_inside_ensembles(cluster, tmp_path):
    marker = tmp_path / "marker"
    marker.touch()
    spec = SweepSpec(**{**SMALL, "seeds": 6, "measures": {"flaky": {
        "function": "tests.scenarios.sweep_measures:fails_while", "marker": str(marker)}}})
    out = tmp_path / "out"
    first = run_sweep(spec, out, client=cluster, progress=False)
    failed = set(first.loc[first["status"] == "failed", "cell"])
    assert 0 < len(failed) < 24  # ensembles of six to two cells hold both kinds
    marker.unlink()
    again = run_sweep(spec, out, client=cluster, progress=False)
    assert set(again.loc[again["status"] == "failed", "cell"]) == failed  # not retried
    done = run_sweep(spec, out, client=cluster, progress=False, retry_failed=True)
    assert len(done) == 24 and done["cell"].is_unique and set(done["status"]) == {"ok"}
    kept = first.loc[first["status"] == "ok"].set_index("cell")["draw"]
    assert done.set_index("cell").loc[kept.index, "draw"].equals(kept)


def test_the_table_a_sweep_returns_is_what_reading_its_folder_gives(cluster, tmp_path):
    # The driver keeps the rows it writes and reads the earlier runs' files once, instead of
    # reading the whole folder back at the end: the same table, to the dtype and the bit,
    # with files of differing columns (a failed cell's traceback) from two runs.
    marker = tmp_path / "marker"
    marker.touch()
    spec = SweepSpec(**{**SMALL, "seeds": 6, "measures": {"variance": {}, "flaky": {
        "function": "tests.scenarios.sweep_measures:fails_while", "marker": str(marker)}}})
    out = tmp_path / "out"
    first = run_sweep(spec, out, client=cluster, progress=False)
    assert 0 < (first["status"] == "failed").sum() < 24 and "traceback" in first.columns
    pd.testing.assert_frame_equal(first, load_table(out), check_exact=True)
    marker.unlink()
    done = run_sweep(spec, out, client=cluster, progress=False, retry_failed=True)
    assert set(done["status"]) == {"ok"} and len(done) == 24
    pd.testing.assert_frame_equal(done, load_table(out), check_exact=True)
    pd.testing.assert_frame_equal(done, pd.read_parquet(out / "table.parquet"), check_exact=True)


def test_an_ensemble_that_kills_its_worker_is_split_and_only_the_culprit_fails(tmp_path):
    import dask
    import numpy as np
    from distributed import Client, LocalCluster

    from scenarios.sweep import ensembles

    spec = SweepSpec(**SMALL)  # 8 cells: on one worker, ensembles of 4, 2, 1 and 1
    draws = {}
    for cell_id, point, replicate, _ in cells_of(spec):
        _, measure_ss = np.random.SeedSequence(spec.seed, spawn_key=(point, replicate)).spawn(2)
        draws[cell_id] = float(np.random.default_rng(measure_ss).random())
    culprit = "p0000-s001"  # the second cell of the first ensemble kills its worker
    groups = ensembles(cells_of(spec), spec.steps, 1)
    assert [len(g) for g in groups] == [4, 2, 1, 1] and groups[0][1][0] == culprit
    assert list(draws.values()).count(draws[culprit]) == 1
    spec = SweepSpec(**{**SMALL, "measures": {"die": {
        "function": "tests.scenarios.sweep_measures:kills_worker_when", "draw": draws[culprit]}}})
    # A task fails at the second worker it kills (a cell caught in a restart is not failed
    # for one death), and a worker holds only the task it runs (a death blames that one).
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}), \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                         dashboard_address=":0") as lc, Client(lc) as client:
        table = run_sweep(spec, tmp_path, client=client, progress=False)
    assert len(table) == 8 and table["cell"].is_unique
    failed = table.loc[table["status"] == "failed"]
    assert list(failed["cell"]) == [culprit], failed[["cell", "error"]].to_dict("records")
    assert failed["error"].str.contains("KilledWorker").all()
    ok = table.loc[table["status"] == "ok"].set_index("cell")["draw"]
    assert ok.to_dict() == {c: d for c, d in draws.items() if c != culprit}


def test_the_local_cluster_runs_with_its_own_dask_settings_and_leaves_the_callers(monkeypatch):
    import dask
    import distributed  # noqa: F401 (its defaults join dask's configuration)

    from scenarios.executor import LOCAL_CLUSTER_CONFIG, dask_client

    def settings():
        return {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG}

    before = settings()
    assert before != LOCAL_CLUSTER_CONFIG  # else the test would prove nothing
    # A cluster of Dask's defaults (the fixture above) leaves it in this process's environment.
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    with dask_client(workers=1) as client:
        seen = client.run(settings)
        assert settings() == before
        ticks = client.run(lambda dask_worker: dask_worker.periodic_callbacks["tick"]
                           .callback_time)
        trim = client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_"))
    assert list(seen.values()) == [LOCAL_CLUSTER_CONFIG]
    assert list(ticks.values()) == [500]  # milliseconds: the worker was built with them
    assert settings() == before
    # Dask's default sets it in every worker, and in the driver's own environment.
    assert "MALLOC_TRIM_THRESHOLD_" not in os.environ
    assert list(trim.values()) == [None]
    # A caller who sets it keeps it, in the workers too.
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    with dask_client(workers=1) as client:
        trim = client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_"))
    assert list(trim.values()) == ["131072"]
