"""What every estimator of :mod:`analysis` shares: input checks, the generator, a fit, JSON.

Kept here, public, so that no module reaches into another's private names:

- :func:`as_generator`: the one way an ``rng`` argument becomes a ``numpy.random.Generator``
  (an int seed or a Generator, nothing else); the model uses the same function.
- :func:`real_series`: a finite, real, 1-D float64 array, or a ``ValueError`` naming the argument.
- :func:`ols_line`: least squares of ``y`` on ``x`` with the textbook standard errors.
- :func:`jsonable`: numpy scalars and arrays to plain Python, NaN and inf to None.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from pathlib import Path

import numpy as np

__all__ = ["as_generator", "check_integer", "integer_array", "real_array", "real_series",
           "power_of_two_scale", "ols_line", "jsonable"]


_INT64_MAX = 2**63 - 1


def as_generator(rng, name: str = "rng") -> np.random.Generator:
    """Return ``rng`` as a ``numpy.random.Generator``: an int seed >= 0 or a Generator."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, numbers.Integral) and not isinstance(rng, (bool, np.bool_)):
        if rng < 0:
            raise ValueError(f"{name}: seed must be a non-negative integer, got {rng!r}")
        return np.random.default_rng(int(rng))
    raise ValueError(
        f"{name}: expected an int seed or a numpy.random.Generator, got {rng!r} "
        f"({type(rng).__name__})"
    )


def check_integer(name: str, value, lo: int, hi: int | None = None) -> int:
    """``value`` as an int in ``[lo, hi]`` (``hi`` None: no upper bound), or a ValueError."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name}: expected an integer {bound}, got {value!r}")
    return int(value)


def integer_array(name: str, values, lo: int, hi: int | None = None, *,
                  integral_floats: bool = False) -> np.ndarray:
    """A non-empty 1-D array of integers in ``[lo, hi]`` as int64, or a ValueError naming it.

    Booleans are refused (``True`` is not a lag), and so are floats unless ``integral_floats``
    (then only integral, finite ones). Values are compared exactly, before any conversion, so
    an out-of-range value (``2**64 - 1``, ``10**30``) is quoted as given instead of wrapping.
    """
    items = values.tolist() if isinstance(values, np.ndarray) else values
    if isinstance(items, (str, bytes)) or not isinstance(items, (list, tuple)):
        items = [items]
    if len(items) == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D sequence of integers, got {values!r}")
    out = []
    for v in items:
        if isinstance(v, (bool, np.bool_)):
            raise ValueError(f"{name}: expected integers, got {v!r} in {values!r}")
        if integral_floats and isinstance(v, (float, np.floating)) and math.isfinite(v) \
                and float(v).is_integer():
            v = int(v)
        if not isinstance(v, numbers.Integral):
            raise ValueError(f"{name}: expected integers, got {v!r} in {values!r}")
        if v < lo or (hi is not None and v > hi):
            bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
            raise ValueError(f"{name}: every value must be an integer {bound}, got {v!r}")
        if v > _INT64_MAX:
            raise ValueError(f"{name}: every value must be an integer below 2**63, got {v!r}")
        out.append(int(v))
    return np.array(out, dtype=np.int64)


def power_of_two_scale(x: np.ndarray, limit: float = 2.0**400) -> int:
    """``e`` such that ``x / 2**e`` has a largest magnitude in ``[0.5, 1)``, or 0 if none needed.

    0 when ``max |x|`` lies in ``[1 / limit, limit]``, so ordinary series are left as they are;
    beyond, dividing by ``2**e`` (exact in binary floating point) keeps squares and sums of
    squares of a scale-free statistic inside float64.
    """
    top = float(np.max(np.abs(x))) if x.size else 0.0
    if top == 0.0 or 1.0 / limit <= top <= limit:
        return 0
    return math.frexp(top)[1]


def real_array(x, name: str = "x") -> np.ndarray:
    """``x`` as a float64 array of any shape, refusing what is not real numbers.

    Complex input would lose its imaginary part and booleans are not a series of numbers;
    strings (which numpy would parse) and other objects are refused too. Checked on the dtype
    numpy infers for ``x``, so a list is judged like the array it makes.
    """
    probe = x if isinstance(x, np.ndarray) else None
    if probe is None:
        try:
            probe = np.asarray(x)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}: expected an array of real numbers ({exc})") from None
    kind = probe.dtype.kind
    if kind == "c":
        raise ValueError(f"{name}: expected real numbers, got a complex array")
    if kind == "b":
        raise ValueError(f"{name}: expected real numbers, got a boolean array")
    if kind == "O":
        for v in probe.ravel().tolist():
            if isinstance(v, (bool, np.bool_, complex)) or not isinstance(v, numbers.Real):
                raise ValueError(f"{name}: expected real numbers, got {v!r}")
    elif kind not in "iuf":
        raise ValueError(f"{name}: expected real numbers, got an array of dtype {probe.dtype}")
    try:
        return np.asarray(probe, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name}: expected an array of real numbers ({exc})") from None


def real_series(x, name: str = "x", min_size: int = 2) -> np.ndarray:
    """Return ``x`` as a finite 1-D float64 array of at least ``min_size`` real numbers.

    Complex and boolean input is refused rather than silently converted (a complex array
    would lose its imaginary part, a boolean one is not a series of numbers); see
    :func:`real_array`.
    """
    arr = real_array(x, name)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name}: the series is empty")
    if arr.size < min_size:
        raise ValueError(f"{name}: need at least {min_size} points, got {arr.size}")
    finite = np.isfinite(arr)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise ValueError(f"{name}: contains NaN or inf (first at index {bad}: {arr[bad]!r})")
    return arr


def ols_line(x: np.ndarray, y: np.ndarray):
    """Least squares ``y = intercept + slope x``.

    Returns ``(slope, intercept, se_slope, se_intercept, r_squared, ssr)``; the standard errors
    assume independent, homoscedastic residuals (NaN with fewer than three points).
    """
    m = x.size
    xm, ym = x.mean(), y.mean()
    dx, dy = x - xm, y - ym
    sxx = float(dx @ dx)
    slope = float(dx @ dy) / sxx
    intercept = ym - slope * xm
    resid = dy - slope * dx
    ssr = float(resid @ resid)
    sst = float(dy @ dy)
    s2 = ssr / (m - 2) if m > 2 else math.nan
    se_slope = math.sqrt(s2 / sxx)
    se_intercept = math.sqrt(s2 * (1.0 / m + xm * xm / sxx))
    r2 = 1.0 - ssr / sst if sst > 0 else math.nan
    return slope, float(intercept), se_slope, se_intercept, r2, ssr


def jsonable(value):
    """Plain-JSON version of ``value``, recursively.

    Numpy scalars and arrays become Python numbers and lists, NaN and inf become None, paths
    become strings, dataclasses and objects with ``to_dict()`` become their dicts.
    """
    if hasattr(value, "to_dict") and callable(value.to_dict) and not isinstance(value, type):
        return jsonable(value.to_dict())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (numbers.Integral, np.integer)):
        return int(value)
    if isinstance(value, (numbers.Real, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "to_dict"):  # pandas objects
        return jsonable(value.to_dict())
    return value
