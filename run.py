#!/usr/bin/env python
"""Command line of the linear random Farmer model: ``python run.py <job> [options]``.

Thin over library calls that a notebook can make the same way: every job is a function of
``market`` or ``analysis``. Exit status: 0 success, 2 bad argument (one line on stderr),
3 the market diverged (what was simulated is still written).
"""

from __future__ import annotations

import argparse
import json
import sys

EXIT_BAD_ARGUMENT = 2
EXIT_DIVERGED = 3


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message):
        self.exit(EXIT_BAD_ARGUMENT, f"{self.prog}: error: {message}\n")


def _number_or_kinds(text: str):
    """``0.1`` -> 0.1; ``value=0.1,trend=0.05`` -> {"value": 0.1, "trend": 0.05}."""
    if "=" in text:
        out = {}
        for part in text.split(","):
            key, _, val = part.partition("=")
            out[key.strip()] = float(val)
        return out
    return float(text)


def _lag(text: str):
    """``5`` -> 5; ``1:100`` -> (1, 100) drawn uniformly; ``1,2,3`` -> [1, 2, 3]."""
    if ":" in text:
        lo, _, hi = text.partition(":")
        return (int(lo), int(hi))
    if "," in text:
        return [int(v) for v in text.split(",")]
    return int(text)


def _typed(convert, what):
    def parse(text):
        try:
            return convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {what}: {text!r}") from None

    return parse


SCENARIOS = {
    "simulate": "one model run from command-line parameters: series.csv and summary.json",
    "bench": "benchmarks: plain Mesa model vs agent engine vs compiled engine, and the analysis",
}


def cmd_list(args) -> int:
    width = max(map(len, SCENARIOS))
    for name, text in SCENARIOS.items():
        print(f"{name:<{width}}  {text}")
    return 0


def cmd_simulate(args) -> int:
    from market.simulate import simulate

    params = {
        "value_investors": args.value_investors,
        "trend_followers": args.trend_followers,
        "capital": args.capital,
        "activity": args.activity,
        "lag": args.lag,
        "liquidity": args.liquidity,
        "value_noise": args.value_noise,
        "price_noise": args.price_noise,
    }
    out = args.out if args.out is not None else "results/simulate"
    _, summary = simulate(params, args.steps, seed=args.seed, out=out, engine=args.engine,
                          progress=False if args.quiet else None)
    _report(summary, args.json)
    if summary["diverged"] is not None:
        print(f"{args.prog}: {summary['diverged']['message']}", file=sys.stderr)
        return EXIT_DIVERGED
    return 0


def cmd_bench(args) -> int:
    from benchmarks import run_all

    run_all(quick=args.quick, as_json=args.json, repeats=args.repeats)
    return 0


def _report(summary: dict, as_json: bool):
    from market.io import to_jsonable

    if as_json:
        print(json.dumps(to_jsonable(summary), indent=2))
        return
    r = summary["returns"]
    print(f"steps run: {summary['steps_run']} of {summary['steps_requested']}  "
          f"seed: {summary['seed']}  wall: {summary['wall_seconds']:.2f} s")
    if r.get("n"):
        print(f"returns: std {r['std']:.4g}, excess kurtosis {r.get('excess_kurtosis', 'n/a')}, "
              f"lag-1 acf {r.get('acf_lag1', 'n/a')}")
    for path in summary.get("files", []):
        print(f"wrote {path}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="run.py", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="job", required=True, parser_class=_Parser)

    sub.add_parser("list", help="list the jobs and scenarios").set_defaults(func=cmd_list)

    sim = sub.add_parser("simulate", help=SCENARIOS["simulate"])
    sim.add_argument("--value-investors", type=_typed(int, "count"), default=1000)
    sim.add_argument("--trend-followers", type=_typed(int, "count"), default=0)
    sim.add_argument("--capital", type=_typed(_number_or_kinds, "capital"), default=0.1,
                     help="c_i: a number, or value=C1,trend=C2 per kind (default 0.1)")
    sim.add_argument("--activity", type=_typed(_number_or_kinds, "activity"), default=9.5e-3,
                     help="p_i: a number, or value=P1,trend=P2 per kind (default 9.5e-3)")
    sim.add_argument("--lag", type=_typed(_lag, "lag"), default=1,
                     help="trend-follower lag: N, MIN:MAX (uniform), or a list N1,N2,...")
    sim.add_argument("--liquidity", type=_typed(float, "liquidity"), default=1.0)
    sim.add_argument("--value-noise", type=_typed(float, "value noise"), default=0.1)
    sim.add_argument("--price-noise", type=_typed(float, "price noise"), default=0.0)
    sim.add_argument("--steps", type=_typed(int, "steps"), default=100_000)
    sim.add_argument("--seed", type=_typed(int, "seed"), default=None,
                     help="generator seed (default: fresh, recorded in summary.json)")
    sim.add_argument("--engine", choices=("auto", "agents", "compiled"), default="auto")
    sim.add_argument("--out", default=None, help="output folder (default results/simulate)")
    sim.add_argument("--json", action="store_true", help="print summary.json to stdout")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(func=cmd_simulate)

    bench = sub.add_parser("bench", help=SCENARIOS["bench"])
    bench.add_argument("--quick", action="store_true", help="small sizes, for a smoke check")
    bench.add_argument("--repeats", type=_typed(int, "repeats"), default=3)
    bench.add_argument("--json", action="store_true", help="print the results as JSON")
    bench.set_defaults(func=cmd_bench)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.prog = parser.prog
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_ARGUMENT
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
