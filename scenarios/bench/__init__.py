"""Benchmarks behind ``python run.py bench`` (never collected by pytest)."""


#: Benchmarks that ``run.py bench --only NAME`` runs alone.
ONLY = ("calibrate", "sweep", "farmer-joshi", "paper")


def run_all(quick: bool = False, as_json: bool = False, repeats: int = 3,
            only: str | None = None, markdown: bool = False) -> dict:
    """Run the engine, Farmer-Joshi, sweep, store, analysis and paper benchmarks side by side.

    Prints each benchmark's detailed table, then one summary table of every headline figure
    (:mod:`.summary`: the median over ``repeats`` runs with its range, the unit and the target
    where an issue sets one), as Markdown with ``markdown=True``. With ``as_json`` it prints
    the result as JSON instead; the result holds the summary's rows under ``"summary"`` and
    its Markdown under ``"summary_markdown"``.

    ``only="calibrate"`` runs the calibration benchmark alone (:mod:`.calibrate`; minutes, so
    not part of the default run); ``only="sweep"`` the sweep benchmark alone (:mod:`.sweep`);
    ``only="farmer-joshi"`` the Farmer-Joshi benchmark alone (:mod:`.farmer_joshi`, under the
    key ``"farmer_joshi"``), followed by its rows of the summary table; ``only="paper"``
    ``python run.py paper`` alone (:mod:`.paper`), followed by its rows.
    """
    import json

    if only is not None:
        if only not in ONLY:
            raise ValueError(f"only: expected one of {ONLY}, got {only!r}")
        if only == "sweep":
            from . import sweep as bench_sweep

            out = {only: bench_sweep.run(quick=quick, repeats=repeats, echo=not as_json)}
        elif only in ("farmer-joshi", "paper"):
            from .summary import markdown_table, summary_rows, text_table

            if only == "paper":
                from . import paper as bench_paper

                out = {"paper": bench_paper.run(quick=quick, repeats=repeats,
                                                echo=not as_json)}
            else:
                from . import farmer_joshi as bench_fj

                out = {"farmer_joshi": bench_fj.run(quick=quick, repeats=repeats,
                                                    echo=not as_json)}
            rows = summary_rows(out)
            if not as_json:
                print(f"\nSummary: median of {repeats} runs and their range (min - max)")
                print(markdown_table(rows) if markdown else text_table(rows))
        else:
            from . import calibrate as bench_calibrate

            out = {only: bench_calibrate.run(quick=quick, echo=not as_json)}
        if as_json:
            print(json.dumps(out, indent=2))
        return out

    from . import analysis as bench_analysis
    from . import engine as bench_engine
    from . import farmer_joshi as bench_fj
    from . import paper as bench_paper
    from . import store as bench_store
    from . import sweep as bench_sweep
    from .summary import markdown_table, summary_rows, text_table

    echo = not as_json
    out = {"engine": bench_engine.run(quick=quick, repeats=repeats, echo=echo)}
    out["farmer_joshi"] = bench_fj.run(quick=quick, repeats=repeats, echo=echo)
    out["sweep"] = bench_sweep.run(quick=quick, repeats=repeats, echo=echo)
    out["store"] = bench_store.run(quick=quick, repeats=repeats, echo=echo)
    rows = bench_analysis.run(n=10**6 if quick else 10**7, repeats=repeats)
    out["analysis"] = rows
    if echo:
        print()
        bench_analysis.print_table(rows)
    out["paper"] = bench_paper.run(quick=quick, repeats=repeats, echo=echo)
    out["summary"] = summary_rows(out)
    out["summary_markdown"] = markdown_table(out["summary"])
    if as_json:
        print(json.dumps(out, indent=2))
    else:
        print(f"\nSummary: median of {repeats} runs and their range (min - max); n = the runs "
              "behind the figure")
        print(out["summary_markdown"] if markdown else text_table(out["summary"]))
    return out
