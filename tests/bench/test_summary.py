"""The summary table of ``python run.py bench``: one row per headline figure, median in range.

No timing is checked here (speed is measured by the benchmark, never in unit tests): these
pin the structure. The hand-made result has the shape the benchmark modules return; the last
tests take real (tiny) children of the engine and Farmer-Joshi benchmarks, so that a renamed
key in a child breaks a test.
"""

import itertools
import re

import pytest

from scenarios.bench import engine as bench_engine
from scenarios.bench import farmer_joshi as bench_fj
from scenarios.bench.summary import (
    add_spread,
    markdown_table,
    ratio_spread,
    spread,
    summary_rows,
    text_table,
)


def _engine_row(impl, traders, per_step):
    row = {"impl": impl, "traders": traders, "steps_per_repeat": 100, "repeats": len(per_step)}
    add_spread(row, "us_per_step", per_step)
    return row


def _speedup(base, other):
    med, low, high = ratio_spread(base["us_per_step_all"], other["us_per_step_all"])
    return {"traders": base["traders"], "impl": other["impl"], "speedup_vs_plain_mesa": med,
            "speedup_vs_plain_mesa_min": low, "speedup_vs_plain_mesa_max": high,
            "repeats": 3}


def _fj_row(impl, ns):
    row = {"impl": impl, "traders": 2400, "steps_per_repeat": 20, "repeats": len(ns)}
    add_spread(row, "cpu_ns_per_trader_step", ns)
    return row


