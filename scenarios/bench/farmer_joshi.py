"""Benchmark of the Farmer-Joshi threshold market (Table 1: 2,400 traders, all active).

Six implementations of the same market, each timed in its own fresh process (as
:mod:`scenarios.bench.engine` does, sharing its child launcher's conventions):

``plain_mesa``
    :mod:`scenarios.bench.plain_mesa_fj`, the market as a Mesa user would write it;
``agents``
    ``FarmerModel`` with the built-in threshold traders, agent engine (stepped in Python, the
    orders of a step computed in one compiled call);
``python``
    the same on the ``"python"`` engine (each trader's rule called in Python, trader by
    trader: the reference);
``compiled``
    the same model on the compiled engine (the rules compiled and inlined in the kernel);
``compiled_user``
    the same market with threshold traders declared *in this module*, as a user declares a
    strategy (:class:`UserThresholdValue`, :class:`UserThresholdTrend`), their rules written
    as if-chains of returns, compiled engine;
``compiled_user_selects``
    the same, the user's rules written as choices between computed values, as
    ``docs/strategies.md`` advises (:class:`UserSelectsValue`, :class:`UserSelectsTrend`):
    what the declaration costs apart from the style of the rule;
``floor``
    the same market stepped by :mod:`scenarios.bench.fj_floor`, a kernel that does only the
    irreducible work of a step on the trader book's arrays (equal to the compiled engine to
    the bit): the floor under the compiled engine on this machine and this data layout.

Reported per implementation: wall and CPU time per step and per active trader per step (ns),
each the median over the repeats with its range (``<key>_min``, ``<key>_max``; the per-repeat
values in ``<key>_all``); the ratios' ranges cover every pairing of the two rows' repeats.
Targets (issue 18): the compiled engine at <= 4 ns per active trader per step, the user's
strategy within 1.5x of the built-in ones (``user_over_builtin``, the if-chains, held to it;
``user_selects_over_builtin`` is the same ratio for the rules in the advised style), the agent
engine at least 10x faster than the plain Mesa model. ``compiled_over_floor`` is the compiled engine's time over the floor kernel's. On a shared machine compare CPU times, and rows of one table only.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

from agents import DeclaredTrader

from .engine import peak_rss_kb, spawn_child, time_runs
from .fj_floor import FloorMarket
from .summary import add_spread, ratio_spread

TRADERS = 2400
#: implementation -> steps per timed repeat (full, quick)
PLAN = {"plain_mesa": (200, 20), "python": (200, 20), "agents": (5_000, 500),
        "compiled": (100_000, 10_000),
        "compiled_user": (100_000, 10_000), "compiled_user_selects": (100_000, 10_000),
        "floor": (100_000, 10_000)}
SCALE = 2.5e-3
#: The user's classes take a capital: a(mean T - mean tau), which costs the kernel the same as
#: sizes drawn per trader.
USER_SIZE = SCALE * (2.1 - (-0.1))
TARGETS = {"compiled_ns_per_trader_step": 4.0, "user_over_builtin": 1.5,
           "agents_speedup_vs_plain_mesa": 10.0}


def user_value_rule(market, position, capital, entry, exit, offset):
    """A user's threshold value investor, written independently of agents.strategies."""
    gap = market.price - market.value - offset
    if position > 0.0:
        return 0.0 if gap > -exit else position
    if position < 0.0:
        return 0.0 if gap < exit else position
    if gap > entry:
        return -capital
    return capital if gap < -entry else 0.0


def user_trend_rule(market, position, capital, lag, entry, exit):
    """A user's threshold trend follower."""
    n = market.step
    before = market.prices[n - lag - 1] if n > lag else 0.0
    move = market.price - before
    if position > 0.0:
        return 0.0 if move < exit else position
    if position < 0.0:
        return 0.0 if move > -exit else position
    if move > entry:
        return capital
    return -capital if move < -entry else 0.0


