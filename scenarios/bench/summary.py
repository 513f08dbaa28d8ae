"""The one table of ``python run.py bench``: every headline figure, a median with its spread.

Each benchmark module keeps the per-repeat values of what it times and reports, beside the
median under its historical key (``us_per_step``, ``overhead``, ...), the smallest and the
largest repeat under ``<key>_min`` and ``<key>_max``. The spread is the full range over the
repeats, min to max, not an interquartile range: with the three repeats a run makes, the
quartiles would be interpolated between the same three numbers.

A ratio of two quantities timed in separate runs (a speed-up, one engine against another) has
the ratio of the medians as its median and, as its spread, the range of the ratio over every
pairing of the two sets of repeats: ``min(a) / max(b)`` to ``max(a) / min(b)``. A quantity
timed in pairs (a sweep and its loop, alternated) has the median and range of the per-pair
values.

:func:`summary_rows` collects the headline figures of a :func:`scenarios.bench.run_all` result
into rows; :func:`text_table` and :func:`markdown_table` render the same rows, so the README
can quote the Markdown of one run verbatim.
"""

from __future__ import annotations

import math
import statistics

__all__ = ["spread", "ratio_spread", "add_spread", "summary_rows", "text_table",
           "markdown_table"]

#: Keys of a summary row, in the order the tables show them.
COLUMNS = ("what", "config", "median", "min", "max", "unit", "n", "target")


def spread(values) -> tuple[float, float, float]:
    """Median, minimum and maximum of ``values`` (at least one number)."""
    values = [float(v) for v in values]
    if not values:
        raise ValueError("values: expected at least one number, got none")
    return statistics.median(values), min(values), max(values)


def ratio_spread(num, den) -> tuple[float, float, float]:
    """Median and range of ``num / den`` for two independently timed sets of repeats.

    The median is ``median(num) / median(den)``; the range covers every pairing,
    ``min(num) / max(den)`` to ``max(num) / min(den)`` (all values positive).
    """
    num, den = [float(v) for v in num], [float(v) for v in den]
    if not num or not den or min(num) <= 0 or min(den) <= 0:
        raise ValueError(f"num, den: expected positive numbers, got {num!r} and {den!r}")
    return (statistics.median(num) / statistics.median(den), min(num) / max(den),
            max(num) / min(den))


def add_spread(row: dict, key: str, values, scale: float = 1.0) -> dict:
    """Store the median of ``values * scale`` under ``key``, its range under ``key_min/_max``.

    The per-repeat values (scaled) go under ``key_all``. Returns ``row``.
    """
    scaled = [float(v) * scale for v in values]
    row[key], row[f"{key}_min"], row[f"{key}_max"] = spread(scaled)
    row[f"{key}_all"] = scaled
    return row


def _row(what, config, values, unit, n, target=None, at_least=False) -> dict:
    median, low, high = values
    return {"what": what, "config": config, "median": float(median), "min": float(low),
            "max": float(high), "unit": unit, "n": int(n),
            "target": None if target is None else (">= " if at_least else "<= ") + f"{target:g}"}


def _from(row: dict, key: str, scale: float = 1.0) -> tuple[float, float, float]:
    """(median, min, max) of ``row[key]``; a figure measured once has min = max = median."""
    median = row[key] * scale
    return median, row.get(f"{key}_min", row[key]) * scale, row.get(f"{key}_max", row[key]) * scale


#: Engines in the order the table shows them at each size: the baseline first.
_ENGINES = ("plain_mesa", "python", "agents", "compiled", "floor", "floor_fill")


