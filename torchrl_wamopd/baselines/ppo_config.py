"""The configs of the PPO baselines: PPO from scratch and PPO post-training of a student.

Torch-free, so the command line builds their options without loading torch; the runs
are in :mod:`~torchrl_wamopd.baselines.ppo` and :mod:`~torchrl_wamopd.baselines.ppo_student`.

Examples:
    >>> from torchrl_wamopd.baselines.ppo_config import PPOConfig, StudentPPOConfig
    >>> PPOConfig().reward, StudentPPOConfig().reward
    ('dense', 'sparse')
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

from torchrl_wamopd.utils.checks import check_bool, check_float, check_int, check_seed

__all__ = ["REWARD_MODES", "PPOConfig", "StudentPPOConfig", "check_ppo_floats"]

REWARD_MODES = {"dense": "normalized_dense", "sparse": "sparse"}
"""``PPOConfig.reward`` / ``StudentPPOConfig.reward`` -> ManiSkill ``reward_mode``."""


def check_ppo_floats(cfg) -> None:
    """Checks the float fields shared by ``PPOConfig`` and ``StudentPPOConfig`` (errors name them)."""
    n = type(cfg).__name__
    check_float(cfg.gamma, f"{n}.gamma", low=0.0, high=1.0)
    check_float(cfg.gae_lambda, f"{n}.gae_lambda", low=0.0, high=1.0)
    check_float(cfg.clip_epsilon, f"{n}.clip_epsilon", low=0.0, low_open=True)
    check_float(cfg.lr, f"{n}.lr", low=0.0, low_open=True)
    check_float(cfg.vf_coeff, f"{n}.vf_coeff", low=0.0)
    check_float(cfg.max_grad_norm, f"{n}.max_grad_norm", low=0.0, low_open=True)
    if cfg.target_kl is not None:
        check_float(cfg.target_kl, f"{n}.target_kl", low=0.0, low_open=True)
    check_float(cfg.reward_scale, f"{n}.reward_scale", low=0.0, low_open=True)
    check_float(cfg.init_log_std, f"{n}.init_log_std")
    if hasattr(cfg, "entropy_coeff"):
        check_float(cfg.entropy_coeff, f"{n}.entropy_coeff", low=0.0)
    if not isinstance(cfg.logger, str) or not cfg.logger:
        raise TypeError(f"{n}.logger must be a logger name, got {cfg.logger!r}")


@dataclasses.dataclass
class PPOConfig:
    """Everything that determines a PPO-from-scratch run (and its checkpoint's shape).

    Attributes:
        task: ManiSkill task id.
        control_mode: ManiSkill controller; ManiSkill's PPO uses joint deltas.
        reward: ``"dense"`` (ManiSkill's ``normalized_dense`` reward, in [0, 1]
            per step) or ``"sparse"`` (ManiSkill's ``sparse``: 1 on success).
        max_episode_steps: episode limit; ``None`` keeps the task's (50 for PushCube/PickCube).
        total_frames: the training budget, in env control steps (simulator steps; one
            TorchRL step of the state env is one control step).
        frames_per_batch: env control steps per PPO iteration, summed over workers.
        num_workers: CPU env processes (1 = in-process :class:`Collector`).
        gamma: discount.
        gae_lambda: GAE lambda.
        clip_epsilon: PPO ratio clip.
        update_epochs: passes over each batch.
        num_minibatches: minibatches per pass.
        lr: Adam learning rate.
        anneal_lr: linearly anneal the learning rate to 0.
        entropy_coeff: entropy bonus (0 disables it, as in ManiSkill).
        vf_coeff: CleanRL's value coefficient; the loss is ``vf_coeff * 0.5 * MSE``.
        max_grad_norm: gradient-norm clip.
        target_kl: stop the epochs of an iteration once the approximate KL of
            the last epoch exceeds it; ``None`` never stops early.
        reward_scale: multiplies the reward before GAE.
        hidden: MLP widths of actor and critic.
        init_log_std: initial log standard deviation of the Gaussian.
        seed: seeds network init, the envs and the replay sampler.
        eval_every: evaluate the deterministic policy every this many
            iterations (0 disables it; the last iteration always evaluates).
        eval_episodes: episodes per evaluation.
        checkpoint_every: write ``checkpoint.pt`` every this many iterations
            (and always at the end).
        num_threads: torch intra-op threads while training (restored after);
            ``None`` leaves them. 1 by default: on a small shared CPU, intra-op
            threads contend with the simulator and other processes (a student
            call took 24 ms on 1 thread and 0.8-2.4 s on 2 threads, 2 busy cores).
        logger: TorchRL logger type (``"csv"``, ``"tensorboard"``, ``"wandb"``, ...).

    Examples:
        >>> cfg = PPOConfig(frames_per_batch=400, num_minibatches=4)
        >>> (cfg.minibatch_size, cfg.gamma, cfg.gae_lambda, cfg.clip_epsilon, cfg.update_epochs)
        (100, 0.8, 0.9, 0.2, 4)
        >>> PPOConfig(reward="shaped")
        Traceback (most recent call last):
        ...
        ValueError: PPOConfig.reward must be 'dense' or 'sparse', got 'shaped'
    """

    task: str = "PushCube-v1"
    control_mode: str = "pd_joint_delta_pos"
    reward: str = "dense"
    max_episode_steps: int | None = None
    total_frames: int = 100_000
    frames_per_batch: int = 2000
    num_workers: int = 2
    gamma: float = 0.8
    gae_lambda: float = 0.9
    clip_epsilon: float = 0.2
    update_epochs: int = 4
    num_minibatches: int = 32
    lr: float = 3e-4
    anneal_lr: bool = False
    entropy_coeff: float = 0.0
    vf_coeff: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = 0.1
    reward_scale: float = 1.0
    hidden: tuple[int, ...] = (256, 256, 256)
    init_log_std: float = -0.5
    seed: int = 1
    eval_every: int = 10
    eval_episodes: int = 8
    checkpoint_every: int = 5
    logger: str = "csv"
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        if self.reward not in ("dense", "sparse"):
            raise ValueError(f"PPOConfig.reward must be 'dense' or 'sparse', got {self.reward!r}")
        if not isinstance(self.task, str) or not self.task:
            raise TypeError(f"PPOConfig.task must be a non-empty task id, got {self.task!r}")
        if not isinstance(self.control_mode, str) or not self.control_mode:
            raise TypeError(f"PPOConfig.control_mode must be a str, got {self.control_mode!r}")
        for name in ("total_frames", "frames_per_batch", "num_workers", "update_epochs",
                     "num_minibatches", "checkpoint_every"):  # fmt: skip
            check_int(getattr(self, name), f"PPOConfig.{name}", low=1)
        check_int(self.eval_every, "PPOConfig.eval_every", low=0)
        check_int(self.eval_episodes, "PPOConfig.eval_episodes", low=0)
        for name in ("max_episode_steps", "num_threads"):
            if getattr(self, name) is not None:
                check_int(getattr(self, name), f"PPOConfig.{name}", low=1)
        check_ppo_floats(self)
        self.seed = check_seed(self.seed, "PPOConfig.seed")
        if not isinstance(self.hidden, (list, tuple)) or not self.hidden:
            raise TypeError(f"PPOConfig.hidden must be a list of widths, got {self.hidden!r}")
        for h in self.hidden:
            check_int(h, "PPOConfig.hidden entry", low=1)
        check_bool(self.anneal_lr, "PPOConfig.anneal_lr")
        if not 1 <= self.num_minibatches <= self.frames_per_batch:
            raise ValueError(
                f"PPOConfig.num_minibatches must be in [1, frames_per_batch={self.frames_per_batch}],"
                f" got {self.num_minibatches}"
            )
        if self.frames_per_batch % self.num_workers:
            raise ValueError(
                f"PPOConfig.frames_per_batch={self.frames_per_batch} must be divisible by"
                f" num_workers={self.num_workers}"
            )
        self.hidden = tuple(int(h) for h in self.hidden)

    @property
    def minibatch_size(self) -> int:
        """Transitions per gradient step (``frames_per_batch // num_minibatches``)."""
        return self.frames_per_batch // self.num_minibatches

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly copy (tuples become lists)."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PPOConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``KeyError``."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise KeyError(f"unknown PPOConfig keys: {unknown}")
        return cls(**d)


@dataclasses.dataclass
class StudentPPOConfig:
    """Hyper-parameters of PPO post-training of a student; budgets in env control steps.

    A TorchRL step of the student's env is one macro-step of ``H`` (the student's
    chunk) control steps; ``total_frames`` and ``frames_per_batch`` count control
    steps, as :class:`~torchrl_wamopd.baselines.PPOConfig`'s do, and must be
    multiples of ``H`` (:meth:`budgets` converts them). ``gamma`` and the episode
    length are per macro-step.

    Attributes:
        task: ManiSkill task id.
        reward: ``"sparse"`` (ManiSkill's success reward) or ``"dense"``
            (``normalized_dense``), summed over the executed chunk.
        max_macro_steps: episode length in macro-steps (``None``: the task's limit / H).
        total_frames: the training budget, in env control steps (one macro-step
            counts ``H``).
        frames_per_batch: env control steps per PPO iteration (``H`` x the
            macro-steps of a batch).
        gamma: discount per macro-step (0.9 per chunk of 8 is ~0.987 per control step).
        gae_lambda: GAE lambda.
        clip_epsilon: PPO ratio clip.
        update_epochs: passes over each batch.
        num_minibatches: minibatches per pass.
        lr: Adam learning rate of the LoRA adapters and the log-std.
        critic_lr: Adam learning rate of the critic.
        vf_coeff: value coefficient (loss = ``vf_coeff * 0.5 * MSE``).
        max_grad_norm: gradient-norm clip.
        target_kl: skip the remaining epochs past this approximate KL (``None``: never).
        reward_scale: multiplies the reward before GAE.
        lora_rank: JointLoRA rank (paper / OPD: 8).
        lora_alpha: JointLoRA alpha (``None``: the rank).
        init_adapters: a JointLoRA adapter file (as ``wamopd opd`` or ``ppo-student``
            saves it) that the PPO adapters start from instead of zero: PPO fine-tuning
            of a distilled student (distill-then-finetune). ``lora_rank`` /
            ``lora_alpha`` must match the file's. ``None``: fresh adapters.
        init_log_std: initial log of sigma / action std (-1.6: 0.2 action std).
        critic_hidden: MLP widths of the critic.
        seed: seeds the critic init, the collection noise, the scenes and the sampler.
        eval_every: evaluate the mean policy every this many iterations (0: only at the end).
        eval_at_start: also evaluate before the first update (the released student, or
            the student with ``init_adapters``).
        eval_episodes: episodes per evaluation.
        checkpoint_every: write the checkpoint every this many iterations (and at the end).
        num_threads: torch intra-op threads while training (restored after);
            ``None`` leaves them. 1 by default: on a small shared CPU, intra-op
            threads contend with the simulator and other processes (a student
            call took 24 ms on 1 thread and 0.8-2.4 s on 2 threads, 2 busy cores).
        logger: TorchRL logger type.

    Examples:
        >>> StudentPPOConfig(total_frames=3200, frames_per_batch=320).budgets(chunk=8)
        (3200, 40)
    """

    task: str = "PushCube-v1"
    reward: str = "sparse"
    max_macro_steps: int | None = None
    total_frames: int = 16_000
    frames_per_batch: int = 1_600
    gamma: float = 0.9
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    update_epochs: int = 4
    num_minibatches: int = 4
    lr: float = 1e-4
    critic_lr: float = 3e-4
    vf_coeff: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = 0.1
    reward_scale: float = 1.0
    lora_rank: int = 8
    lora_alpha: float | None = None
    init_adapters: str | None = None
    init_log_std: float = -1.6
    critic_hidden: tuple[int, ...] = (256, 256)
    seed: int = 0
    eval_every: int = 5
    eval_at_start: bool = True
    eval_episodes: int = 8
    checkpoint_every: int = 5
    logger: str = "csv"
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        if self.reward not in REWARD_MODES:
            raise ValueError(
                f"StudentPPOConfig.reward must be 'dense' or 'sparse', got {self.reward!r}"
            )
        if not isinstance(self.task, str) or not self.task:
            raise TypeError(f"StudentPPOConfig.task must be a non-empty task id, got {self.task!r}")
        for name in ("total_frames", "frames_per_batch", "update_epochs", "lora_rank",
                     "num_minibatches", "checkpoint_every"):  # fmt: skip
            check_int(getattr(self, name), f"StudentPPOConfig.{name}", low=1)
        check_int(self.eval_every, "StudentPPOConfig.eval_every", low=0)
        check_int(self.eval_episodes, "StudentPPOConfig.eval_episodes", low=0)
        for name in ("max_macro_steps", "num_threads"):
            if getattr(self, name) is not None:
                check_int(getattr(self, name), f"StudentPPOConfig.{name}", low=1)
        check_ppo_floats(self)
        check_float(self.critic_lr, "StudentPPOConfig.critic_lr", low=0.0, low_open=True)
        if self.lora_alpha is not None:
            check_float(self.lora_alpha, "StudentPPOConfig.lora_alpha", low=0.0, low_open=True)
        self.seed = check_seed(self.seed, "StudentPPOConfig.seed")
        check_bool(self.eval_at_start, "StudentPPOConfig.eval_at_start")
        if self.init_adapters is not None:
            if not isinstance(self.init_adapters, (str, os.PathLike)) or not str(
                self.init_adapters
            ):
                raise TypeError(
                    "StudentPPOConfig.init_adapters must be an adapter file path or None, "
                    f"got {self.init_adapters!r}"
                )
            self.init_adapters = str(self.init_adapters)
        if not isinstance(self.critic_hidden, (list, tuple)) or not self.critic_hidden:
            raise TypeError(
                f"StudentPPOConfig.critic_hidden must be a list of widths, got {self.critic_hidden!r}"
            )
        for h in self.critic_hidden:
            check_int(h, "StudentPPOConfig.critic_hidden entry", low=1)
        if not 1 <= self.num_minibatches <= self.frames_per_batch:
            raise ValueError(
                "StudentPPOConfig.num_minibatches must be in [1, frames_per_batch="
                f"{self.frames_per_batch}], got {self.num_minibatches}"
            )
        self.critic_hidden = tuple(int(h) for h in self.critic_hidden)

    def budgets(self, chunk: int, *, budget_unit: str = "env_steps") -> tuple[int, int]:
        """``(total env control steps, macro-steps per batch)`` for a student of chunk ``H``.

        Args:
            chunk: ``H``, control steps per macro-step.

        Keyword Args:
            budget_unit: ``"env_steps"`` (the unit of the fields; both must be multiples
                of ``H``) or ``"macro_steps"`` (reads them as macro-steps: their meaning
                before the two PPO runners were merged, kept for old callers).

        Examples:
            >>> StudentPPOConfig(total_frames=40, frames_per_batch=8).budgets(4, budget_unit="macro_steps")
            (160, 8)
            >>> StudentPPOConfig(total_frames=100, frames_per_batch=40).budgets(8)
            Traceback (most recent call last):
            ...
            ValueError: StudentPPOConfig.total_frames=100 counts env control steps and must be a multiple of the student's chunk H=8
        """
        check_int(chunk, "chunk", low=1)
        if budget_unit == "macro_steps":
            return self.total_frames * chunk, self.frames_per_batch
        if budget_unit != "env_steps":
            raise ValueError(
                f"budget_unit must be 'env_steps' or 'macro_steps', got {budget_unit!r}"
            )
        for name in ("total_frames", "frames_per_batch"):
            if getattr(self, name) % chunk:
                raise ValueError(
                    f"StudentPPOConfig.{name}={getattr(self, name)} counts env control steps and "
                    f"must be a multiple of the student's chunk H={chunk}"
                )
        return self.total_frames, self.frames_per_batch // chunk

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly copy."""
        d = dataclasses.asdict(self)
        d["critic_hidden"] = list(self.critic_hidden)
        return d