def user_value_rule_selects(market, position, capital, entry, exit, offset):
    """:func:`user_value_rule` as choices between targets computed first, one choice a
    statement (a nested conditional expression compiles to branches again)."""
    gap = market.price - market.value - offset
    enter = capital if gap < -entry else 0.0
    enter = -capital if gap > entry else enter
    keep_long = 0.0 if gap > -exit else position
    keep_short = 0.0 if gap < exit else position
    keep = keep_long if position > 0.0 else keep_short
    return enter if position == 0.0 else keep


def user_trend_rule_selects(market, position, capital, lag, entry, exit):
    """:func:`user_trend_rule` as choices between targets computed first."""
    n = market.step
    before = market.prices[n - lag - 1] if n > lag else 0.0
    move = market.price - before
    enter = -capital if move < -entry else 0.0
    enter = capital if move > entry else enter
    keep_long = 0.0 if move < exit else position
    keep_short = 0.0 if move > -exit else position
    keep = keep_long if position > 0.0 else keep_short
    return enter if position == 0.0 else keep


class UserThresholdValue(DeclaredTrader):
    kind = "value"
    parameters = ("entry", "exit", "offset")
    rule = staticmethod(user_value_rule)


class UserThresholdTrend(DeclaredTrader):
    kind = "trend"
    parameters = ("lag", "entry", "exit")
    rule = staticmethod(user_trend_rule)


class UserSelectsValue(DeclaredTrader):
    kind = "value"
    parameters = ("entry", "exit", "offset")
    rule = staticmethod(user_value_rule_selects)


class UserSelectsTrend(DeclaredTrader):
    kind = "trend"
    parameters = ("lag", "entry", "exit")
    rule = staticmethod(user_trend_rule_selects)


#: The user's classes of each user implementation: (value investor, trend follower).
USER_CLASSES = {"compiled_user": (UserThresholdValue, UserThresholdTrend),
                "compiled_user_selects": (UserSelectsValue, UserSelectsTrend)}


def _market(impl: str, seed: int, **options):
    """The benchmark's market for ``impl`` (``options``: more ``FarmerModel.empty`` options)."""
    if impl == "plain_mesa":
        from .plain_mesa_fj import PlainFarmerJoshiModel

        return PlainFarmerJoshiModel(seed=seed)
    from agents import ThresholdTrendFollower, ThresholdValueInvestor
    from market import FarmerModel

    model = FarmerModel.empty(value_noise=0.01, price_noise=0.35, rng=seed, **options)
    entry, exit_ = (0.2, 4.0), (-0.2, 0.0)
    if impl in USER_CLASSES:
        value_cls, trend_cls = USER_CLASSES[impl]
        value_cls.create_many(model, TRADERS // 2, capital=USER_SIZE, entry=entry, exit=exit_,
                              offset=(-2.0, 2.0))
        trend_cls.create_many(model, TRADERS // 2, capital=USER_SIZE, lag=(1, 100),
                              entry=entry, exit=exit_)
    else:
        ThresholdValueInvestor.create_many(model, TRADERS // 2, entry=entry, exit=exit_,
                                           offset=(-2.0, 2.0), scale=SCALE)
        ThresholdTrendFollower.create_many(model, TRADERS // 2, lag=(1, 100), entry=entry,
                                           exit=exit_, scale=SCALE)
    return model


def _child(impl: str, steps: int, repeats: int) -> dict:
    rss0 = peak_rss_kb()
    t0 = time.perf_counter()
    model = _market("compiled" if impl == "floor" else impl, 1)
    if impl == "floor":
        model = FloorMarket(model, 1 + steps * repeats)
    build = time.perf_counter() - t0
    engine = "compiled" if impl.startswith("compiled") else impl  # agents, python

    def advance(k):
        if impl == "floor":
            model.run(k)
        elif impl == "plain_mesa":
            for _ in range(k):
                model.step()
        else:
            model.run(k, engine=engine, progress=False)

    first, times, cpu = time_runs(advance, steps, repeats)
    row = {"impl": impl, "traders": TRADERS, "steps_per_repeat": steps, "repeats": repeats}
    add_spread(row, "us_per_step", times, 1e6 / steps)
    add_spread(row, "cpu_us_per_step", cpu, 1e6 / steps)
    add_spread(row, "ns_per_trader_step", times, 1e9 / steps / TRADERS)
    add_spread(row, "cpu_ns_per_trader_step", cpu, 1e9 / steps / TRADERS)
    return {
        **row,
        "build_s": build, "first_step_s": first,
        "peak_rss_mb": peak_rss_kb() / 1024,
        "rss_growth_mb": (peak_rss_kb() - rss0) / 1024,
    }