def _engine_rows(result: dict) -> list[dict]:
    targets = result.get("targets", {})
    at_size = {10_000: targets.get("compiled_us_per_step_at_1e4"),
               1_000_000: targets.get("compiled_us_per_step_at_1e6")}
    order = {impl: i for i, impl in enumerate(_ENGINES)}
    rows = []
    for r in sorted(result["rows"], key=lambda r: (r["traders"], order.get(r["impl"], 99))):
        target = at_size.get(r["traders"]) if r["impl"] == "compiled" else None
        rows.append(_row(f"engine step, {r['impl']} (wall)",
                         f"N={r['traders']:,}, {r['steps_per_repeat']:,} steps",
                         _from(r, "us_per_step"), "us/step", r["repeats"], target))
    for s in result.get("speedups", []):
        if s["impl"] == "compiled" and s["traders"] == 10_000:
            target = targets.get("compiled_speedup_vs_plain_mesa_at_1e4")
        elif s["impl"] == "agents":
            target = targets.get("agents_speedup_vs_plain_mesa")
        else:
            target = None
        rows.append(_row(f"engine speed-up, {s['impl']} over plain_mesa",
                         f"N={s['traders']:,}", _from(s, "speedup_vs_plain_mesa"), "x",
                         s.get("repeats", 1), target, at_least=True))
    for f in result.get("floor_ratios", []):
        rows.append(_row("engine step, compiled over the floor kernel", f"N={f['traders']:,}",
                         _from(f, "compiled_over_floor"), "x", f.get("repeats", 1)))
    for f in result.get("floor_fill_ratios", []):
        rows.append(_row("engine step, compiled over the floor kernel with the fills",
                         f"N={f['traders']:,}", _from(f, "compiled_over_floor_fill"), "x",
                         f.get("repeats", 1)))
    c = result.get("compile")
    if c:
        rows.append(_row("compiled engine first step, new process", "empty numba cache",
                         _from(c, "cold_first_step_s"), "s", 1))
        rows.append(_row("compiled engine first step, new process", "numba cache reused",
                         _from(c, "cached_first_step_s"), "s", 1))
    return rows


def _fj_rows(result: dict) -> list[dict]:
    targets = result.get("targets", {})
    rows = []
    for r in result["rows"]:
        target = targets.get("compiled_ns_per_trader_step") if r["impl"] == "compiled" else None
        rows.append(_row(f"Farmer-Joshi trader-step, {r['impl']} (CPU)",
                         f"N={r['traders']:,} all active, {r['steps_per_repeat']:,} steps",
                         _from(r, "cpu_ns_per_trader_step"), "ns/trader-step", r["repeats"],
                         target))
    labels = {"agents_speedup_vs_plain_mesa": ("Farmer-Joshi speed-up, agents over plain_mesa",
                                               True),
              "compiled_speedup_vs_plain_mesa": ("Farmer-Joshi speed-up, compiled over "
                                                 "plain_mesa", True),
              "user_over_builtin": ("Farmer-Joshi user-declared over built-in, compiled",
                                    False),
              "user_selects_over_builtin": ("Farmer-Joshi user-declared over built-in, "
                                            "compiled, the user's rules written as choices",
                                            False),
              "compiled_over_floor": ("Farmer-Joshi compiled engine over the floor kernel",
                                      False)}
    ratios = result["ratios"]
    repeats = min(r["repeats"] for r in result["rows"])
    for key, value in ratios.items():
        if key.endswith(("_min", "_max", "_all")) or not isinstance(value, (int, float)):
            continue
        what, at_least = labels.get(key, (f"Farmer-Joshi {key}", True))
        rows.append(_row(what, "CPU time", _from(ratios, key), "x", repeats, targets.get(key),
                         at_least=at_least))
    return rows


def _sweep_rows(result: dict) -> list[dict]:
    targets = result.get("targets", {})
    rows = []
    for r in result["rows"]:
        config = f"{r['workers']} worker(s), {r['cells']} cells x {r['steps']:,} steps"
        target = targets.get("overhead_at_1e5") if r["steps"] == 100_000 else None
        rows.append(_row("sweep overhead (wall)", config, _from(r, "overhead", 100), "%",
                         r["repeats"], None if target is None else target * 100))
        rows.append(_row("sweep overhead (CPU)", config, _from(r, "cpu_overhead", 100), "%",
                         r["repeats"]))
        if "parallel_overhead" in r:  # against as many plain loops at once as workers
            rows.append(_row("sweep overhead over parallel loops (wall)", config,
                             _from(r, "parallel_overhead", 100), "%", r["repeats"]))
            rows.append(_row("sweep overhead over parallel loops (CPU)", config,
                             _from(r, "parallel_cpu_overhead", 100), "%", r["repeats"]))
        if "hardware_share" in r:  # those loops against the one loop: no sweep at all
            rows.append(_row("plain loops side by side over one loop (wall)", config,
                             _from(r, "hardware_share", 100), "%", r["repeats"]))
    first = result["rows"][0]
    rows.append(_row("sweep throughput, 2 workers over 1",
                     f"{first['cells']} cells x {first['steps']:,} steps",
                     _from(result, "speedup_2_vs_1"), "x", first["repeats"],
                     targets.get("speedup_2_vs_1"), at_least=True))
    return rows


