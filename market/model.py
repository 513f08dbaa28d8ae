"""``FarmerModel``: the linear random Farmer market as a Mesa model of explicit agents.

The model implements the trade protocol of Carvalho (2001), section 2.1, exactly as stated in
``docs/model.md``. One step ``n -> n+1``:

1. **Activity.** The :class:`~market.sampler.ActivationSampler` draws the active traders from
   the model's generator (each trader ``i`` independently with probability ``p_i``).
2. **Orders.** Each active trader, and only those, is asked for its order,
   :meth:`agents.Trader.order_rule`, given the state at time ``n`` (inactive traders order 0
   and are not touched).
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
2. ``rng.standard_normal()`` for ``xi`` if ``price_noise > 0``;
3. ``rng.standard_normal()`` for ``eta`` if ``value_noise > 0``.

Nothing else in the model draws random numbers.
"""

from __future__ import annotations

import math
import numbers
import sys

import mesa
import numpy as np
import pandas as pd

from agents import MarketMaker, MarketState, Trader, TrendFollower, ValueInvestor
from agents.market_maker import check_noise

from .collector import ActiveSets, SeriesCollector
from .population import Population, as_generator, build_population
from .sampler import ActivationSampler

__all__ = [
    "FarmerModel", "MarketDivergence", "DEFAULT_DIVERGENCE_THRESHOLD", "ENGINES", "progress_bar",
]

#: The engines :meth:`FarmerModel.run` accepts.
ENGINES = ("auto", "agents", "compiled")

#: ``engine="auto"`` runs the compiled engine from this many steps on.
AUTO_COMPILED_STEPS = 1000

#: A return or log price past this (in absolute value), or not finite, stops the run.
DEFAULT_DIVERGENCE_THRESHOLD = 1e100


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


def _level(log_price: float) -> float:
    """``exp(log_price)``, infinite instead of an error on overflow (as compiled code does)."""
    try:
        return math.exp(log_price)
    except OverflowError:
        return math.inf


def _check_steps(steps) -> int:
    if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 0:
        raise ValueError(f"steps: expected an integer >= 0, got {steps!r}")
    return int(steps)


