"""The options of ``wamopd ppo`` and ``wamopd ppo-student``, derived from their dataclasses.

Examples:
    >>> import argparse
    >>> args = add_ppo_arguments(argparse.ArgumentParser()).parse_args(["--frames", "4000"])
    >>> ppo_config_from_args(args).total_frames
    4000
"""

from __future__ import annotations

import argparse

from torchrl_wamopd.cli.flags_base import config_option as _config_option
from torchrl_wamopd.cli.flags_base import flag_names as _names
from torchrl_wamopd.cli.flags_base import run_control as _run_control
from torchrl_wamopd.utils.cliargs import Flag, add_config_flags, resolve_layers

__all__ = [
    "PPO_FLAGS",
    "STUDENT_PPO_FLAGS",
    "add_ppo_arguments",
    "add_student_ppo_arguments",
    "ppo_config_from_args",
    "student_ppo_config_from_args",
]

#: ``wamopd ppo`` -> :class:`~torchrl_wamopd.baselines.PPOConfig`.
PPO_FLAGS = (
    Flag("task"),
    Flag("total_frames", "--frames"),
    Flag("frames_per_batch"),
    Flag("num_workers", "--workers"),
    Flag("reward", choices=("dense", "sparse")),
    Flag("max_episode_steps"),
    Flag("update.lr", "--lr"),
    Flag("update.gamma", "--gamma"),
    Flag("update.gae_lambda", "--gae-lambda"),
    Flag("update.update_epochs", "--update-epochs"),
    Flag("update.num_minibatches", "--num-minibatches"),
    Flag("run.eval_every", "--eval-every"),
    Flag("run.eval_episodes", "--eval-episodes"),
    Flag("seed"),
    Flag("run.logger", "--logger"),
)

#: ``wamopd ppo-student`` -> :class:`~torchrl_wamopd.baselines.StudentPPOConfig`.
STUDENT_PPO_FLAGS = (
    Flag("task"),
    Flag("total_frames", "--frames"),
    Flag("frames_per_batch"),
    Flag("reward", choices=("dense", "sparse")),
    Flag("max_macro_steps"),
    Flag("update.lr", "--lr"),
    Flag("lora_rank"),
    Flag("lora_alpha"),
    Flag("init_adapters"),
    Flag("run.eval_every", "--eval-every"),
    Flag("run.eval_episodes", "--eval-episodes"),
    Flag("seed"),
    Flag("run.logger", "--logger"),
)


def add_ppo_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``wamopd ppo`` options (budgets in env control steps).

    Examples:
        >>> import argparse
        >>> p = add_ppo_arguments(argparse.ArgumentParser())
        >>> args = p.parse_args(["--task", "PushCube-v1", "--frames", "5000", "--workers", "1"])
        >>> ppo_config_from_args(args).total_frames, ppo_config_from_args(args).num_workers
        (5000, 1)
    """
    from torchrl_wamopd.baselines.ppo_config import PPOConfig

    _config_option(parser, "PPOConfig")
    add_config_flags(parser, PPOConfig, PPO_FLAGS)
    _run_control(parser, "outputs/ppo", resume="continue from OUT/checkpoint.pt")
    return parser


def ppo_config_from_args(args: argparse.Namespace):
    """The :class:`~torchrl_wamopd.baselines.PPOConfig` of :func:`add_ppo_arguments`."""
    from torchrl_wamopd.baselines.ppo_config import PPOConfig

    return resolve_layers(PPOConfig, args, _names(PPO_FLAGS))


def add_student_ppo_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``wamopd ppo-student`` options (budgets: env control steps, multiples of the chunk).

    Examples:
        >>> import argparse
        >>> p = add_student_ppo_arguments(argparse.ArgumentParser())
        >>> args = p.parse_args(["--task", "PushCube-v1", "--frames", "3200"])
        >>> student_ppo_config_from_args(args).total_frames, args.release
        (3200, None)
    """
    from torchrl_wamopd.baselines.ppo_config import StudentPPOConfig

    _config_option(parser, "StudentPPOConfig")
    parser.add_argument(
        "--release",
        default=None,
        help="release folder or packaged release name (default: the task's packaged one)",
    )
    add_config_flags(parser, StudentPPOConfig, STUDENT_PPO_FLAGS)
    _run_control(parser, "outputs/ppo_student", resume="continue from OUT")
    return parser


def student_ppo_config_from_args(args: argparse.Namespace):
    """The :class:`~torchrl_wamopd.baselines.StudentPPOConfig` of the ``ppo-student`` options."""
    from torchrl_wamopd.baselines.ppo_config import StudentPPOConfig

    return resolve_layers(StudentPPOConfig, args, _names(STUDENT_PPO_FLAGS))
