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
    >>> cfg = StudentPPOConfig(total_frames=3200, frames_per_batch=320, update={"num_minibatches": 4})
    >>> cfg.budgets(chunk=8), cfg.budgets(chunk=8)[1] // cfg.update.num_minibatches
    ((3200, 40), 10)
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase, RewardScaling, RewardSum, TransformedEnv

from torchrl_wamopd.baselines.ppo_config import REWARD_MODES, StudentPPOConfig
from torchrl_wamopd.baselines.ppo_parts import (
    SnapshotKeys,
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
    if config.update.reward_scale != 1.0:
        env.append_transform(RewardScaling(loc=0.0, scale=config.update.reward_scale))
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
        self._check_init_adapters()

    def _check_init_adapters(self) -> None:
        """``config.init_adapters`` exists and has the config's rank and alpha (before any write)."""
        from torchrl_wamopd.modules import adapter_file_hparams

        c = self.config
        if c.init_adapters is None:
            return
        path = Path(c.init_adapters)
        if not path.is_file():
            raise FileNotFoundError(
                f"StudentPPOConfig.init_adapters: no adapter file {str(path)!r}"
            )
        theirs = adapter_file_hparams(path)
        mine = {"rank": c.lora_rank, "alpha": float(c.lora_alpha or c.lora_rank)}
        if theirs is not None and (theirs["rank"], float(theirs["alpha"])) != (
            mine["rank"],
            mine["alpha"],
        ):
            raise ValueError(
                f"StudentPPOConfig.init_adapters {str(path)!r} holds adapters of rank "
                f"{theirs['rank']} / alpha {theirs['alpha']}; set lora_rank / lora_alpha to "
                f"them (the config has rank {mine['rank']} / alpha {mine['alpha']})"
            )

    def _build(self) -> PPOParts:
        c, (student, codec, env_fn) = self.config, self._inputs
        actor, critic = make_student_ppo_modules(student, config=c)
        self.model = student_of(actor)
        if c.init_adapters is not None:  # distill-then-finetune: PPO goes on from them
            from torchrl_wamopd.modules import load_lora_adapters

            load_lora_adapters(self.model, c.init_adapters)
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
        return [{"params": policy, "lr": self.config.update.lr},
                {"params": critic, "lr": self.config.critic_lr}]  # fmt: skip

    def _ppo_state(self) -> dict[str, Any]:
        from torchrl_wamopd.modules.lora import lora_state_dict

        return {"lora": lora_state_dict(self.model), "head": self.head.state_dict(),
                "critic": self.parts.critic.state_dict()}  # fmt: skip

    def _load_ppo_state(self, state: dict[str, Any]) -> None:
        from torchrl_wamopd.models._checkpoint import validate_state
        from torchrl_wamopd.modules import load_lora_adapters
        from torchrl_wamopd.modules.lora import load_lora_state_dict

        missing = sorted({"head", "critic", "optimizer", "iteration", "frames"} - set(state))
        if missing:
            raise KeyError(f"student-PPO checkpoint {str(self.checkpoint_path)!r} lacks {missing}")
        src = self.checkpoint_path  # every part checked before the first is copied
        validate_state(self.head.state_dict(), state["head"], f"{src} head")
        validate_state(self.parts.critic.state_dict(), state["critic"], f"{src} critic")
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
    restored after) and ``config.run.num_threads`` intra-op threads.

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
    with num_threads(config.run.num_threads), torch.random.fork_rng(devices=[]):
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
