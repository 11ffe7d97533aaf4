"""The command-line options of ``wamopd compare`` and the config they describe.

Examples:
    >>> import argparse
    >>> from torchrl_wamopd.compare.args import add_compare_arguments, compare_config_from_args
    >>> args = add_compare_arguments(argparse.ArgumentParser()).parse_args(["--seeds", "3"])
    >>> compare_config_from_args(args).num_seeds
    3
"""

from __future__ import annotations

import argparse

from torchrl_wamopd.compare.config import METHODS, CompareConfig

__all__ = ["add_compare_arguments", "compare_config_from_args"]


def add_compare_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the options of ``wamopd compare`` / ``examples/compare_opd_vs_ppo.py``.

    Examples:
        >>> p = add_compare_arguments(argparse.ArgumentParser())
        >>> args = p.parse_args(["--seeds", "2", "--wam-budgets", "1280", "--ppo-frames", "4000"])
        >>> cfg = compare_config_from_args(args)
        >>> cfg.num_seeds, cfg.wam_budgets, cfg.ppo_frames, cfg.methods == METHODS
        (2, (1280,), 4000, True)
    """
    d = CompareConfig()
    a = parser.add_argument
    a("--task", default=d.task, help="ManiSkill task with a packaged release")
    a("--release", default=None, help="release folder (default: the task's packaged one)")
    a("--seeds", type=int, default=d.num_seeds, help="held-out scene seeds (x banks = units)")
    a("--first-seed", type=int, default=d.first_seed, help="offset from EVAL_SEED_BASE")
    a("--banks", type=int, nargs="+", default=list(d.banks), help="locked noise banks")
    a("--max-macro-steps", type=int, default=d.max_macro_steps, help="eval episode length")
    a("--methods", nargs="+", default=list(d.methods), choices=list(METHODS))
    a("--wam-budgets", type=int, nargs="+", default=list(d.wam_budgets),
      help="env-step budgets of OPD iterative and PPO post-training (rounded to OPD rounds)")  # fmt: skip
    a("--opd-trajectories", type=int, default=d.opd_trajectories)
    a("--opd-contexts", type=int, default=d.opd_contexts)
    a("--opd-epochs", type=int, default=d.opd_epochs)
    a("--opd-batch-size", type=int, default=d.opd_batch_size)
    a("--opd-lr", type=float, default=d.opd_lr)
    a("--opd-calibration", type=int, default=d.opd_calibration_trajectories,
      help="OPD calibration trajectories")  # fmt: skip
    a("--no-opd-screen", action="store_true", help="OPD without screening selection")
    a("--beta-schedule", default=d.iterative_beta_schedule,
      choices=["none", "constant", "exponential"], help="OPD iterative DAgger mixing")  # fmt: skip
    a("--beta0", type=float, default=d.iterative_beta0)
    a("--ppo-student-reward", choices=["dense", "sparse"], default=d.ppo_student_reward)
    a("--ppo-student-lr", type=float, default=d.ppo_student_lr)
    a("--ppo-budgets", type=int, nargs="*", default=[],
      help="PPO-from-scratch budgets (default: --ppo-points log-spaced up to --ppo-frames)")  # fmt: skip
    a("--ppo-frames", type=int, default=d.ppo_frames)
    a("--ppo-points", type=int, default=d.ppo_points)
    a("--ppo-frames-per-batch", type=int, default=d.ppo_frames_per_batch)
    a("--ppo-minibatches", type=int, default=d.ppo_num_minibatches)
    a("--seed", type=int, default=d.seed, help="seeds every training run")
    a("--threads", type=int, default=d.num_threads, help="torch intra-op threads")
    a("--out", default="outputs/compare", help="output folder (a rerun resumes it)")
    a("--no-progress", action="store_true", help="hide progress bars")
    return parser


def compare_config_from_args(args: argparse.Namespace) -> CompareConfig:
    """The :class:`CompareConfig` that :func:`add_compare_arguments` flags describe."""
    return CompareConfig(
        task=args.task,
        release=args.release,
        num_seeds=args.seeds,
        first_seed=args.first_seed,
        banks=tuple(args.banks),
        max_macro_steps=args.max_macro_steps,
        methods=tuple(args.methods),
        wam_budgets=tuple(args.wam_budgets),
        opd_trajectories=args.opd_trajectories,
        opd_contexts=args.opd_contexts,
        opd_epochs=args.opd_epochs,
        opd_batch_size=args.opd_batch_size,
        opd_lr=args.opd_lr,
        opd_screen=not args.no_opd_screen,
        opd_calibration_trajectories=args.opd_calibration,
        iterative_beta_schedule=args.beta_schedule,
        iterative_beta0=args.beta0,
        ppo_student_reward=args.ppo_student_reward,
        ppo_student_lr=args.ppo_student_lr,
        ppo_budgets=tuple(args.ppo_budgets),
        ppo_frames=args.ppo_frames,
        ppo_points=args.ppo_points,
        ppo_frames_per_batch=args.ppo_frames_per_batch,
        ppo_num_minibatches=args.ppo_minibatches,
        seed=args.seed,
        num_threads=args.threads,
    )