def _spawn(impl, steps, repeats, cache_dir) -> dict:
    return spawn_child("scenarios.bench.farmer_joshi", (impl, steps, repeats), cache_dir, impl)


def run(quick: bool = False, repeats: int = 3, echo: bool = True) -> dict:
    """Time every implementation (each in a new process); return rows and ratios."""
    rows = {}
    with tempfile.TemporaryDirectory(prefix="farmer-numba-cache-") as cache:
        for impl, (full, short) in PLAN.items():
            if impl != "plain_mesa":
                _spawn(impl, 10, 1, cache)  # compile into the cache; the timed child loads it
            rows[impl] = _spawn(impl, short if quick else full, repeats, cache)
    cpu = {k: r["cpu_ns_per_trader_step_all"] for k, r in rows.items()}
    ratios = {}
    for key, num, den in (("agents_speedup_vs_plain_mesa", "plain_mesa", "agents"),
                          ("compiled_speedup_vs_plain_mesa", "plain_mesa", "compiled"),
                          ("user_over_builtin", "compiled_user", "compiled"),
                          ("user_selects_over_builtin", "compiled_user_selects", "compiled"),
                          ("compiled_over_floor", "compiled", "floor")):
        ratios[key], ratios[f"{key}_min"], ratios[f"{key}_max"] = ratio_spread(cpu[num],
                                                                               cpu[den])
    result = {"rows": list(rows.values()), "ratios": ratios, "targets": TARGETS}
    if echo:
        print_table(result)
    return result


def print_table(result: dict) -> None:
    print()
    print(f"Farmer-Joshi Table 1 market, {TRADERS:,} traders all active")
    print(f"{'implementation':<15}{'us/step':>11}{'cpu us/step':>13}{'ns/trader-step':>16}"
          f"{'cpu ns/trader-step':>20}{'first step s':>14}")
    for r in result["rows"]:
        print(f"{r['impl']:<15}{r['us_per_step']:>11.2f}{r['cpu_us_per_step']:>13.2f}"
              f"{r['ns_per_trader_step']:>16.2f}{r['cpu_ns_per_trader_step']:>20.2f}"
              f"{r['first_step_s']:>14.2f}")
    q = result["ratios"]
    t = result["targets"]
    print(f"agent engine vs plain Mesa: {q['agents_speedup_vs_plain_mesa']:.1f}x faster "
          f"(target {t['agents_speedup_vs_plain_mesa']:g}x); compiled vs plain Mesa: "
          f"{q['compiled_speedup_vs_plain_mesa']:,.0f}x")
    print(f"user-declared over built-in threshold traders: {q['user_over_builtin']:.2f}x "
          f"(target <= {t['user_over_builtin']:g}x); compiled target <= "
          f"{t['compiled_ns_per_trader_step']:g} ns per trader-step (CPU time)")
    print(f"the same, the user's rules written as choices (docs/strategies.md): "
          f"{q['user_selects_over_builtin']:.2f}x")
    print(f"compiled engine over the floor kernel: {q['compiled_over_floor']:.2f}x")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", nargs=3, metavar=("IMPL", "STEPS", "REPEATS"))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.child:
        impl, steps, repeats = args.child
        print(json.dumps(_child(impl, int(steps), int(repeats))))
        return
    result = run(quick=args.quick, repeats=args.repeats, echo=not args.json)
    if args.json:
        print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
