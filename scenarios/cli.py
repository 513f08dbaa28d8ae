"""The command line of the linear random Farmer model: ``farmer-abm <job> [options]``.

In a checkout, ``python run.py <job> ...`` is the same command. Every job is a function of
:mod:`scenarios` that a notebook can call the same way. Exit status: 0 success; 2 a bad
argument or an output folder that cannot be written, one line on stderr naming the flag, and
checked before any work; 3 the market diverged (what was simulated is still written); 130
interrupted. Every message on stderr starts with the program's name (``run.py:``); a job
that needs an optional extra which is not installed says so in one line, exit 2.
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import json
import re
import sys
from decimal import Decimal, InvalidOperation

EXIT_BAD_ARGUMENT = 2
EXIT_DIVERGED = 3
EXIT_INTERRUPTED = 130

#: Significant digits of the statistics printed on the terminal (summary.json keeps every
#: digit): a sample statistic of a heavy-tailed series is not known to more.
DIGITS = 4

#: Parameter names in library messages -> the flag a user of the command line typed.
FLAGS = {
    "rng": "--seed", "seed": "--seed", "steps": "--steps", "seeds": "--seeds", "out": "--out",
    "value_investors": "--value-investors", "trend_followers": "--trend-followers",
    "capital": "--capital", "activity": "--activity", "lag": "--lag",
    "liquidity": "--liquidity", "value_noise": "--value-noise", "price_noise": "--price-noise",
    "engine": "--engine", "repeats": "--repeats", "n": "--n", "p": "--p", "alpha": "--alpha",
    "k_max": "--n", "lyapunov_steps": "--steps", "workers": "--workers",
    "scheduler": "--scheduler", "points": "--points", "spec": "spec", "port": "--port",
    "format": "--format", "chunk_steps": "--chunk-steps",
    "checkpoint_every": "--checkpoint-every", "checkpoint_seconds": "--checkpoint-seconds",
    "resume": "--resume",
    "source": "--data", "date_column": "--date-column", "price_column": "--price-column",
    "volume_column": "--volume-column", "bootstrap": "--bootstrap", "days": "--days",
    "steps_per_day": "--steps-per-day", "model": "--model", "only": "--only",
}

JOBS = {
    "paper": "every scenario below into one folder, plus REPORT.md (the main job)",
    "kesten": "moments M^(1..4), E[alpha_n^k], intervals I_{k,k+1} and Kesten's mu",
    "value-investors": "figure 1: value investors only, Hill plots against Kesten's mu",
    "critical": "figures 2-4: the critical population: series, ACF, delta_1, tails, lambda_1",
    "always-active": "the same population trading at every step: random-walk mispricing?",
    "lyapunov": "largest Lyapunov exponent against capital and activity, critical point",
    "self-organisation": "capital that follows profits: does lambda_1 drift to zero?",
    "simulate": "one model run from command-line parameters: its series and summary.json",
    "sweep": "a grid of parameters x seeds from a TOML file, on Dask, resumable (Parquet)",
    "calibrate": "calibration by simulated moments to real data, from a TOML file, on Dask",
    "facts": "stylized facts of real indices (S&P 500, NASDAQ, a file) and of a simulated market",
    "phase": "phase diagram over capital and activity: lambda_1, tail index, critical line",
    "farmer-joshi": "Farmer & Joshi (2002): the threshold market of Table 1, and under p < 1",
    "bench": "benchmarks: plain Mesa model vs agent engine vs compiled engine (and its floor "
             "kernel), and the analysis",
    "dashboard": "the market in a browser: a Solara page on 127.0.0.1 (viz extra)",
}


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2.

    Every job's errors carry the program's own prefix (``run.py: error: ...``), not argparse's
    ``run.py simulate: error: ...``: one prefix for every message of the command line.
    """

    def __init__(self, *args, root: str | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.root = root or self.prog

    def error(self, message):
        self.exit(EXIT_BAD_ARGUMENT, f"{self.root}: error: {message}\n")


class _Help(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows each option's default, unless its help says it already or there is none."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or any(action.default is v for v in (None, False, argparse.SUPPRESS)):
            return text
        return super()._get_help_string(action)


#: What an integral flag takes, as its error message says.
INTEGER_FORM = "an integer such as 1000000, 1_000_000 or 1e6"
#: What a real-valued flag takes.
NUMBER_FORM = "a number such as 0.1, 1e-3 or 1_000"

#: Decimal exponents beyond this are refused before an int is built (``1e999999999`` would
#: take minutes to expand, and no count or length of this model comes near it).
_MAX_EXPONENT = 100


def _integer(text: str) -> int:
    """An integer in any form Python reads whose value is integral.

    ``1000000``, ``1_000_000``, ``0x10``, ``1e6`` and ``2.0`` are integers; ``1.5``,
    ``nan`` and ``inf`` are not (ValueError).
    """
    stripped = text.strip()
    try:
        return int(stripped, 0)
    except ValueError:
        pass
    try:
        value = Decimal(stripped)
    except InvalidOperation:
        raise ValueError(text) from None
    if not value.is_finite() or value.adjusted() > _MAX_EXPONENT:
        raise ValueError(text)
    if value != value.to_integral_value():
        raise ValueError(text)
    return int(value)


def _number(text: str) -> float:
    return float(text)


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
        return (_integer(lo), _integer(hi))
    if "," in text:
        return [_integer(v) for v in text.split(",")]
    return _integer(text)


#: The forms of the flags that take more than a plain number.
KINDS_FORM = f"{NUMBER_FORM}, or value=C1,trend=C2 per kind"
LAG_FORM = "N, MIN:MAX (uniform) or N1,N2,... with integers such as 100 or 1e2"


def _typed(convert, form: str):
    """An argparse type: ``convert(text)``, or an error naming the expected ``form``."""

    def parse(text):
        try:
            return convert(text)
        except (ValueError, ArithmeticError):
            raise argparse.ArgumentTypeError(f"expected {form}, got {text!r}") from None

    parse.form = form
    return parse


def _integral():
    return _typed(_integer, INTEGER_FORM)


def _real():
    return _typed(_number, NUMBER_FORM)


def _flag_message(message: str) -> str:
    """Name the flags, not the library's parameters, at the head of an error message."""
    match = re.match(r"^([A-Za-z_]\w*(?:, [A-Za-z_]\w*)*)(\[[^\]]*\])?:", message)
    if not match:
        return message
    names = match.group(1).split(", ")
    if not all(name in FLAGS for name in names):
        return message
    head = ", ".join(FLAGS[name] for name in names)
    return head + message[match.end(1):]


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--activity -inf`` -> ``--activity=-inf``: argparse reads ``-inf`` as an option."""
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        if (tok.startswith("--") and "=" not in tok and i + 1 < len(argv)
                and argv[i + 1].startswith("-") and _looks_numeric(argv[i + 1])):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def _looks_numeric(text: str) -> bool:
    head = text.split(",")[0].split(":")[0].split("=")[-1]
    try:
        float(head)
    except ValueError:
        return False
    return True


def cmd_list(args) -> int:
    width = max(map(len, JOBS))
    for name, text in JOBS.items():
        print(f"{name:<{width}}  {text}")
    return 0


def _print_json(data) -> None:
    from analysis.common import jsonable

    print(json.dumps(jsonable(data), indent=2))


def cmd_simulate(args) -> int:
    from .simulate import (
        RunInterrupted,
        check_memory,
        check_output_folder,
        resume,
        simulate,
    )

    if args.resume is not None:
        try:
            _, summary = resume(args.resume, steps=args.steps,
                                progress=False if args.quiet else None,
                                accept_code_change=args.accept_code_change)
        except RunInterrupted as exc:
            print(f"{args.prog}: {exc}; resume with: {args.prog} simulate --resume "
                  f"{args.resume}", file=sys.stderr)
            return EXIT_INTERRUPTED
        return _simulate_report(args, summary)
    steps = args.steps if args.steps is not None else 100_000
    out = args.out if args.out is not None else "results/simulate"
    stream = True if args.checkpoint_every or args.checkpoint_seconds else None
    check_memory(steps, stream=stream)
    check_output_folder(out)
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
    try:
        _, summary = simulate(params, steps, seed=args.seed, out=out, engine=args.engine,
                              progress=False if args.quiet else None, format=args.format,
                              chunk_steps=args.chunk_steps,
                              checkpoint_every=args.checkpoint_every,
                              checkpoint_seconds=args.checkpoint_seconds)
    except RunInterrupted as exc:
        print(f"{args.prog}: {exc}; resume with: {args.prog} simulate --resume {out}",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    return _simulate_report(args, summary)


def _simulate_report(args, summary) -> int:
    if args.json:
        _print_json(summary)
    else:
        from .common import fmt

        r = summary["returns"]
        print(f"steps run: {summary['steps_run']:,} of {summary['steps_requested']:,}  "
              f"seed: {summary['seed']}  engine: {summary['engine']}  "
              f"wall: {summary['wall_seconds']:.2f} s")
        if r.get("n"):
            print(f"returns: std {fmt(r.get('std'), digits=DIGITS)}, excess kurtosis "
                  f"{fmt(r.get('excess_kurtosis'), digits=DIGITS)}, lag-1 acf "
                  f"{fmt(r.get('acf_lag1'), digits=DIGITS)}")
        for path in summary.get("files", []):
            print(f"wrote {path}")
    if summary["diverged"] is not None:
        print(f"{args.prog}: {summary['diverged']['message']}", file=sys.stderr)
        return EXIT_DIVERGED
    return 0


def _scenario(name):
    from . import (
        always_active,
        critical,
        farmer_joshi,
        kesten,
        lyapunov,
        paper,
        self_organisation,
        value_investors,
    )

    return {"paper": paper.paper, "kesten": kesten.kesten,
            "value-investors": value_investors.value_investors,
            "critical": critical.critical, "always-active": always_active.always_active,
            "lyapunov": lyapunov.lyapunov,
            "self-organisation": self_organisation.self_organisation,
            "farmer-joshi": farmer_joshi.farmer_joshi}[name]


def cmd_scenario(args) -> int:
    from .simulate import check_output_folder

    out = args.out if args.out is not None else f"results/{args.scenario}"
    check_output_folder(out)
    kwargs = {"out": out, "quiet": args.quiet}
    if args.scenario == "kesten":
        kwargs.update(n=args.n, p=args.p, alpha=args.alpha)
    if args.scenario == "paper":
        kwargs.update(parallel=not args.serial, workers=args.workers, scheduler=args.scheduler)
    for size in ("steps", "seeds"):
        if getattr(args, size, None) is not None:
            kwargs[size] = getattr(args, size)
    if args.scenario == "critical" and "steps" in kwargs:
        from .critical import TAIL_STEPS

        kwargs["tail_steps"] = min(kwargs["steps"], TAIL_STEPS)  # as `paper --steps` does
    if args.scenario == "paper" and kwargs["parallel"]:
        # The cluster first, and its workers importing the package while this process does
        # (scenarios.executor.warm_workers): about 0.7 s of the paper's wall time on 2 cores.
        # The sizes are checked before it starts, as scenarios.paper.paper checks them.
        from .executor import dask_client, warm_workers
        from .sizes import check_sizes

        check_sizes(kwargs.get("steps"), kwargs.get("seeds"), min_steps=max(
            source_constant(module, "MIN_STEPS") for module in PAPER_MIN_STEPS_FROM))
        with dask_client(args.scheduler, args.workers) as client:
            warming = warm_workers(client, "scenarios.paper")
            result = _scenario(args.scenario)(**kwargs, client=client)
            del warming
    else:
        result = _scenario(args.scenario)(**kwargs)
    if args.json:
        if args.scenario == "paper":
            _print_json({name: res.to_dict() for name, res in result.items()})
        else:
            _print_json(result.to_dict())
    elif args.scenario == "paper":
        print(f"wrote {out}/REPORT.md")
        for name, res in result.items():
            counted = outcome_counts(res.to_dict())
            if counted:
                print(f"  {name}: {counted}")
    else:
        counted = outcome_counts(result.to_dict())
        written = "REPORT.md and summary.json" if args.scenario == "farmer-joshi" else \
            "summary.json"
        print(f"wrote {out}/{written}" + (f": {counted}" if counted else ""))
    return 0


def outcome_counts(summary: dict) -> str | None:
    """How a scenario's runs ended, from its ``to_dict()``: ``"3 runs, 1 diverged"``, or for a
    table of sweep cells ``"6 cells: 4 ok, 2 diverged, 0 failed"``; None without runs."""
    table = summary.get("table")
    if isinstance(table, list) and table and all("status" in row for row in table):
        return cell_counts([row["status"] for row in table])
    runs = summary.get("runs")
    if isinstance(runs, list) and runs and all(
            isinstance(row, dict) and "diverged" in row for row in runs):
        diverged = sum(row["diverged"] is not None for row in runs)
        return f"{len(runs)} run{'s' * (len(runs) != 1)}, {diverged} diverged"
    if "diverged" in summary and not isinstance(summary["diverged"], (int, float)):
        return f"1 run, {int(summary['diverged'] is not None)} diverged"
    return None


def cell_counts(statuses) -> str:
    """``"6 cells: 4 ok, 2 diverged, 0 failed"`` from the status of every cell."""
    statuses = list(statuses)
    counts = {word: sum(s == word for s in statuses) for word in ("ok", "diverged", "failed")}
    text = ", ".join(f"{n} {word}" for word, n in counts.items())
    other = len(statuses) - sum(counts.values())
    if other:
        text += f", {other} other"
    return f"{len(statuses)} cell{'s' * (len(statuses) != 1)}: {text}"


def cmd_sweep(args) -> int:
    from .simulate import check_output_folder
    from .sweep import load_spec, run_sweep

    try:
        spec = load_spec(args.spec)
    except ValueError as exc:
        # The spec's fields are not flags: name the file and the field as written there.
        raise ValueError(f"{args.spec}: {exc}") from None
    out = args.out if args.out is not None else f"results/sweep-{spec.name}"
    check_output_folder(out)
    table = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers,
                      retry_failed=args.retry_failed, progress=False if args.quiet else None)
    if args.json:
        _print_json(table.to_dict("records"))
    else:
        statuses = table["status"].tolist() if len(table) else []
        print(f"wrote {out}/table.parquet: {cell_counts(statuses)}")
    return 0


def _model_params(args) -> dict:
    return {"value_investors": args.value_investors, "trend_followers": args.trend_followers,
            "capital": args.capital, "activity": args.activity, "lag": args.lag,
            "liquidity": args.liquidity, "value_noise": args.value_noise,
            "price_noise": args.price_noise}


#: The flags of ``model_args``, by destination: they set the linear model's parameters.
LINEAR_FLAGS = ("value_investors", "trend_followers", "capital", "activity", "lag",
                "liquidity", "value_noise", "price_noise")


def _param_value(text: str):
    """``--param`` values: an integer, a number, or ``MIN:MAX`` (a range of either)."""
    def number(part):
        for kind in (int, float):
            try:
                return kind(part)
            except ValueError:
                pass
        raise ValueError(f"--param: expected NAME=VALUE with a number or MIN:MAX, got {text!r}")

    lo, sep, hi = text.partition(":")
    return (number(lo), number(hi)) if sep else number(text)


def _simulated_params(args) -> dict:
    """The parameters of ``--model``: the linear flags for farmer, ``--param`` otherwise."""
    params = args.param or []
    if args.model == "farmer":
        if params:
            raise ValueError("--param: only with --model farmer-joshi (the farmer model's "
                             "parameters are the flags --value-investors ... --price-noise)")
        return _model_params(args)
    changed = [dest for dest in LINEAR_FLAGS if getattr(args, dest) != args.defaults[dest]]
    if changed:
        from .daily import MODELS

        raise ValueError(f"{FLAGS[changed[0]]}: a flag of --model farmer; give {args.model}'s "
                         f"parameters as --param NAME=VALUE, NAME one of "
                         f"{', '.join(MODELS[args.model]['keywords'])}")
    out = {}
    for item in params:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ValueError(f"--param: expected NAME=VALUE, got {item!r}")
        out[name] = _param_value(value)
    return out


def cmd_facts(args) -> int:
    from market import MarketDivergence

    from .facts import facts

    data = args.data if args.data is not None else ([] if args.simulate else ["sp500"])
    simulate = None
    if args.simulate:
        simulate = _simulated_params(args)
    elif args.param or args.model != "farmer":
        raise ValueError("--model: --model and --param choose the simulated market: add "
                         "--simulate")
    try:
        table = facts(data, simulate=simulate, model=args.model,
                      steps_per_day=args.steps_per_day, days=args.days, seed=args.seed,
                      bootstrap=args.bootstrap, date_column=args.date_column,
                      price_column=args.price_column, volume_column=args.volume_column,
                      plot=args.plot)
    except MarketDivergence as exc:
        print(f"{args.prog}: {exc}", file=sys.stderr)
        return EXIT_DIVERGED
    except ValueError as exc:
        # The threshold market's parameters come from --param: its refusals name that flag.
        if args.model == "farmer" or not str(exc).startswith("parameters: "):
            raise
        raise ValueError(str(exc).replace("parameters: ", "--param: ", 1)) from None
    if args.json:
        _print_json(table.to_dict())
    else:
        print(table.summary())
        if args.plot:
            print(f"wrote {args.plot}")
    return 0


def cmd_calibrate(args) -> int:
    from .calibrate import calibrate, load_spec
    from .simulate import check_output_folder

    try:
        spec = load_spec(args.spec)
    except ValueError as exc:
        # The spec's fields are not flags: name the file and the field as written there.
        raise ValueError(f"{args.spec}: {exc}") from None
    out = args.out if args.out is not None else f"results/calibration-{spec.name}"
    check_output_folder(out)
    result = calibrate(spec, out, scheduler=args.scheduler, workers=args.workers,
                       progress=False if args.quiet else None)
    if args.json:
        _print_json(result.to_dict())
    else:
        print(result.summary())
        print(f"wrote {out}/REPORT.md")
    return 0


def cmd_phase(args) -> int:
    from .phase import phase
    from .simulate import check_output_folder

    out = args.out if args.out is not None else "results/phase"
    check_output_folder(out)
    kwargs = {k: getattr(args, k) for k in ("steps", "points", "seeds")
              if getattr(args, k) is not None}
    if args.steps is not None:
        kwargs["lyapunov_steps"] = args.steps
    result = phase(out, quiet=args.quiet, scheduler=args.scheduler, workers=args.workers,
                   **kwargs)
    if args.json:
        _print_json(result.to_dict())
    else:
        counted = outcome_counts(result.to_dict())
        print(f"wrote {out}/REPORT.md" + (f": {counted}" if counted else ""))
    return 0


def cmd_dashboard(args) -> int:
    # The top floor, imported only by this job; its server needs the viz extra, which
    # main() reports in one line when it is missing (MissingExtra).
    from dashboard import serve

    return serve(host=args.host, port=args.port, open_browser=args.open)


def cmd_bench(args) -> int:
    from .bench import run_all

    if args.repeats < 1:
        raise ValueError(f"repeats: expected an integer >= 1, got {args.repeats}")
    run_all(quick=args.quick, as_json=args.json, repeats=args.repeats, only=args.only,
            markdown=args.markdown)
    return 0


#: Each job of :mod:`scenarios` -> (module, function) that runs it.
SCENARIOS = {
    "paper": ("paper", "paper"), "kesten": ("kesten", "kesten"),
    "value-investors": ("value_investors", "value_investors"),
    "critical": ("critical", "critical"), "always-active": ("always_active", "always_active"),
    "lyapunov": ("lyapunov", "lyapunov"),
    "self-organisation": ("self_organisation", "self_organisation"),
    "phase": ("phase", "phase"),
    "farmer-joshi": ("farmer_joshi", "farmer_joshi"),
}


def _source(module: str) -> ast.Module:
    spec = importlib.util.find_spec(f"{__package__}.{module}")
    with open(spec.origin, encoding="utf-8") as handle:
        return ast.parse(handle.read(), spec.origin)


def source_defaults(module: str, function: str) -> dict:
    """The literal defaults of ``scenarios.<module>.<function>``, read from its signature.

    The source is parsed rather than imported: importing every scenario (scipy, matplotlib,
    Dask) would about double the time ``--help`` takes. A default that is not a literal is
    left out.
    """
    for node in _source(module).body:
        if isinstance(node, ast.FunctionDef) and node.name == function:
            args = node.args
            positional = args.posonlyargs + args.args
            pairs = list(zip(positional[len(positional) - len(args.defaults):], args.defaults))
            pairs += [(a, d) for a, d in zip(args.kwonlyargs, args.kw_defaults) if d is not None]
            out = {}
            for arg, default in pairs:
                try:
                    out[arg.arg] = ast.literal_eval(default)
                except ValueError:
                    continue
            return out
    raise LookupError(f"scenarios.{module} has no function {function}")


#: The scenarios whose ``MIN_STEPS`` bound ``paper --steps`` (``scenarios.paper.paper``
#: checks the same ones; ``tests/scenarios/test_cli.py`` holds the two lists equal).
PAPER_MIN_STEPS_FROM = ("value_investors", "critical", "always_active")


def source_constant(module: str, name: str):
    """A module-level literal constant of ``scenarios.<module>``, read from its source."""
    for node in _source(module).body:
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) else [])
        if any(isinstance(t, ast.Name) and t.id == name for t in targets):
            return ast.literal_eval(node.value)
    raise LookupError(f"scenarios.{module} has no constant {name}")


def scenario_defaults(job: str) -> dict:
    """The defaults of the function behind ``job``; for ``paper``, each scenario's own:
    ``{"steps": {"critical": 3000000, ...}, "seeds": {...}}``."""
    if job != "paper":
        return source_defaults(*SCENARIOS[job])
    out = {"steps": {}, "seeds": {}}
    for name in ("value-investors", "critical", "always-active", "lyapunov",
                 "self-organisation"):
        own = source_defaults(*SCENARIOS[name])
        for size in out:
            if size in own:
                out[size][name] = own[size]
    out["always_active_max_steps"] = source_constant("paper", "ALWAYS_ACTIVE_MAX_STEPS")
    return out


def _size_help(job: str, size: str, text: str, own: dict) -> str:
    if job != "paper":
        return f"{text} (default: {own[size]:_})"
    each = ", ".join(f"{name} {value:_}" for name, value in own[size].items())
    if size == "steps":
        return (f"{text} of every scenario, always-active at most "
                f"{own['always_active_max_steps']:_} (default: each its own: {each})")
    return f"{text} of every scenario that has several (default: each its own: {each})"


def _cores() -> int:
    from .executor import default_workers

    return default_workers()


def build_parser(prog: str = "farmer-abm") -> argparse.ArgumentParser:
    parser = _Parser(prog=prog, description=__doc__.splitlines()[0].replace("``", ""),
                     formatter_class=_Help)
    sub = parser.add_subparsers(dest="job", required=True, parser_class=_Parser)

    sub.add_parser("list", help="list the jobs", root=prog).set_defaults(func=cmd_list)

    def scenario(name, sizes=("steps", "seeds"), extra=None):
        sp = sub.add_parser(name, help=JOBS[name], description=JOBS[name],
                            formatter_class=_Help, root=prog)
        own = scenario_defaults(name)
        if "steps" in sizes:
            sp.add_argument("--steps", type=_integral(), default=None,
                            help=_size_help(name, "steps", "steps of each run", own))
        if "seeds" in sizes:
            sp.add_argument("--seeds", type=_integral(), default=None,
                            help=_size_help(name, "seeds", "independent runs", own))
        if extra:
            extra(sp, own)
        sp.add_argument("--out", default=None, help=f"output folder (default: results/{name})")
        sp.add_argument("--json", action="store_true", help="print summary.json to stdout")
        sp.add_argument("--quiet", action="store_true",
                        help="no progress (bars on a terminal, one line a run otherwise)")
        sp.set_defaults(func=cmd_scenario, scenario=name)
        return sp

    def kesten_args(sp, own):
        sp.add_argument("--n", type=_integral(), default=own["n"], help="value investors N")
        sp.add_argument("--p", type=_real(), default=own["p"], help="activity p")
        sp.add_argument("--alpha", type=_real(), default=own["alpha"], help="c / lambda")

    def cluster_args(sp, own=None):
        sp.add_argument("--workers", type=_integral(), default=None,
                        help="local Dask worker processes (default: one per core, "
                        f"{_cores()} here)")
        sp.add_argument("--scheduler", default=None,
                        help="address of an existing Dask scheduler, tcp://HOST:PORT "
                        "(default: a local cluster of --workers processes)")

    def paper_args(sp, own):
        cluster_args(sp)
        sp.add_argument("--serial", action="store_true",
                        help="run everything in this process, one run after another")

    def model_args(sp):
        sp.add_argument("--value-investors", type=_integral(), default=1000,
                        help="number of value investors")
        sp.add_argument("--trend-followers", type=_integral(), default=0,
                        help="number of trend followers")
        sp.add_argument("--capital", type=_typed(_number_or_kinds, KINDS_FORM), default=0.1,
                        help="c_i: a number, or value=C1,trend=C2 per kind")
        sp.add_argument("--activity", type=_typed(_number_or_kinds, KINDS_FORM), default=9.5e-3,
                        help="p_i: a number, or value=P1,trend=P2 per kind")
        sp.add_argument("--lag", type=_typed(_lag, LAG_FORM), default=1,
                        help="trend-follower lag: N, MIN:MAX (uniform), or a list N1,N2,...")
        sp.add_argument("--liquidity", type=_real(), default=1.0,
                        help="the market maker's lambda")
        sp.add_argument("--value-noise", type=_real(), default=0.1,
                        help="sd of the fundamental's increments, sigma_eta")
        sp.add_argument("--price-noise", type=_real(), default=0.0,
                        help="sd of the impact function's noise, sigma_xi")

    scenario("paper", extra=paper_args)
    scenario("kesten", sizes=(), extra=kesten_args)
    scenario("value-investors")
    scenario("critical")
    scenario("always-active", sizes=("steps",))
    scenario("lyapunov", sizes=("steps",))
    scenario("self-organisation")
    scenario("farmer-joshi")

    sim = sub.add_parser("simulate", help=JOBS["simulate"], description=JOBS["simulate"],
                         formatter_class=_Help, root=prog)
    model_args(sim)
    sim.add_argument("--steps", type=_integral(), default=None,
                     help="steps to run (default: 100_000; with --resume: the run's own total)")
    sim.add_argument("--seed", type=_integral(), default=None,
                     help="generator seed (default: fresh, recorded in summary.json)")
    from market.model import ENGINES

    sim.add_argument("--engine", choices=ENGINES, default="auto",
                     help="which engine runs the market")
    sim.add_argument("--out", default=None, help="output folder (default: results/simulate)")
    sim.add_argument("--format", choices=("parquet", "csv"), default="parquet",
                     help="series file: series.parquet (a folder of parts) or series.csv")
    sim.add_argument("--chunk-steps", type=_integral(), default=1_000_000,
                     help="steps written at a time when streaming (runs of 2_000_000 steps "
                     "or more, or with checkpoints, stream)")
    sim.add_argument("--checkpoint-every", type=_integral(),
                     default=None, help="checkpoint every N steps (streams the run; default: none, "
                     "only by time)")
    sim.add_argument("--checkpoint-seconds", type=_real(),
                     default=None, help="checkpoint every T seconds (streaming default 60)")
    sim.add_argument("--resume", default=None, metavar="DIR",
                     help="continue the killed or interrupted run saved in DIR "
                     "(default: start a new run)")
    sim.add_argument("--accept-code-change", action="store_true",
                     help="with --resume: continue a checkpoint written by other code (the "
                     "continuation then need not equal the interrupted run)")
    sim.add_argument("--json", action="store_true", help="print summary.json to stdout")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(func=cmd_simulate)

    sw = sub.add_parser("sweep", help=JOBS["sweep"], description=JOBS["sweep"],
                        formatter_class=_Help, root=prog)
    sw.add_argument("spec", help="the sweep's TOML file (example: docs/sweep-example.toml)")
    sw.add_argument("--out", default=None, help="folder (default: results/sweep-NAME); "
                    "rerun over the same folder to resume")
    cluster_args(sw)
    sw.add_argument("--retry-failed", action="store_true", help="run failed cells again")
    sw.add_argument("--json", action="store_true", help="print the table as JSON")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)

    ca = sub.add_parser("calibrate", help=JOBS["calibrate"], description=JOBS["calibrate"],
                        formatter_class=_Help, root=prog)
    ca.add_argument("spec", help="the calibration's TOML file (example: "
                    "docs/calibration-example.toml)")
    ca.add_argument("--out", default=None, help="folder (default: results/calibration-NAME); "
                    "rerun over the same folder to resume")
    cluster_args(ca)
    ca.add_argument("--json", action="store_true", help="print result.json to stdout")
    ca.add_argument("--quiet", action="store_true", help="no progress bar")
    ca.set_defaults(func=cmd_calibrate)

    fa = sub.add_parser("facts", help=JOBS["facts"], description=JOBS["facts"],
                        formatter_class=_Help, root=prog)
    fa.add_argument("--data", action="append", default=None, metavar="SOURCE",
                    help="sp500, nasdaq or a CSV/Parquet file of prices; repeat for several "
                    "(default: sp500, none with --simulate)")
    fa.add_argument("--date-column", default="Date", help="date column of a file")
    fa.add_argument("--price-column", default=None,
                    help="price column of a file (default: Adj Close, Close, close, price or "
                    "Price)")
    fa.add_argument("--volume-column", default=None,
                    help="volume column of a file (default: none; Volume for sp500, nasdaq)")
    fa.add_argument("--simulate", action="store_true",
                    help="add a series of the model with the parameters below")
    fa.add_argument("--model", choices=("farmer", "farmer-joshi"), default="farmer",
                    help="the simulated market: farmer (the flags below) or farmer-joshi "
                    "(scenarios.farmer_joshi.TABLE_1, changed by --param)")
    fa.add_argument("--param", action="append", default=None, metavar="NAME=VALUE",
                    help="a farmer-joshi parameter, repeatable: entry=2, entry.max=3, "
                    "lag=1:100, value_investors=600, ... (default: none, Table 1 as it is)")
    model_args(fa)
    fa.set_defaults(defaults={dest: fa.get_default(dest) for dest in LINEAR_FLAGS})
    fa.add_argument("--steps-per-day", type=_integral(), default=1,
                    help="model steps summed into one day's return")
    fa.add_argument("--days", type=_integral(), default=None,
                    help="days simulated (default: as many as the first data source)")
    fa.add_argument("--bootstrap", type=_integral(), default=500,
                    help="stationary-bootstrap resamples for the standard errors")
    fa.add_argument("--seed", type=_integral(), default=0,
                    help="root seed of the simulation and the bootstraps")
    fa.add_argument("--plot", default=None, metavar="FILE.png",
                    help="write the side-by-side figure (default: none)")
    fa.add_argument("--json", action="store_true",
                    help="every statistic with its standard error, as JSON")
    fa.set_defaults(func=cmd_facts)

    ph = sub.add_parser("phase", help=JOBS["phase"], description=JOBS["phase"],
                        formatter_class=_Help, root=prog)
    own = scenario_defaults("phase")
    ph.add_argument("--steps", type=_integral(), default=None,
                    help=_size_help("phase", "steps", "steps a run and of each lambda_1", own))
    ph.add_argument("--points", type=_integral(), default=None,
                    help=_size_help("phase", "points", "grid values of capital and of activity",
                                    own))
    ph.add_argument("--seeds", type=_integral(), default=None,
                    help=_size_help("phase", "seeds", "runs a grid point", own))
    ph.add_argument("--out", default=None, help="output folder (default: results/phase)")
    cluster_args(ph)
    ph.add_argument("--json", action="store_true", help="print summary.json to stdout")
    ph.add_argument("--quiet", action="store_true", help="no progress bar")
    ph.set_defaults(func=cmd_phase)

    dash = sub.add_parser("dashboard", help=JOBS["dashboard"], description=JOBS["dashboard"],
                          formatter_class=_Help, root=prog)
    dash.add_argument("--host", default="127.0.0.1", help="address to listen on")
    dash.add_argument("--port", type=_integral(), default=None,
                      help="port (default: a free one)")
    dash.add_argument("--open", action="store_true", help="open the page in a browser")
    dash.set_defaults(func=cmd_dashboard)

    bench = sub.add_parser("bench", help=JOBS["bench"], description=JOBS["bench"],
                           formatter_class=_Help, root=prog)
    bench.add_argument("--quick", action="store_true", help="small sizes, for a smoke check")
    bench.add_argument("--repeats", type=_integral(), default=3,
                       help="timed runs per configuration")
    bench.add_argument("--only", default=None,
                       choices=("calibrate", "sweep", "farmer-joshi", "paper"),
                       help="run this benchmark alone (calibrate: the example calibration, "
                       "minutes, not in the default run; sweep: the sweep's overhead; "
                       "farmer-joshi: the Table 1 threshold market on every engine and the "
                       "floor kernel; paper: python run.py paper, each repeat a new process "
                       "with its own cluster; default: all but calibrate)")
    bench.add_argument("--json", action="store_true",
                       help="print the results as JSON (the summary's rows and its Markdown "
                       "included)")
    bench.add_argument("--markdown", action="store_true",
                       help="print the summary table as Markdown (to quote it verbatim)")
    bench.set_defaults(func=cmd_bench)
    return parser


#: Top-level modules of the optional extras -> the extra that installs them.
EXTRAS = {"solara": "viz", "uvicorn": "viz", "ipyvuetify": "viz", "ipywidgets": "viz",
          "reacton": "viz", "altair": "viz", "solara_assets": "viz"}


def missing_extra(exc: BaseException) -> tuple[str, str] | None:
    """``(module, extra)`` when ``exc`` (or what caused it) is a module of an optional
    extra that is not installed; None for any other error, which is a bug to show whole."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, ModuleNotFoundError) and exc.name:
            top = exc.name.partition(".")[0]
            if top in EXTRAS:
                return top, EXTRAS[top]
        exc = exc.__cause__ or exc.__context__
    return None


def main(argv=None, prog: str = "farmer-abm") -> int:
    """Run the command line; return the exit status (see the module docstring).

    Every message on stderr starts with ``prog:`` (``run.py: error: ...`` for a bad
    argument, exit 2).
    """
    parser = build_parser(prog)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(_join_negative_values(argv))
    args.prog = prog
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"{prog}: error: {_flag_message(str(exc))}", file=sys.stderr)
        return EXIT_BAD_ARGUMENT
    except ImportError as exc:
        missing = missing_extra(exc)
        if missing is None:
            raise
        module, extra = missing
        print(f"{prog}: error: {args.job} needs the {extra} extra, and {module} is not "
              f"installed: pip install \"farmer-abm[{extra}]\" (in a checkout: pip install "
              f"-e \".[{extra}]\")", file=sys.stderr)
        return EXIT_BAD_ARGUMENT
    except OSError as exc:
        print(f"{prog}: error: cannot write the output: {exc}", file=sys.stderr)
        return EXIT_BAD_ARGUMENT
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def entry() -> None:
    """The ``farmer-abm`` console script."""
    sys.exit(main())
