"""``python run.py bench --only paper``: papers in new processes, the same numbers in each.

No timing is checked (speed is measured by the benchmark, never in unit tests). The
comparison of two paper folders is pinned on hand-made folders; one real run of the small
paper checks the whole path: a new process with its own cluster, its CPU counted with its
workers', and its numbers compared with those of the serial warm-up of the same sizes.
"""

import json
import sys
import time

import pytest

from scenarios.bench import paper as bench_paper


def _folder(root, wall, csv=b"k,alpha\n1,2.5\n", extra=None):
    (root / "critical").mkdir(parents=True)
    (root / "summary.json").write_text(json.dumps(
        {"scenario": "paper", "wall_seconds": wall, "claims": [{"value": 1.25}]}))
    (root / "critical" / "summary.json").write_text(json.dumps(
        {"runs": [{"lyapunov": -0.01, "wall_seconds": wall}], "wall_seconds": wall}))
    (root / "critical" / "fig.csv").write_bytes(csv)
    (root / "critical" / "fig.png").write_bytes(bytes([wall % 256]))  # figures: not compared
    if extra:
        (root / extra).write_text("{}")
    return root


def test_differences_ignore_wall_times_and_figures_but_not_numbers(tmp_path):
    a = _folder(tmp_path / "a", 70)
    assert bench_paper.differences(a, _folder(tmp_path / "b", 66)) == []
    c = _folder(tmp_path / "c", 70, csv=b"k,alpha\n1,2.5000000000000004\n")
    assert bench_paper.differences(a, c) == ["critical/fig.csv"]
    d = _folder(tmp_path / "d", 70, extra="critical/more.json")
    assert bench_paper.differences(a, d) == ["critical/more.json"]
    e = _folder(tmp_path / "e", 70)
    (e / "summary.json").write_text(json.dumps(
        {"scenario": "paper", "wall_seconds": 70, "claims": [{"value": 1.2500000000000002}]}))
    assert bench_paper.differences(a, e) == ["summary.json"]


def _fake_paper(differing):
    """A stand-in for one paper run: writes a CSV whose content differs in ``differing``."""
    def paper(out, *args):
        out.mkdir(parents=True)
        (out / "x.csv").write_text("other" if out.name in differing else "same")
        return {"wall_seconds": 1.0, "cpu_seconds": 2.0, "user_seconds": 1.5,
                "system_seconds": 0.5}
    return paper


@pytest.mark.parametrize("quick, differing", [
    (False, {"repeat-1"}),          # the default paper: each repeat against the first
    (True, {"warm-up"}),            # quick: every repeat against the serial warm-up too
])
def test_a_difference_between_repeats_is_an_error(monkeypatch, quick, differing):
    monkeypatch.setattr(bench_paper, "_paper", _fake_paper(differing))
    with pytest.raises(RuntimeError, match="different numbers"):
        bench_paper.run(quick=quick, repeats=2, echo=False)
    monkeypatch.setattr(bench_paper, "_paper", _fake_paper(set()))
    (row,) = bench_paper.run(quick=quick, repeats=2, echo=False)["rows"]
    assert row["identical_numbers"] is True


def test_one_repeat_of_the_default_paper_claims_no_comparison(monkeypatch, capsys):
    calls = []
    fake = _fake_paper({"warm-up"})  # other sizes
    monkeypatch.setattr(bench_paper, "_paper", lambda out, *args: (
        calls.append((out.name, args)), fake(out, *args))[-1])
    result = bench_paper.run(quick=False, repeats=1, echo=True)
    # First the small serial paper that fills the numba cache, then the default one.
    assert calls == [("warm-up", (*bench_paper.QUICK_ARGS, "--serial")), ("repeat-0", ())]
    assert result["rows"][0]["identical_numbers"] is None
    assert "same numbers" not in capsys.readouterr().out


def test_an_interrupted_timing_interrupts_its_child(monkeypatch, tmp_path):
    # The child records SIGINT in a file, then exits; the interruption is a KeyboardInterrupt
    # raised while the parent waits, as a Ctrl-C would.
    flag = tmp_path / "interrupted"
    child = ("import signal, sys, time\n"
             "def stop(*_):\n"
             f"    open({str(flag)!r}, 'w').write('yes'); sys.exit(1)\n"
             "signal.signal(signal.SIGINT, stop)\n"
             "print('ready', flush=True, file=sys.stderr)\n"
             "time.sleep(60)\n")
    real_wait4 = bench_paper.os.wait4

    def interrupted_wait4(pid, options):
        time.sleep(1.0)  # the child installs its handler
        raise KeyboardInterrupt

    monkeypatch.setattr(bench_paper.os, "wait4", interrupted_wait4)
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        bench_paper.timed([sys.executable, "-c", child], "sleeper")
    monkeypatch.setattr(bench_paper.os, "wait4", real_wait4)
    assert flag.read_text() == "yes" and time.perf_counter() - t0 < 30


def test_timed_counts_the_cpu_of_the_processes_the_child_waited_for():
    # The child itself sleeps; its own child burns about 0.5 s of CPU and is waited for, as
    # the paper's process waits for its cluster's workers.
    burn = "import time; t = time.process_time(); exec('while time.process_time() - t < 0.5: pass')"
    cmd = [sys.executable, "-c",
           f"import subprocess, sys; subprocess.run([sys.executable, '-c', {burn!r}], check=True)"]
    got = bench_paper.timed(cmd, "burner")
    assert got["cpu_seconds"] >= 0.5
    assert got["wall_seconds"] >= 0.5


def test_a_failing_paper_reports_its_error(tmp_path):
    with pytest.raises(RuntimeError, match="--steps"):
        bench_paper._paper(tmp_path / "out", "--steps", "5")


@pytest.mark.slow
def test_small_paper_in_new_processes_gives_the_serial_numbers():
    result = bench_paper.run(quick=True, repeats=1, echo=False)
    (row,) = result["rows"]
    assert row["identical_numbers"] and row["repeats"] == 1
    assert result["targets"] == {}  # the target is for the default sizes
    assert row["wall_seconds"] > 0 and row["cpu_seconds"] > 0
    assert row["cpu_seconds"] == pytest.approx(row["user_seconds"] + row["system_seconds"])


def test_only_paper_runs_that_benchmark_alone_then_its_summary_rows(monkeypatch, capsys):
    import importlib

    from scenarios import bench
    from scenarios.bench.summary import add_spread, summary_rows, text_table
    from scenarios.cli import main

    row = {"config": "default sizes", "workers": "local cluster, one per core", "repeats": 2,
           "identical_numbers": True}
    for key, values in (("wall_seconds", [70.0, 66.0]), ("cpu_seconds", [130.0, 128.0])):
        add_spread(row, key, values)
    section = {"rows": [row], "targets": dict(bench_paper.TARGETS)}
    calls = []
    monkeypatch.setattr(bench_paper, "run", lambda quick=False, repeats=3, echo=True: (
        calls.append((quick, repeats, echo)), section)[-1])

    def elsewhere(*args, **kwargs):
        raise AssertionError("only the paper benchmark may run")

    for name in ("engine", "farmer_joshi", "sweep", "store", "analysis"):
        monkeypatch.setattr(importlib.import_module(f"scenarios.bench.{name}"), "run", elsewhere)
    assert list(bench.run_all(only="paper", repeats=2)) == ["paper"]
    assert calls == [(False, 2, True)]
    assert text_table(summary_rows({"paper": section})) in capsys.readouterr().out
    assert main(["bench", "--only", "paper", "--quick", "--repeats", "1"]) == 0
    assert calls[-1] == (True, 1, True)
