"""The command line (``scenarios.cli``, ``run.py``): jobs, files, exit statuses, atomic writes.

The contract (``run.py``'s docstring and the house style): exit 0 on success, 2 on a bad
argument with one line on stderr and never a traceback, 3 when the market diverged, in which
case what was simulated is still written. Most tests call ``cli.main`` in-process; a few run
``python run.py`` in a subprocess to see the real exit status and stderr.
"""

import importlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from market.io import atomic_write
from scenarios import cli as run

ROOT = Path(__file__).resolve().parents[2]

SERIES_COLUMNS = ["price", "value", "ret", "mispricing", "net_order", "eta", "xi",
                  "active_value", "active_trend", "active_other"]

#: A market that explodes: r_{n+1} = -3 r_n + 3 eta_n passes 1e100 after about 210 steps.
DIVERGING = ["--value-investors", "2", "--capital", "1.5", "--activity", "1", "--steps", "1000",
             "--seed", "1", "--format", "csv"]


def call(capsys, *argv):
    """``run.main(argv)`` -> (exit status, stdout, stderr); argparse exits become statuses."""
    try:
        code = run.main([str(a) for a in argv], prog="run.py")
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(err: str):
    """One line, no traceback, and the program's one prefix (never ``run.py simulate:``)."""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("run.py: "), err


def simulate_args(out, *extra):
    return ["simulate", "--steps", "2000", "--seed", "1", "--out", out, "--format", "csv",
            *extra]


# ---------------------------------------------------------------------------- list
def test_list_prints_every_job(capsys):
    code, out, err = call(capsys, "list")
    assert code == 0 and err == ""
    listed = [line.split()[0] for line in out.splitlines() if line.strip()]
    assert listed == list(run.JOBS)
    assert set(listed) >= {"kesten", "value-investors", "critical", "always-active", "lyapunov",
                           "paper", "simulate", "bench"}
    for job in listed:  # every listed job is a real command
        code, help_text, _ = call(capsys, job, "--help")
        assert code == 0 and help_text.startswith(f"usage: run.py {job}")
        assert "(default: None)" not in help_text
        if job not in ("list", "dashboard"):
            assert "--json" in help_text


# ---------------------------------------------------------------------------- simulate
def test_simulate_writes_series_and_summary(capsys, tmp_path):
    code, out, err = call(capsys, *simulate_args(tmp_path))
    assert code == 0, err
    assert err == ""
    series = pd.read_csv(tmp_path / "series.csv", index_col=0)
    assert list(series.columns) == SERIES_COLUMNS
    assert len(series) == 2000
    np.testing.assert_array_equal(series.index, np.arange(1, 2001))
    assert np.isfinite(series.to_numpy()).all()

    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["parameters"] == {
        "value_investors": 1000, "trend_followers": 0, "capital": 0.1, "activity": 9.5e-3,
        "lag": 1, "liquidity": 1.0, "value_noise": 0.1, "price_noise": 0.0,
        "capital_rule": None}
    assert summary["seed"] == 1
    assert summary["steps_requested"] == summary["steps_run"] == 2000
    assert summary["diverged"] is None
    assert summary["versions"]["numpy"] == np.__version__
    r = series["ret"].to_numpy()
    stats = summary["returns"]
    assert stats["n"] == 2000
    assert stats["mean"] == pytest.approx(r.mean(), rel=1e-12)
    assert stats["std"] == pytest.approx(r.std(), rel=1e-12)
    assert (stats["min"], stats["max"]) == (r.min(), r.max())
    assert summary["mean_active"]["value"] == pytest.approx(series["active_value"].mean())
    for path in (tmp_path / "series.csv", tmp_path / "summary.json"):
        assert str(path) in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["series.csv", "summary.json"]


def test_simulate_json_prints_the_summary_file(capsys, tmp_path):
    code, out, err = call(capsys, *simulate_args(tmp_path, "--json"))
    assert code == 0, err
    printed = json.loads(out)
    assert printed.pop("files") == [str(tmp_path / "series.csv"), str(tmp_path / "summary.json")]
    assert printed == json.loads((tmp_path / "summary.json").read_text())


