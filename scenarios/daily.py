"""Daily returns of a simulated market, for comparison with a real index.

A model step is not a day. :func:`simulate_daily` runs a named model for
``burn_in + days`` days of ``steps_per_day`` steps each and returns the daily log returns,
each the sum of the ``steps_per_day`` step returns of its day (log returns add), the first
``burn_in`` days dropped (the market starts at ``p = v = 0`` with no history for its trend
followers' lags).

Models are named, so that a calibration or a comparison says which market it ran
(:data:`MODELS`):

- ``"farmer"``, the linear random Farmer model (:class:`market.FarmerModel`). A parameter may
  be addressed per trader kind with a dot, ``"capital.value"`` or ``"activity.trend"`` (the
  mapping form of those FarmerModel keywords).
- ``"farmer-joshi"``, the threshold market of Farmer and Joshi (2002)
  (:func:`scenarios.farmer_joshi.build_market`), its parameters those of
  :data:`scenarios.farmer_joshi.TABLE_1`, which supplies every one not given. A range
  parameter (``entry``, ``exit``, ``offset``, ``lag``) is a ``[low, high]`` pair (or
  ``"MIN:MAX"`` for the lag), or one end of it addressed as ``"entry.min"`` /
  ``"entry.max"``; a range whose ``min`` exceeds its ``max`` is refused. The counts and the
  lag ends are integers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MODELS", "simulate_daily", "model_keywords", "check_model", "integer_parameters"]

#: Model name -> the keywords it accepts (``per_kind`` ones also as ``name.kind``, ``ranges``
#: also as ``name.min`` / ``name.max``) and which of them are integers.
MODELS = {
    "farmer": {
        "keywords": ("value_investors", "trend_followers", "capital", "activity", "lag",
                     "liquidity", "value_noise", "price_noise"),
        "per_kind": ("capital", "activity"),
        "ranges": (),
        "integers": ("value_investors", "trend_followers"),
        "description": "linear random Farmer model (market.FarmerModel, Carvalho 2001)",
    },
    "farmer-joshi": {
        # The keys of scenarios.farmer_joshi.TABLE_1 (a test checks they are the same).
        "keywords": ("value_investors", "trend_followers", "entry", "exit", "offset", "lag",
                     "scale", "liquidity", "price_noise", "value_noise", "activity"),
        "per_kind": (),
        "ranges": ("entry", "exit", "offset", "lag"),
        "integers": ("value_investors", "trend_followers", "lag.min", "lag.max"),
        "description": "threshold market of Farmer and Joshi 2002 "
                       "(scenarios.farmer_joshi.build_market, defaults TABLE_1)",
    },
}

ENDS = ("min", "max")

KINDS = ("value", "trend")


def check_model(model: str) -> dict:
    """The entry of :data:`MODELS` for ``model``, or a ValueError naming the known ones."""
    if model not in MODELS:
        raise ValueError(f"model: unknown model {model!r}; known: {sorted(MODELS)}")
    return MODELS[model]


def integer_parameters(model: str) -> tuple:
    """The parameters of ``model`` (flat names, as a calibration addresses them) that take
    integer values only."""
    return check_model(model)["integers"]


def model_keywords(model: str, params: dict) -> dict:
    """The model's keywords from a flat parameter mapping.

    ``"farmer"``: FarmerModel keywords (``"capital.value"`` -> a per-kind mapping; a lag
    ``"MIN:MAX"`` string -> a range). ``"farmer-joshi"``: every key of
    :data:`scenarios.farmer_joshi.TABLE_1`, those not in ``params`` from the table
    (``"entry.max"`` replaces that end of the table's range).
    """
    if check_model(model)["ranges"]:
        return _farmer_joshi_keywords(model, params)
    from .sweep import as_lag

    entry = check_model(model)
    out: dict = {}
    for name, value in params.items():
        key, kind = _split(model, name)
        if kind:
            if key not in entry["per_kind"] or kind not in KINDS:
                raise ValueError(f"parameters: {name!r}: only {list(entry['per_kind'])} take a "
                                 f"kind, one of {list(KINDS)}")
            current = out.get(key)
            if current is not None and not isinstance(current, dict):
                current = {k: current for k in KINDS}
            out[key] = {**(current or {}), kind: value}
        elif isinstance(out.get(key), dict):
            out[key] = {**{k: value for k in KINDS}, **out[key]}
        else:
            out[key] = as_lag(value) if key == "lag" else value
    for key in entry["per_kind"]:
        if isinstance(out.get(key), dict):
            missing = [k for k in KINDS if k not in out[key]]
            if missing:
                raise ValueError(f"parameters: {key}.{missing[0]} is not given (a per-kind "
                                 f"{key} needs both {list(KINDS)})")
    return out


def _split(model: str, name: str) -> tuple[str, str]:
    """``("capital", "value")`` for ``"capital.value"``; a name that is not one of the
    model's keywords is refused."""
    key, _, suffix = name.partition(".")
    known = check_model(model)["keywords"]
    if key not in known:
        raise ValueError(f"parameters: {name!r} is not a parameter of model {model!r}; "
                         f"known: {list(known)}")
    return key, suffix


def _farmer_joshi_keywords(model: str, params: dict) -> dict:
    from .farmer_joshi import TABLE_1
    from .sweep import as_lag

    entry = check_model(model)
    out = dict(TABLE_1)
    ends: dict = {}
    for name, value in params.items():
        key, end = _split(model, name)
        if end:
            if key not in entry["ranges"] or end not in ENDS:
                raise ValueError(f"parameters: {name!r}: only the ranges "
                                 f"{list(entry['ranges'])} take an end, one of {list(ENDS)}")
            ends.setdefault(key, {})[end] = value
        else:
            value = as_lag(value) if key == "lag" else value
            out[key] = tuple(value) if key in entry["ranges"] and isinstance(value, list) \
                else value
    for key, given in ends.items():
        if key in params:
            raise ValueError(f"parameters: {key} is given whole and by its ends; give one")
        current = out[key]
        lo, hi = (current, current) if not isinstance(current, tuple) else current
        out[key] = (given.get("min", lo), given.get("max", hi))
    for name in dict.fromkeys(k.partition(".")[0] for k in entry["integers"]):
        out[name] = _integers(name, out[name])
    for key in entry["ranges"]:
        value = out[key]
        parts = value if isinstance(value, tuple) else (value,)
        if not all(_finite(v) for v in parts) or (
                isinstance(value, tuple) and (len(value) != 2 or not value[0] <= value[1])):
            raise ValueError(f"parameters: {key}: expected a number or a range [min, max] with "
                             f"min <= max, got {value!r}")
    # Every trader needs exit < entry (agents.strategies refuses one that does not): refused
    # here for the ranges, before any trader is drawn.
    if _hi(out["exit"]) >= _lo(out["entry"]):
        raise ValueError(f"parameters: exit: expected every exit threshold below every entry "
                         f"threshold, got exit {out['exit']!r}, entry {out['entry']!r}")
    return out


def _finite(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) \
        and bool(np.isfinite(v))


def _lo(value):
    return min(value) if isinstance(value, tuple) else value


def _hi(value):
    return max(value) if isinstance(value, tuple) else value


def _integers(name: str, value):
    parts = value if isinstance(value, tuple) else (value,)
    if not all((isinstance(v, (int, np.integer)) and not isinstance(v, bool))
               or (isinstance(v, float) and v.is_integer()) for v in parts):
        raise ValueError(f"parameters: {name}: expected integers, got {value!r}")
    ints = tuple(int(v) for v in parts)
    return ints if isinstance(value, tuple) else ints[0]


def simulate_daily(model: str, params: dict, days: int, steps_per_day: int, rng,
                   burn_in: int = 100, engine: str = "auto") -> np.ndarray:
    """Daily log returns of ``days`` days of a simulated market (see the module docstring).

    Parameters
    ----------
    model : str
        A name of :data:`MODELS`.
    params : dict
        Its parameters (flat; ``"capital.value"`` allowed).
    days, steps_per_day, burn_in : int
    rng : int or numpy.random.Generator
        The model's generator.

    Returns
    -------
    ndarray of shape (days,)

    Raises
    ------
    market.MarketDivergence
        When the market explodes (the caller decides what a diverged run is worth).
    ValueError
        Bad parameters.
    """
    for name, value, lo in (("days", days, 1), ("steps_per_day", steps_per_day, 1),
                            ("burn_in", burn_in, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
            raise ValueError(f"{name}: expected an integer >= {lo}, got {value!r}")
    kwargs = model_keywords(model, params)
    if model == "farmer-joshi":
        from .farmer_joshi import build_market

        market = build_market(kwargs, rng, record_volume=False)
    else:
        from market import FarmerModel

        market = FarmerModel(**kwargs, rng=rng)
    market.run(int((burn_in + days) * steps_per_day), progress=False, engine=engine)
    r = np.asarray(market.results()["ret"], dtype=np.float64)[burn_in * steps_per_day:]
    return r.reshape(days, steps_per_day).sum(axis=1)