def _store_rows(result: dict) -> list[dict]:
    targets = result.get("targets", {})
    memory, stream = result["rows"]
    mib = 1 / 2**20
    repeats = stream.get("repeats", 1)
    config = f"{stream['steps']:,} steps streamed"
    rows = [
        _row("store size on disk", config, _from(result, "disk_bytes_per_step"), "bytes/step",
             repeats),
        _row("store streamed over in-memory run, per step", config,
             _from(result, "time_ratio"), "x", repeats, targets.get("time_ratio")),
        _row("store peak RSS, in-memory run", f"{memory['steps']:,} steps",
             _from(memory, "peak_rss_bytes", mib), "MB", memory.get("repeats", 1)),
        _row("store peak RSS, streamed run", config, _from(stream, "peak_rss_bytes", mib),
             "MB", repeats,
             # the store issue's target is for a run of 10^8 steps
             targets["peak_rss_bytes_at_1e8"] * mib
             if stream["steps"] >= 10**8 and "peak_rss_bytes_at_1e8" in targets else None),
    ]
    for r in result.get("reads", []):
        rows.append(_row(f"store read-back peak RSS, {r['read']}", f"{r['steps']:,} steps",
                         _from(r, "peak_rss_bytes", mib), "MB", r.get("repeats", 1)))
    return rows


def _analysis_rows(rows: list[dict]) -> list[dict]:
    return [_row(f"analysis {r['name']}", f"n={r['n']:,}",
                 (r["median_seconds"], r["min_seconds"], r.get("max_seconds",
                                                               r["median_seconds"])),
                 "s", r.get("repeats", 1),
                 # a target is set for the default size only (the --quick run is smaller)
                 r.get("target_seconds") if r.get("at_target_size", True) else None)
            for r in rows]


def _paper_rows(result: dict) -> list[dict]:
    target = result.get("targets", {}).get("wall_seconds")
    rows = []
    for r in result["rows"]:
        config = f"{r['config']}, {r['workers']}"
        rows.append(_row("python run.py paper (wall)", config, _from(r, "wall_seconds"), "s",
                         r["repeats"], target))
        rows.append(_row("python run.py paper (CPU, its processes)", config,
                         _from(r, "cpu_seconds"), "s", r["repeats"]))
    return rows


_SECTIONS = {"engine": _engine_rows, "farmer_joshi": _fj_rows, "sweep": _sweep_rows,
             "store": _store_rows, "analysis": _analysis_rows, "paper": _paper_rows}


def summary_rows(result: dict) -> list[dict]:
    """The headline figures of a :func:`scenarios.bench.run_all` result, one row each.

    Parameters
    ----------
    result : dict
        ``run_all``'s result; any of its sections ``engine``, ``farmer_joshi``, ``sweep``,
        ``store``, ``analysis``, ``paper`` may be missing.

    Returns
    -------
    list of dict
        Keys ``what``, ``config``, ``median``, ``min``, ``max`` (the range over the repeats,
        see the module docstring), ``unit``, ``n`` (the repeats behind the figure) and
        ``target`` (``"<= x"``, ``">= x"`` in ``unit``, or None where the issues set none).
    """
    rows = []
    for section, build in _SECTIONS.items():
        if section in result:
            rows.extend(build(result[section]))
    return rows


def _number(x: float) -> str:
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    digits = max(0, 2 - math.floor(math.log10(abs(x))))  # three significant figures
    return f"{x:,.{digits}f}"


def _cells(row: dict) -> list[str]:
    return [row["what"], row["config"], _number(row["median"]),
            f"{_number(row['min'])} - {_number(row['max'])}", row["unit"], str(row["n"]),
            row["target"] or ""]


_HEADER = ["what", "configuration", "median", "spread (min - max)", "unit", "n", "target"]


def text_table(rows: list[dict]) -> str:
    """The rows as an aligned plain-text table (numbers right-aligned)."""
    cells = [_HEADER] + [_cells(r) for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(_HEADER))]
    right = {2, 3, 5}
    lines = ["  ".join(c[i].rjust(widths[i]) if i in right else c[i].ljust(widths[i])
                       for i in range(len(_HEADER))).rstrip() for c in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def markdown_table(rows: list[dict]) -> str:
    """The rows as a Markdown table, the same cells as :func:`text_table`."""
    def line(cells):
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    out = [line(_HEADER), "|" + "|".join(["---", "---", "---:", "---:", "---", "---:", "---"])
           + "|"]
    out.extend(line(_cells(r)) for r in rows)
    return "\n".join(out)
