"""The experiments of Carvalho (2001) and the command line: the top floor of the package.

Each scenario is a function that runs the market (:mod:`market`), measures it with
:mod:`analysis`, and returns a typed result with ``to_dict()`` and ``summary()``; the report
turns those results into claims, verdicts and ``REPORT.md``; :mod:`scenarios.cli` is the
command line (``farmer-abm`` or ``python run.py`` in a checkout). Benchmarks live in
:mod:`scenarios.bench`.
"""