class FarmerModel(mesa.Model):
    """Farmer's market-maker model with stochastic value investors and trend followers.

    Parameters
    ----------
    value_investors, trend_followers : int
        How many traders of each kind (value investors get indices first).
    capital : float, sequence or mapping
        ``c_i >= 0``; a scalar, one value per trader, or ``{"value": ..., "trend": ...}``.
    activity : float, sequence or mapping
        ``p_i`` in ``[0, 1]``, the probability of being active at each step; same forms.
    lag : int, sequence or tuple
        Trend-follower lags ``theta_i >= 1``: an int, one per trend follower, or a
        ``(min, max)`` range drawn uniformly on the integers from ``rng``.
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

    Attributes
    ----------
    traders : list of agents.Trader
        All traders in index order (value investors first).
    market_maker : agents.MarketMaker
    datacollector : market.collector.SeriesCollector
        A ``mesa.DataCollector``; ``get_model_vars_dataframe()`` equals :meth:`results`.
    seed : int or None
        The seed the generator was made from (None when a Generator was passed in).
    price, value, ret, eta, xi, net_order, active_value, active_trend
        The current state (after the last step); all 0 before the first step.

    Examples
    --------
    >>> from market import FarmerModel
    >>> from agents import TrendFollower
    >>> model = FarmerModel(5000, 5000, capital=0.08, activity=0.01, lag=(1, 100), rng=1)
    >>> model.run(1000, progress=False)
    >>> frame = model.results()          # price, value, ret, mispricing, ...
    >>> slow = model.agents_by_type[TrendFollower].select(lambda a: a.lag > 90)
    """

    def __init__(
        self,
        value_investors: int = 0,
        trend_followers: int = 0,
        *,
        capital=0.1,
        activity=1.0,
        lag=1,
        liquidity: float = 1.0,
        value_noise: float = 0.1,
        price_noise: float = 0.0,
        rng=None,
        divergence_threshold: float = DEFAULT_DIVERGENCE_THRESHOLD,
        record_active: bool = False,
    ):
        if rng is None:
            rng = int(np.random.SeedSequence().entropy)
        self.seed = int(rng) if isinstance(rng, numbers.Integral) else None
        gen = as_generator(rng)
        sigma_eta = check_noise("value_noise", value_noise)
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
        traders = []
        for i in range(population.n_value):
            traders.append(
                ValueInvestor(self, population.capital[i], population.activity[i])
            )
        for i in range(population.n_value, population.n):
            traders.append(
                TrendFollower(
                    self, population.capital[i], population.activity[i], int(population.lag[i])
                )
            )
        for i, trader in enumerate(traders):
            trader.index = i
        self.traders: list[Trader] = traders
        self.n_value = population.n_value
        self._population = population
        self._sampler = ActivationSampler(population.activity)
        self._active_buffer = np.empty(population.n, dtype=np.int64)

        self.price = self.value = self.ret = self.eta = self.xi = self.net_order = 0.0
        self.active_value = self.active_trend = 0
        self.diverged: MarketDivergence | None = None
        self.datacollector = SeriesCollector()
        self._active_sets = ActiveSets() if record_active else None

    # ------------------------------------------------------------------ parameters
    def _parameters_changed(self):
        """Called by a trader whose capital, activity or lag was reassigned."""
        self._population = None
        self._sampler = None

    @property
    def population(self) -> Population:
        """The traders' current parameters as flat arrays (rebuilt after any change)."""
        if self._population is None:
            traders = self.traders
            n_value = self.n_value
            self._population = Population(
                n_value,
                len(traders) - n_value,
                np.array([t.capital for t in traders], dtype=np.float64),
                np.array([t.activity for t in traders], dtype=np.float64),
                np.array([getattr(t, "lag", 0) if i >= n_value else 0
                          for i, t in enumerate(traders)], dtype=np.int64),
                self.market_maker.liquidity,
            )
        return self._population

    @property
    def sampler(self) -> ActivationSampler:
        if self._sampler is None:
            self._sampler = ActivationSampler(self.population.activity)
        return self._sampler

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
        return MarketState(
            self.steps, self.price, self.value, self.ret, self.eta,
            self.datacollector.array("ret"),
        )

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """Advance the market by one step (the protocol of the module docstring)."""
        self._check_alive()
        self.datacollector.reserve(1)
        self._step()

    def _check_alive(self):
        if self.diverged is not None:
            raise MarketDivergence(
                self.diverged.step, self.diverged.quantity, self.diverged.value,
                self.diverged.threshold,
            )

    def _step(self) -> None:
        rng = self.rng
        n = self.steps
        state = self.market_state()
        buf = self._active_buffer
        k = self.sampler.draw(rng, buf)
        active = buf[:k].tolist()
        traders = self.traders
        orders = [traders[i].order_rule(state) for i in active]

        mm = self.market_maker
        net = mm.net(orders)
        r = mm.impact(net, rng)
        eta = self.value_noise * rng.standard_normal() if self.value_noise > 0 else 0.0
        price = self.price + r
        self.value += eta
        level = _level(price)
        step = n + 1
        for i, omega in zip(active, orders):
            traders[i].fill(omega, level, step)

        n_value = self.n_value
        active_value = sum(1 for i in active if i < n_value)
        self.price, self.ret, self.eta, self.xi = price, r, eta, mm.last_noise
        self.net_order = net
        self.active_value, self.active_trend = active_value, k - active_value
        self.steps = step
        self.datacollector.collect(self)
        if self._active_sets is not None:
            self._active_sets.append(buf[:k])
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
            Number of steps (>= 0).
        progress : bool, optional
            Show a tqdm progress bar. ``None`` (default) shows one only for long runs on an
            interactive terminal.
        engine : {"auto", "agents", "compiled"}
            ``"agents"`` asks every active trader's :meth:`~agents.Trader.order_rule` (the
            reference; any Trader subclass works). ``"compiled"`` runs the same protocol in
            numba on arrays read from the agents at the start of the run, and writes every
            trader's state back at the end; for the same seed it gives identical series and
            leaves the generator in the same state. ``"auto"`` picks ``"compiled"`` for runs of
            at least :data:`AUTO_COMPILED_STEPS` steps when every trader is a plain
            :class:`~agents.ValueInvestor` or :class:`~agents.TrendFollower`.

        Raises
        ------
        MarketDivergence
            If the market explodes; the series up to and including that step are kept.
        """
        steps = _check_steps(steps)
        if engine not in ENGINES:
            raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
        self._check_alive()
        if engine == "auto":
            engine = (
                "compiled"
                if steps >= AUTO_COMPILED_STEPS and self._compiled_unsupported() is None
                else "agents"
            )
        elif engine == "compiled":
            reason = self._compiled_unsupported()
            if reason is not None:
                raise ValueError(f"engine: 'compiled' cannot run this model: {reason}")
        self.datacollector.reserve(steps)
        expected_active = float(self.population.activity.sum())
        if self._active_sets is not None:
            self._active_sets.reserve(steps, expected_active)
        show = _show_progress(progress, steps * max(1.0, expected_active), engine)
        bar = progress_bar(steps, show)
        try:
            if engine == "compiled":
                self._run_compiled(steps, bar)
            else:
                self._run_agents(steps, bar)
        finally:
            if bar is not None:
                bar.close()

    def _run_agents(self, steps: int, bar) -> None:
        chunk = max(1, steps // 200)
        done = 0
        while done < steps:
            todo = min(chunk, steps - done)
            for _ in range(todo):
                self._step()
            done += todo
            if bar is not None:
                bar.update(todo)

    def _compiled_unsupported(self) -> str | None:
        """Why the compiled engine cannot run this model, or None."""
        for trader in self.traders:
            if type(trader) not in (ValueInvestor, TrendFollower):
                return (
                    f"trader {trader.index} is a {type(trader).__name__}; the compiled engine "
                    f"knows only ValueInvestor and TrendFollower (use engine='agents')"
                )
        if type(self.market_maker) is not MarketMaker:
            return "the market maker is a subclass; use engine='agents'"
        return None

    def _run_compiled(self, steps: int, bar) -> None:
        from . import kernels

        pop = self.population
        sampler = self.sampler
        traders = self.traders
        mm = self.market_maker
        n_traders = len(traders)
        book = np.array(
            [(t.holdings, t.cash, t.last_order, t.activations, t.last_active_step)
             for t in traders],
            dtype=np.float64,
        ).reshape(n_traders, 5)
        start_step = self.steps
        state = np.array(
            [self.price, self.value, self.ret, self.eta, self.xi, self.net_order, mm.inventory]
        )
        orders = np.empty(n_traders, dtype=np.float64)
        col = self.datacollector.array
        rec = self._active_sets
        chunk = steps if bar is None else max(1, steps // 100)
        done = 0
        status = kernels.DONE
        try:
            while done < steps:
                todo = min(chunk, steps - done)
                if rec is not None:
                    rec.reserve(todo, float(pop.activity.sum()), slack=n_traders)
                status, did, used = kernels.run_market(
                    self.rng,
                    sampler.members, sampler.bin_ptr, sampler.bin_rate, sampler.accept,
                    pop.n_value, pop.capital, pop.lag, mm.liquidity,
                    mm.price_noise, self.value_noise, self.divergence_threshold,
                    state, self.steps, todo,
                    col("price"), col("value"), col("ret"), col("mispricing"),
                    col("net_order"), col("eta"), col("xi"),
                    col("active_value"), col("active_trend"),
                    book,
                    rec is not None,
                    rec.ptr if rec is not None else np.zeros(1, dtype=np.int64),
                    rec.indices if rec is not None else np.zeros(0, dtype=np.int64),
                    rec.used if rec is not None else 0,
                    self._active_buffer, orders,
                )
                self.steps += did
                self.datacollector.advance(did)
                if rec is not None:
                    rec.advance(did, used)
                done += did
                if bar is not None:
                    bar.update(did)
                if status == kernels.NEED_SPACE:
                    rec.reserve(1, 0.0, slack=2 * rec.indices.size)  # the kernel wants room for N
                    continue
                if status != kernels.DONE:
                    break
        finally:
            (self.price, self.value, self.ret, self.eta, self.xi, self.net_order,
             mm.inventory) = (float(x) for x in state)
            mm.net_order, mm.last_noise = self.net_order, self.xi
            n = len(self.datacollector)
            if n:
                self.active_value = int(col("active_value")[n - 1])
                self.active_trend = int(col("active_trend")[n - 1])
            # Write back only the traders this run touched: O(active), not O(N).
            for i in np.flatnonzero(book[:, 4] > start_step).tolist():
                t = traders[i]
                holding, cash, last_order, activations, last_step = book[i].tolist()
                t.holdings, t.cash, t.last_order = holding, cash, last_order
                t.activations, t.last_active_step = int(activations), int(last_step)
        if status in (kernels.DIVERGED_RET, kernels.DIVERGED_PRICE):
            quantity = "ret" if status == kernels.DIVERGED_RET else "price"
            self._check_divergence(self.steps, self.ret, self.price)
            raise AssertionError(f"compiled engine flagged {quantity} but the check passed")

    # ------------------------------------------------------------------ output
    def results(self) -> pd.DataFrame:
        """The recorded series as a DataFrame indexed by step (1..n).

        Columns: ``price`` (log price p_n), ``value`` (v_n), ``ret`` (r_n), ``mispricing``
        (m_n), ``net_order``, ``eta`` (eta_n), ``xi`` (xi_n), ``active_value``,
        ``active_trend``. The initial state (step 0) is p_0 = v_0 = r_0 = 0 and is not a row.
        """
        return self.datacollector.get_model_vars_dataframe()

    def active_sets(self) -> ActiveSets:
        """Every step's active trader indices (needs ``record_active=True``)."""
        if self._active_sets is None:
            raise ValueError("active_sets: build the model with record_active=True to record them")
        return self._active_sets

    def trader_frame(self) -> pd.DataFrame:
        """One row per trader: kind, parameters and state (holdings, cash, activations, ...)."""
        rows = {
            "unique_id": [t.unique_id for t in self.traders],
            "kind": [t.kind for t in self.traders],
            "capital": [t.capital for t in self.traders],
            "activity": [t.activity for t in self.traders],
            "lag": [getattr(t, "lag", 0) for t in self.traders],
            "holdings": [t.holdings for t in self.traders],
            "cash": [t.cash for t in self.traders],
            "activations": [t.activations for t in self.traders],
            "active": [t.active for t in self.traders],
            "order": [t.order for t in self.traders],
        }
        frame = pd.DataFrame(rows)
        frame.index.name = "index"
        return frame

    def __repr__(self):
        return (
            f"FarmerModel(steps={self.steps}, {self.population!r}, "
            f"value_noise={self.value_noise:g}, price_noise={self.market_maker.price_noise:g})"
        )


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
