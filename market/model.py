"""``FarmerModel``: the linear random Farmer market as a Mesa model of explicit agents.

The model implements the trade protocol of Carvalho (2001), section 2.1, exactly as stated in
``docs/model.md``. One step ``n -> n+1``:

1. **Activity.** The :class:`~market.sampler.ActivationSampler` draws the active traders from
   the model's generator (each trader ``i`` independently with probability ``p_i``).
2. **Orders.** Each active trader, and only those, is asked for its order,
   :meth:`agents.Trader.order_rule`, given the state at time ``n`` (inactive traders order 0
   and are not touched). Engines (:meth:`FarmerModel.run`) that compute the orders of
   compiled rules in compiled code make the same operations in the same order.
3. **Price.** The market maker sums the orders one by one in the sampler's order and sets
   ``r_{n+1} = (1/lambda) sum_i omega_i + xi_{n+1}``, ``p_{n+1} = p_n + r_{n+1}``.
4. **Fundamental.** ``eta_{n+1} ~ N(0, sigma_eta^2)``, ``v_{n+1} = v_n + eta_{n+1}``.
5. **Fill.** Each active trader books its order at the new price ``exp(p_{n+1})``.

Random numbers, in the exact order they are drawn (the compiled engine draws the same)
--------------------------------------------------------------------------------------
At construction, from the generator ``rng`` (an int seed is turned into
``numpy.random.default_rng(seed)`` first):

a. ``mesa.Model.__init__`` draws one ``rng.integers(2**31 - 1)`` to seed its stdlib
   ``random.Random`` (used by Mesa's ``AgentSet.shuffle``, never by this model);
b. if ``lag`` is a ``(min, max)`` range: ``rng.integers(min, max + 1, size=trend_followers)``.

At every step:

1. the sampler's draws, bin by bin (``rng.standard_exponential()`` for each gap, then
   ``rng.random()`` for a thinning test where a bin mixes activities; see
   :mod:`market.sampler`);
2. the draws of the active traders' rules, trader by trader in the order the orders are
   summed: a :class:`~agents.NoiseTrader` draws one ``rng.standard_normal()``, a declared
   strategy whatever its rule draws from ``market.rng``, the other built-in strategies
   nothing; a trader with capital 0 is not asked and draws nothing;
3. ``rng.standard_normal()`` for ``xi`` if ``price_noise > 0``;
4. ``rng.standard_normal()`` for ``eta`` if ``value_noise > 0``.

Traders created after construction draw their parameter ranges when they are created
(:mod:`agents.strategies`, "Creating traders"). Nothing else in the model draws random
numbers.

Who is in the market
--------------------
``model.agents`` (Mesa's AgentSet) is the one registry of traders: a trader created with
``SomeTrader(model, ...)`` at any time takes part from the next step, and ``trader.remove()``
takes it out from the next step (its booked state stays readable). The market maker is a Mesa
agent with its own unique id but is not in ``model.agents`` (it is ``model.market_maker``), so
that AgentSet operations that read trader fields (``get``, ``groupby(...).agg``) work on it;
``model.agents.do("step")`` is refused (:meth:`agents.Trader.step`): the market steps its
traders together, with ``model.step()``. Every trader owns one row
of the model's :class:`~agents.book.TraderBook`, rows in creation order: the constructor's value
investors are rows ``0 .. value_investors - 1``, its trend followers the next rows, later traders
the rows after. Removed rows keep their place and are given activity 0 in the sampler, so they
are never drawn. The sampler is built from the rows' activities (module :mod:`market.sampler`:
bins of decreasing activity, rows increasing within a bin), and this is also the order in which
the orders are summed, by both engines. Any change of membership or of an activity rebuilds the
sampler (O(N)) before the next step; capital and lag changes are read in place.
"""

from __future__ import annotations

import math
import numbers
import os
import sys
import time

import mesa
import numpy as np
import pandas as pd

from agents import (
    MarketMaker,
    MarketState,
    Trader,
    TraderBook,
    TrendFollower,
    ValueInvestor,
)
from agents.book import CAPITAL
from agents.market_maker import check_noise

from . import kernels
from .capital import CapitalLedger, check_capital_rule
from agents.traders import next_unique_id, set_next_unique_id

from .collector import ActiveSets, SeriesCollector
from .population import VALUE_COEFFICIENTS, Population, as_generator, build_population
from .rules import market_kernel, order_kernel
from .rules import unsupported as rules_unsupported
from .sampler import ActivationSampler

__all__ = [
    "FarmerModel", "MarketDivergence", "ModelStateLost", "DEFAULT_DIVERGENCE_THRESHOLD",
    "ENGINES", "progress_bar",
]

#: The engines :meth:`FarmerModel.run` accepts.
ENGINES = ("auto", "agents", "compiled", "python")

#: The costs behind ``engine="auto"`` (:meth:`FarmerModel.resolve_engine`), in microseconds:
#: the agent engine's cost of a step besides its traders' orders, in a market whose every
#: rule is compiled (30 to 50 us: one compiled call for the active set and the orders, the
#: market maker, the fill, the collector), and the compiled engine's fixed cost of a call (75
#: to 90 us). An active trader costs both engines about the same (about 10 ns). Measured with
#: ``run(steps)`` (median of 30 calls) on markets of 40, 10^3 and 10^4 traders at p = 0.01
#: and p = 1, for 1 and 10 steps: the rule picks the faster engine in all twelve cases
#: (``python run.py bench`` times the engines; this table was taken by hand, 2026-12-17).
AUTO_STEP_COST = 30
AUTO_CALL_COST = 75

#: A return or log price past this (in absolute value), or not finite, stops the run.
DEFAULT_DIVERGENCE_THRESHOLD = 1e100

#: The compiled engine runs in chunks of about this many seconds of wall time, so that a
#: SIGINT (KeyboardInterrupt) is acted on between chunks, within about this long.
CHUNK_SECONDS = 0.2

#: Bytes of series storage per step (ten 8-byte columns, see ``market.collector.COLUMNS``).
SERIES_BYTES_PER_STEP = 10 * 8


