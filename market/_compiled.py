"""Compiled (numba) twins of the market's hot loops.

Each function here restates, for speed, a rule whose reference lives in plain Python:
:func:`sample_active` is :meth:`market.sampler.ActivationSampler.draw`. The tests hold each
pair equal to the bit. Compiled with ``cache=True`` (a second process reuses the machine
code) and without ``fastmath``, so floating-point operations happen in the order written.
"""

from __future__ import annotations

import math

import numba as nb

ALWAYS = -1.0  # market.sampler.ALWAYS


@nb.njit(cache=True)
def sample_active(rng, members, bin_ptr, bin_rate, accept, out):
    """Compiled :meth:`ActivationSampler.draw`: same draws, same order, same result."""
    k = 0
    for b in range(bin_rate.size):
        lo = bin_ptr[b]
        hi = bin_ptr[b + 1]
        c = bin_rate[b]
        if c == ALWAYS:
            for j in range(lo, hi):
                out[k] = members[j]
                k += 1
            continue
        pos = lo - 1
        while True:
            skip = rng.standard_exponential() * c
            if skip >= hi - 1 - pos:
                break
            pos += 1 + int(skip)
            a = accept[pos]
            if a < 1.0:
                if not rng.random() < a:
                    continue
            out[k] = members[pos]
            k += 1
    return k


# Status codes returned by run_market.
DONE = 0
DIVERGED_RET = 1
DIVERGED_PRICE = 2
NEED_SPACE = 3


@nb.njit(cache=True)
def run_market(
    rng,
    members, bin_ptr, bin_rate, accept,
    n_value, capital, lag, liquidity, price_noise, value_noise, threshold,
    state,
    start, steps,
    price_s, value_s, ret_s, mis_s, net_s, eta_s, xi_s, nvi_s, ntf_s,
    book,
    record, rec_ptr, rec_idx, rec_used,
    active, orders,
):
    """Compiled twin of ``FarmerModel._step`` repeated ``steps`` times.

    Restates, operation for operation, ``ValueInvestor.order_rule``,
    ``TrendFollower.order_rule``, ``MarketMaker.net``/``impact`` and ``Trader.fill``; the
    random draws are those of the module docstring of ``market.model``, in that order.

    ``book`` is the traders' ledger, one row per trader so that a fill touches one cache
    line: holdings, cash, last order, activations and last active step (the two counts are
    stored as float64, exact below 2**53).
    ``state`` holds ``[price, value, ret, eta, xi, net_order, inventory]`` and is updated in
    place. Series rows ``start .. start + steps - 1`` (0-based; row j is step j + 1) are written.
    Returns ``(status, steps_done, rec_used)``; on a divergence the offending step is done and
    recorded, then the run stops.
    """
    price = state[0]
    value = state[1]
    r = state[2]
    eta = state[3]
    xi = state[4]
    net = state[5]
    inventory = state[6]
    n_traders = capital.size
    status = DONE
    done = 0
    for s in range(steps):
        if record and rec_used + n_traders > rec_idx.size:
            status = NEED_SPACE
            break
        n = start + s  # steps done before this one
        k = sample_active(rng, members, bin_ptr, bin_rate, accept, active)
        for j in range(k):
            i = active[j]
            if i < n_value:
                orders[j] = -capital[i] * (r - eta)
            else:
                back = n - lag[i]
                past = ret_s[back - 1] if back >= 1 else 0.0
                orders[j] = capital[i] * (r - past)
        net = 0.0
        for j in range(k):
            net += orders[j]
        if price_noise > 0:
            xi = price_noise * rng.standard_normal()
        else:
            xi = 0.0
        inventory -= net
        r = net / liquidity + xi
        if value_noise > 0:
            eta = value_noise * rng.standard_normal()
        else:
            eta = 0.0
        price = price + r
        value = value + eta
        level = math.exp(price)
        step = n + 1
        n_vi = 0
        for j in range(k):
            i = active[j]
            omega = orders[j]
            book[i, 0] += omega
            book[i, 1] -= omega * level
            book[i, 2] = omega
            book[i, 3] += 1.0
            book[i, 4] = step
            if i < n_value:
                n_vi += 1
        price_s[n] = price
        value_s[n] = value
        ret_s[n] = r
        mis_s[n] = price - value
        net_s[n] = net
        eta_s[n] = eta
        xi_s[n] = xi
        nvi_s[n] = n_vi
        ntf_s[n] = k - n_vi
        if record:
            for j in range(k):
                rec_idx[rec_used + j] = active[j]
            rec_used += k
            rec_ptr[n + 1] = rec_used
        done += 1
        if not abs(r) <= threshold:
            status = DIVERGED_RET
            break
        if not abs(price) <= threshold:
            status = DIVERGED_PRICE
            break
    state[0] = price
    state[1] = value
    state[2] = r
    state[3] = eta
    state[4] = xi
    state[5] = net
    state[6] = inventory
    return status, done, rec_used
