"""Helpers shared by the market tests: replaying the generator and comparing two runs."""

import numpy as np
import pandas as pd


def replay_generator(seed: int) -> np.random.Generator:
    """A generator in the state the model's is in after construction (no lag range).

    ``market.model`` documents the draws: ``mesa.Model.__init__`` takes one
    ``integers(2**31 - 1)`` to seed its stdlib ``random.Random``; nothing else is drawn before
    the first step unless ``lag`` is a range.
    """
    rng = np.random.default_rng(seed)
    rng.integers(2**31 - 1)
    return rng


def stingy_active_sets(monkeypatch) -> list:
    """Make the active-set recorder reserve no room for the expected actives, only the slack
    the kernel asks for, so that a compiled run stops for room (``NEED_SPACE``) again and
    again; returns the list of the recorder's sizes at each reservation."""
    from market.collector import ActiveSets

    original = ActiveSets.reserve
    calls = []

    def stingy(self, steps, per_step, slack=0):
        calls.append(self.indices.size)
        return original(self, steps, 0.0, slack)

    monkeypatch.setattr(ActiveSets, "reserve", stingy)
    return calls


def active_set_list(model) -> list[np.ndarray]:
    """Every recorded step's active set, through the public ``sets[n]`` accessor."""
    sets = model.active_sets()
    return [sets[n] for n in range(1, len(sets) + 1)]


def aggregate_prediction(frame: pd.DataFrame, sets, population) -> np.ndarray:
    """``r_{n+1}`` from the aggregate law of ``docs/model.md``, one step at a time.

    ``r_{n+1} = -(a^vi_n - a^tf_n) r_n - sum_theta A_n(theta) r_{n-theta} + a^vi_n eta_n
    + xi_{n+1}``, the sums running over the traders active at step n -> n+1 (recorded as
    ``sets[n+1]``), evaluated on the recorded r, eta and xi. Returns the predictions of
    ``r_1 .. r_T`` in an array aligned with ``frame``.
    """
    r = frame["ret"].to_numpy()
    eta = frame["eta"].to_numpy()
    xi = frame["xi"].to_numpy()
    alpha = population.alpha
    lag = population.lag
    n_value = population.n_value
    steps = len(frame)
    # Index 0 holds r_0 = eta_0 = 0; r_k for k < 1 reads as 0.
    r0 = np.concatenate([[0.0], r])
    eta0 = np.concatenate([[0.0], eta])
    out = np.empty(steps)
    for n in range(steps):
        active = np.asarray(sets[n + 1])
        vi = active[active < n_value]
        tf = active[active >= n_value]
        a_vi = alpha[vi].sum()
        a_tf = alpha[tf].sum()
        back = n - lag[tf]
        past = np.where(back >= 1, r0[np.maximum(back, 0)], 0.0)
        out[n] = (
            -(a_vi - a_tf) * r0[n] - (alpha[tf] * past).sum() + a_vi * eta0[n] + xi[n]
        )
    return out


def assert_frames_identical(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """Same index, same columns, same dtypes, every value equal to the bit."""
    assert list(a.columns) == list(b.columns)
    assert a.index.equals(b.index)
    for name in a.columns:
        x, y = a[name].to_numpy(), b[name].to_numpy()
        assert x.dtype == y.dtype, name
        assert np.array_equal(x, y, equal_nan=True), f"column {name!r} differs"


MODEL_STATE = ("steps", "price", "value", "ret", "eta", "xi", "net_order",
               "active_value", "active_trend", "active_other", "running")
MAKER_STATE = ("net_order", "inventory", "last_noise", "liquidity", "price_noise")


def restored(model):
    """``model`` rebuilt from its ``state()`` by ``FarmerModel.from_state``, in memory (no
    store), with the original's data collector: the series so far, as a store would hold
    them."""
    from market import FarmerModel

    meta, arrays = model.state()
    copy = FarmerModel.from_state(meta, arrays)
    copy.datacollector = model.datacollector
    return copy


def assert_same_run(a, b, *, check_unique_id: bool = True, capital: bool = True) -> None:
    """Two models ran the same market, in everything a user can read.

    The series, the generator (and Mesa's random.Random), the market's state, the market
    maker and its P&L, every trader's row (removed traders included) and every numpy column
    of the book over the rows in use, the capital rule's ledger and record, the recorded
    active sets, and Mesa's registry (who is in it, in which order, with which ids).
    ``capital=False`` leaves out what only a capital rule keeps (its rule, its record of
    capital and the P&L at its last sweep), to compare runs under different rules.
    """
    assert_frames_identical(a.results(), b.results())
    assert a.rng.bit_generator.state == b.rng.bit_generator.state
    assert a.random.getstate() == b.random.getstate()
    for name in MODEL_STATE:
        assert getattr(a, name) == getattr(b, name), name
    for name in MAKER_STATE:
        assert getattr(a.market_maker, name) == getattr(b.market_maker, name), name
    assert a.maker_pnl == b.maker_pnl
    fa, fb = a.trader_frame(removed=True), b.trader_frame(removed=True)
    if not check_unique_id:
        fa, fb = fa.drop(columns="unique_id"), fb.drop(columns="unique_id")
    pd.testing.assert_frame_equal(fa, fb, check_exact=True)
    ba, bb = a.trader_book, b.trader_book
    assert ba.n == bb.n
    skip = (set() if check_unique_id else {"uid"}) | (set() if capital else {"swept_store"})
    for name, value in vars(ba).items():
        if not isinstance(value, np.ndarray) or name in skip:
            continue
        other = getattr(bb, name)
        if value.ndim and value.shape[0] == ba.rec.shape[0]:  # one entry per row: rows in use
            value, other = value[: ba.n], other[: bb.n]
        assert np.array_equal(value, other), f"book.{name}"
    assert [c.declaration() for c in ba.strategies] == [c.declaration() for c in bb.strategies]
    for ta, tb in zip(a.traders, b.traders):
        assert (ta.last_order, ta.last_active_step) == (tb.last_order, tb.last_active_step)
    assert a.capital_ledger.ruined == b.capital_ledger.ruined
    if capital:
        pd.testing.assert_frame_equal(a.capital_frame(), b.capital_frame(), check_exact=True)
        assert a.capital_ledger.rule == b.capital_ledger.rule
    if check_unique_id:
        assert [x.unique_id for x in a.agents] == [x.unique_id for x in b.agents]
    assert [type(x).__name__ for x in a.agents] == [type(x).__name__ for x in b.agents]
    if _records(a) or _records(b):
        sa, sb = active_set_list(a), active_set_list(b)
        assert len(sa) == len(sb) == a.steps
        assert all(np.array_equal(x, y) for x, y in zip(sa, sb))
    assert (a.diverged is None) == (b.diverged is None)


def _records(model) -> bool:
    try:
        model.active_sets()
    except ValueError:
        return False
    return True


def kill_once_checkpointed(script: str, folder, args, at_least: int, timeout: float = 120):
    """Run ``script`` (Python source that prints "ready", then streams a run into ``folder``)
    in a new process and SIGKILL it once its checkpoint holds at least ``at_least`` steps."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from market.checkpoint import CHECKPOINT_NAME, read_checkpoint

    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root)}
    proc = subprocess.Popen([sys.executable, "-c", script, str(folder), *map(str, args)],
                            cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                step = read_checkpoint(Path(folder) / CHECKPOINT_NAME)[0]["state"]["steps"]
            except ValueError:
                step = 0
            if step >= at_least:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