def test_simulate_writes_parquet_by_default(capsys, tmp_path):
    code, _, err = call(capsys, "simulate", "--steps", "2000", "--seed", "1", "--out", tmp_path)
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["series.parquet", "summary.json"]
    parquet = pd.read_parquet(tmp_path / "series.parquet")
    call(capsys, *simulate_args(tmp_path / "csv"))
    csv = pd.read_csv(tmp_path / "csv" / "series.csv", index_col=0)
    assert len(parquet) == len(csv) == 2000
    np.testing.assert_array_equal(parquet["ret"].to_numpy(), csv["ret"].to_numpy())


def test_same_seed_same_series(capsys, tmp_path):
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        code, _, err = call(capsys, "simulate", "--steps", "2000", "--seed", seed,
                            "--trend-followers", "100", "--lag", "1:10", "--format", "csv",
                            "--out", tmp_path / name)
        assert code == 0, err
    a, b, c = ((tmp_path / n / "series.csv").read_bytes() for n in "abc")
    assert a == b
    assert a != c  # the seed matters, so the equality above is not vacuous


def test_scenario_job_passes_sizes_and_prints_its_summary(capsys, tmp_path):
    code, out, err = call(capsys, "value-investors", "--steps", 10_000, "--seeds", 1,
                          "--quiet", "--json", "--out", tmp_path)
    assert code == 0, err
    printed = json.loads(out)
    assert printed == json.loads((tmp_path / "summary.json").read_text())
    assert printed["steps"] == 10_000 and len(printed["runs"]) == 1


def test_kesten_job_takes_the_markets_parameters(capsys, tmp_path):
    code, out, err = call(capsys, "kesten", "--n", 500, "--p", 0.02, "--alpha", 0.1, "--json",
                          "--out", tmp_path)
    assert code == 0, err
    printed = json.loads(out)
    assert printed["parameters"] == {"n": 500, "p": 0.02, "alpha": 0.1}
    assert printed["activity_moments"]["E[alpha^1]"] == pytest.approx(500 * 0.02 * 0.1)


# ---------------------------------------------------------------------------- bad arguments
BAD_SIMULATE = [
    (["--capital", "-1"], "capital"),
    (["--activity", "2"], "activity"),
    (["--trend-followers", "10", "--lag", "0"], "lag"),
    (["--trend-followers", "10", "--lag", "5:1"], "lag"),
    (["--lag", "0"], "lag"),  # validated even with no trend follower to use it
    (["--lag", "5:1"], "lag"),
    (["--lag", "1:x"], "lag"),
    (["--steps", "-1"], "steps"),
    (["--steps", "abc"], "steps"),
    (["--liquidity", "0"], "liquidity"),
    (["--value-noise", "-0.1"], "--value-noise"),
    (["--activity", "-inf"], "--activity"),
    (["--seed", "-1"], "--seed"),
    (["--out", ""], "--out"),
    (["--capital", "value=0.1,bogus=2"], "bogus"),
    (["--seed", "-1"], "seed"),
    (["--engine", "fast"], "engine"),
    (["--bogus"], "bogus"),
]


@pytest.mark.parametrize("extra, word", BAD_SIMULATE,
                         ids=[" ".join(e) for e, _ in BAD_SIMULATE])
def test_bad_simulate_argument_exits_2(capsys, tmp_path, extra, word):
    out_dir = tmp_path / "out"
    code, out, err = call(capsys, *simulate_args(out_dir), *extra)
    assert code == 2
    assert_one_line_error(err)
    assert word in err
    assert out == ""
    assert not (out_dir / "series.csv").exists() and not (out_dir / "summary.json").exists()


