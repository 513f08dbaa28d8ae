"""``run.py facts``: the table, its JSON names, a simulated market beside the index, bad input."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.stylized import STATISTICS
from scenarios.daily import model_keywords, simulate_daily
from scenarios.facts import facts

ROOT = Path(__file__).resolve().parents[2]


def _run(*argv):
    return subprocess.run([sys.executable, "run.py", "facts", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)


def test_json_has_every_statistic_with_its_error(tmp_path):
    png = tmp_path / "facts.png"
    proc = _run("--data", "sp500", "--simulate", "--value-investors", "2000",
                "--trend-followers", "2000", "--capital", "0.05", "--activity", "0.01",
                "--lag", "1:50", "--bootstrap", "20", "--json", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert list(data) == ["sp500", "farmer (simulated)"]
    sp = data["sp500"]["statistics"]
    for name in ("acf_1", "excess_kurtosis", "tail_lower", "abs_acf_100", "sq_acf_100",
                 "abs_acf_decay", "leverage_1", "gain_loss_asymmetry", "kurtosis_h10",
                 "volume_volatility_corr"):
        assert set(sp[name]) == {"value", "stderr"} and sp[name]["stderr"] > 0, name
    assert "volume_volatility_corr" not in data["farmer (simulated)"]["statistics"]
    assert data["sp500"]["n"] == data["farmer (simulated)"]["n"] == 5030
    assert data["sp500"]["block_rule"] == "politis-white" and data["sp500"]["n_bootstrap"] == 20
    assert png.stat().st_size > 0
    # The names are the documented ones.
    assert all(any(name.startswith(k.split("{")[0]) for k in STATISTICS) for name in sp)


def test_table_of_a_file(tmp_path):
    g = np.random.default_rng(0)
    path = tmp_path / "mine.csv"
    pd.DataFrame({"day": pd.bdate_range("2000-01-03", periods=1200),
                  "close": 50 * np.exp(np.cumsum(0.01 * g.standard_normal(1200)))}
                 ).to_csv(path, index=False)
    proc = _run("--data", str(path), "--date-column", "day", "--bootstrap", "10")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0].split() == ["statistic", "mine.csv"]
    assert "excess_kurtosis" in proc.stdout and "+-" in proc.stdout


@pytest.mark.parametrize("argv, flag", [
    (("--data", "dowjones"), "--data"),
    (("--data", "missing.csv"), "--data"),
    (("--bootstrap", "1"), "--bootstrap"),
    (("--simulate", "--capital", "-1"), "--capital"),
    (("--simulate", "--steps-per-day", "0"), "--steps-per-day"),
    (("--seed", "-3"), "--seed"),
    (("--simulate", "--model", "farmer-joshi", "--capital", "0.2"), "--capital"),
    (("--simulate", "--param", "entry=2"), "--param"),
    (("--simulate", "--model", "farmer-joshi", "--param", "entry"), "--param"),
    (("--simulate", "--model", "farmer-joshi", "--param", "entry=x"), "--param"),
    (("--simulate", "--model", "farmer-joshi", "--param", "bogus=1"), "--param"),
    (("--simulate", "--model", "farmer-joshi", "--param", "exit=5"), "--param"),
    (("--model", "farmer-joshi"), "--model"),
])
def test_bad_input_is_one_line_and_exit_2(argv, flag):
    proc = _run(*argv)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("run.py: error: ") and flag in lines[0], \
        proc.stderr


def test_a_diverging_market_is_exit_3():
    proc = _run("--simulate", "--value-investors", "500", "--capital", "0.1", "--activity",
                "0.05", "--days", "1000", "--bootstrap", "2")
    assert proc.returncode == 3
    assert proc.stderr.startswith("run.py: market diverged") and len(
        proc.stderr.strip().splitlines()) == 1


def test_bad_file_column_names_the_flag(tmp_path):
    path = tmp_path / "p.csv"
    pd.DataFrame({"Date": pd.bdate_range("2000-01-03", periods=200), "x": 1.0 + np.arange(200)}
                 ).to_csv(path, index=False)
    proc = _run("--data", str(path), "--price-column", "close")
    assert proc.returncode == 2 and "--price-column: no column 'close'" in proc.stderr


def test_simulated_days_are_sums_of_steps():
    params = {"value_investors": 200, "trend_followers": 200, "capital": 0.05,
              "activity": 0.05, "lag": "1:20"}
    daily = simulate_daily("farmer", params, 300, 4, np.random.default_rng(3), burn_in=10)
    from market import FarmerModel

    ref = FarmerModel(**model_keywords("farmer", params), rng=np.random.default_rng(3))
    ref.run(310 * 4, progress=False)
    steps = ref.results()["ret"].to_numpy()[40:]
    np.testing.assert_allclose(daily, steps.reshape(300, 4).sum(axis=1), rtol=0, atol=1e-14)


def test_model_keywords_per_kind():
    kw = model_keywords("farmer", {"capital.value": 0.1, "capital.trend": 0.2, "lag": "1:5"})
    assert kw == {"capital": {"value": 0.1, "trend": 0.2}, "lag": (1, 5)}
    with pytest.raises(ValueError, match=r"^parameters: capital.trend is not given"):
        model_keywords("farmer", {"capital.value": 0.1})
    with pytest.raises(ValueError, match=r"^parameters: 'lag.value': only"):
        model_keywords("farmer", {"lag.value": 3})
    with pytest.raises(ValueError, match=r"^model: unknown model 'joshi'"):
        model_keywords("joshi", {})


def test_facts_from_python_is_reproducible():
    params = {"value_investors": 500, "capital": 0.02, "activity": 0.05}
    a = facts([], simulate=params, days=1000, bootstrap=20, seed=4)
    b = facts([], simulate=params, days=1000, bootstrap=20, seed=4)
    assert a.frame().equals(b.frame())


def test_the_threshold_market_beside_the_index_is_the_one_python_simulates():
    proc = _run("--simulate", "--model", "farmer-joshi", "--param", "lag=1:50", "--param",
                "entry.max=3", "--days", "1000", "--bootstrap", "5", "--seed", "2", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert list(data) == ["farmer-joshi (simulated)"]
    ref = facts([], simulate={"lag": (1, 50), "entry.max": 3}, model="farmer-joshi",
                days=1000, bootstrap=5, seed=2).to_dict()
    assert data == json.loads(json.dumps(ref))
    # The parameters were used: Table 1 itself gives another series.
    table_1 = facts([], simulate={}, model="farmer-joshi", days=1000, bootstrap=5,
                    seed=2).to_dict()
    assert table_1["farmer-joshi (simulated)"] != ref["farmer-joshi (simulated)"]


def test_bad_simulated_parameters_are_refused_before_any_source_is_read(tmp_path):
    missing = tmp_path / "missing.csv"  # reading it would fail with another message
    with pytest.raises(ValueError, match=r"^parameters: 'bogus' is not a parameter"):
        facts([missing], simulate={"bogus": 1}, model="farmer-joshi")
    with pytest.raises(ValueError, match=r"^parameters: capital.trend is not given"):
        facts([missing], simulate={"capital.value": 0.1})
