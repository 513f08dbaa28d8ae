"""The check of a scenario's sizes, in a module that imports nothing heavy: the command line
checks ``paper``'s sizes with it before it starts a cluster (:mod:`scenarios.cli`)."""

from __future__ import annotations


def check_sizes(steps=None, seeds=None, *, min_steps: int = 1) -> None:
    """``steps >= min_steps`` and ``seeds >= 1``, or a ValueError naming the flag."""
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int)
                              or steps < min_steps):
        raise ValueError(f"steps: expected an integer >= {min_steps}, got {steps!r}")
    if seeds is not None and (isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1):
        raise ValueError(f"seeds: expected an integer >= 1, got {seeds!r}")
