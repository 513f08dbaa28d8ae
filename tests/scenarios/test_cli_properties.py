"""A fuzzer over the command line: any argument list ends in status 0, 2 or 3, never a traceback.

Every flag of ``simulate`` and ``kesten`` gets values drawn from numbers (huge, tiny,
negative, non-finite), per-kind forms, lag forms and junk. The contract (``scenarios.cli``):
the job succeeds (0), or says in one line on stderr what is wrong, naming a flag (2), or the
market diverged (3). Runs are kept short so that the fuzzer can try many inputs.
"""

import contextlib
import io
import warnings

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scenarios import cli

NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-10**30, max_value=10**30).map(str),
    st.sampled_from(["0", "1", "-1", "1e-300", "1e300", "nan", "-inf", "0x10", "", " ", "1_000",
                     "true", "value=0.1,trend=0.05", "value=-1", "vi=0.1", "bogus=1",
                     "1:100", "5:1", "1,2,3", "2.0", "1e19", str(2**63)]),
)

FLAGS = {
    "--value-investors": st.one_of(st.integers(0, 30).map(str), NUMBERS),
    "--trend-followers": st.one_of(st.integers(0, 30).map(str), NUMBERS),
    "--capital": NUMBERS, "--activity": NUMBERS, "--lag": NUMBERS, "--liquidity": NUMBERS,
    "--value-noise": NUMBERS, "--price-noise": NUMBERS,
    "--steps": st.one_of(st.integers(0, 300).map(str), NUMBERS),
    "--seed": st.one_of(st.integers(0, 100).map(str), NUMBERS),
    "--engine": st.sampled_from(["auto", "agents", "compiled", "fast", ""]),
}


def _call(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv, prog="run.py")
        except SystemExit as exc:
            code = exc.code
    return code, err.getvalue()


@settings(max_examples=120, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(flags=st.dictionaries(st.sampled_from(sorted(FLAGS)), st.none(), max_size=5)
       .flatmap(lambda keys: st.fixed_dictionaries({k: FLAGS[k] for k in keys})))
def test_simulate_never_tracebacks(tmp_path_factory, flags):
    out = tmp_path_factory.mktemp("fuzz")
    argv = ["simulate", "--quiet", "--out", str(out), "--steps", "50"]
    for flag, value in flags.items():
        argv.append(f"{flag}={value}")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        code, err = _call(argv)
    assert code in (0, 2, 3), (argv, code, err)
    assert "Traceback" not in err
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("run.py"), (argv, err)
        assert "--" in lines[0] or "invalid choice" in lines[0] or "argument" in lines[0], err


@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(n=NUMBERS, p=NUMBERS, alpha=NUMBERS)
def test_kesten_never_tracebacks(tmp_path_factory, n, p, alpha):
    out = tmp_path_factory.mktemp("fuzz")
    argv = ["kesten", "--quiet", "--out", str(out), f"--n={n}", f"--p={p}", f"--alpha={alpha}"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        code, err = _call(argv)
    assert code in (0, 2), (argv, code, err)
    assert "Traceback" not in err
    if code == 2:
        assert len(err.strip().splitlines()) == 1, err