BAD_OTHER = [
    ([], "job"),
    (["nojob"], "nojob"),
    (["list", "--bogus"], "bogus"),
    (["kesten", "--n", "0"], "n:"),
    (["kesten", "--p", "1.5"], "p:"),
    (["value-investors", "--seeds", "0"], "seeds"),
    (["critical", "--seeds", "0"], "seeds"),
    (["paper", "--seeds", "0"], "seeds"),
    (["critical", "--steps", "x"], "steps"),
    (["critical", "--steps", "1000", "--seeds", "1"], "--steps: expected an integer >= 10000"),
    (["value-investors", "--steps", "10"], "--steps: expected an integer >= 10000"),
    (["always-active", "--steps", "1"], "--steps: expected an integer >= 2000"),
    (["simulate", "--steps", "1000000000000"], "--steps: 1,000,000,000,000 steps need about"),
] + [([job, "--steps", "0"], "steps")
     for job in ("paper", "value-investors", "critical", "always-active", "lyapunov")]


@pytest.mark.parametrize("argv", [["--seeds", "0"], ["--steps", "5"],
                                  ["--steps", "5", "--scheduler", "tcp://127.0.0.1:1"]])
def test_paper_refuses_bad_sizes_before_it_starts_a_cluster(capsys, tmp_path, monkeypatch,
                                                            argv):
    import scenarios.executor

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(scenarios.executor, "dask_client", no_cluster)
    code, out, err = call(capsys, "paper", *argv, "--out", str(tmp_path / "out"))
    assert code == 2 and out == ""
    assert_one_line_error(err)
    assert ("--seeds: expected an integer >= 1" if "--seeds" in argv
            else "--steps: expected an integer >= 10000") in err


def test_paper_warms_its_cluster_before_it_imports_the_scenarios(capsys, tmp_path,
                                                                 monkeypatch):
    """``run.py paper`` starts the cluster and has its workers import ``scenarios.paper``
    (``warm_workers``) before it imports the scenarios itself, then runs on that cluster."""
    import scenarios.executor

    calls = []
    real = scenarios.executor.warm_workers

    def warm(client, *modules):
        calls.append(("warm", modules))
        return real(client, *modules)

    def scenario(name):
        calls.append(("import", name))
        return lambda **kwargs: calls.append(("run", kwargs["client"] is not None)) or {}

    monkeypatch.setattr(scenarios.executor, "warm_workers", warm)
    monkeypatch.setattr(run, "_scenario", scenario)
    code, out, err = call(capsys, "paper", "--workers", "1", "--out", str(tmp_path / "out"))
    assert code == 0, err
    assert calls == [("warm", ("scenarios.paper",)), ("import", "paper"), ("run", True)]


def test_the_command_line_bounds_paper_steps_by_the_scenarios_paper_checks():
    import inspect

    from scenarios import paper

    text = inspect.getsource(paper.paper)
    used = re.search(r"min_steps=max\(([^)]*)\)", text).group(1)
    aliases = {alias: module for module, alias in re.findall(
        r"from \.(\w+) import MIN_STEPS as (\w+)", inspect.getsource(paper))}
    assert sorted(aliases[name.strip()] for name in used.split(",")) == sorted(
        run.PAPER_MIN_STEPS_FROM)


@pytest.mark.parametrize("argv, word", BAD_OTHER,
                         ids=[" ".join(a) or "<none>" for a, _ in BAD_OTHER])
def test_bad_job_argument_exits_2(capsys, tmp_path, argv, word):
    out_dir = tmp_path / "out"
    extra = ["--out", str(out_dir)] if argv and argv[0] in run.JOBS and argv[0] != "bench" else []
    code, out, err = call(capsys, *argv, *extra)
    assert code == 2
    assert_one_line_error(err)
    assert word in err
    assert out == ""
    assert not out_dir.exists() or not any(out_dir.rglob("*"))


