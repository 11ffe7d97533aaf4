"""torchrl_wamopd.baselines: PPO built from TorchRL parts, to compare OPD against.

Examples:
    >>> from torchrl_wamopd.baselines import PPOConfig
    >>> PPOConfig().control_mode
    'pd_joint_delta_pos'
"""

from torchrl_wamopd.baselines.ppo import (
    PPOConfig,
    add_ppo_arguments,
    config_from_args,
    evaluate_policy,
    load_ppo_checkpoint,
    make_ppo_env,
    make_ppo_modules,
    run_from_args,
    train_ppo,
)

__all__ = [
    "PPOConfig",
    "add_ppo_arguments",
    "config_from_args",
    "evaluate_policy",
    "load_ppo_checkpoint",
    "make_ppo_env",
    "make_ppo_modules",
    "run_from_args",
    "train_ppo",
]
