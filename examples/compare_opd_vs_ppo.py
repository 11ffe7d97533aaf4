"""OPD vs PPO at matched env-step budgets on one task, evaluated exactly paired (issue #9).

Runs, from the task's release: OPD with the paper's fixed package, OPD iterative
at increasing budgets, PPO post-training of the same student at the same budgets,
and PPO from scratch on state observations at log-spaced budgets; evaluates every
checkpoint, the released teacher and the released student on the same held-out
scene seeds x noise banks; writes ``compare.{json,md,png}`` to ``--out`` and prints
the env steps each method needs to reach the teacher's success. A rerun with the
same flags skips the finished points. The logic lives in
:mod:`torchrl_wamopd.compare` (also ``wamopd compare``).

Small run (about 2 min on one core)::

    python examples/compare_opd_vs_ppo.py --seeds 2 --banks 0 --max-macro-steps 4 \\
        --wam-budgets 64 --opd-contexts 8 --opd-trajectories 2 --opd-epochs 1 \\
        --opd-calibration 0 --ppo-budgets 400 800 --ppo-frames-per-batch 400 \\
        --out outputs/compare_small

Medium run (``docs/results/compare_pushcube``, about 35 min on one core)::

    python examples/compare_opd_vs_ppo.py --task PushCube-v1 --seeds 10 --banks 0 1 \\
        --wam-budgets 1280 3840 12800 --ppo-frames 100000 --ppo-points 5 \\
        --out docs/results/compare_pushcube
"""

from __future__ import annotations

import argparse
import sys

from torchrl_wamopd.cli.flags import add_compare_arguments, compare_config_from_args
from torchrl_wamopd.compare import print_summary, run_comparison
from torchrl_wamopd.utils.gc_freeze import freeze_long_lived


def main(argv: list[str] | None = None) -> int:
    parser = add_compare_arguments(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    args = parser.parse_args(argv)
    freeze_long_lived()  # ManiSkill's gc.collect() at each scene build then skips the imports
    record = run_comparison(
        compare_config_from_args(args),
        out_dir=args.out,
        progress=not args.no_progress,
        command="python examples/compare_opd_vs_ppo.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
    )
    print_summary(record, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