def physical_memory() -> int | None:
    """This machine's physical memory in bytes, or None where it cannot be read."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def series_memory_bound() -> int:
    """The most memory a run's recorded series may need: half the machine's physical memory.

    ``run(steps)`` refuses a run whose series (and recorded active sets) would need more.
    64 GiB when the physical memory cannot be read.
    """
    total = physical_memory()
    return 64 * 2**30 if total is None else total // 2


class MarketDivergence(RuntimeError):
    """The market exploded: a return or log price became non-finite or absurdly large.

    Attributes
    ----------
    step : int
        The step at which it happened (recorded in ``results()`` as the last row).
    quantity : str
        ``"ret"`` or ``"price"``.
    value : float
        The offending value.
    threshold : float
        The model's divergence threshold.
    """

    def __init__(self, step: int, quantity: str, value: float, threshold: float):
        self.step, self.quantity, self.value, self.threshold = step, quantity, value, threshold
        super().__init__(
            f"market diverged at step {step}: {quantity} = {value!r} is not finite or exceeds "
            f"{threshold:g} in absolute value; the parameters are probably past the critical "
            f"point (largest Lyapunov exponent > 0)"
        )


class ModelStateLost(RuntimeError):
    """A compiled rule raised inside the compiled engine, and the model's state is lost.

    The compiled engine keeps a call's market state in the kernel and writes it back when the
    call returns; an exception raised by a compiled rule (a division by zero, a ``raise`` in
    the rule) leaves the call without writing it, while the trader book and the generator
    already hold some of that call's steps. The model then refuses every further step and
    checkpoint with this error, whose ``__cause__`` is the rule's exception. Rebuild the model
    or restore a checkpoint; the ``"python"`` engine runs the same rule in Python, where a
    debugger can step through it.
    """


def _check_steps(steps) -> int:
    if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 0:
        raise ValueError(f"steps: expected an integer >= 0, got {steps!r}")
    return int(steps)


class FarmerModel(mesa.Model):
    """Farmer's market-maker model with stochastic traders (value investors, trend followers...).

    Parameters
    ----------
    value_investors, trend_followers : int
        How many traders of each kind to start with (value investors get the first rows).
        Both default to 0: a market whose traders (of any strategy) all join later.
    capital : float, sequence or mapping
        ``c_i >= 0``; a scalar, one value per trader, or ``{"value": ..., "trend": ...}``.
    activity : float, sequence or mapping
        ``p_i`` in ``[0, 1]``, the probability of being active at each step; same forms.
    lag : int, sequence or tuple
        Trend-follower lags ``theta_i >= 1``: an int, one per trend follower, or a
        ``(min, max)`` range drawn uniformly on the integers from ``rng``.

        The defaults of ``capital``, ``activity`` and ``lag`` are the paper's market
        (``c = 0.08``, ``p = 0.01``, ``theta`` uniform on 1..100), which runs: its largest
        Lyapunov exponent is negative up to the paper's 5000 + 5000 traders (measured with
        ``largest_lyapunov(model, 10**6)``: -0.041 at 100 + 100, -0.017 at 1000 + 1000,
        -0.0017 at 5000 + 5000), and positive, an exploding market, from about 7500 + 7500
        (+0.009). The critical capital falls as ``1 / (N p)``: a larger market needs a lower
        capital (:func:`market.lyapunov.critical_capital` finds it).
    liquidity : float
        The market maker's ``lambda > 0``.
    value_noise : float
        ``sigma_eta >= 0`` of the fundamental's increments (the paper's "eta = 0.1").
    price_noise : float
        ``sigma_xi >= 0`` of the impact function's noise (0 in the paper).
    rng : int or numpy.random.Generator, optional
        The model's only source of randomness. ``None`` draws a fresh seed from the operating
        system and stores it in :attr:`seed`, so that the run can be repeated.
    divergence_threshold : float
        See :class:`MarketDivergence`.
    record_active : bool
        Keep every step's active set (see :meth:`active_sets`); memory O(steps * N * p).
    capital_rule : market.capital.ConstantCapital or market.capital.Reinvest, optional
        How capital follows profit and loss (:mod:`market.capital`); default (None) constant
        capital, the paper's model. Both engines run it, to the bit.
    agent_reporters : dict, optional
        Mesa agent reporters collected from the first step on, as :meth:`collect_agents`
        takes them (so that ``mesa.batch_run`` can collect them); ``agent_every`` and
        ``agent_select`` are its ``every`` and ``select``.
    record_volume : bool
        Keep every step's traded volume ``sum_i |omega_i|`` (see :meth:`volume`).

    Attributes
    ----------
    agents : mesa.AgentSet
        Mesa's registry of the current traders. This *is* the market. The market maker is
        not in it (every trader operation of Mesa's AgentSet, ``get``, ``groupby``, ``agg``,
        works on traders only); it is :attr:`market_maker`.
    trader_book : agents.TraderBook
        Every trader's row (parameters and state), in creation order.
    market_maker : agents.MarketMaker
        A ``mesa.Agent`` with a unique id of its own (taken before the traders'), kept out
        of :attr:`agents`.
    datacollector : market.collector.SeriesCollector
        A ``mesa.DataCollector``; ``get_model_vars_dataframe()`` equals :meth:`results`, and
        its ``model_vars`` are what ``mesa.batch_run`` reads (:mod:`market.collector`): the
        series by step and the model reporters ``seed``, ``diverged``, ``divergence_step``.
    running : bool
        Mesa's flag: True until the market diverges.
    seed : int or None
        The seed the generator was made from (None when a Generator was passed in).
    diverged : MarketDivergence or None
        Why the market stopped, if it did; ``divergence_step`` is its step (else None).
    price, value, ret, eta, xi, net_order, active_value, active_trend, active_other
        The current state (after the last step); all 0 before the first step.
        ``active_value`` counts the active traders of kind ``"value"``, ``active_trend``
        those of kind ``"trend"``, ``active_other`` those of every other kind.

    Examples
    --------
    >>> from market import FarmerModel
    >>> from agents import Contrarian, TrendFollower
    >>> model = FarmerModel(5000, 5000, capital=0.08, activity=0.01, lag=(1, 100), rng=1)
    >>> model.run(1000, progress=False)
    >>> frame = model.results()          # price, value, ret, mispricing, ...
    >>> slow = model.agents_by_type[TrendFollower].select(lambda a: a.lag > 90)
    >>> newcomer = Contrarian(model, capital=0.05, activity=0.01, lag=10)  # trades from now on
    >>> next(iter(slow)).remove()                                            # and this one leaves
    """

    _volume = None  # the volume record (record_volume=True), see volume()

    def __init__(
        self,
        value_investors: int = 0,
        trend_followers: int = 0,
        *,
        capital=0.08,
        activity=0.01,
        lag=(1, 100),
        liquidity: float = 1.0,
        value_noise: float = 0.1,
        price_noise: float = 0.0,
        rng=None,
        divergence_threshold: float = DEFAULT_DIVERGENCE_THRESHOLD,
        record_active: bool = False,
        capital_rule=None,
        agent_reporters: dict | None = None,
        agent_every: int = 1,
        agent_select=None,
        record_volume: bool = False,
    ):
        if rng is None:
            rng = int(np.random.SeedSequence().entropy)
        self.seed = int(rng) if isinstance(rng, numbers.Integral) else None
        gen = as_generator(rng)
        sigma_eta = check_noise("value_noise", value_noise)
        capital_rule = check_capital_rule(capital_rule)
        if not (
            isinstance(divergence_threshold, numbers.Real)
            and not isinstance(divergence_threshold, bool)
            and divergence_threshold > 0
        ):
            raise ValueError(
                f"divergence_threshold: expected a number > 0, got {divergence_threshold!r}"
            )
        super().__init__(rng=gen)
        # Mesa wraps step() in its own scheduler (an event list in Mesa >= 3.4); this model is
        # a plain discrete-time loop and keeps its own step count, identical on both versions.
        self.__dict__.pop("step", None)

        population = build_population(
            value_investors,
            trend_followers,
            capital=capital,
            activity=activity,
            lag=lag,
            liquidity=liquidity,
            rng=self.rng,
        )
        self._value_noise = sigma_eta
        self.divergence_threshold = float(divergence_threshold)
        self.market_maker = MarketMaker(self, liquidity, price_noise)
        nv, n = population.n_value, population.n
        self.trader_book = TraderBook(self, capacity=n + 16)
        ValueInvestor.create_many(self, nv, population.capital[:nv], population.activity[:nv])
        TrendFollower.create_many(self, n - nv, population.capital[nv:],
                                  population.activity[nv:], lag=population.lag[nv:])
        self._population = population
        self._population_version = self.trader_book.param_version
        self._plan = None
        self._plan_version = -1

        self.price = self.value = self.ret = self.eta = self.xi = self.net_order = 0.0
        self.active_value = self.active_trend = self.active_other = 0
        self._counts = np.zeros(3, dtype=np.int64)
        self.diverged: MarketDivergence | None = None
        self._state_lost: str | None = None  # why, once a compiled rule raised
        self.datacollector = SeriesCollector()
        self.datacollector.model = self
        if agent_reporters is not None:
            self.collect_agents(agent_reporters, every=agent_every, select=agent_select)
        self._active_sets = ActiveSets() if record_active else None
        self._volume = np.zeros(1024) if record_volume else None
        self.capital_ledger = CapitalLedger(capital_rule)
        #: The streamed run (``market.checkpoint.Run``) this model belongs to, or None: a
        #: streamed model's :meth:`run` streams its series and saves checkpoints.
        self.stream = None
        self._sampling_plan()  # built now, so that run() starts in O(1)

    @classmethod
    def empty(cls, *, liquidity: float = 1.0, value_noise: float = 0.1, price_noise: float = 0.0,
              rng=None, **options):
        """A market with no traders yet, for traders created afterwards.

        ``FarmerModel(0, 0, ...)`` with only the market's own parameters, named for what it
        is: a market of other strategies (for instance Farmer & Joshi's threshold traders,
        ``agents.strategies``) starts from here::

            model = FarmerModel.empty(value_noise=0.01, price_noise=0.35, rng=1)
            ThresholdValueInvestor.create_many(model, 1200, entry=(0.2, 4), exit=(-0.2, 0),
                                               offset=(-2, 2), scale=2.5e-3)

        ``liquidity``, ``value_noise``, ``price_noise``, ``rng`` and the other keyword
        ``options`` (``divergence_threshold``, ``record_active``, ``capital_rule``) are the
        constructor's. Nothing is drawn but Mesa's own seed (``market.model`` docstring, a).
        """
        return cls(0, 0, liquidity=liquidity, value_noise=value_noise, price_noise=price_noise,
                   rng=rng, **options)

    def collect_agents(self, agent_reporters: dict, every: int = 1, select=None) -> None:
        """Collect Mesa agent reporters of the traders every ``every`` steps.

        Parameters
        ----------
        agent_reporters : dict
            As Mesa's ``DataCollector(agent_reporters=...)``: name -> attribute name (e.g.
            ``{"holdings": "holdings"}``), function of a trader, or ``[function, args]``.
            Collected from the next step on, for the traders only (not the market maker); read
            them with ``model.datacollector.get_agent_vars_dataframe()``. Attribute names
            among :data:`market.collector.VECTOR_FIELDS` are read for all the traders at once
            from the book. An attribute reporter gives None for a trader without the
            attribute (on every Mesa: Mesa's own raise from 3.4.1).
        every : int
            Record after the steps that are multiples of ``every`` (>= 1).
        select : callable or sequence of int, optional
            Which traders: a function of a trader (True to record it), or the book rows
            (``trader.index``) to record; those that left are skipped. Default: all.

        Notes
        -----
        Both engines collect them: the compiled engine runs in pieces that end at the
        reporting steps and reads the book there, so between reports a linear market runs at
        the compiled engine's speed. The records are Python objects, one per recorded trader
        and report.
        """
        self.datacollector.add_agent_reporters(agent_reporters, every=every, select=select)

    @property
    def divergence_step(self) -> int | None:
        """The step at which the market diverged, or None."""
        return None if self.diverged is None else self.diverged.step

    # ------------------------------------------------------------------ the traders
    @property
    def traders(self) -> list[Trader]:
        """The current traders in row order (a new list at each call, from the book).

        A convenience view: the registry is :attr:`agents`, and ``agents_by_type``,
        ``select`` and the rest work on it as Mesa documents.
        """
        book = self.trader_book
        agents = book.agents
        return [agents[i] for i in book.live_rows().tolist()]

    def _parameters_changed(self):
        """Called by the market maker when its liquidity changes (the population caches it)."""
        self._population = None

    @property
    def population(self) -> Population:
        """The current traders' parameters as a :class:`~market.population.Population`.

        Value investors first, then every other trader, each in row order (so indices match
        rows as long as no trader joined or left and no other strategy is mixed in). Every
        :class:`~agents.LinearTrader` strategy is described, with its coefficients and kind
        (contrarians, declared strategies), so that :mod:`market.lyapunov` can tell the
        stability of any linear market. Rebuilt after any change.

        Raises
        ------
        ValueError
            If the market holds traders whose order rule is Python (not a linear strategy),
            naming their class: their map is not known.
        """
        book = self.trader_book
        if self._population is None or self._population_version != book.param_version:
            rows = book.live_rows()
            rec = book.records
            sid = rec[rows, 2].astype(np.int64)
            classes = book.strategies
            coef = np.zeros((len(classes), 3))
            for j, cls in enumerate(classes):
                c = cls.compiled_coefficients()
                if c is None and np.any(sid == j):
                    raise ValueError(
                        f"population: the market holds {cls.__name__} traders, whose order "
                        f"rule is Python; a Population describes linear strategies "
                        f"(LinearTrader classes) only"
                    )
                coef[j] = c if c is not None else np.nan
            value_like = (coef == VALUE_COEFFICIENTS).all(axis=1)
            is_vi = value_like[sid]
            order = np.concatenate([rows[is_vi], rows[~is_vi]])
            osid = np.concatenate([sid[is_vi], sid[~is_vi]])
            looks_back = coef[osid, 2] != 0.0
            lag = np.where(looks_back, rec[order, 1], 0).astype(np.int64)
            kinds = np.array([cls.kind for cls in classes], dtype=object)
            n_value = int(is_vi.sum())
            self._population = Population(
                n_value, order.size - n_value,
                rec[order, 0].copy(), book.activity[order].copy(), lag,
                self.market_maker.liquidity, coefficients=coef[osid], kinds=kinds[osid],
            )
            self._population_version = book.param_version
        return self._population

    def _sampling_plan(self):
        """The sampler and what the compiled kernel needs with it, rebuilt when stale."""
        book = self.trader_book
        if self._plan is None or self._plan_version != book.version:
            activity = book.effective_activity()
            sampler = ActivationSampler(activity)
            members = sampler.members
            # Bins without thinning draws, and bins whose members are consecutive rows (no
            # lookup of members): the kernel's shortcuts.
            exact, first = kernels.plan_shortcuts(members, sampler.bin_ptr, sampler.accept)
            self._plan = (sampler, exact, first,
                          np.empty(max(1, members.size), np.int64),
                          np.empty(max(1, sampler.members.size)), float(activity.sum()))
            self._plan_version = book.version
        return self._plan

    @property
    def sampler(self) -> ActivationSampler:
        """The activation sampler of the current traders (rebuilt after any change)."""
        return self._sampling_plan()[0]

    @property
    def value_noise(self) -> float:
        """``sigma_eta``; may be changed between steps (validated)."""
        return self._value_noise

    @value_noise.setter
    def value_noise(self, value):
        self._value_noise = check_noise("value_noise", value)

    @property
    def mispricing(self) -> float:
        """``m_n = p_n - v_n``."""
        return self.price - self.value

    def market_state(self) -> MarketState:
        """What traders see now (time ``n`` = :attr:`steps`)."""
        col = self.datacollector.array
        return MarketState(
            self.steps, self.price, self.value, self.ret, self.eta,
            col("ret"), col("price"), col("value"), self.rng,
        )

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """Advance the market by one step (the protocol of the module docstring), Mesa's way.

        As ``run(1)`` (the engine chosen by :meth:`resolve_engine`), except that a
        divergence does not raise: as Mesa's loop ``while model.running: model.step()``
        expects, the step sets :attr:`running` to False and records the divergence in
        :attr:`diverged` (and the model reporters ``diverged`` and ``divergence_step``). A
        step of a diverged market raises :class:`MarketDivergence`.
        """
        self._check_alive()
        try:
            self.run(1, progress=False)
        except MarketDivergence:
            pass  # recorded in self.diverged; self.running is False

    def resolve_engine(self, steps: int | None = None, engine: str = "auto") -> str:
        """The engine a run of ``steps`` steps with ``engine`` uses (``"auto"`` resolved to
        ``"agents"`` or ``"compiled"``; ``"python"`` is only ever asked for).

        The one rule, used by :meth:`run`, :meth:`step` and :meth:`market.checkpoint.Run.advance`.
        ``"auto"`` is ``"compiled"`` whenever the compiled engine can run the market (every
        trader a :class:`~agents.LinearTrader` or :class:`~agents.DeclaredTrader` strategy
        and the stock market maker), except
        for a run so short that the compiled engine's fixed cost of a call dominates:
        ``steps * AUTO_STEP_COST < AUTO_CALL_COST`` (one or two steps) runs the agents
        (``steps=None``: no such exception). The engines give identical results, so the rule
        decides speed only. Its constants are measured (see :data:`AUTO_CALL_COST`).

        Raises
        ------
        ValueError
            For an unknown engine, or ``"compiled"`` for a market it cannot run (naming why).
        """
        return self._resolve(steps, engine)[0]

    def _resolve(self, steps, engine) -> tuple[str, str | None]:
        """``(resolve_engine(steps, engine), why the compiled engine cannot run the market
        or None)``; the reason is not looked for on the "python" engine, which needs none."""
        if engine not in ENGINES:
            raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
        reason = self._compiled_unsupported() if engine != "python" else None
        if engine == "auto":
            if reason is not None:
                return "agents", reason
            if steps is not None and steps * AUTO_STEP_COST < AUTO_CALL_COST:
                return "agents", reason
            return "compiled", reason
        if reason is not None and engine == "compiled":
            raise ValueError(f"engine: 'compiled' cannot run this model: {reason}")
        return engine, reason

    def _reserve_volume(self, steps: int) -> None:
        if self._volume is not None and self._volume.size < self.steps + steps:
            grown = np.zeros(max(self.steps + steps, 2 * self._volume.size))
            grown[: self.steps] = self._volume[: self.steps]
            self._volume = grown

    def volume(self) -> pd.Series:
        """The traded volume ``sum_i |omega_i|`` of every step, indexed by step (1..n).

        Needs ``record_volume=True``: both engines then record it (equal to the bit), in
        memory, one float a step, and a checkpoint keeps it. It is not a column of
        ``results()`` or of a streamed series' files.
        """
        if self._volume is None:
            raise ValueError("volume: build the model with record_volume=True to record it")
        return pd.Series(self._volume[: self.steps].copy(), name="volume",
                         index=pd.RangeIndex(1, self.steps + 1, name="step"))

    def _check_alive(self):
        self._check_state()
        if self.diverged is not None:
            raise MarketDivergence(
                self.diverged.step, self.diverged.quantity, self.diverged.value,
                self.diverged.threshold,
            )

    def _check_state(self):
        if self._state_lost is not None:
            raise ModelStateLost(self._state_lost)

    def _step(self, batch=None) -> None:
        rng = self.rng
        n = self.steps
        sampler, exact, first, buf, out, _ = self._sampling_plan()
        book = self.trader_book
        mm = self.market_maker
        if batch is not None:
            # Every trader's rule is compiled: the active set and the orders of the step in
            # one compiled call, the same draws and operations in the same order as the
            # sampler and the per-trader calls below (tested to the bit).
            col = self.datacollector.array
            k, net = batch(rng, sampler.members, sampler.bin_ptr, sampler.bin_rate,
                           sampler.accept, exact, first, buf, book.rec, book.coef, book.ext, n,
                           self.price, self.value, self.ret, self.eta, col("price"),
                           col("value"), col("ret"), out)
            rows = buf[:k]
            orders = out[:k]
        else:
            k = sampler.draw(rng, buf)
            rows = buf[:k]
            state = self.market_state()
            book.refresh_views()
            agents = book.agents
            cells = book.cells
            # A trader with capital 0 orders exactly 0 whatever its rule (a ruined trader
            # under a capital rule); the compiled engine does the same.
            orders = [0.0 if cells[i, CAPITAL] == 0.0 else agents[i].order_rule(state)
                      for i in rows.tolist()]
            net = mm.net(orders)
            orders = np.array(orders, dtype=np.float64)
        r = mm.impact(net, rng)
        eta = self.value_noise * rng.standard_normal() if self.value_noise > 0 else 0.0
        price = self.price + r
        self.value += eta
        step = n + 1
        counts = self._counts
        if k:
            volume = kernels.fill_book(book.rec, rows, orders, book.kind_store, price, step,
                                       counts)
        else:
            counts[:] = 0
            volume = 0.0
        if self._volume is not None:
            self._volume[n] = volume
        self.capital_ledger.after_step(book, step, net, price)
        self.price, self.ret, self.eta, self.xi = price, r, eta, mm.last_noise
        self.net_order = net
        self.active_value, self.active_trend, self.active_other = counts.tolist()
        self.steps = step
        self.datacollector.collect(self)
        if self._active_sets is not None:
            self._active_sets.append(rows)
        self._check_divergence(step, r, price)

    def _check_divergence(self, step: int, r: float, price: float) -> None:
        threshold = self.divergence_threshold
        for quantity, value in (("ret", r), ("price", price)):
            if not (math.isfinite(value) and abs(value) <= threshold):
                self.diverged = MarketDivergence(step, quantity, value, threshold)
                self.running = False
                raise self.diverged

    def run(self, steps: int, progress: bool | None = None, engine: str = "auto") -> None:
        """Advance the market by ``steps`` steps.

        Parameters
        ----------
        steps : int
            Number of steps (>= 0). A run whose series would need more memory than
            :func:`series_memory_bound` (half the machine's memory) is refused.
        progress : bool, optional
            Show a tqdm progress bar (its description names the engine). ``None`` (default)
            shows one only for long runs on an interactive terminal.
        engine : {"auto", "agents", "compiled", "python"}
            ``"agents"`` steps the market in Python, one step at a time, through its Mesa
            agents (any Trader subclass works). When every trader's rule is compiled (every
            :class:`~agents.LinearTrader` class, every importable declared strategy
            :class:`~agents.DeclaredTrader`, the stock market maker) it draws the active set
            and computes their orders in one compiled call a step
            (:func:`market.kernels.rule_orders`); otherwise it asks every active trader's
            :meth:`~agents.Trader.order_rule`, as ``"python"`` always does: each rule called
            in Python, trader by trader (the reference; use it to step through a rule in a
            debugger). ``"compiled"`` runs the same protocol in numba directly on the trader
            book, many steps a call (no per-trader work in Python: its fixed cost is O(1)).
            All three give identical series and books for the same seed and leave the
            generator in the same state. The compiled engine refuses a market holding a
            trader class whose rule is Python (naming it). ``"auto"`` picks ``"compiled"``
            whenever it can run the market, except for runs too short for its fixed cost
            to pay (:meth:`resolve_engine`), else ``"agents"``.
            Agent reporters do not change the choice: the compiled engine runs in pieces
            between their reporting steps.

        Raises
        ------
        ValueError
            For a bad ``steps`` or ``engine``, or a run past the memory bound.
        MarketDivergence
            If the market explodes; the series up to and including that step are kept.
        ModelStateLost
            If a compiled rule raised inside the compiled engine (its error is the cause), and
            on every later run of such a model.

        Notes
        -----
        The compiled engine runs in chunks of about :data:`CHUNK_SECONDS` of wall time; a
        KeyboardInterrupt (SIGINT) takes effect between chunks, leaving the model consistent:
        the steps done are counted, recorded and booked.
        """
        steps = _check_steps(steps)
        stream = self.stream
        if stream is not None and not stream.advancing:
            # A streamed model runs through its Run: series to the store, checkpoints.
            stream.advance(steps, progress=progress, engine=None if engine == "auto" else engine)
            return
        self._check_alive()
        expected_active = self._sampling_plan()[-1]
        self._check_memory(steps, expected_active)
        engine, unsupported = self._resolve(steps, engine)
        #: The engine the last run() used ("agents", "compiled" or "python"), "auto" resolved.
        self.last_engine = engine
        self.datacollector.reserve(steps)
        self._reserve_volume(steps)
        if self._active_sets is not None:
            self._active_sets.reserve(steps, expected_active)
        show = _show_progress(progress, steps * max(1.0, expected_active), engine)
        bar = progress_bar(steps, show, desc=f"FarmerModel [{engine}]")
        try:
            if engine == "compiled":
                self._run_compiled_reporting(steps, bar)
            else:
                # The agent engine computes the orders of a market whose every rule is
                # compiled in one compiled call a step; "python" asks each trader.
                batch = (order_kernel(self.trader_book) if engine == "agents"
                         and unsupported is None else None)
                self._run_agents(steps, bar, batch)
        finally:
            if bar is not None:
                bar.close()

    def _check_memory(self, steps: int, expected_active: float) -> None:
        # A streamed series (market.store) keeps a bounded window in memory: 0 bytes a step.
        per_step = getattr(self.datacollector, "bytes_per_step", SERIES_BYTES_PER_STEP)
        if self._active_sets is not None:
            per_step += 8 * (1.5 * expected_active + 1)
        need = (len(self.datacollector) + steps) * per_step
        bound = series_memory_bound()
        if need > bound:
            raise ValueError(
                f"steps: {steps} steps would need about {need / 2**30:.3g} GiB for the series "
                f"({per_step:.0f} bytes a step), more than the bound of {bound / 2**30:.3g} "
                f"GiB (half the machine's memory); run in shorter pieces and keep what you "
                f"need of each"
            )

    def _run_agents(self, steps: int, bar, batch=None) -> None:
        chunk = max(1, steps // 200)
        done = 0
        while done < steps:
            todo = min(chunk, steps - done)
            for _ in range(todo):
                self._step(batch)
            done += todo
            if bar is not None:
                bar.update(todo)

    def _compiled_unsupported(self) -> str | None:
        """Why the compiled engine cannot run this model, or None."""
        python_only = self.trader_book.python_only_classes()
        if python_only:
            names = ", ".join(cls.__name__ for cls in python_only)
            return (
                f"the market holds {names} traders, whose order_rule is Python; the compiled "
                f"engine runs LinearTrader and DeclaredTrader strategies only (use "
                f"engine='agents')"
            )
        reason = rules_unsupported(self.trader_book)
        if reason is not None:
            return reason
        if type(self.market_maker) is not MarketMaker:
            return "the market maker is a subclass; use engine='agents'"
        return None

    def _run_compiled_reporting(self, steps: int, bar) -> None:
        """The compiled engine, in pieces that end at the agent reporters' steps."""
        dc = self.datacollector
        if not dc.agent_reporters:
            self._run_compiled(steps, bar)
            return
        end = self.steps + steps
        every = dc.agent_every
        while self.steps < end:
            try:
                self._run_compiled(min(end - self.steps, every - self.steps % every), bar)
            except MarketDivergence:
                dc.collect_agents(self)  # as the agent engine records the step it diverged at
                raise
            dc.collect_agents(self)

    def _run_compiled(self, steps: int, bar) -> None:
        sampler, exact, first, active, orders, expected = self._sampling_plan()
        book = self.trader_book
        mm = self.market_maker
        state = np.array(
            [self.price, self.value, self.ret, self.eta, self.xi, self.net_order, mm.inventory]
        )
        rec = self._active_sets
        counters = np.array([self.steps, rec.used if rec is not None else 0], dtype=np.int64)
        col = self.datacollector.array
        series = kernels.SeriesArrays(
            *(col(name) for name in kernels.SeriesArrays._fields[:-1]),
            self._volume if self._volume is not None else np.zeros(0))
        plan = kernels.SamplerPlan(sampler.members, sampler.bin_ptr, sampler.bin_rate,
                                   sampler.accept, exact, first)
        params = kernels.MarketParams(mm.liquidity, mm.price_noise, self.value_noise,
                                      self.divergence_threshold)
        no_record = kernels.ActiveRecord(False, np.zeros(1, dtype=np.int64),
                                         np.zeros(0, dtype=np.int64))
        ledger = self.capital_ledger
        run_market = market_kernel(book)
        # A large book without declared strategies: orders computed inside the sampling loop.
        depth = (kernels.pipeline_depth(sampler.members.size)
                 if run_market is kernels.run_market else None)
        # The first chunk is sized from a guess of the cost of a step; later ones from the
        # measured cost of the previous chunk.
        chunk = max(1, int(CHUNK_SECONDS / (2e-7 + 3e-8 * expected)))
        end = self.steps + steps
        status = kernels.DONE
        try:
            while self.steps < end:
                todo = min(chunk, end - self.steps)
                if rec is not None:
                    rec.reserve(todo, expected, slack=sampler.members.size)
                ledger.reserve(book, todo)
                record = (no_record if rec is None
                          else kernels.ActiveRecord(True, rec.ptr, rec.indices))
                t0 = time.perf_counter()
                try:
                    status = run_market(
                        self.rng, plan, kernels.book_arrays(book), params, state, counters,
                        todo, series, record, (active, orders), ledger.arrays(book), depth,
                    )
                except Exception as exc:  # a compiled rule raised (see ModelStateLost)
                    self._state_lost = (
                        f"the model's state is lost: a compiled rule raised "
                        f"{type(exc).__name__} ({exc}) in the compiled engine during steps "
                        f"{self.steps + 1} to {self.steps + todo}, after the trader book and "
                        f"the generator had taken some of them; rebuild the model or restore a "
                        f"checkpoint (engine='python' runs the rule in Python, to debug it)")
                    raise ModelStateLost(self._state_lost) from exc
                elapsed = time.perf_counter() - t0
                before = self.steps
                self._commit(state, counters)
                if bar is not None:
                    bar.update(self.steps - before)
                if status == kernels.NEED_SPACE:
                    rec.reserve(1, 0.0, slack=2 * rec.indices.size)  # the kernel wants room for N
                    continue
                if status != kernels.DONE:
                    break
                if elapsed > 0:
                    chunk = max(1, min(4 * todo, int(todo * CHUNK_SECONDS / elapsed)))
        finally:
            self._commit(state, counters)
            ledger.commit(book)
        if status in (kernels.DIVERGED_RET, kernels.DIVERGED_PRICE):
            quantity = "ret" if status == kernels.DIVERGED_RET else "price"
            self._check_divergence(self.steps, self.ret, self.price)
            raise AssertionError(f"compiled engine flagged {quantity} but the check passed")

    def _commit(self, state: np.ndarray, counters: np.ndarray) -> None:
        """Make the model agree with what the kernel wrote (idempotent: absolute values).

        The kernel updates ``state``, ``counters``, the series and the book in place before
        it returns, so whatever interrupts the Python code around it, calling this leaves the
        steps counted, the series rows and the traders' books consistent.
        """
        n = int(counters[0])
        self.datacollector.set_length(n)
        if self._active_sets is not None:
            self._active_sets.set_length(n, int(counters[1]))
        mm = self.market_maker
        (self.price, self.value, self.ret, self.eta, self.xi, self.net_order,
         mm.inventory) = state.tolist()
        mm.net_order, mm.last_noise = self.net_order, self.xi
        if n:
            col = self.datacollector.array
            self.active_value = int(col("active_value")[n - 1])
            self.active_trend = int(col("active_trend")[n - 1])
            self.active_other = int(col("active_other")[n - 1])
        self.steps = n

    # ------------------------------------------------------------------ state
    def state(self) -> tuple[dict, dict]:
        """Everything the next step depends on, as ``(meta, arrays)``: JSON and numpy arrays.

        Collected from the objects that own it: the trader book (every row, the strategies'
        declarations, memberships; :meth:`agents.book.TraderBook.state`), the capital rule
        and its ledger (:meth:`market.capital.CapitalLedger.state`), the recorded active sets,
        the market maker, the market's scalars, the generator's ``bit_generator.state`` and
        Mesa's ``random.Random`` state and unique-id counter. The series is not included
        (a streamed run's store holds it; :mod:`market.checkpoint` saves the lookback rows).
        :meth:`from_state` rebuilds the model, equal in everything a user can read.

        Raises
        ------
        ValueError
            For a market that a checkpoint cannot rebuild (:meth:`checkpoint_refusal`).
        ModelStateLost
            After a compiled rule raised in the compiled engine: there is no consistent state
            to save.
        """
        self._check_state()
        reason = self.checkpoint_refusal()
        if reason is not None:
            raise ValueError(f"model: {reason}")
        book_meta, book_arrays = self.trader_book.state()
        ledger_meta, ledger_arrays = self.capital_ledger.state()
        mm = self.market_maker
        d = self.diverged
        bitgen = self.rng.bit_generator
        meta = {
            "steps": int(self.steps),
            "price": self.price, "value": self.value, "ret": self.ret, "eta": self.eta,
            "xi": self.xi, "net_order": self.net_order,
            "active": [int(self.active_value), int(self.active_trend), int(self.active_other)],
            "value_noise": self.value_noise, "divergence_threshold": self.divergence_threshold,
            "market_maker": {"unique_id": int(mm.unique_id), "liquidity": mm.liquidity,
                             "price_noise": mm.price_noise, "inventory": mm.inventory,
                             "net_order": mm.net_order, "last_noise": mm.last_noise},
            "running": bool(self.running),
            "diverged": None if d is None else {
                "step": d.step, "quantity": d.quantity, "value": d.value,
                "threshold": d.threshold},
            "seed": self.seed,
            "bit_generator": type(bitgen).__name__,
            "rng": bitgen.state,
            "random": _random_state(self.random.getstate()),
            "next_id": next_unique_id(self),
            "record_active": self._active_sets is not None,
            "record_volume": self._volume is not None,
            "book": book_meta,
            "capital": ledger_meta,
        }
        arrays = {f"book.{k}": v for k, v in book_arrays.items()}
        arrays.update({f"capital.{k}": v for k, v in ledger_arrays.items()})
        if self._active_sets is not None:
            arrays.update({f"active.{k}": v for k, v in self._active_sets.state().items()})
        if self._volume is not None:
            arrays["volume"] = self._volume[: self.steps].copy()
        return meta, arrays

    def checkpoint_refusal(self) -> str | None:
        """Why :meth:`state` (a checkpoint) cannot capture this market, or None if it can.

        A trader class whose ``order_rule`` is Python and that declares no ``state_fields``
        (``agents.Trader.checkpoint_refusal``), a market-maker subclass, or agent reporters.
        """
        for cls, n in zip(self.trader_book.strategies, self.trader_book.live):
            reason = cls.checkpoint_refusal()
            if reason is not None and n > 0:
                return reason
        if type(self.market_maker) is not MarketMaker:
            return (f"the market maker is a {type(self.market_maker).__name__}: a checkpoint "
                    f"rebuilds a plain MarketMaker only")
        if self.datacollector.agent_reporters:
            return "it collects agent_reporters, which a checkpoint does not keep"
        return None

    @classmethod
    def from_state(cls, meta: dict, arrays: dict) -> FarmerModel:
        """The model of :meth:`state` (with an empty in-memory series), equal to the bit.

        Strategy classes are found by their declarations (``agents.traders.resolve_strategy``:
        imported, or rebuilt when linear).

        Raises
        ------
        ValueError
            For a strategy class that cannot be found, or arrays that do not fit.
        """
        from agents.traders import register_rows, resolve_strategy

        mm_meta = meta["market_maker"]
        bitgen = getattr(np.random, meta["bit_generator"], None)
        if not (isinstance(bitgen, type) and issubclass(bitgen, np.random.BitGenerator)):
            raise ValueError(f"rng: unknown bit generator {meta['bit_generator']!r}")
        classes = [resolve_strategy(decl) for decl in meta["book"]["strategies"]]
        model = cls(
            0, 0, liquidity=mm_meta["liquidity"], value_noise=meta["value_noise"],
            price_noise=mm_meta["price_noise"], rng=np.random.Generator(bitgen()),
            divergence_threshold=meta["divergence_threshold"],
            record_active=meta["record_active"],
        )
        book = TraderBook.from_state(
            model, meta["book"],
            {k[5:]: v for k, v in arrays.items() if k.startswith("book.")}, classes)
        model.trader_book = book
        register_rows(model, [a for a in book.agents if a is not None])
        model.capital_ledger = CapitalLedger.from_state(
            meta["capital"], {k[8:]: v for k, v in arrays.items() if k.startswith("capital.")})
        if meta.get("record_volume"):
            saved = arrays["volume"]
            model._volume = np.zeros(max(1024, 2 * saved.size))
            model._volume[: saved.size] = saved
        if meta["record_active"]:
            model._active_sets = ActiveSets.from_state(
                {k[7:]: v for k, v in arrays.items() if k.startswith("active.")})
        mm = model.market_maker
        mm.unique_id = mm_meta["unique_id"]
        mm.inventory, mm.net_order, mm.last_noise = (
            mm_meta["inventory"], mm_meta["net_order"], mm_meta["last_noise"])
        model.steps = meta["steps"]
        (model.price, model.value, model.ret, model.eta, model.xi, model.net_order) = (
            meta["price"], meta["value"], meta["ret"], meta["eta"], meta["xi"],
            meta["net_order"])
        model.active_value, model.active_trend, model.active_other = meta["active"]
        model.running = meta["running"]
        if meta["diverged"] is not None:
            d = meta["diverged"]
            model.diverged = MarketDivergence(d["step"], d["quantity"], d["value"],
                                              d["threshold"])
        model.seed = meta["seed"]
        model.rng.bit_generator.state = meta["rng"]
        version, internal, gauss = meta["random"]
        model.random.setstate((version, tuple(internal), gauss))
        set_next_unique_id(model, meta["next_id"])
        model._population = None
        model._plan = None
        model._sampling_plan()
        return model

    @classmethod
    def resume(cls, folder, *, accept_code_change: bool = False) -> FarmerModel:
        """The model of a checkpointed run in ``folder``, ready to go on.

        Its generator, traders, capital ledger and series store are as they were at the last
        checkpoint; ``model.run(steps)`` goes on streaming and checkpointing as the run did,
        and ``model.stream`` is the :class:`market.checkpoint.Run` (``model.stream.finish()``
        finalises the store). Raises ``ValueError`` (naming the file) for a missing,
        corrupted or foreign checkpoint, one written by other code (unless
        ``accept_code_change``), or a store that does not match it.
        """
        from .checkpoint import Run

        return Run.open(folder, accept_code_change=accept_code_change).model

    # ------------------------------------------------------------------ output
    def results(self) -> pd.DataFrame:
        """The recorded series as a DataFrame indexed by step (1..n).

        Columns: ``price`` (log price p_n), ``value`` (v_n), ``ret`` (r_n), ``mispricing``
        (m_n), ``net_order``, ``eta`` (eta_n), ``xi`` (xi_n), ``active_value``,
        ``active_trend``, ``active_other``. The initial state (step 0) is p_0 = v_0 = r_0 = 0 and is not a row.
        """
        return self.datacollector.get_model_vars_dataframe()

    @property
    def maker_pnl(self) -> float:
        """The market maker's cumulative P&L in log-return units (:mod:`market.capital`)."""
        return self.capital_ledger.maker_pnl(self.market_maker.inventory, self.price)

    def capital_frame(self) -> pd.DataFrame:
        """Capital by kind at each reinvestment sweep (:mod:`market.capital`, "Recorder").

        Indexed by step; columns ``capital_<kind>`` and ``traders_<kind>`` (traders with
        capital > 0) per kind. Empty under constant capital.
        """
        return self.capital_ledger.frame(self.trader_book.kinds())

    def active_sets(self) -> ActiveSets:
        """Every step's active trader rows (needs ``record_active=True``)."""
        if self._active_sets is None:
            raise ValueError("active_sets: build the model with record_active=True to record them")
        return self._active_sets

    def trader_frame(self, removed: bool = False) -> pd.DataFrame:
        """One row per trader: kind, parameters and state (holdings, cash, activations, ...).

        Indexed by the trader's row in the book (``index``). Built from the book's arrays
        (vectorised). ``removed=True`` also lists the traders that left, with a ``removed``
        column. ``lag`` is 0 for traders without one. Each field declared by a strategy in the
        market (``agents.strategies``: parameters and state, e.g. ``entry``, ``exit``) adds a
        column, NaN for the traders whose class does not declare it.
        """
        book = self.trader_book
        rows = np.arange(book.n) if removed else book.live_rows()
        rec = book.records[rows]
        sid = rec[:, 2].astype(np.int64)
        steps = self.steps
        last = rec[:, 7].astype(np.int64)
        active = (last == steps) & (steps > 0)
        frame = pd.DataFrame({
            "unique_id": book.uid[rows],
            "kind": book.kinds()[sid] if rows.size else np.empty(0, dtype=object),
            "capital": rec[:, 0],
            "activity": book.activity[rows],
            "lag": rec[:, 1].astype(np.int64),
            "holdings": rec[:, 3],
            "cash": rec[:, 4],
            "pnl": book.pnl(self.price, rows),  # also the wealth, in log units
            "activations": rec[:, 6].astype(np.int64),
            "active": active,
            "order": np.where(active, rec[:, 5], 0.0),
        }, index=pd.Index(rows, name="index"))
        # Declared strategies' fields (agents.strategies): NaN for traders without the field.
        lookup = np.full(book.n, -1, dtype=np.int64)
        lookup[rows] = np.arange(rows.size)
        for name in book.field_names():
            values = np.full(rows.size, np.nan)
            have, field = book.field_rows(name)
            keep = lookup[have] >= 0
            values[lookup[have[keep]]] = field[keep]
            frame[name] = values
        if removed:
            frame["removed"] = ~book.alive[rows]
        return frame

    def trader_columns(self, rows, names, as_arrays: bool = False) -> dict:
        """Columns of :meth:`trader_frame` for the given book rows only, as Python lists.

        What vectorised agent reporters read (:data:`market.collector.VECTOR_FIELDS`): the
        same values, and (as lists) the same Python types, as each trader's attribute of that
        name, O(len(rows)) with no DataFrame built. ``as_arrays=True`` gives numpy arrays
        (copies) instead of lists.
        """
        book = self.trader_book
        rows = np.asarray(rows, dtype=np.int64)
        rec = book.records[rows]
        steps = self.steps
        out = {}
        for name in names:
            if name == "unique_id":
                values = book.uid[rows]
            elif name == "kind":
                values = book.kinds()[rec[:, 2].astype(np.int64)]
            elif name == "capital":
                values = rec[:, 0]
            elif name == "activity":
                values = book.activity[rows]
            elif name == "holdings":
                values = rec[:, 3]
            elif name == "cash":
                values = rec[:, 4]
            elif name == "pnl":
                values = book.pnl(self.price, rows)
            elif name == "activations":
                values = rec[:, 6].astype(np.int64)
            elif name in ("active", "order"):
                active = (rec[:, 7] == steps) & (steps > 0)
                values = active if name == "active" else np.where(active, rec[:, 5], 0.0)
            else:
                raise ValueError(f"names: {name!r} is not a column of trader_columns")
            out[name] = np.array(values) if as_arrays else values.tolist()
        return out

    def __repr__(self):
        try:
            population = self.population
            traders = repr(population) if population.is_paper else None
        except ValueError:  # a Python strategy: no population
            traders = None
        if traders is None:  # other strategies than the paper's two: count them by class
            book = self.trader_book
            traders = "traders=[" + ", ".join(
                f"{cls.__name__}={int(n)}" for cls, n in zip(book.strategies, book.live) if n
            ) + f"], liquidity={self.market_maker.liquidity:g}"
        return (
            f"FarmerModel(steps={self.steps}, {traders}, "
            f"value_noise={self.value_noise:g}, price_noise={self.market_maker.price_noise:g})"
        )


def _random_state(state) -> list:
    """``random.Random.getstate()`` as JSON (a list; the internal tuple as a list)."""
    version, internal, gauss = state
    return [version, list(internal), gauss]


def _show_progress(progress, work: float, engine: str) -> bool:
    if progress is None:
        # Roughly: more than a few seconds of work on an interactive terminal.
        per_second = 5e8 if engine == "compiled" else 2e6
        return work > 5 * per_second and sys.stderr.isatty()
    return bool(progress)


def progress_bar(total: int, show: bool, desc: str = "FarmerModel", unit: str = "step",
         leave: bool = True):
    """A tqdm bar, or None when not shown (tqdm is imported only when a bar is wanted)."""
    if not show:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, unit=unit, unit_scale=unit == "step", desc=desc, leave=leave)
