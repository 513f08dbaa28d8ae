"""Checkpoints (``market.checkpoint``): resume to the bit, refuse anything that is not right.

A resumed run must equal the uninterrupted one in every series column, every trader's row and
the generator's state; a damaged or foreign checkpoint or store must end in a ValueError that
names the file, and leave the previous checkpoint usable.
"""

import errno
import shutil
import subprocess
import sys

import numpy as np
import pytest

from market import FarmerModel
from market import checkpoint as ckpt
from market.checkpoint import CHECKPOINT_NAME, Run, read_checkpoint

from ._util import assert_same_run

STEPS = 30_000


def critical(seed=5):
    return FarmerModel(300, 300, capital=0.08, activity=0.01, lag=(1, 80), price_noise=0.01,
                       rng=seed)


def reference(seed=5, steps=STEPS):
    model = critical(seed)
    model.run(steps, progress=False)
    return model


def started(folder, seed=5, steps=12_000, **options):
    """A run checkpointed at ``steps`` that then went on without saving (as if killed)."""
    options.setdefault("chunk_steps", 5_000)
    run = Run.create(critical(seed), folder, checkpoint_seconds=None, target_steps=STEPS,
                     **options)
    run.advance(steps)
    run.checkpoint()
    run.advance(7_000)  # written to the store in part, never checkpointed
    run.close()
    return run


@pytest.mark.parametrize("format", ["parquet", "csv"])
def test_resume_equals_uninterrupted_run(tmp_path, format):
    started(tmp_path, format=format)
    run = Run.open(tmp_path)
    assert run.model.steps == 12_000
    run.advance(STEPS - run.model.steps)
    run.finish()
    assert_same_run(reference(), run.model)
    assert run.model.random.getstate() == reference().random.getstate()


def test_resume_twice_and_extend_a_finished_run(tmp_path):
    started(tmp_path)
    for _ in range(2):  # resuming does not consume the checkpoint
        run = Run.open(tmp_path)
        run.advance(5_000)
        run.close()
    run = Run.open(tmp_path)
    run.advance(STEPS - 12_000 - 10_000)
    run.finish()
    run = Run.open(tmp_path)
    final = sorted(p.read_bytes() for p in (tmp_path / "series.parquet").iterdir())
    # A finished run is extended only after reopen(); before it, nothing is run or written.
    with pytest.raises(ValueError, match="finished .*call reopen"):
        run.advance(10)
    assert run.model.steps == STEPS - 10_000
    assert sorted(p.read_bytes() for p in (tmp_path / "series.parquet").iterdir()) == final
    run.reopen()
    run.advance(10_000)
    run.finish()
    assert_same_run(reference(steps=STEPS), run.model)


def corrupt(path, how):
    data = bytearray(path.read_bytes())
    if how == "truncated":
        data = data[: len(data) // 2]
    elif how == "altered":
        data[len(data) // 3] ^= 0x40
    elif how == "empty":
        data = b""
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("how, message", [
    ("truncated", "truncated"), ("altered", "checksum mismatch"), ("empty", "not a farmer")])
def test_damaged_checkpoint_is_refused_and_the_previous_one_still_works(tmp_path, how,
                                                                        message):
    started(tmp_path)
    good = (tmp_path / CHECKPOINT_NAME).read_bytes()
    corrupt(tmp_path / CHECKPOINT_NAME, how)
    with pytest.raises(ValueError, match=message) as info:
        Run.open(tmp_path)
    assert str(tmp_path / CHECKPOINT_NAME) in str(info.value)
    (tmp_path / CHECKPOINT_NAME).write_bytes(good)  # the previous checkpoint, kept aside
    run = Run.open(tmp_path)
    run.advance(STEPS - run.model.steps)
    run.finish()
    assert_same_run(reference(), run.model)


def test_other_code_or_format_is_refused(tmp_path, monkeypatch):
    started(tmp_path)
    monkeypatch.setattr(ckpt, "source_digest", lambda model=None: "0" * 32)
    with pytest.raises(ValueError, match=r"written by other code .*accept_code_change"):
        Run.open(tmp_path)
    with pytest.raises(ValueError, match="written by other code"):
        FarmerModel.resume(tmp_path)
    run = Run.open(tmp_path, accept_code_change=True)  # knowingly
    assert run.model.steps == 12_000
    run.close()
    monkeypatch.undo()
    path = tmp_path / CHECKPOINT_NAME
    data = bytearray(path.read_bytes())
    data[8] = 7  # the format version field
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="format version 7"):
        read_checkpoint(path)
    data[8] = 1  # a checkpoint of the first format, which did not hold the whole market
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="version 1 checkpoints did not save the whole"):
        read_checkpoint(path)


