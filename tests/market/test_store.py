"""Streamed series stores (``market.store``): equal to the in-memory run, bounded, readable.

A streamed run writes its series chunk by chunk and gives the rows' memory back; its frame,
read back lazily, must equal the in-memory run's to the bit, for both engines, whatever the
chunk size, and its generator and traders must end in the same state.
"""

import errno

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from agents import Trader
from market import FarmerModel
from market.checkpoint import Run
from market.io import return_statistics, streaming_return_statistics
from market.store import STORED_COLUMNS, SeriesFrame, read_series

from ._util import assert_frames_identical, assert_same_run


def critical(seed=3, n=400):
    return FarmerModel(n, n, capital=0.08, activity=0.01, lag=(1, 60), price_noise=0.01,
                       rng=seed)


@pytest.mark.parametrize("engine, steps, chunk", [
    ("compiled", 40_000, 7_001), ("compiled", 20_000, 20_000), ("agents", 2_500, 333)])
def test_streamed_run_equals_in_memory_run(tmp_path, engine, steps, chunk):
    memory = critical()
    memory.run(steps, progress=False, engine=engine)
    run = Run.create(critical(), tmp_path, chunk_steps=chunk, engine=engine,
                     checkpoint_seconds=None)
    run.advance(steps)
    run.finish()
    streamed = run.model
    assert_same_run(memory, streamed)
    frame = streamed.results()
    assert isinstance(frame, SeriesFrame) and len(frame) == steps
    np.testing.assert_array_equal(frame["ret"].to_numpy(), memory.results()["ret"].to_numpy())
    assert_frames_identical(frame.to_pandas(), memory.results())


def test_a_streamed_model_run_directly_also_streams(tmp_path):
    """model.run() on a model with a streamed store flushes chunks by itself."""
    memory = critical()
    memory.run(30_000, progress=False)
    run = Run.create(critical(), tmp_path, chunk_steps=5_000, checkpoint_seconds=None)
    run.model.run(30_000, progress=False)
    run.collector.sync()
    assert run.store.rows == 30_000  # written by the collector, without finish()
    run.model.run(2_000, progress=False, engine="agents")  # a row at a time
    run.collector.sync()
    assert run.store.rows == 30_000  # the next chunk is not full yet
    memory.run(2_000, progress=False, engine="agents")
    assert_frames_identical(run.model.results().to_pandas(), memory.results())


def test_layout_types_and_lazy_reading(tmp_path):
    run = Run.create(critical(), tmp_path, chunk_steps=4_000, checkpoint_seconds=None)
    run.advance(10_000)
    path = run.finish()
    assert path == tmp_path / "series.parquet" and path.is_dir()
    parts = sorted(path.glob("part-*.parquet"))
    assert [p.name for p in parts] == [f"part-{s:012d}.parquet" for s in (1, 4001, 8001)]
    schema = pq.read_schema(parts[0])
    assert schema.names == list(STORED_COLUMNS)  # mispricing is derived, not stored
    assert str(schema.field("active_value").type) == "int32"
    meta = pq.read_metadata(parts[1]).metadata
    assert meta[b"farmer.run"].decode() == run.digest and meta[b"farmer.first_step"] == b"4001"
    frame = read_series(path)
    full = frame.to_pandas()
    assert list(full.columns) == list(run.model.results().columns)
    np.testing.assert_array_equal(frame.column("mispricing"), full["price"] - full["value"])
    pieces = pd.concat(list(frame.chunks(rows=1_500)))
    assert_frames_identical(pieces, full)
    assert frame.dataset.count_rows() == 10_000
    plain = pd.read_parquet(path)  # an ordinary Parquet dataset for any reader
    np.testing.assert_array_equal(plain["ret"].to_numpy(), full["ret"].to_numpy())


def test_csv_store_equals_parquet_store(tmp_path):
    frames = []
    for fmt in ("parquet", "csv"):
        run = Run.create(critical(), tmp_path / fmt, format=fmt, chunk_steps=3_000,
                         checkpoint_seconds=None)
        run.advance(8_000)
        path = run.finish()
        frames.append(read_series(path).to_pandas())
    assert (tmp_path / "csv" / "series.csv").is_file()
    pd.testing.assert_frame_equal(frames[0], frames[1], check_exact=False, rtol=1e-15)


def test_memory_pages_are_given_back(tmp_path):
    """Only a window of rows stays resident: released rows read back as zeros."""
    run = Run.create(critical(), tmp_path, chunk_steps=10_000, checkpoint_seconds=None)
    run.advance(60_000)
    run.checkpoint()
    ret = run.model.datacollector.array("ret")
    assert not ret[:40_000].any()  # given back to the system, re-read as fresh zero pages
    assert ret[60_000 - run.options["history"]:60_000].all()
    assert ret.size >= 60_000


def test_python_traders_are_not_streamed(tmp_path):
    class Gambler(Trader):
        def order_rule(self, state):
            return 0.01 * state.past_return(5000)

    model = critical()
    Gambler(model, capital=0.1, activity=0.5)
    with pytest.raises(ValueError, match="Gambler"):
        Run.create(model, tmp_path)


def test_write_failure_keeps_rows_and_store_consistent(tmp_path, monkeypatch):
    """A full disk raises OSError; the rows stay in memory and are written once space is back."""
    memory = critical()
    memory.run(12_000, progress=False)
    run = Run.create(critical(), tmp_path, chunk_steps=4_000, checkpoint_seconds=None)
    run.advance(4_000)
    run.checkpoint()
    real = pq.write_table

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pq, "write_table", full)
    with pytest.raises(OSError, match="No space"):
        run.advance(8_000)
        run.checkpoint()
    assert run.store.rows == 4_000
    assert not list(run.store.path.glob(".*.tmp"))
    monkeypatch.setattr(pq, "write_table", real)
    resumed = Run.open(tmp_path)  # the checkpoint before the failure is intact
    resumed.advance(8_000)
    resumed.finish()
    assert_same_run(memory, resumed.model)


def test_streaming_statistics_match_return_statistics():
    r = np.random.default_rng(0).standard_t(3, size=100_003)
    r[17] = np.nan
    whole = return_statistics(r)
    pieces = streaming_return_statistics(lambda: np.array_split(r, 7))
    assert whole.keys() == pieces.keys()
    for key, value in whole.items():
        assert pieces[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


def test_in_memory_results_are_views_copied_on_write():
    model = critical()
    model.run(5_000, progress=False)
    frame = model.results()
    ret = model.datacollector.array("ret")
    assert np.shares_memory(frame["ret"].to_numpy(), ret)
    first = float(ret[0])
    edited = model.results()
    edited.loc[1, "ret"] = 99.0  # copy on write: the model's series is untouched
    edited["price"] *= 2
    assert ret[0] == first and model.results()["ret"].iat[0] == first
    before = frame.copy()
    model.run(3_000, progress=False)  # later steps leave the frame as it was
    assert_frames_identical(frame, before)
    assert len(model.results()) == 8_000