def _result():
    """A result of run_all's shape, with spreads wide enough to see (values out of order)."""
    engine_rows = [_engine_row("plain_mesa", 10_000, [2100.0, 1990.0, 2400.0]),
                   _engine_row("agents", 10_000, [140.0, 131.0, 150.0]),
                   _engine_row("compiled", 10_000, [1.3, 1.1, 1.2]),
                   _engine_row("compiled", 1_000_000, [260.0, 300.0, 250.0])]
    fj_rows = [_fj_row("plain_mesa", [900.0, 1000.0, 950.0]),
               _fj_row("python", [600.0, 640.0, 610.0]),
               _fj_row("agents", [40.0, 50.0, 45.0]),
               _fj_row("compiled", [9.8, 10.5, 9.9]),
               _fj_row("compiled_user", [10.1, 11.0, 10.0])]
    cpu = {r["impl"]: r["cpu_ns_per_trader_step_all"] for r in fj_rows}
    ratios = {}
    for key, num, den in (("agents_speedup_vs_plain_mesa", "plain_mesa", "agents"),
                          ("compiled_speedup_vs_plain_mesa", "plain_mesa", "compiled"),
                          ("user_over_builtin", "compiled_user", "compiled")):
        ratios[key], ratios[f"{key}_min"], ratios[f"{key}_max"] = ratio_spread(cpu[num],
                                                                               cpu[den])
    sweep_rows = []
    for workers, steps, cells in ((1, 100_000, 4), (2, 100_000, 4), (2, 100_000, 16)):
        row = {"workers": workers, "steps": steps, "cells": cells, "repeats": 3}
        add_spread(row, "wall_s", [3.0 / workers, 3.2 / workers, 2.9 / workers])
        add_spread(row, "overhead", [0.11, 0.09, 0.14])
        add_spread(row, "cpu_overhead", [0.04, 0.05, 0.03])
        if workers > 1:
            add_spread(row, "parallel_overhead", [0.02, 0.01, 0.05])
            add_spread(row, "parallel_cpu_overhead", [0.01, 0.02, 0.0])
            add_spread(row, "hardware_share", [0.03, 0.02, 0.04])
        sweep_rows.append(row)
    speed, low, high = ratio_spread(sweep_rows[0]["wall_s_all"], sweep_rows[1]["wall_s_all"])
    store = {"rows": [], "reads": [], "targets": {"time_ratio": 1.3, "write_cost": 0.10}}
    for mode, steps in (("memory", 10**6), ("stream", 10**6)):
        row = {"mode": mode, "steps": steps, "repeats": 2}
        add_spread(row, "peak_rss_bytes", [300 * 2**20, 310 * 2**20])
        store["rows"].append(row)
    add_spread(store, "time_ratio", [1.08, 1.12])
    add_spread(store, "disk_bytes_per_step", [22.5, 22.5])
    for how in ("open", "ret", "chunks"):
        row = {"read": how, "steps": 10**6, "repeats": 2}
        add_spread(row, "peak_rss_bytes", [120 * 2**20, 125 * 2**20])
        store["reads"].append(row)
    analysis = [{"name": "alternative_hill", "n": 10**7, "repeats": 3, "median_seconds": 0.5,
                 "min_seconds": 0.45, "max_seconds": 0.61, "target_seconds": 5.0,
                 "at_target_size": True},
                {"name": "autocorrelation r and |r|, lags 0..1000", "n": 10**6, "repeats": 3,
                 "median_seconds": 0.06, "min_seconds": 0.05, "max_seconds": 0.07,
                 "target_seconds": 2.0, "at_target_size": False}]
    paper = {"config": "default sizes", "workers": "local cluster, one per core", "repeats": 3,
             "identical_numbers": True}
    add_spread(paper, "wall_seconds", [70.0, 66.0, 75.0])
    add_spread(paper, "cpu_seconds", [130.0, 128.0, 140.0])
    return {
        "paper": {"rows": [paper], "targets": {"wall_seconds": 60.0}},
        "engine": {"rows": engine_rows,
                   "speedups": [_speedup(engine_rows[0], r) for r in engine_rows[1:3]],
                   "compile": {"cold_first_step_s": 1.5, "cached_first_step_s": 0.3},
                   "targets": {"compiled_us_per_step_at_1e4": 0.9,
                               "compiled_us_per_step_at_1e6": 150,
                               "compiled_speedup_vs_plain_mesa_at_1e4": 2000,
                               "agents_speedup_vs_plain_mesa": 10}},
        "farmer_joshi": {"rows": fj_rows, "ratios": ratios, "targets": bench_fj.TARGETS},
        "sweep": {"rows": sweep_rows, "speedup_2_vs_1": speed, "speedup_2_vs_1_min": low,
                  "speedup_2_vs_1_max": high,
                  "targets": {"speedup_2_vs_1": 1.7, "overhead_at_1e5": 0.05}},
        "store": store,
        "analysis": analysis,
    }


