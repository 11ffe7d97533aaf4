"""torchrl_wamopd.baselines: PPO built from TorchRL parts, to compare OPD against.

Both baselines run on one runner, :class:`~torchrl_wamopd.baselines.ppo_runner.PPOTrainer`
(TorchRL's ``Trainer`` and its hooks), with one resume rule and budgets in env
control steps:

* :mod:`~torchrl_wamopd.baselines.ppo`: PPO from scratch on state observations
  (ManiSkill's reference hyper-parameters, CPU env processes; networks in
  :mod:`~torchrl_wamopd.baselines.ppo_modules`).
* :mod:`~torchrl_wamopd.baselines.ppo_student`: PPO post-training of a released
  student through the same JointLoRA adapters as OPD (networks in
  :mod:`~torchrl_wamopd.baselines.ppo_student_modules`).
* :mod:`~torchrl_wamopd.baselines.ppo_parts`: the shared pieces (update step,
  evaluation, collector); :mod:`~torchrl_wamopd.baselines.ppo_cli`: the command flags.

Examples:
    >>> from torchrl_wamopd.baselines import PPOConfig, StudentPPOConfig
    >>> PPOConfig().control_mode, StudentPPOConfig().reward
    ('pd_joint_delta_pos', 'sparse')
"""

from torchrl_wamopd.baselines.ppo import (
    PPOConfig,
    SnapshotKeys,
    StatePPOTrainer,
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
from torchrl_wamopd.baselines.ppo_runner import PPOTrainer
from torchrl_wamopd.baselines.ppo_student import (
    ChunkGaussianScale,
    HistoryCritic,
    StudentPPOConfig,
    StudentPPOTrainer,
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
    "PPOTrainer",
    "SnapshotKeys",
    "StatePPOTrainer",
    "StudentPPOConfig",
    "StudentPPOTrainer",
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
