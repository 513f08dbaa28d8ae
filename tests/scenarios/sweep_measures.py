"""Measures of a user's own, for the sweep tests (workers import them by name)."""

import time


def slow_mean(run, rng, seconds=0.0):
    """The mean return, after sleeping (to keep a cell in flight long enough to kill it)."""
    time.sleep(seconds)
    return {"mean_return": float(run["ret"].mean()), "draw": float(rng.random())}


def broken(run, rng):
    raise RuntimeError("this measure always fails")
