"""The ``wamopd ppo`` and ``wamopd ppo-student`` options: flags mirroring the config dataclasses.

Budgets (``--frames``, ``--frames-per-batch``) are env control steps for both
commands; for ``ppo-student`` they must be multiples of the student's chunk.

Examples:
    >>> import argparse
    >>> from torchrl_wamopd.baselines.ppo_cli import add_student_ppo_arguments
    >>> p = add_student_ppo_arguments(argparse.ArgumentParser())
    >>> student_config_from_args(p.parse_args(["--frames", "3200"])).total_frames
    3200
"""

from __future__ import annotations

import argparse
import json

__all__ = [
    "PPO_FLAGS",
    "STUDENT_PPO_FLAGS",
    "add_ppo_arguments",
    "add_student_ppo_arguments",
    "config_from_args",
    "run_from_args",
    "run_student_from_args",
    "student_config_from_args",
]

#: ``wamopd ppo`` flag ``dest`` -> :class:`~torchrl_wamopd.baselines.PPOConfig` field.
PPO_FLAGS = {
    "task": "task",
    "frames": "total_frames",
    "frames_per_batch": "frames_per_batch",
    "workers": "num_workers",
    "reward": "reward",
    "max_episode_steps": "max_episode_steps",
    "lr": "lr",
    "gamma": "gamma",
    "gae_lambda": "gae_lambda",
    "update_epochs": "update_epochs",
    "num_minibatches": "num_minibatches",
    "eval_every": "eval_every",
    "eval_episodes": "eval_episodes",
    "seed": "seed",
    "logger": "logger",
}

#: ``wamopd ppo-student`` flag ``dest`` -> :class:`~torchrl_wamopd.baselines.StudentPPOConfig` field.
STUDENT_PPO_FLAGS = {
    "task": "task",
    "frames": "total_frames",
    "frames_per_batch": "frames_per_batch",
    "reward": "reward",
    "max_macro_steps": "max_macro_steps",
    "lr": "lr",
    "lora_rank": "lora_rank",
    "eval_every": "eval_every",
    "eval_episodes": "eval_episodes",
    "seed": "seed",
    "logger": "logger",
}


def _common(parser: argparse.ArgumentParser, d, what: str) -> None:
    parser.add_argument("--task", default=d.task, help="ManiSkill task id")
    parser.add_argument(
        "--config", default=None, help=f"{what} JSON (flags given on the command line win)"
    )


def _run_control(parser: argparse.ArgumentParser, d, out: str, resume: str) -> None:
    parser.add_argument("--eval-every", type=int, default=d.eval_every)
    parser.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--logger", default=d.logger, help="TorchRL logger type")
    parser.add_argument("--out", default=out, help="run folder")
    parser.add_argument("--resume", action="store_true", help=resume)
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def add_ppo_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the ``wamopd ppo`` options to ``parser`` (flags mirror :class:`PPOConfig`).

    Examples:
        >>> import argparse
        >>> p = add_ppo_arguments(argparse.ArgumentParser())
        >>> args = p.parse_args(["--task", "PushCube-v1", "--frames", "5000", "--workers", "1"])
        >>> config_from_args(args).total_frames, config_from_args(args).num_workers
        (5000, 1)
    """
    from torchrl_wamopd.baselines.ppo import PPOConfig

    d = PPOConfig()
    _common(parser, d, "PPOConfig")
    parser.add_argument(
        "--frames", type=int, default=d.total_frames, help="env control steps to train"
    )
    parser.add_argument(
        "--frames-per-batch", type=int, default=d.frames_per_batch, help="env control steps"
    )
    parser.add_argument("--workers", type=int, default=d.num_workers, help="CPU env processes")
    parser.add_argument("--reward", choices=("dense", "sparse"), default=d.reward)
    parser.add_argument("--max-episode-steps", type=int, default=None)
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--gamma", type=float, default=d.gamma)
    parser.add_argument("--gae-lambda", type=float, default=d.gae_lambda)
    parser.add_argument("--update-epochs", type=int, default=d.update_epochs)
    parser.add_argument("--num-minibatches", type=int, default=d.num_minibatches)
    _run_control(parser, d, "outputs/ppo", "continue from OUT/checkpoint.pt")
    return parser


def add_student_ppo_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the options of a ``wamopd ppo-student`` command (flags mirror :class:`StudentPPOConfig`).

    Examples:
        >>> import argparse
        >>> p = add_student_ppo_arguments(argparse.ArgumentParser())
        >>> args = p.parse_args(["--task", "PushCube-v1", "--frames", "400"])
        >>> student_config_from_args(args).total_frames, args.release
        (400, None)
    """
    from torchrl_wamopd.baselines.ppo_student import StudentPPOConfig

    d = StudentPPOConfig()
    _common(parser, d, "StudentPPOConfig")
    parser.add_argument(
        "--release", default=None, help="release folder (default: the task's packaged release)"
    )
    parser.add_argument(
        "--frames",
        type=int,
        default=d.total_frames,
        help="env control steps to train (a multiple of the student's chunk)",
    )
    parser.add_argument(
        "--frames-per-batch",
        type=int,
        default=d.frames_per_batch,
        help="env control steps per PPO batch (a multiple of the student's chunk)",
    )
    parser.add_argument("--reward", choices=("dense", "sparse"), default=d.reward)
    parser.add_argument("--max-macro-steps", type=int, default=None)
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--lora-rank", type=int, default=d.lora_rank)
    _run_control(parser, d, "outputs/ppo_student", "continue from OUT")
    return parser


def config_from_args(args: argparse.Namespace):
    """The :class:`PPOConfig` of parsed :func:`add_ppo_arguments` flags.

    With ``--config FILE.json`` the file sets every field the flags given on the
    command line do not.
    """
    from torchrl_wamopd.baselines.ppo import PPOConfig
    from torchrl_wamopd.utils.cliargs import layered_config

    return layered_config(PPOConfig, args, PPO_FLAGS)


def student_config_from_args(args: argparse.Namespace):
    """The :class:`StudentPPOConfig` of :func:`add_student_ppo_arguments` flags.

    With ``--config FILE.json`` the file sets every field the flags given on the
    command line do not.
    """
    from torchrl_wamopd.baselines.ppo_student import StudentPPOConfig
    from torchrl_wamopd.utils.cliargs import layered_config

    return layered_config(StudentPPOConfig, args, STUDENT_PPO_FLAGS)


def _print_summary(summary: dict) -> None:
    print(json.dumps({k: v for k, v in summary.items() if k != "history"}, indent=2))


def run_from_args(args: argparse.Namespace) -> int:
    """Runs ``wamopd ppo``: trains, prints the summary (without history), returns 0."""
    from torchrl_wamopd.baselines.ppo import train_ppo

    summary = train_ppo(
        config_from_args(args),
        out_dir=args.out,
        resume=args.resume,
        progress=not args.no_progress,
    )
    _print_summary(summary)
    return 0


def run_student_from_args(args: argparse.Namespace) -> int:
    """Loads the released student and codec (:class:`~torchrl_wamopd.releases.Release`), trains, prints.

    The budgets are env control steps (``budget_unit="env_steps"``).
    """
    from torchrl_wamopd.baselines.ppo_student import train_student_ppo
    from torchrl_wamopd.releases import Release

    rel = Release.load(args.task, path=args.release)
    student, codec = rel.student, rel.codec
    summary = train_student_ppo(
        student_config_from_args(args),
        student=student,
        codec=codec,
        out_dir=args.out,
        resume=args.resume,
        progress=not args.no_progress,
        budget_unit="env_steps",
    )
    _print_summary(summary)
    return 0
