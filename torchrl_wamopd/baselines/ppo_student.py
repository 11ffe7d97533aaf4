"""PPO post-training of a distilled WAM student (SimpleVLA-RL / WAM-RL style), from TorchRL parts.

The RL alternative to OPD for repairing a student: the student's one-step
action chunk ``a_S(h, sg(z_S))`` (its deployment output for history ``h`` and
the noise it consumed) is the **mean** of a Gaussian policy over the whole
chunk, ``pi(a | h) = N(a_S, diag(sigma^2))`` with a learned, state-independent
log-std per (step, action dim) scaled by the student's action std. The critic is
a separate MLP on the student's history window (its frame latents, validity
mask, proprioception and task conditioning). Only the JointLoRA adapters
(:func:`torchrl_wamopd.modules.apply_joint_lora`, the same adapters OPD trains),
the log-std and the critic receive gradients, through TorchRL's
:class:`~torchrl.objectives.ClipPPOLoss` on :class:`~torchrl.objectives.value.GAE`
advantages (networks: :mod:`~torchrl_wamopd.baselines.ppo_student_modules`). The
reward is the task's: ManiSkill's ``sparse`` success reward (default, as in
SimpleVLA-RL) or its ``normalized_dense`` reward, summed over the chunk's control steps.

The run is :class:`StudentPPOTrainer`, the same
:class:`~torchrl_wamopd.baselines.ppo_runner.PPOTrainer` as PPO from scratch. A
TorchRL step here is one macro-step (one chunk of ``H`` control actions), so
``gamma`` is per macro-step, while budgets (``total_frames``, ``frames_per_batch``)
are env control steps, one macro-step counting ``H`` (the Trainer's ``frame_skip``).

Noise: the student's samplers consume noise (``("noise", "video")``,
``("noise", "action")``). Collection wraps the actor in
``WAMPolicy(actor, generator=..., fresh_noise=True)``
(:class:`~torchrl_wamopd.modules.WAMPolicy`, the same wrapper OPD collects
with), which draws it from a seeded generator at every step and writes it into
the TensorDict, so the replay buffer holds it and the loss recomputes exactly
the mean that was acted on. (A collector carries root entries from one step to
the next, so without redrawing, a policy that reuses noise found in its input
would act with the first step's noise forever.)

Examples:
    >>> cfg = StudentPPOConfig(total_frames=3200, frames_per_batch=320, num_minibatches=4)
    >>> cfg.budgets(chunk=8), cfg.budgets(chunk=8)[1] // cfg.num_minibatches
    ((3200, 40), 10)
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase, RewardScaling, RewardSum, TransformedEnv

from torchrl_wamopd.baselines.ppo_parts import (
    REWARD_MODES,
    SnapshotKeys,
    check_ppo_floats,
    num_threads,
)
from torchrl_wamopd.baselines.ppo_runner import PPOParts, PPOTrainer
from torchrl_wamopd.baselines.ppo_student_modules import (
    ChunkGaussianScale,
    HistoryCritic,
    fresh_noise_policy,
    make_student_ppo_modules,
    student_of,
)
from torchrl_wamopd.utils.checks import check_bool, check_float, check_int, check_seed

__all__ = [
    "ChunkGaussianScale",
    "HistoryCritic",
    "StudentPPOConfig",
    "StudentPPOTrainer",
    "make_student_env",
    "make_student_ppo_modules",
    "train_student_ppo",
]

ADAPTERS_NAME = "lora_adapters.safetensors"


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
        init_log_std: initial log of sigma / action std (-1.6: 0.2 action std).
        critic_hidden: MLP widths of the critic.
        seed: seeds the critic init, the collection noise, the scenes and the sampler.
        eval_every: evaluate the mean policy every this many iterations (0: only at the end).
        eval_at_start: also evaluate before the first update (the released student).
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


def make_student_env(
    config: StudentPPOConfig, *, codec, model_config, seed: int | None = None
) -> TransformedEnv:
    """The student's env (``make_wam_env``: rgb macro-steps, latents, history) + return bookkeeping.

    Args:
        config: task, reward, episode length, reward scale.
        codec: the student's frozen frame codec.
        model_config: the student's :class:`~torchrl_wamopd.models.WAMConfig`.
        seed: seeds the scene-seed generator.
    """
    from torchrl_wamopd.transforms.wam_env import make_wam_env

    env = make_wam_env(
        config.task,
        codec=codec,
        config=model_config,
        max_macro_steps=config.max_macro_steps,
        seed=seed,
        reward_mode=REWARD_MODES[config.reward],
    )
    env.append_transform(SnapshotKeys())  # the env's success flag is a view of mutable state
    if config.reward_scale != 1.0:
        env.append_transform(RewardScaling(loc=0.0, scale=config.reward_scale))
    env.append_transform(RewardSum())
    return env


class StudentPPOTrainer(PPOTrainer):
    """PPO post-training of a student: :class:`PPOTrainer` with the Gaussian-chunk actor.

    Writes to ``out_dir``: ``config.json``, ``checkpoint.pt`` (``config``, ``lora``,
    ``head`` (the log-std), ``critic``, ``optimizer``, ``iteration``, ``frames``
    (macro-steps), ``env_steps``, ``budget_unit``; ``weights_only=True``),
    ``lora_adapters.safetensors`` (the adapters, as OPD saves them: load with
    :func:`~torchrl_wamopd.modules.load_lora_adapters`; written after the checkpoint,
    which holds them too), the logger's files (``logs/ppo_student``, step = env
    control steps) and ``summary.json``. ``student`` itself is not modified.

    Args:
        config: hyper-parameters (see :class:`StudentPPOConfig`).

    Keyword Args:
        student: the released :class:`~torchrl_wamopd.modules.WorldActionModel`.
        codec: its frozen :class:`~torchrl_wamopd.models.FrameAutoencoder`.
        out_dir: run folder.
        resume: continue from ``out_dir``'s checkpoint; refused (before anything is
            written) when ``config`` differs from the stored one beyond the budget and
            the evaluation / checkpoint / thread settings.
        progress: a tqdm bar over env control steps.
        env_fn: zero-argument env factory (default: :func:`make_student_env`).
        budget_unit: how ``config.total_frames`` / ``frames_per_batch`` are read:
            ``"env_steps"`` (env control steps) or ``"macro_steps"`` (the meaning
            before the two PPO runners were merged; see :meth:`StudentPPOConfig.budgets`).
    """

    experiment_name = "ppo_student"
    checkpoint_kind = "student-PPO"
    length_key = "macro_step"
    eval_max_steps = 10_000
    legacy_unit = "macro_steps"  # checkpoints written before the runners were merged

    def __init__(
        self,
        config: StudentPPOConfig,
        *,
        student,
        codec,
        out_dir: str | Path,
        resume: bool = False,
        progress: bool = True,
        env_fn: Callable[[], EnvBase] | None = None,
        budget_unit: str = "env_steps",
    ) -> None:
        if not isinstance(config, StudentPPOConfig):
            raise TypeError(
                f"StudentPPOTrainer config must be a StudentPPOConfig, got {type(config).__name__}"
            )
        self.budget_unit = budget_unit
        self._inputs = (student, codec, env_fn)
        super().__init__(config, out_dir=out_dir, resume=resume, progress=progress)

    def _check_inputs(self) -> None:
        from torchrl_wamopd.modules import WorldActionModel

        student = self._inputs[0]
        if not isinstance(student, WorldActionModel):
            raise TypeError(f"student must be a WorldActionModel, got {type(student).__name__}")
        self._budgets = self.config.budgets(student.config.chunk, budget_unit=self.budget_unit)

    def _build(self) -> PPOParts:
        c, (student, codec, env_fn) = self.config, self._inputs
        actor, critic = make_student_ppo_modules(student, config=c)
        self.model = student_of(actor)
        self.head = actor.module[0][1].module
        env_fn = env_fn or functools.partial(
            make_student_env, c, codec=codec, model_config=self.model.config, seed=c.seed
        )
        eval_env = env_fn()
        # one generator for every evaluation: the noise the mean chunk is computed from
        self._eval_pol = fresh_noise_policy(actor, seed=c.seed + 10_000)
        total, batch = self._budgets
        return PPOParts(actor=actor, critic=critic, env_fn=env_fn, eval_env=eval_env,
                        frames_per_batch=batch, total_env_steps=total,
                        frame_skip=self.model.config.chunk,
                        functional_loss=False)  # the peft-injected student is used as is  # fmt: skip

    def _param_groups(self, loss_module) -> list[dict[str, Any]]:
        from torchrl_wamopd.modules import lora_parameters

        policy = [p for _, p in lora_parameters(self.model)] + [self.head.log_std]
        critic = list(self.parts.critic.parameters())
        return [{"params": policy, "lr": self.config.lr},
                {"params": critic, "lr": self.config.critic_lr}]  # fmt: skip

    def _ppo_state(self) -> dict[str, Any]:
        from torchrl_wamopd.modules.lora import lora_state_dict

        return {"lora": lora_state_dict(self.model), "head": self.head.state_dict(),
                "critic": self.parts.critic.state_dict()}  # fmt: skip

    def _load_ppo_state(self, state: dict[str, Any]) -> None:
        from torchrl_wamopd.modules import load_lora_adapters
        from torchrl_wamopd.modules.lora import load_lora_state_dict

        missing = sorted({"head", "critic", "optimizer", "iteration", "frames"} - set(state))
        if missing:
            raise KeyError(f"student-PPO checkpoint {str(self.checkpoint_path)!r} lacks {missing}")
        if "lora" in state:  # the adapters of the checkpoint itself (one atomic file)
            load_lora_state_dict(self.model, state["lora"], source=str(self.checkpoint_path))
        else:  # checkpoints written before the adapters moved inside them
            load_lora_adapters(self.model, self.out_dir / ADAPTERS_NAME)
        self.head.load_state_dict(state["head"])
        self.parts.critic.load_state_dict(state["critic"])

    def _after_save(self) -> None:
        from torchrl_wamopd.modules import save_lora_adapters

        save_lora_adapters(self.model, self.out_dir / ADAPTERS_NAME)

    def _collection_policy(self):
        seed = self.config.seed + 7919 * (self.iteration + 1)
        return fresh_noise_policy(self.parts.actor, seed=seed)

    def _eval_policy(self):
        return self._eval_pol

    def _log_std(self) -> float:
        return float(self.head.log_std.detach().mean())

    def _summary_extras(self) -> dict[str, Any]:
        return {"adapters": str(self.out_dir / ADAPTERS_NAME)}


def train_student_ppo(
    config: StudentPPOConfig,
    *,
    student,
    codec,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    env_fn: Callable[[], EnvBase] | None = None,
    budget_unit: str | None = None,
) -> dict[str, Any]:
    """PPO post-training of ``student`` on the task's reward; logs, checkpoints, resumes.

    Runs :class:`StudentPPOTrainer` (see it for the files written to ``out_dir``)
    with torch's global RNG seeded from ``config.seed`` (the caller's RNG state is
    restored after) and ``config.num_threads`` intra-op threads.

    Args:
        config: hyper-parameters.

    Keyword Args:
        student: the released :class:`~torchrl_wamopd.modules.WorldActionModel`.
        codec: its frozen :class:`~torchrl_wamopd.models.FrameAutoencoder`.
        out_dir: run folder.
        resume: continue from ``out_dir``'s checkpoint and adapters (same config
            required, up to the budget and the evaluation / checkpoint / thread settings).
        progress: tqdm bar over env control steps.
        env_fn: zero-argument env factory (default: :func:`make_student_env`).
        budget_unit: ``"env_steps"``: ``config.total_frames`` / ``frames_per_batch``
            are env control steps (the unit of both PPO runners, and of ``wamopd
            ppo-student``). ``None`` (deprecated) keeps this function's former
            reading, ``"macro_steps"``, with a ``DeprecationWarning``, for callers
            written before the runners were merged.

    Returns:
        ``frames`` (macro-steps), ``env_steps`` (control steps), ``iterations``,
        ``wall_s``, ``steps_per_s`` (control steps / s), ``initial_eval`` (before any
        update, when ``eval_at_start``), ``final_eval``, ``adapters`` and ``history``.
    """
    if budget_unit is None:
        warnings.warn(
            "train_student_ppo without budget_unit reads StudentPPOConfig.total_frames and "
            "frames_per_batch as macro-steps, as before the PPO runners were merged; pass "
            "budget_unit='env_steps' (env control steps, the unit of both PPO runners)",
            DeprecationWarning,
            stacklevel=2,
        )
        budget_unit = "macro_steps"
    # actions are sampled from torch's global RNG: seed it, and leave the caller's untouched
    with num_threads(config.num_threads), torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        trainer = StudentPPOTrainer(
            config,
            student=student,
            codec=codec,
            out_dir=out_dir,
            resume=resume,
            progress=progress,
            env_fn=env_fn,
            budget_unit=budget_unit,
        )
        return trainer.train()
