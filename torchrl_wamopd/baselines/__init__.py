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
  evaluation, collector);
* :mod:`~torchrl_wamopd.baselines.ppo_config`: both configs (torch-free). Their
  command-line options are in :mod:`torchrl_wamopd.cli.flags`.

Examples:
    >>> from torchrl_wamopd.baselines import PPOConfig, StudentPPOConfig
    >>> PPOConfig().control_mode, StudentPPOConfig().reward
    ('pd_joint_delta_pos', 'sparse')
"""

from torchrl_wamopd.utils.lazy import lazy_exports

# names load on first use: the configs import without torch (the command line reads them)
lazy_exports(
    __name__,
    {
        "torchrl_wamopd.baselines.ppo_config": (
            "PPOBaseConfig",
            "PPOConfig",
            "PPORunConfig",
            "PPOUpdateConfig",
            "StudentPPOConfig",
        ),
        "torchrl_wamopd.baselines.ppo": (
            "SnapshotKeys",
            "StatePPOTrainer",
            "evaluate_policy",
            "load_ppo_actor",
            "load_ppo_checkpoint",
            "make_ppo_env",
            "make_ppo_modules",
            "ppo_update",
            "train_ppo",
        ),
        "torchrl_wamopd.baselines.ppo_runner": ("PPOTrainer",),
        "torchrl_wamopd.baselines.ppo_student": (
            "ChunkGaussianScale",
            "HistoryCritic",
            "StudentPPOTrainer",
            "make_student_env",
            "make_student_ppo_modules",
            "train_student_ppo",
        ),
    },
)

__all__ = [
    "ChunkGaussianScale",
    "HistoryCritic",
    "PPOBaseConfig",
    "PPOConfig",
    "PPORunConfig",
    "PPOTrainer",
    "PPOUpdateConfig",
    "SnapshotKeys",
    "StatePPOTrainer",
    "StudentPPOConfig",
    "StudentPPOTrainer",
    "evaluate_policy",
    "load_ppo_actor",
    "load_ppo_checkpoint",
    "make_ppo_env",
    "make_ppo_modules",
    "make_student_env",
    "make_student_ppo_modules",
    "ppo_update",
    "train_ppo",
    "train_student_ppo",
]
