"""``run.py simulate`` streaming, killed and interrupted for real, resumed to the bit.

Each test runs ``python run.py simulate`` in a subprocess with checkpoints every few thousand
steps, kills it (SIGKILL) or interrupts it (SIGINT) at a seeded-random moment after its first
checkpoint, resumes it with ``--resume``, and compares everything with an uninterrupted run of
the same seed: every series column ``array_equal``, every trader's row and the generator.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from market.checkpoint import CHECKPOINT_NAME, Run, read_checkpoint
from market.store import read_series
from scenarios import cli
from scenarios.simulate import resume, simulate

ROOT = Path(__file__).resolve().parents[2]

MARKET = ["--value-investors", "1500", "--trend-followers", "1500", "--capital", "0.08",
          "--activity", "0.01", "--lag", "1:100", "--price-noise", "0.01", "--seed", "11",
          "--format", "parquet", "--quiet"]
STEPS = 400_000
EVERY = ["--checkpoint-every", "4000", "--chunk-steps", "20000"]


def command(*argv):
    return [sys.executable, str(ROOT / "run.py"), "simulate", *map(str, argv)]


def sh(*argv):
    """Run ``run.py simulate ARGV`` to the end; the CompletedProcess (text output)."""
    return subprocess.run(command(*argv), check=False, cwd=ROOT, capture_output=True, text=True)


def start(out, *extra):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(command(*MARKET, "--steps", STEPS, "--out", out, *EVERY, *extra),
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def wait_for_checkpoint(out: Path, proc, timeout=120.0) -> int:
    """Wait until the run has saved a checkpoint past step 0; return its step."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        try:
            step = read_checkpoint(out / CHECKPOINT_NAME)[0]["state"]["steps"]
        except ValueError:  # not written yet (a checkpoint appears whole or not at all)
            step = 0
        if step > 0:
            return step
        time.sleep(0.01)
    raise AssertionError("no checkpoint in time")


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The same run, never interrupted (CLI, same flags)."""
    out = tmp_path_factory.mktemp("reference")
    done = sh(*MARKET, "--steps", STEPS, "--out", out, *EVERY)
    assert done.returncode == 0, done.stderr
    return out


def assert_same_result(a: Path, b: Path) -> None:
    fa, fb = read_series(a / "series.parquet"), read_series(b / "series.parquet")
    assert len(fa) == len(fb) == STEPS
    for name in fa.columns:
        assert np.array_equal(fa.column(name), fb.column(name)), name
    (ha, xa), (hb, xb) = read_checkpoint(a / CHECKPOINT_NAME), read_checkpoint(b / CHECKPOINT_NAME)
    assert ha["state"] == hb["state"]  # market, generator and Mesa random states
    assert ha["run_digest"] == hb["run_digest"]
    for name in xa:
        assert np.array_equal(xa[name], xb[name]), name  # the book's rows: every trader


@pytest.mark.parametrize("seed", [0, 1])
def test_sigkill_at_a_random_moment_then_resume_equals_uninterrupted(tmp_path, uninterrupted,
                                                                     seed):
    out = tmp_path / "run"
    proc = start(out)
    wait_for_checkpoint(out, proc)
    time.sleep(np.random.default_rng(seed).uniform(0.0, 0.4))
    assert proc.poll() is None, "the run ended before the kill"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "series.parquet").exists()  # the final name only when complete
    killed_at = read_checkpoint(out / CHECKPOINT_NAME)[0]["state"]["steps"]
    assert 0 < killed_at < STEPS
    done = sh("--resume", out, "--quiet")
    assert done.returncode == 0, done.stderr
    assert_same_result(out, uninterrupted)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_from_step"] == killed_at and summary["steps_run"] == STEPS


def test_sigint_writes_a_checkpoint_exits_130_and_resumes(tmp_path, uninterrupted):
    out = tmp_path / "run"
    proc = start(out)
    wait_for_checkpoint(out, proc)
    time.sleep(np.random.default_rng(7).uniform(0.0, 0.3))
    assert proc.poll() is None, "the run ended before the signal"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted at step" in lines[0] and "--resume" in lines[0], err
    header, _ = read_checkpoint(out / CHECKPOINT_NAME)
    step = header["state"]["steps"]
    assert 0 < step < STEPS and header["store"]["rows"] == step
    run = Run.open(out)  # checkpoint and store agree
    assert len(run.results()) == step
    run.close()
    done = sh("--resume", out, "--quiet")
    assert done.returncode == 0, done.stderr
    assert_same_result(out, uninterrupted)


def test_csv_kill_and_resume(tmp_path):
    steps = 60_000
    market = [*MARKET[:-3], "--format", "csv", "--checkpoint-every", "3000",
              "--chunk-steps", "6000"]
    ref = tmp_path / "ref"
    assert sh(*market, "--steps", steps, "--out", ref).returncode == 0
    out = tmp_path / "run"
    proc = subprocess.Popen(command(*market, "--steps", steps, "--out", out), cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_for_checkpoint(out, proc)
    proc.kill()
    proc.wait()
    if (out / "series.csv").exists():
        pytest.skip("the run finished before the kill")
    assert (out / ".series.csv.partial").exists()
    assert sh("--resume", out).returncode == 0
    assert (out / "series.csv").read_bytes() == (ref / "series.csv").read_bytes()


def test_streamed_simulate_equals_in_memory_simulate(tmp_path):
    params = {"value_investors": 300, "trend_followers": 300, "capital": 0.08,
              "activity": 0.01, "lag": (1, 50)}
    _, memory = simulate(params, 50_000, seed=2, out=tmp_path / "m", stream=False)
    _, streamed = simulate(params, 50_000, seed=2, out=tmp_path / "s", chunk_steps=7_000,
                           checkpoint_every=10_000)
    assert not memory["streamed"] and streamed["streamed"]
    a = read_series(tmp_path / "m" / "series.parquet").to_pandas()
    b = read_series(tmp_path / "s" / "series.parquet").to_pandas()
    for name in a.columns:
        assert np.array_equal(a[name].to_numpy(), b[name].to_numpy()), name
    for key, value in memory["returns"].items():
        assert streamed["returns"][key] == pytest.approx(value, rel=1e-9), key
    assert streamed["mean_active"] == pytest.approx(memory["mean_active"])
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == [
        CHECKPOINT_NAME, "series.parquet", "summary.json"]
    # Extending a finished run: --resume with more --steps.
    _, longer = resume(tmp_path / "s", steps=60_000)
    assert longer["steps_run"] == 60_000 and longer["resumed_from_step"] == 50_000


def test_resume_errors_are_one_line(tmp_path, capsys):
    code = cli.main(["simulate", "--resume", str(tmp_path / "none")], prog="run.py")
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no checkpoint" in err
    simulate({"value_investors": 50}, 5_000, seed=1, out=tmp_path / "r", checkpoint_every=1000)
    (tmp_path / "r" / CHECKPOINT_NAME).write_bytes(b"FARMCKPT garbage")
    code = cli.main(["simulate", "--resume", str(tmp_path / "r")], prog="run.py")
    err = capsys.readouterr().err
    assert code == 2 and str(tmp_path / "r" / CHECKPOINT_NAME) in err