def test_one_row_per_headline_figure_each_median_within_its_range():
    result = _result()
    rows = summary_rows(result)
    expected = (4 + 2 + 2            # engine rows, speed-ups, first step cold and cached
                + 5 + 3              # Farmer-Joshi rows and ratios
                + 2 * 3 + 1          # sweep overhead wall and CPU per row, throughput 2 / 1
                + 2 * 3              # and over parallel loops with the loops' hardware
                                     # share, for the rows of two workers
                + 4 + 3              # store bytes, time ratio, two peak RSS; three reads
                + 2                  # analysis
                + 2)                 # paper wall and CPU
    assert len(rows) == expected
    for row in rows:
        assert row["min"] <= row["median"] <= row["max"], row
        assert row["unit"] and row["what"] and row["config"]
    # Engines at each size, the baseline first.
    assert [r["what"] for r in rows[:4]] == [
        "engine step, plain_mesa (wall)", "engine step, agents (wall)",
        "engine step, compiled (wall)", "engine step, compiled (wall)"]
    # Nothing made up: every row's median is a median the benchmark reported.
    by = {(r["what"], r["config"]): r for r in rows}
    compiled_1e4 = by[("engine step, compiled (wall)", "N=10,000, 100 steps")]
    assert (compiled_1e4["median"], compiled_1e4["min"], compiled_1e4["max"]) == (1.2, 1.1, 1.3)
    assert compiled_1e4["target"] == "<= 0.9" and compiled_1e4["n"] == 3
    assert by[("engine step, compiled (wall)", "N=1,000,000, 100 steps")]["target"] == "<= 150"
    assert by[("engine step, plain_mesa (wall)", "N=10,000, 100 steps")]["target"] is None
    overhead = by[("sweep overhead (wall)", "2 worker(s), 16 cells x 100,000 steps")]
    assert overhead["median"] == pytest.approx(11.0) and overhead["target"] == "<= 5"
    one = by[("sweep overhead (wall)", "1 worker(s), 4 cells x 100,000 steps")]
    assert one["target"] == "<= 5"
    assert overhead["min"] == pytest.approx(9.0) and overhead["max"] == pytest.approx(14.0)
    parallel = by[("sweep overhead over parallel loops (wall)",
                   "2 worker(s), 16 cells x 100,000 steps")]
    assert (parallel["median"], parallel["min"], parallel["max"]) == pytest.approx((2, 1, 5))
    assert ("sweep overhead over parallel loops (wall)",
            "1 worker(s), 4 cells x 100,000 steps") not in by
    share = by[("plain loops side by side over one loop (wall)",
                "2 worker(s), 16 cells x 100,000 steps")]
    assert (share["median"], share["min"], share["max"]) == pytest.approx((3, 2, 4))
    assert share["target"] is None
    user = by[("Farmer-Joshi user-declared over built-in, compiled", "CPU time")]
    assert user["target"] == "<= 1.5"
    agents = by[("Farmer-Joshi speed-up, agents over plain_mesa", "CPU time")]
    assert agents["target"] == ">= 10" and agents["median"] == pytest.approx(950 / 45)
    assert by[("analysis alternative_hill", "n=10,000,000")]["target"] == "<= 5"
    # A target set for 10^7 points is not shown against a smaller (--quick) run.
    assert by[("analysis autocorrelation r and |r|, lags 0..1000", "n=1,000,000")]["target"] \
        is None
    paper = by[("python run.py paper (wall)", "default sizes, local cluster, one per core")]
    assert (paper["median"], paper["min"], paper["max"]) == (70.0, 66.0, 75.0)
    assert paper["target"] == "<= 60" and paper["n"] == 3
    assert by[("python run.py paper (CPU, its processes)",
               "default sizes, local cluster, one per core")]["target"] is None
    assert rows[-1]["what"] == "python run.py paper (CPU, its processes)"  # the last section
    read = by[("store read-back peak RSS, chunks", "1,000,000 steps")]
    assert (read["median"], read["max"], read["unit"]) == (122.5, 125.0, "MB")


def test_markdown_and_text_tables_render_the_same_rows():
    rows = summary_rows(_result())
    md = markdown_table(rows).splitlines()
    assert md[1].startswith("|---")
    # Split on the unescaped column bars; a bar inside a cell is written \|.
    body = [re.split(r"(?<!\\)\|", line.strip()[1:-1]) for line in md[2:]]
    body = [[cell.strip().replace("\\|", "|") for cell in cells] for cells in body]
    assert all(len(cells) == 7 for cells in body)
    assert len(body) == len(rows)
    text = text_table(rows).splitlines()[2:]
    assert len(text) == len(rows)
    for row, cells, line in zip(rows, body, text):
        assert cells[0] == row["what"] and cells[1] == row["config"]
        assert cells[4] == row["unit"] and cells[6] == (row["target"] or "")
        for cell in cells[:5]:
            assert cell in line


def test_ratio_spread_covers_every_pairing_and_spread_is_median_min_max():
    num, den = [3.0, 1.0, 2.0], [0.5, 2.0]
    med, low, high = ratio_spread(num, den)
    pairs = [a / b for a, b in itertools.product(num, den)]
    assert (low, high) == (min(pairs), max(pairs))
    assert med == pytest.approx(2.0 / 1.25)
    assert spread([5, 1, 4, 2]) == (3.0, 1.0, 5.0)
    with pytest.raises(ValueError, match="values"):
        spread([])