def test_checkpoint_with_another_seeds_store_is_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    started(a, seed=5)
    started(b, seed=6)
    kept = (a / CHECKPOINT_NAME).read_bytes()
    shutil.copy(b / CHECKPOINT_NAME, a / CHECKPOINT_NAME)  # b's checkpoint, a's store
    with pytest.raises(ValueError, match="another run") as info:
        Run.open(a)
    assert "part-" in str(info.value)
    (a / CHECKPOINT_NAME).write_bytes(kept)
    run = Run.open(a)
    run.advance(STEPS - run.model.steps)
    run.finish()
    assert_same_run(reference(seed=5), run.model)


def test_altered_or_missing_store_is_refused(tmp_path):
    started(tmp_path)
    parts = sorted((tmp_path / ".series.parquet.partial").glob("part-*.parquet"))
    first = parts[0]
    saved = first.read_bytes()
    first.write_bytes(saved[:-10])
    with pytest.raises(ValueError, match="altered"):
        Run.open(tmp_path)
    first.unlink()
    with pytest.raises(ValueError, match="missing"):
        Run.open(tmp_path)
    first.write_bytes(saved)
    Run.open(tmp_path).close()


def test_parts_after_the_checkpoint_are_discarded(tmp_path):
    started(tmp_path)
    folder = tmp_path / ".series.parquet.partial"
    assert len(list(folder.glob("part-*"))) > 3  # 12k checkpointed + 7k more, 5k a part
    run = Run.open(tmp_path)
    assert [p["first_step"] for p in run.store.parts] == [1, 5001, 10001]
    assert sorted(p.name for p in folder.iterdir()) == [p["name"] for p in run.store.parts]


def _can_mount_tmpfs(path) -> bool:
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(path)],
                          check=False, capture_output=True)
    return done.returncode == 0


def test_full_disk_ends_with_an_error_and_keeps_the_last_checkpoint(tmp_path):
    disk = tmp_path / "disk"
    if sys.platform != "linux" or not _can_mount_tmpfs(disk):
        pytest.skip("needs root to mount a 1 MB tmpfs")
    try:
        run = Run.create(critical(), disk, chunk_steps=2_000, checkpoint_every=2_000,
                         checkpoint_seconds=None)
        with pytest.raises(OSError) as info:
            run.advance(STEPS)  # about 84 kB a part, 70 kB a checkpoint: 1 MB fills up
        run.close()
        assert info.value.errno == errno.ENOSPC
        assert 0 < run.store.rows < STEPS
        header, _ = read_checkpoint(disk / CHECKPOINT_NAME)  # complete and readable
        assert header["state"]["steps"] == header["store"]["rows"] > 0
        roomy = tmp_path / "roomy"
        shutil.copytree(disk, roomy)
    finally:
        subprocess.run(["umount", str(disk)], check=False)
    resumed = Run.open(roomy)
    resumed.advance(STEPS - resumed.model.steps)
    resumed.finish()
    assert_same_run(reference(), resumed.model)


def test_bad_options_are_refused(tmp_path):
    with pytest.raises(ValueError, match="chunk_steps"):
        Run.create(critical(), tmp_path, chunk_steps=0)
    with pytest.raises(ValueError, match="format"):
        Run.create(critical(), tmp_path, format="hdf5")
    model = critical()
    model.run(10, progress=False)
    with pytest.raises(ValueError, match="step 0"):
        Run.create(model, tmp_path)
    with pytest.raises(ValueError, match="no checkpoint"):
        Run.open(tmp_path / "nothing")
    assert np.isfinite(model.price)


def test_a_run_left_by_its_with_block_is_closed_and_its_market_freed(tmp_path):
    import gc
    import weakref

    with pytest.raises(RuntimeError, match="stop here"):
        with Run.create(critical(), tmp_path, chunk_steps=500, checkpoint_every=1_000) as run:
            run.advance(1_500)
            thread, model = run.collector._thread, weakref.ref(run.model)
            raise RuntimeError("stop here")
    assert not thread.is_alive() and run.collector._thread is None
    del run
    gc.collect()
    assert model() is None
    resumed = FarmerModel.resume(tmp_path)  # still resumable, from its checkpoint
    assert resumed.steps == 1_000
    resumed.stream.close()
    with Run.create(critical(), tmp_path / "plain", chunk_steps=500) as run:  # a plain exit
        run.advance(500)
        thread = run.collector._thread
    assert not thread.is_alive() and run.collector._thread is None