def test_out_that_is_a_file_is_one_line_error(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    try:
        code, _, err = call(capsys, *simulate_args(blocker))
    except OSError as exc:
        pytest.fail(f"OSError escaped run.main: {exc!r}")
    assert code not in (0, None)
    assert_one_line_error(err)
    assert blocker.read_text() == "not a folder"


@pytest.mark.slow
def test_bench_repeats_zero_exits_2():
    proc = subprocess.run([sys.executable, "run.py", "bench", "--quick", "--repeats", "0"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert_one_line_error(proc.stderr)


# ---------------------------------------------------------------------------- divergence
def test_divergence_exits_3_and_writes_what_was_simulated(capsys, tmp_path):
    code, out, err = call(capsys, "simulate", *DIVERGING, "--out", tmp_path)
    assert code == 3
    assert_one_line_error(err)
    assert "diverged" in err
    series = pd.read_csv(tmp_path / "series.csv", index_col=0)
    summary = json.loads((tmp_path / "summary.json").read_text())
    step = summary["diverged"]["step"]
    assert step == len(series) == summary["steps_run"] < 1000
    assert summary["diverged"]["quantity"] in ("ret", "price")
    # The last row is the step that crossed the threshold, and only that one.
    r = series["ret"].to_numpy()
    assert not (np.isfinite(r[-1]) and abs(r[-1]) <= 1e100)
    assert np.all(np.abs(r[:-1]) <= 1e100)


# ---------------------------------------------------------------------------- real process
@pytest.mark.parametrize("argv, status", [
    (["simulate", "--steps", "2000", "--seed", "1", "--format", "csv"], 0),
    (["simulate", "--steps", "abc"], 2),
    (["simulate", "--steps", "2000", "--capital", "-1"], 2),
    (["critical", "--steps", "0"], 2),
    (["simulate", *DIVERGING], 3),
], ids=["ok", "argparse", "value-error", "scenario", "diverged"])
def test_real_exit_status_and_stderr(tmp_path, argv, status):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "run.py", *argv, "--out", str(tmp_path / "out")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == status, proc.stderr
    assert "Traceback" not in proc.stderr
    if status == 0:
        assert proc.stderr == ""
        assert (tmp_path / "out" / "series.csv").is_file()
    else:
        assert_one_line_error(proc.stderr)
    if status == 3:
        assert (tmp_path / "out" / "summary.json").is_file()


# ---------------------------------------------------------------------------- atomic writes
class Boom(Exception):
    pass


def test_atomic_write_failure_leaves_nothing(tmp_path):
    target = tmp_path / "sub" / "file.txt"
    with pytest.raises(Boom):
        with atomic_write(target) as handle:
            handle.write("partial")
            raise Boom
    assert not target.exists()
    assert list(target.parent.iterdir()) == []


def test_atomic_write_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "file.txt"
    target.write_text("old")
    for exc in (Boom, KeyboardInterrupt):
        with pytest.raises(exc):
            with atomic_write(target) as handle:
                handle.write("new")
                handle.flush()
                raise exc
        assert target.read_text() == "old"
        assert [p.name for p in tmp_path.iterdir()] == ["file.txt"]


def test_atomic_write_replaces_only_on_success(tmp_path):
    target = tmp_path / "file.bin"
    target.write_bytes(b"old")
    with atomic_write(target, "wb") as handle:
        handle.write(b"new")
        handle.flush()
        assert target.read_bytes() == b"old"  # readers see the old file until the rename
    assert target.read_bytes() == b"new"
    assert [p.name for p in tmp_path.iterdir()] == ["file.bin"]


def test_written_files_get_ordinary_permissions(tmp_path):
    import os
    import stat

    from market.io import write_text

    mask = os.umask(0o022)
    try:
        path = write_text(tmp_path / "f.txt", "x")
    finally:
        os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


# ---------------------------------------------------------------------------- numbers
@pytest.mark.parametrize("text, value", [
    ("1000", 1000), ("1_000_000", 1_000_000), ("1e6", 1_000_000), ("1E6", 1_000_000),
    ("2.0", 2), ("1.5e3", 1500), ("0x10", 16), ("007", 7), (" 12 ", 12), ("-3", -3),
    ("+4", 4), ("1e20", 10**20), ("123456789012345678901", 123456789012345678901),
])
def test_integers_in_any_form_python_reads(text, value):
    parsed = run._integer(text)
    assert parsed == value and type(parsed) is int


@pytest.mark.parametrize("text", ["1.5", "1e-3", "nan", "inf", "-inf", "abc", "", "1,000",
                                  "true", "1e101", "1e999999999", "0x1.8p1"])
def test_non_integers_are_refused(text):
    with pytest.raises(ValueError):
        run._integer(text)


def test_steps_in_scientific_and_underscore_forms_run(capsys, tmp_path):
    for name, steps in (("e", "2e3"), ("u", "2_000"), ("f", "2000.0")):
        code, _, err = call(capsys, "simulate", "--steps", steps, "--seed", "1", "--quiet",
                            "--format", "csv", "--lag", "1:1e1", "--trend-followers", "1e1",
                            "--out", tmp_path / name)
        assert code == 0, err
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["steps_requested"] == summary["steps_run"] == 2000
        assert summary["parameters"]["trend_followers"] == 10
        assert summary["parameters"]["lag"] == [1, 10]
    first = (tmp_path / "e" / "series.csv").read_bytes()
    assert first == (tmp_path / "u" / "series.csv").read_bytes()
    assert first == (tmp_path / "f" / "series.csv").read_bytes()


def _typed_actions():
    """``(job, action)`` for every option of every job whose value is converted."""
    parser = run.build_parser("run.py")
    sub = next(a for a in parser._actions if isinstance(a, run.argparse._SubParsersAction))
    for job, sp in sub.choices.items():
        for action in sp._actions:
            if action.type is not None:
                yield job, sp, action


def test_every_converted_option_names_its_form():
    forms = {job + " " + action.option_strings[0]: getattr(action.type, "form", None)
             for job, _, action in _typed_actions()}
    assert len(forms) > 20  # simulate alone has 14
    assert all(forms.values()), [k for k, v in forms.items() if not v]


@pytest.mark.parametrize("job, flag, bad, form", [
    (job, action.option_strings[0], "1.5" if action.type.form == run.INTEGER_FORM else "abc",
     action.type.form)
    for job, _, action in _typed_actions()
], ids=lambda x: str(x)[:40])
def test_a_bad_number_names_the_flag_and_the_expected_form(capsys, tmp_path, job, flag, bad,
                                                           form):
    argv = [job, flag, bad]
    if job == "sweep":
        argv.insert(1, str(tmp_path / "spec.toml"))
    code, out, err = call(capsys, *argv)
    assert code == 2 and out == ""
    assert_one_line_error(err)
    assert err.strip() == f"run.py: error: argument {flag}: expected {form}, got {bad!r}"


def test_steps_refuses_a_fraction_naming_the_integer_forms(capsys, tmp_path):
    code, _, err = call(capsys, *simulate_args(tmp_path), "--steps", "1.5")
    assert code == 2
    assert err.strip() == ("run.py: error: argument --steps: expected an integer such as "
                           "1000000, 1_000_000 or 1e6, got '1.5'")
    code, _, err = call(capsys, *simulate_args(tmp_path), "--capital", "abc")
    assert code == 2
    assert "argument --capital: expected a number such as 0.1" in err and "'abc'" in err


# ---------------------------------------------------------------------------- --help
def test_every_option_with_a_value_shows_its_default(capsys):
    parser = run.build_parser("run.py")
    sub = next(a for a in parser._actions if isinstance(a, run.argparse._SubParsersAction))
    missing = []
    for job, sp in sub.choices.items():
        for action in sp._actions:
            if not action.option_strings or action.nargs == 0:
                continue  # positionals and switches (--json, --quiet) have no default
            formatter = sp._get_formatter()
            if "default" not in formatter._get_help_string(action):
                missing.append(f"{job} {action.option_strings[0]}")
        code, text, _ = call(capsys, job, "--help")
        assert code == 0
        assert "scenario's own" not in text and "(default: None)" not in text
    assert not missing


def _help_of(capsys, job) -> str:
    code, text, _ = call(capsys, job, "--help")
    assert code == 0
    return " ".join(text.split())  # argparse wraps lines


@pytest.mark.parametrize("job", ["critical", "lyapunov", "value-investors", "always-active",
                                 "self-organisation", "phase"])
def test_help_shows_the_scenarios_own_defaults(capsys, job):
    import inspect

    module, function = run.SCENARIOS[job]
    func = getattr(importlib.import_module(f"scenarios.{module}"), function)
    signature = inspect.signature(func).parameters
    text = _help_of(capsys, job)
    for size in ("steps", "seeds", "points"):
        if f"--{size} {size.upper()}" in text:
            assert f"(default: {signature[size].default:_})" in text, (job, size)


def test_paper_help_shows_each_scenarios_defaults(capsys):
    import inspect

    from scenarios.paper import ALWAYS_ACTIVE_MAX_STEPS

    text = _help_of(capsys, "paper")
    text = text[text.index("options:"):]
    steps_help = text[text.index("--steps STEPS"):text.index("--seeds SEEDS")]
    seeds_help = text[text.index("--seeds SEEDS"):text.index("--workers WORKERS")]
    assert f"at most {ALWAYS_ACTIVE_MAX_STEPS:_}" in steps_help
    for job in ("value-investors", "critical", "always-active", "lyapunov",
                "self-organisation"):
        module, function = run.SCENARIOS[job]
        params = inspect.signature(
            getattr(importlib.import_module(f"scenarios.{module}"), function)).parameters
        assert f"{job} {params['steps'].default:_}" in steps_help
        if "seeds" in params:
            assert f"{job} {params['seeds'].default:_}" in seeds_help
        else:
            assert job not in seeds_help


@pytest.mark.parametrize("job", sorted(run.SCENARIOS))
def test_defaults_read_from_the_source_equal_the_signature(job):
    import inspect

    module, function = run.SCENARIOS[job]
    func = getattr(importlib.import_module(f"scenarios.{module}"), function)
    read = run.source_defaults(module, function)
    signature = {name: p.default for name, p in inspect.signature(func).parameters.items()
                 if p.default is not inspect.Parameter.empty}
    assert read and set(read) <= set(signature)
    assert {name: signature[name] for name in read} == read
    assert {"steps", "seeds", "points", "n", "p"} & set(signature) <= set(read)


# ---------------------------------------------------------------------------- summaries
def test_simulate_prints_four_significant_digits(capsys, tmp_path):
    code, out, err = call(capsys, *simulate_args(tmp_path), "--quiet")
    assert code == 0, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    r = summary["returns"]
    line = next(x for x in out.splitlines() if x.startswith("returns:"))
    assert line == (f"returns: std {r['std']:.4g}, excess kurtosis {r['excess_kurtosis']:.4g}, "
                    f"lag-1 acf {r['acf_lag1']:.4g}")
    for number in re.findall(r"-?\d[\d.e+-]*", line.split(":", 1)[1]):
        if number.strip("-") != "1":  # the "1" of "lag-1"
            mantissa = number.split("e")[0].replace("-", "").replace(".", "").lstrip("0")
            assert len(mantissa) <= 4, (number, line)


def test_a_diverged_simulate_prints_na_for_what_it_cannot_measure(capsys, tmp_path):
    code, out, _ = call(capsys, "simulate", *DIVERGING, "--out", tmp_path, "--quiet")
    assert code == 3
    line = next(x for x in out.splitlines() if x.startswith("returns:"))
    assert "nan" not in line and re.search(r"excess kurtosis (n/a|-?\d)", line)


def test_outcome_counts_reads_runs_cells_and_single_runs():
    assert run.outcome_counts({"runs": [{"diverged": None}, {"diverged": {"step": 5}},
                                        {"diverged": None}]}) == "3 runs, 1 diverged"
    assert run.outcome_counts({"diverged": {"step": 9}}) == "1 run, 1 diverged"
    assert run.outcome_counts({"diverged": None, "steps": 5}) == "1 run, 0 diverged"
    table = [{"status": s} for s in ("ok", "diverged", "ok", "failed", "diverged", "ok")]
    assert run.outcome_counts({"table": table}) == "6 cells: 3 ok, 2 diverged, 1 failed"
    assert run.outcome_counts({"moments": [1, 2]}) is None


def test_scenario_job_counts_its_diverged_runs(capsys, tmp_path):
    """The line says how many runs diverged, as summary.json records them (a table with
    diverged cells is the sweep's test below)."""
    code, out, err = call(capsys, "value-investors", "--steps", 10_000, "--seeds", 2,
                          "--quiet", "--out", tmp_path)
    assert code == 0, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    diverged = sum(r["diverged"] is not None for r in summary["runs"])
    assert out.strip() == f"wrote {tmp_path}/summary.json: 2 runs, {diverged} diverged"


SWEEP_CROSSING = """
[sweep]
name = "crossing"
seeds = 1
seed = 3
steps = 1000
[base]
value_investors = 2
activity = 1.0
[grid]
capital = [0.1, 1.5, 0.2]
[measures]
variance = {}
"""


def test_sweep_summary_counts_diverged_cells(tmp_path):
    """Two value investors always active: c = 1.5 explodes, 0.1 and 0.2 do not."""
    spec = tmp_path / "crossing.toml"
    spec.write_text(SWEEP_CROSSING)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "run.py", "sweep", str(spec), "--workers", "1",
                           "--quiet", "--out", str(tmp_path / "out")], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    table = pd.read_parquet(tmp_path / "out" / "table.parquet")
    assert list(table["status"]) == ["ok", "diverged", "ok"]
    assert proc.stdout.strip() == (f"wrote {tmp_path / 'out'}/table.parquet: "
                                   "3 cells: 2 ok, 1 diverged, 0 failed")


# ---------------------------------------------------------------------------- progress in a log
def test_a_scenario_sent_to_a_file_writes_one_line_a_run(tmp_path):
    log = tmp_path / "log"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    with open(log, "w") as handle:
        proc = subprocess.run([sys.executable, "run.py", "critical", "--steps", "10000",
                               "--seeds", "2", "--out", str(tmp_path / "out")], cwd=ROOT,
                              env=env, stdout=handle, stderr=subprocess.STDOUT, timeout=600)
    text = log.read_text()
    assert proc.returncode == 0, text
    assert "\r" not in text  # no bar
    lines = text.splitlines()
    runs = [x for x in lines if x.startswith("critical: run ")]
    from scenarios.critical import TAIL_SEEDS

    total = 2 + TAIL_SEEDS  # the two runs and the tails set's (scenarios.critical)
    assert len(runs) == total, text
    for k, line in enumerate(runs, 1):
        assert re.fullmatch(rf"critical: run {k} of {total} done, \d+\.\d s elapsed",
                            line), line
    assert lines[-1] == f"wrote {tmp_path / 'out'}/summary.json: 2 runs, 0 diverged"


def test_quiet_writes_no_progress_to_a_file(capsys, tmp_path):
    code, out, err = call(capsys, "critical", "--steps", "10000", "--seeds", "1", "--quiet",
                          "--out", tmp_path)
    assert code == 0 and err == ""


def test_line_progress_and_elapsed_text(capsys):
    from scenarios.common import LineProgress, bar, elapsed_text

    assert [elapsed_text(s) for s in (0.04, 59.94, 61, 3599, 3600, 7322)] == [
        "0.0 s", "59.9 s", "1 min 01 s", "59 min 59 s", "1 h 00 min", "2 h 02 min"]
    progress = bar(3, quiet=False, desc="job", unit="cell")  # stderr is captured: not a tty
    assert isinstance(progress, LineProgress)
    progress.update(1)
    progress.update(2)
    progress.close()
    err = capsys.readouterr().err.splitlines()
    assert [x.rsplit(",", 1)[0] for x in err] == ["job: cell 1 of 3 done", "job: cell 3 of 3 done"]
    assert bar(3, quiet=True, desc="job") is None


@pytest.mark.slow
@pytest.mark.parametrize("where", [["--serial"], ["--workers", "2"]], ids=["serial", "dask"])
def test_paper_sent_to_a_file_shows_each_scenario_and_run(tmp_path, where):
    log = tmp_path / "log"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    with open(log, "w") as handle:
        proc = subprocess.run([sys.executable, "run.py", "paper", *where, "--steps",
                               "10000", "--seeds", "1", "--out", str(tmp_path / "out")],
                              cwd=ROOT, env=env, stdout=handle, stderr=subprocess.STDOUT,
                              timeout=1800)
    text = log.read_text()
    assert proc.returncode == 0, text
    assert "\r" not in text
    done = re.findall(r"^paper: ([\w-]+) done \((\d) of 6 scenarios\), [\d.]+ (?:s|min \d\d s) "
                      r"elapsed$", text, flags=re.M)
    scenarios = ["kesten", "value-investors", "critical", "always-active", "lyapunov",
                 "self-organisation"]
    # Serially in this order; on Dask in the order they finish.
    names = [name for name, _ in done]
    assert names == scenarios if where == ["--serial"] else sorted(names) == sorted(scenarios)
    assert [int(k) for _, k in done] == list(range(1, 7))
    from scenarios.critical import TAIL_SEEDS

    # critical: its one run and its tails set (scenarios.critical).
    for name, runs in (("value-investors", 1), ("critical", 1 + TAIL_SEEDS),
                       ("always-active", 1), ("self-organisation", 4)):
        assert re.search(rf"^{name}: run {runs} of {runs} done, ", text, flags=re.M), name
    # Each half of the grid is one task, and each of the 3 searches.
    assert re.search(r"^lyapunov: task 5 of 5 done, ", text, flags=re.M)


# ---------------------------------------------------------------------------- optional extras
#: Makes ``import solara`` fail in a subprocess as it does where the viz extra is not
#: installed (the same ModuleNotFoundError, with its ``name``).
BLOCK_SOLARA = '''
import sys

class _NoSolara:
    def find_spec(self, name, path=None, target=None):
        if name == "solara" or name.startswith("solara."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, _NoSolara())
'''


def test_dashboard_without_the_viz_extra_is_one_line_exit_2(tmp_path):
    (tmp_path / "sitecustomize.py").write_text(BLOCK_SOLARA)
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}"}
    check = subprocess.run([sys.executable, "-c", "import solara"], env=env,
                           capture_output=True, text=True, timeout=60)
    assert check.returncode == 1 and "No module named 'solara'" in check.stderr
    proc = subprocess.run([sys.executable, "run.py", "dashboard", "--port", "0"], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert_one_line_error(proc.stderr)
    assert "viz extra" in proc.stderr and "solara" in proc.stderr
    assert '".[viz]"' in proc.stderr and proc.stdout == ""


def test_only_a_missing_extra_is_shortened():
    try:
        import definitely_not_a_module  # noqa: F401
    except ImportError as exc:
        assert run.missing_extra(exc) is None  # a bug: its traceback is shown whole
    try:
        try:
            raise ModuleNotFoundError("No module named 'uvicorn'", name="uvicorn")
        except ImportError as inner:
            raise ImportError("dashboard: needs the viz extra") from inner
    except ImportError as exc:
        assert run.missing_extra(exc) == ("uvicorn", "viz")


def test_a_scenario_summary_prints_four_significant_digits():
    from scenarios.kesten import kesten

    result = kesten(n=500, p=0.02, alpha=0.1)
    floats = {k: v for k, v in result.to_dict().items()
              if isinstance(v, float) and k != "wall_seconds"}
    assert floats  # kesten's mu at least: otherwise this checks nothing
    lines = dict(line.strip().split(": ", 1) for line in result.summary().splitlines()[1:])
    for key, value in floats.items():
        assert lines[key] == f"{value:.4g}", key