def test_real_children_keep_their_repeats_and_feed_the_summary():
    # Tiny plain-Mesa children (pure Python, no compilation): the keys the summary reads.
    eng = bench_engine._child("plain_mesa", 1_000, 3, 3)
    fj = bench_fj._child("plain_mesa", 2, 3)
    for row, key in ((eng, "us_per_step"), (eng, "cpu_us_per_step"),
                     (fj, "ns_per_trader_step"), (fj, "cpu_ns_per_trader_step")):
        assert len(row[f"{key}_all"]) == 3
        assert row[f"{key}_min"] <= row[key] <= row[f"{key}_max"]
        assert spread(row[f"{key}_all"]) == (row[key], row[f"{key}_min"], row[f"{key}_max"])
    rows = summary_rows({"engine": {"rows": [eng], "speedups": [], "targets": {}},
                         "farmer_joshi": {"rows": [fj], "ratios": {}, "targets": {}}})
    assert [r["what"] for r in rows] == ["engine step, plain_mesa (wall)",
                                         "Farmer-Joshi trader-step, plain_mesa (CPU)"]
    assert rows[0]["median"] == eng["us_per_step"] and rows[0]["n"] == 3
    assert rows[1]["median"] == fj["cpu_ns_per_trader_step"]


def test_a_childs_peak_rss_is_its_own_not_its_large_parents():
    # Linux carries the parent's resident size at the fork into a child's ru_maxrss; the
    # benchmarks' children report their own VmHWM instead. The parent holds 256 MB touched;
    # a child that only imports the benchmark module stays far below.
    import subprocess
    import sys

    import numpy as np

    from scenarios.bench import store as bench_store
    from scenarios.bench.engine import PROJECT_ROOT

    held = np.ones(256 * 2**20 // 8)
    code = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from scenarios.bench.engine import peak_rss_kb; print(peak_rss_kb())")
    kb = int(subprocess.run([sys.executable, "-c", code, PROJECT_ROOT], capture_output=True,
                            text=True, check=True).stdout)
    row, rss = bench_store._spawn("import json; print(json.dumps({'hwm_bytes': hwm_bytes()}))",
                                  [], "hwm")
    assert held.sum() == held.size
    assert 0 < kb * 1024 < 128 * 2**20
    assert 0 < rss == row["hwm_bytes"] < 128 * 2**20


def test_only_farmer_joshi_runs_that_benchmark_alone_then_its_summary_rows(monkeypatch,
                                                                           capsys):
    """``run.py bench --only farmer-joshi``: the Farmer-Joshi section and its summary rows."""
    import importlib

    from scenarios import bench
    from scenarios.cli import main

    section = _result()["farmer_joshi"]
    calls = []

    def fj_run(quick=False, repeats=3, echo=True):
        calls.append((quick, repeats, echo))
        return section

    def elsewhere(*args, **kwargs):
        raise AssertionError("only the Farmer-Joshi benchmark may run")

    monkeypatch.setattr(bench_fj, "run", fj_run)
    for name in ("engine", "sweep", "store", "analysis"):
        monkeypatch.setattr(importlib.import_module(f"scenarios.bench.{name}"), "run", elsewhere)
    out = bench.run_all(only="farmer-joshi", repeats=3)
    assert list(out) == ["farmer_joshi"] and calls == [(False, 3, True)]
    printed = capsys.readouterr().out
    expected = text_table(summary_rows({"farmer_joshi": section}))
    assert expected in printed and "Farmer-Joshi trader-step, compiled (CPU)" in expected
    assert main(["bench", "--only", "farmer-joshi", "--quick", "--repeats", "2",
                 "--markdown"]) == 0
    assert calls[-1] == (True, 2, True)
    assert markdown_table(summary_rows({"farmer_joshi": section})) in capsys.readouterr().out
    assert "farmer-joshi" in bench.ONLY
