"""torchrl_wamopd.baselines: PPO built from TorchRL parts, to compare OPD against.

* :mod:`~torchrl_wamopd.baselines.ppo`: PPO from scratch on state observations
  (ManiSkill's reference hyper-parameters, CPU env processes).
* :mod:`~torchrl_wamopd.baselines.ppo_student`: PPO post-training of a released
  student through the same JointLoRA adapters as OPD.

Examples:
    >>> from torchrl_wamopd.baselines import PPOConfig, StudentPPOConfig
    >>> PPOConfig().control_mode, StudentPPOConfig().reward
    ('pd_joint_delta_pos', 'sparse')
"""

from torchrl_wamopd.baselines.ppo import (
    PPOConfig,
    SnapshotKeys,
    add_ppo_arguments,
    config_from_args,
    evaluate_policy,
    load_ppo_actor,
    load_ppo_checkpoint,
    make_ppo_env,
    make_ppo_modules,
    ppo_update,
    run_from_args,
    train_ppo,
)
from torchrl_wamopd.baselines.ppo_student import (
    ChunkGaussianScale,
    HistoryCritic,
    StudentPPOConfig,
    add_student_ppo_arguments,
    make_student_env,
    make_student_ppo_modules,
    run_student_from_args,
    student_config_from_args,
    train_student_ppo,
)

__all__ = [
    "ChunkGaussianScale",
    "HistoryCritic",
    "PPOConfig",
    "SnapshotKeys",
    "StudentPPOConfig",
    "add_ppo_arguments",
    "add_student_ppo_arguments",
    "config_from_args",
    "evaluate_policy",
    "load_ppo_actor",
    "load_ppo_checkpoint",
    "make_ppo_env",
    "make_ppo_modules",
    "make_student_env",
    "make_student_ppo_modules",
    "ppo_update",
    "run_from_args",
    "run_student_from_args",
    "student_config_from_args",
    "train_ppo",
    "train_student_ppo",
]
