"""``python run.py paper`` timed as a user runs it: a new process, its own Dask cluster.

Each repeat runs the command line's ``paper`` job (``farmer-abm paper --quiet``) in a new Python
process, into a fresh folder, and records its wall time and the CPU time of the process and of
everything it started (the cluster's worker processes included: ``os.wait4`` reports the
resources of the child and of its descendants it waited for). Before the first repeat a
small paper (``--steps 10000 --seeds 1 --serial``) fills the numba cache, so that no repeat
compiles. ``quick`` times that small paper instead of the default one, on the local cluster.

The repeats must give the same numbers (with ``quick``, those of the serial warm-up too):
every ``summary.json`` with its ``wall_seconds`` left out, and every CSV file byte for byte,
are compared with the first repeat's, and a difference is an error (the paper's numbers do
not depend on the run). Figures (PNG) and ``REPORT.md``,
which quote times, are not compared.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from .engine import cli_command, progress
from .summary import add_spread

__all__ = ["run", "print_table", "timed", "differences", "TARGETS", "QUICK_ARGS"]

#: The issue's target for the default paper on this 2-core machine (seconds, wall).
TARGETS = {"wall_seconds": 60.0}

#: The sizes of the small paper: the warm-up of every run, and what ``quick`` times.
QUICK_ARGS = ("--steps", "10000", "--seeds", "1")


def timed(cmd: list, what: str) -> dict:
    """Run ``cmd``; its wall seconds and the CPU seconds of it and of the processes it waited
    for (``os.wait4``). A failure raises ``RuntimeError`` with its stderr. Interrupted
    (Ctrl-C), it interrupts the child too, as a Ctrl-C at a terminal would (the paper then
    cancels its tasks and closes its cluster), and kills it if it has not ended 10 s later."""
    # stderr to a file, not a pipe: a pipe read to its end could wait on a grandchild that
    # inherited it and outlived the child.
    with tempfile.TemporaryFile() as err_file:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file)
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        except BaseException:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            raise
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        err_file.seek(0)
        err = err_file.read().decode(errors="replace")
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child {what} failed (exit {proc.returncode}):\n{err}")
    return {"wall_seconds": wall, "cpu_seconds": usage.ru_utime + usage.ru_stime,
            "user_seconds": usage.ru_utime, "system_seconds": usage.ru_stime}


def _paper(out: Path, *args) -> dict:
    """Run ``paper --out out --quiet *args`` in a new process (:func:`timed`)."""
    return timed(cli_command("paper", "--out", out, "--quiet", *args),
                 "paper " + " ".join(args))


def _without_wall(data):
    if isinstance(data, dict):
        return {k: _without_wall(v) for k, v in data.items() if k != "wall_seconds"}
    if isinstance(data, list):
        return [_without_wall(v) for v in data]
    return data


def differences(a: Path, b: Path) -> list[str]:
    """Files of the paper folder ``a`` whose numbers differ in ``b`` (module docstring):
    relative paths, a missing or extra file included."""
    def files(root):
        return {p.relative_to(root).as_posix() for p in root.rglob("*")
                if p.suffix in (".json", ".csv") and p.is_file()}
    names_a, names_b = files(a), files(b)
    out = sorted(names_a ^ names_b)
    for name in sorted(names_a & names_b):
        pa, pb = a / name, b / name
        if name.endswith(".json"):
            same = _without_wall(json.loads(pa.read_text())) == _without_wall(
                json.loads(pb.read_text()))
        else:
            same = pa.read_bytes() == pb.read_bytes()
        if not same:
            out.append(name)
    return out


def run(quick: bool = False, repeats: int = 3, echo: bool = True) -> dict:
    """Time ``repeats`` papers (the small one with ``quick``); see the module docstring.

    The row's ``identical_numbers`` is True when the folders compared gave the same numbers,
    None when there was only one to compare (one repeat of the default paper).
    """
    args = QUICK_ARGS if quick else ()
    show = progress if echo else (lambda text: None)
    with tempfile.TemporaryDirectory(prefix="farmer-paper-bench-") as tmp:
        tmp = Path(tmp)
        try:
            show("paper: warm-up (small, serial)")
            _paper(tmp / "warm-up", *QUICK_ARGS, "--serial")
            runs = []
            for i in range(repeats):
                show(f"paper: repeat {i + 1} of {repeats}")
                runs.append(_paper(tmp / f"repeat-{i}", *args))
        finally:
            show("")
        # The small warm-up ran serially at the sizes of a quick repeat: its numbers too.
        base = "warm-up" if quick else "repeat-0"
        others = [f"repeat-{i}" for i in range(repeats) if f"repeat-{i}" != base]
        differ = {name: d for name in others if (d := differences(tmp / base, tmp / name))}
    if differ:
        raise RuntimeError(f"paper runs gave different numbers: {differ}")
    row = {"config": "small (" + " ".join(QUICK_ARGS) + ")" if quick else "default sizes",
           "workers": "local cluster, one per core", "repeats": repeats,
           "identical_numbers": True if others else None}
    for key in ("wall_seconds", "cpu_seconds", "user_seconds", "system_seconds"):
        add_spread(row, key, [r[key] for r in runs])
    result = {"rows": [row], "targets": {} if quick else dict(TARGETS)}
    if echo:
        print_table(result)
    return result


def print_table(result: dict) -> None:
    print("\npython run.py paper, a new process each time (median [min - max] of the repeats)")
    for row in result["rows"]:
        print(f"  {row['config']}: wall {row['wall_seconds']:.1f} s "
              f"[{row['wall_seconds_min']:.1f} - {row['wall_seconds_max']:.1f}], CPU "
              f"{row['cpu_seconds']:.1f} s (system {row['system_seconds']:.1f}), "
              f"{row['repeats']} repeat(s)"
              + {True: ", the same numbers in each", None: ""}[row["identical_numbers"]])
