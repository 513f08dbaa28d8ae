"""Compiled (numba) twins of the market's hot loops.

Each function here restates, for speed, a rule whose reference lives in plain Python:
:func:`sample_active` is :meth:`market.sampler.ActivationSampler.draw`. The tests hold each
pair equal to the bit. Compiled with ``cache=True`` (a second process reuses the machine
code) and without ``fastmath``, so floating-point operations happen in the order written.
"""

from __future__ import annotations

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
            skip = rng.standard_exponential() / c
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
