"""How long ``wamopd --help`` and each ``wamopd <command> --help`` take.

Each help is run in a fresh subprocess (the cost a user pays: interpreter start-up
plus the imports of that command's parser), ``--repeats`` times; the median is
printed with its ratio to the target (1.5 s: the help of a command line should not
wait for torch to load). Sub-commands are read from the parser itself, so a new
command is timed without editing this script.

Example::

    OMP_NUM_THREADS=1 python benchmarks/cli_help.py --repeats 3

Measured on this project's 2-core CPU with two training runs busy on both cores (load
about 5): every help in 0.08 to 0.19 s (ratios 0.06 to 0.13), where the same helps took
8.3 to 10.2 s (ratios 5.5 to 6.8) when the parser imported every command's dependencies
(torch, TorchRL, ManiSkill) up front.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

TARGET_S = 1.5


def help_seconds(args: list[str], repeats: int) -> float:
    """Median wall time of ``python -m torchrl_wamopd.cli *args`` over ``repeats`` runs."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "torchrl_wamopd.cli", *args],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per help (median)")
    parser.add_argument("--commands", nargs="*", default=None, help="default: every command")
    opts = parser.parse_args()

    from torchrl_wamopd.cli.parser import COMMANDS

    commands = list(COMMANDS) if opts.commands is None else opts.commands
    rows = [("wamopd --help", ["--help"])]
    rows += [(f"wamopd {c} --help", [c, "--help"]) for c in commands]
    worst = 0.0
    print(f"{'command':<34} {'median s':>9} {'/ target':>9}")
    for label, args in rows:
        s = help_seconds(args, opts.repeats)
        worst = max(worst, s / TARGET_S)
        print(f"{label:<34} {s:9.2f} {s / TARGET_S:9.2f}", flush=True)
    print(f"target {TARGET_S} s; worst ratio {worst:.2f} ({'met' if worst <= 1 else 'missed'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
