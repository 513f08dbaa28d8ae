#!/usr/bin/env python
"""Command line of the linear random Farmer model: ``python run.py <job> [options]``.

Thin over library calls that a notebook can make the same way: every job is a function of
``market`` or ``analysis``. Exit status: 0 success, 2 bad argument or an output folder that cannot be written
(one line on stderr), 3 the market diverged (what was simulated is still written).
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


JOBS = {
    "paper": "every scenario below into one folder, plus REPORT.md (the main job)",
    "kesten": "moments M^(1..4), E[alpha_n^k], intervals I_{k,k+1} and Kesten's mu",
    "value-investors": "figure 1: value investors only, Hill plots against Kesten's mu",
    "critical": "figures 2-4: the critical population: series, ACF, delta_1, tails, lambda_1",
    "always-active": "the same population trading at every step: random-walk mispricing?",
    "lyapunov": "largest Lyapunov exponent against capital and activity, critical point",
    "simulate": "one model run from command-line parameters: series.csv and summary.json",
    "bench": "benchmarks: plain Mesa model vs agent engine vs compiled engine, and the analysis",
}


def cmd_list(args) -> int:
    width = max(map(len, JOBS))
    for name, text in JOBS.items():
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


def cmd_scenario(args) -> int:
    from market import scenarios

    out = args.out if args.out is not None else f"results/{args.scenario}"
    kwargs = {"out": out, "quiet": args.quiet}
    if args.scenario == "kesten":
        kwargs.update(n=args.n, p=args.p, alpha=args.alpha)
    for size in ("steps", "seeds"):
        if getattr(args, size, None) is not None:
            kwargs[size] = getattr(args, size)
    func = scenarios.paper if args.scenario == "paper" else scenarios.SCENARIOS[args.scenario][0]
    summary = func(**kwargs)
    if args.json:
        from market.io import to_jsonable

        print(json.dumps(to_jsonable(summary), indent=2))
    else:
        print(f"wrote {out}/" + ("REPORT.md" if args.scenario == "paper" else "summary.json"))
    return 0


def cmd_bench(args) -> int:
    from scenarios.bench import run_all

    if args.repeats < 1:
        raise ValueError(f"repeats: expected an integer >= 1, got {args.repeats}")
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

    def scenario(name, func, sizes=("steps", "seeds"), extra=None):
        sp = sub.add_parser(name, help=JOBS[name])
        if "steps" in sizes:
            sp.add_argument("--steps", type=_typed(int, "steps"), default=None,
                            help="run length (default: the scenario's own)")
        if "seeds" in sizes:
            sp.add_argument("--seeds", type=_typed(int, "seeds"), default=None,
                            help="independent seeds (default: the scenario's own)")
        if extra:
            extra(sp)
        sp.add_argument("--out", default=None, help=f"output folder (default results/{name})")
        sp.add_argument("--json", action="store_true", help="print summary.json to stdout")
        sp.add_argument("--quiet", action="store_true", help="no progress bars")
        sp.set_defaults(func=func, scenario=name)
        return sp

    def kesten_args(sp):
        sp.add_argument("--n", type=_typed(int, "N"), default=1000, help="traders N")
        sp.add_argument("--p", type=_typed(float, "p"), default=9.5e-3, help="activity p")
        sp.add_argument("--alpha", type=_typed(float, "alpha"), default=0.1, help="c / lambda")

    scenario("paper", cmd_scenario)
    scenario("kesten", cmd_scenario, sizes=(), extra=kesten_args)
    scenario("value-investors", cmd_scenario)
    scenario("critical", cmd_scenario)
    scenario("always-active", cmd_scenario, sizes=("steps",))
    scenario("lyapunov", cmd_scenario, sizes=("steps",))

    sim = sub.add_parser("simulate", help=JOBS["simulate"])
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

    bench = sub.add_parser("bench", help=JOBS["bench"])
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
    except OSError as exc:
        print(f"{parser.prog}: error: cannot write the output: {exc}", file=sys.stderr)
        return EXIT_BAD_ARGUMENT
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
