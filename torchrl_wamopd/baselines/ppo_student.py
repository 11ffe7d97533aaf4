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
advantages. The reward is the task's: ManiSkill's ``sparse`` success reward
(default, as in SimpleVLA-RL) or its ``normalized_dense`` reward, summed over
the chunk's control steps.

A TorchRL step here is one macro-step (one chunk of ``H`` control actions), so
``frames`` count macro-steps and ``gamma`` is per macro-step.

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
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_wamopd.models import WAMConfig
    >>> from torchrl_wamopd.modules import WAMPolicy, WorldActionModel
    >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
    ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
    >>> student = WorldActionModel(cfg, sampler="consistency")
    >>> actor, critic = make_student_ppo_modules(student, config=StudentPPOConfig(lora_rank=2))
    >>> td = TensorDict({("history", "latents"): torch.randn(5, 2, 2, 4, 4),
    ...     ("history", "actions"): torch.zeros(5, 2, 2, 3),
    ...     ("history", "mask"): torch.ones(5, 2, dtype=torch.bool),
    ...     "proprio": torch.randn(5, 4), "task_cond": torch.zeros(5, 3)}, [5])
    >>> policy = WAMPolicy(actor, generator=torch.Generator().manual_seed(0), fresh_noise=True)
    >>> td = policy(td)
    >>> td["action"].shape, td["action_log_prob"].shape, critic(td)["state_value"].shape
    (torch.Size([5, 2, 3]), torch.Size([5]), torch.Size([5, 1]))
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import functools
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import (
    EnvBase,
    ExplorationType,
    RewardScaling,
    RewardSum,
    TransformedEnv,
    set_exploration_type,
)
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from torchrl.record.loggers import get_logger

from torchrl_wamopd.baselines.ppo import (
    REWARD_MODES,
    SUCCESS_KEY,
    SnapshotKeys,
    _check_ppo_floats,
    _episode_stats,
    _num_threads,
    ppo_update,
)
from torchrl_wamopd.utils.checks import check_bool, check_float, check_int, check_seed
from torchrl_wamopd.utils.io import atomic_write_json

__all__ = [
    "ChunkGaussianScale",
    "HistoryCritic",
    "StudentPPOConfig",
    "add_student_ppo_arguments",
    "make_student_env",
    "make_student_ppo_modules",
    "run_student_from_args",
    "student_config_from_args",
    "train_student_ppo",
]

CHECKPOINT_NAME = "checkpoint.pt"
ADAPTERS_NAME = "lora_adapters.safetensors"


@dataclasses.dataclass
class StudentPPOConfig:
    """Hyper-parameters of PPO post-training of a student (frames = macro-steps).

    Attributes:
        task: ManiSkill task id.
        reward: ``"sparse"`` (ManiSkill's success reward) or ``"dense"``
            (``normalized_dense``), summed over the executed chunk.
        max_macro_steps: episode length in macro-steps (``None``: the task's limit / H).
        total_frames: macro-steps to train for.
        frames_per_batch: macro-steps per PPO iteration.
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
        >>> StudentPPOConfig(frames_per_batch=64, num_minibatches=4).minibatch_size
        16
    """

    task: str = "PushCube-v1"
    reward: str = "sparse"
    max_macro_steps: int | None = None
    total_frames: int = 2000
    frames_per_batch: int = 200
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
        _check_ppo_floats(self)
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

    @property
    def minibatch_size(self) -> int:
        """Transitions per gradient step."""
        return self.frames_per_batch // self.num_minibatches

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly copy."""
        d = dataclasses.asdict(self)
        d["critic_hidden"] = list(self.critic_hidden)
        return d


class ChunkGaussianScale(nn.Module):
    """``chunk -> (loc, scale)``: the chunk is the mean; ``scale = exp(log_std) * action_std``.

    ``log_std`` ``[H, A]`` is a learned, state-independent parameter; ``action_std``
    (the student's action normalisation, a buffer) puts sigma in env units.

    Args:
        chunk: H.
        action_dim: A.

    Keyword Args:
        action_std: ``[A]`` env-unit scale of each action dim.
        init_log_std: initial ``log_std`` (everywhere).

    Examples:
        >>> head = ChunkGaussianScale(2, 3, action_std=torch.full((3,), 0.5), init_log_std=0.0)
        >>> loc, scale = head(torch.zeros(4, 2, 3))
        >>> scale.shape, float(scale.detach()[0, 0, 0])
        (torch.Size([4, 2, 3]), 0.5)
    """

    def __init__(
        self, chunk: int, action_dim: int, *, action_std: torch.Tensor, init_log_std: float
    ) -> None:
        super().__init__()
        action_std = torch.as_tensor(action_std, dtype=torch.float32).reshape(-1)
        if action_std.numel() != action_dim:
            raise ValueError(
                f"action_std must have {action_dim} entries, got shape {tuple(action_std.shape)}"
            )
        self.log_std = nn.Parameter(torch.full((chunk, action_dim), float(init_log_std)))
        self.register_buffer("action_std", action_std.clone())

    def forward(self, chunk: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        scale = (self.log_std.exp() * self.action_std).expand_as(chunk)
        return chunk, scale


class HistoryCritic(nn.Module):
    """Value MLP on the student's history window: masked latents, proprio, task conditioning.

    Tensor-only. Invalid history entries are zeroed (as the student sees them);
    proprioception is normalised with the student's statistics.

    Args:
        history: K.
        latent_shape: ``(C, h, w)``.
        proprio_dim: P.
        task_cond_dim: G.

    Keyword Args:
        hidden: MLP widths.
        proprio_mean: ``[P]`` (default zeros).
        proprio_std: ``[P]`` (default ones).

    Examples:
        >>> critic = HistoryCritic(2, (2, 4, 4), 4, 3, hidden=(16,))
        >>> critic(torch.randn(5, 2, 2, 4, 4), torch.ones(5, 2, dtype=torch.bool),
        ...        torch.randn(5, 4), torch.zeros(5, 3)).shape
        torch.Size([5, 1])
    """

    def __init__(
        self,
        history: int,
        latent_shape: tuple[int, int, int],
        proprio_dim: int,
        task_cond_dim: int,
        *,
        hidden: tuple[int, ...] = (256, 256),
        proprio_mean: torch.Tensor | None = None,
        proprio_std: torch.Tensor | None = None,
    ) -> None:
        super().__init__()
        self.history = int(history)
        self.latent_shape = tuple(int(s) for s in latent_shape)
        in_dim = self.history * math.prod(self.latent_shape) + self.history + proprio_dim
        in_dim += task_cond_dim
        layers: list[nn.Module] = []
        for width in hidden:
            layers += [nn.Linear(in_dim, width), nn.Tanh()]
            in_dim = width
        layers.append(nn.Linear(in_dim, 1))
        self.net = nn.Sequential(*layers)
        for lin in self.net:
            if isinstance(lin, nn.Linear):
                nn.init.orthogonal_(lin.weight, math.sqrt(2) if lin.out_features > 1 else 1.0)
                nn.init.zeros_(lin.bias)
        pm = torch.zeros(proprio_dim) if proprio_mean is None else torch.as_tensor(proprio_mean)
        ps = torch.ones(proprio_dim) if proprio_std is None else torch.as_tensor(proprio_std)
        self.register_buffer("proprio_mean", pm.float().reshape(-1).clone())
        self.register_buffer("proprio_std", ps.float().reshape(-1).clone())

    def forward(
        self,
        latents: torch.Tensor,
        mask: torch.Tensor,
        proprio: torch.Tensor,
        task_cond: torch.Tensor,
    ) -> torch.Tensor:
        lead = mask.shape[:-1]
        expected = (self.history, *self.latent_shape)
        if tuple(latents.shape[len(lead) :]) != expected:
            raise ValueError(
                f"('history', 'latents') must be [*B, {', '.join(map(str, expected))}], "
                f"got {tuple(latents.shape)}"
            )
        m = mask.bool()
        lat = torch.where(m[..., None, None, None], latents, 0.0).reshape(*lead, -1)
        prop = (proprio - self.proprio_mean) / self.proprio_std
        x = torch.cat([lat, m.to(lat.dtype), prop, task_cond.to(lat.dtype)], dim=-1)
        return self.net(x)


def _student(actor: ProbabilisticActor):
    from torchrl_wamopd.modules import find_world_action_model

    return find_world_action_model(actor)


def _fresh_noise_policy(actor: ProbabilisticActor, *, seed: int) -> TensorDictModuleBase:
    """The actor with new sampler noise from a generator seeded ``seed`` at every call."""
    from torchrl_wamopd.modules import WAMPolicy

    return WAMPolicy(actor, generator=torch.Generator().manual_seed(int(seed)), fresh_noise=True)


def make_student_ppo_modules(
    student, *, config: StudentPPOConfig, copy_student: bool = True
) -> tuple[ProbabilisticActor, ValueOperator]:
    """JointLoRA the student and build the Gaussian-chunk actor and the history critic.

    Args:
        student: a :class:`~torchrl_wamopd.modules.WorldActionModel` (the
            released one-step student); it is deep-copied unless ``copy_student=False``.
        config: LoRA rank / alpha, initial log-std, critic widths, seed.
        copy_student: leave the caller's model untouched.

    Returns:
        ``(actor, critic)``. The actor reads the history keys and the noise keys,
        writes ``"video_plan"``, ``"action_chunk"`` (the mean), ``"loc"``,
        ``"scale"``, ``"action"`` (a sampled chunk ``[B, H, A]``) and
        ``"action_log_prob"`` ``[B]``. The critic writes ``"state_value"``.
        Trainable: the LoRA adapters, ``log_std`` and the critic; all else frozen.
    """
    from torchrl_wamopd.modules import WorldActionModel, apply_joint_lora, has_lora

    if not isinstance(student, WorldActionModel):
        raise TypeError(f"student must be a WorldActionModel, got {type(student).__name__}")
    model = copy.deepcopy(student) if copy_student else student
    if not has_lora(model):
        apply_joint_lora(model, rank=config.lora_rank, alpha=config.lora_alpha)
    c = model.config
    keys = model.keys
    head = ChunkGaussianScale(
        c.chunk, c.action_dim, action_std=model.action_std, init_log_std=config.init_log_std
    )
    mean = TensorDictSequential(
        model, TensorDictModule(head, in_keys=[keys.action_chunk], out_keys=["loc", "scale"])
    )
    actor = ProbabilisticActor(
        mean,
        in_keys=["loc", "scale"],
        distribution_class=IndependentNormal,
        distribution_kwargs={"event_dim": 2},  # one Gaussian over the whole [H, A] chunk
        return_log_prob=True,
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        critic_net = HistoryCritic(
            c.history,
            tuple(c.latent_shape),
            c.proprio_dim,
            c.task_cond_dim,
            hidden=config.critic_hidden,
            proprio_mean=model.proprio_mean,
            proprio_std=model.proprio_std,
        )
    task_key = keys.task_cond if c.task_cond_dim > 0 else None
    in_keys = [keys.hist_latents, keys.hist_mask, keys.proprio]
    if task_key is None:
        raise ValueError("HistoryCritic needs task_cond_dim > 0 (the env always writes task_cond)")
    in_keys.append(task_key)
    critic = ValueOperator(critic_net, in_keys=in_keys)
    return actor, critic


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


def _evaluate(env: EnvBase, policy: TensorDictModuleBase, episodes: int) -> dict[str, float]:
    succ, ret, length = [], [], []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            td = env.rollout(10_000, policy, break_when_any_done=True)
            succ.append(float(td[..., -1]["next"].get(SUCCESS_KEY).float().mean()))
            ret.append(float(td["next", "reward"].sum(-2).mean()))
            length.append(td.shape[-1])
    n = max(episodes, 1)
    return {"success_rate": sum(succ) / n, "return": sum(ret) / n, "length": sum(length) / n}


def train_student_ppo(
    config: StudentPPOConfig,
    *,
    student,
    codec,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    env_fn: Callable[[], EnvBase] | None = None,
) -> dict[str, Any]:
    """PPO post-training of ``student`` on the task's reward; logs, checkpoints, resumes.

    Writes to ``out_dir``: ``config.json``, ``lora_adapters.safetensors`` (the
    adapters, as OPD saves them: load with
    :func:`~torchrl_wamopd.modules.load_lora_adapters`), ``checkpoint.pt``
    (log-std, critic, optimiser, counters; ``weights_only=True``), the logger's
    files and ``summary.json``. ``student`` itself is not modified.

    Args:
        config: hyper-parameters.
        student: the released :class:`~torchrl_wamopd.modules.WorldActionModel`.
        codec: its frozen :class:`~torchrl_wamopd.models.FrameAutoencoder`.
        out_dir: run folder.
        resume: continue from ``out_dir``'s checkpoint and adapters.
        progress: tqdm bar over macro-steps.
        env_fn: zero-argument env factory (default: :func:`make_student_env`).

    Returns:
        ``frames`` (macro-steps), ``iterations``, ``wall_s``, ``steps_per_s``,
        ``initial_eval`` (before any update, when ``eval_at_start``), ``final_eval``
        and ``history``.
    """
    # actions are sampled from torch's global RNG: seed it, and leave the caller's untouched
    with _num_threads(config.num_threads), torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        return _train_student_ppo(
            config,
            student=student,
            codec=codec,
            out_dir=out_dir,
            resume=resume,
            progress=progress,
            env_fn=env_fn,
        )


def _train_student_ppo(
    config: StudentPPOConfig,
    *,
    student,
    codec,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    env_fn: Callable[[], EnvBase] | None = None,
) -> dict[str, Any]:
    """The body of :func:`train_student_ppo` (run under its thread setting)."""
    from torchrl_wamopd.modules import load_lora_adapters, lora_parameters, save_lora_adapters
    from torchrl_wamopd.modules.lora import load_lora_state_dict, lora_state_dict

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT_NAME
    ckpt = None
    if resume:
        if not ckpt_path.is_file():
            raise ValueError(f"no student-PPO checkpoint at {str(ckpt_path)!r}")
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        _check_resume_config(ckpt["config"], config, ckpt_path)
    # config.json after the resume check: a refused resume leaves the folder as it was
    atomic_write_json(out / "config.json", config.to_dict())
    actor, critic = make_student_ppo_modules(student, config=config)
    model = _student(actor)
    head = actor.module[0][1].module
    env_fn = env_fn or functools.partial(
        make_student_env, config, codec=codec, model_config=model.config, seed=config.seed
    )
    gae = GAE(gamma=config.gamma, lmbda=config.gae_lambda, value_network=critic, average_gae=False)
    loss_module = ClipPPOLoss(
        actor,
        critic,
        clip_epsilon=config.clip_epsilon,
        entropy_bonus=False,
        critic_coeff=0.5 * config.vf_coeff,
        loss_critic_type="l2",
        normalize_advantage=True,
        functional=False,  # the peft-injected student is used as is, no functional copy
    )
    policy_params = [p for _, p in lora_parameters(model)] + [head.log_std]
    critic_params = list(critic.parameters())
    optimizer = torch.optim.Adam(
        [
            {"params": policy_params, "lr": config.lr},
            {"params": critic_params, "lr": config.critic_lr},
        ],
        eps=1e-5,
    )
    params = policy_params + critic_params
    iteration, frames = 0, 0
    if ckpt is not None:
        if "lora" in ckpt:  # the adapters of the checkpoint itself (one atomic file)
            load_lora_state_dict(model, ckpt["lora"], source=str(ckpt_path))
        else:  # checkpoints written before the adapters moved inside them
            load_lora_adapters(model, out / ADAPTERS_NAME)
        head.load_state_dict(ckpt["head"])
        critic.load_state_dict(ckpt["critic"])
        optimizer.load_state_dict(ckpt["optimizer"])
        iteration, frames = int(ckpt["iteration"]), int(ckpt["frames"])

    def save() -> None:
        state = {
            "config": config.to_dict(),
            "lora": lora_state_dict(model),
            "head": head.state_dict(),
            "critic": critic.state_dict(),
            "optimizer": optimizer.state_dict(),
            "iteration": iteration,
            "frames": frames,
        }
        torch.save(state, out / (CHECKPOINT_NAME + ".tmp"))
        (out / (CHECKPOINT_NAME + ".tmp")).replace(ckpt_path)
        # the adapters alone, for load_lora_adapters (written after the checkpoint, which
        # holds them too: a crash in between resumes consistently)
        save_lora_adapters(model, out / ADAPTERS_NAME)

    logger = get_logger(config.logger, logger_name=str(out / "logs"), experiment_name="ppo_student")
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(config.frames_per_batch),
        sampler=SamplerWithoutReplacement(drop_last=True),
        batch_size=config.minibatch_size,
    )
    buffer.set_rng(torch.Generator().manual_seed(config.seed + iteration))
    policy = _fresh_noise_policy(actor, seed=config.seed + 7919 * (iteration + 1))
    eval_env = env_fn()
    eval_env.set_seed(config.seed + 10_000)
    eval_policy = _fresh_noise_policy(actor, seed=config.seed + 10_000)
    history: list[dict[str, float]] = []
    initial_eval: dict[str, float] = {}
    final_eval: dict[str, float] = {}
    t_start, frames_at_start = time.time(), frames
    if config.eval_at_start and iteration == 0 and config.eval_episodes > 0:
        initial_eval = _evaluate(eval_env, eval_policy, config.eval_episodes)
        for k, v in initial_eval.items():
            logger.log_scalar(f"eval/{k}", v, step=0)
    remaining = config.total_frames - frames
    if remaining > 0:
        from tqdm.auto import tqdm

        collector = Collector(
            env_fn,
            policy,
            frames_per_batch=config.frames_per_batch,
            total_frames=remaining,
            auto_register_policy_transforms=False,
        )
        collector.set_seed(config.seed + 1000 * iteration)
        collector.reset()  # the first episode was drawn before seeding
        bar = tqdm(total=config.total_frames, initial=frames, disable=not progress, unit="chunk")
        t_last = time.time()
        try:
            for data in collector:
                n = data.numel()
                frames += n
                iteration += 1
                row = {"frames": float(frames), **_episode_stats(data, "macro_step")}
                with torch.no_grad():
                    data = gae(data)
                buffer.empty()
                buffer.extend(data.reshape(-1))
                stats = ppo_update(
                    loss_module,
                    buffer,
                    optimizer,
                    params,
                    update_epochs=config.update_epochs,
                    num_minibatches=config.num_minibatches,
                    max_grad_norm=config.max_grad_norm,
                    target_kl=config.target_kl,
                )
                now = time.time()
                row.update({f"train/{k}": v for k, v in stats.items()})
                row["train/log_std"] = float(head.log_std.detach().mean())
                row["time/steps_per_s"] = n / max(now - t_last, 1e-9)
                t_last = now
                last = frames >= config.total_frames
                if (config.eval_every and iteration % config.eval_every == 0) or last:
                    final_eval = _evaluate(eval_env, eval_policy, config.eval_episodes)
                    row.update({f"eval/{k}": v for k, v in final_eval.items()})
                for k, v in row.items():
                    if k != "frames":
                        logger.log_scalar(k, v, step=frames)
                history.append(row)
                if iteration % config.checkpoint_every == 0 or last:
                    save()
                bar.update(n)
        finally:
            bar.close()
            collector.shutdown()
            save()
    eval_env.close()
    wall = time.time() - t_start
    summary = {
        "task": config.task,
        "frames": frames,
        "iterations": iteration,
        "wall_s": wall,
        "steps_per_s": (frames - frames_at_start) / max(wall, 1e-9),
        "initial_eval": initial_eval,
        "final_eval": final_eval,
        "adapters": str(out / ADAPTERS_NAME),
        "history": history,
    }
    atomic_write_json(out / "summary.json", summary)
    return summary


def add_student_ppo_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the options of a ``wamopd ppo-student`` command (flags mirror :class:`StudentPPOConfig`).

    Examples:
        >>> import argparse
        >>> p = add_student_ppo_arguments(argparse.ArgumentParser())
        >>> args = p.parse_args(["--task", "PushCube-v1", "--frames", "400"])
        >>> student_config_from_args(args).total_frames, args.release
        (400, None)
    """
    d = StudentPPOConfig()
    parser.add_argument("--task", default=d.task, help="ManiSkill task id")
    parser.add_argument(
        "--config", default=None, help="StudentPPOConfig JSON (flags given on the command line win)"
    )
    parser.add_argument(
        "--release", default=None, help="release folder (default: the task's packaged release)"
    )
    parser.add_argument("--frames", type=int, default=d.total_frames, help="macro-steps to train")
    parser.add_argument("--frames-per-batch", type=int, default=d.frames_per_batch)
    parser.add_argument("--reward", choices=("dense", "sparse"), default=d.reward)
    parser.add_argument("--max-macro-steps", type=int, default=None)
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--lora-rank", type=int, default=d.lora_rank)
    parser.add_argument("--eval-every", type=int, default=d.eval_every)
    parser.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--logger", default=d.logger, help="TorchRL logger type")
    parser.add_argument("--out", default="outputs/ppo_student", help="run folder")
    parser.add_argument("--resume", action="store_true", help="continue from OUT")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


#: ``wamopd ppo-student`` flag ``dest`` -> :class:`StudentPPOConfig` field.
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


#: Fields a resumed run may change (budget, evaluation, checkpoint cadence, threads).
_RESUME_FREE = ("total_frames", "eval_every", "eval_at_start", "eval_episodes",
                "checkpoint_every", "num_threads")  # fmt: skip


def _check_resume_config(saved: dict, config: StudentPPOConfig, path: Path) -> None:
    """Refuse to resume ``path`` with a config that differs beyond :data:`_RESUME_FREE`."""
    now = config.to_dict()
    diff = sorted(k for k in set(saved) | set(now) if k not in _RESUME_FREE
                  and json.dumps(saved.get(k)) != json.dumps(now.get(k)))  # fmt: skip
    if diff:
        raise ValueError(
            f"resume: config differs from the one stored in {str(path)!r} in {diff} "
            f"(only {list(_RESUME_FREE)} may change)"
        )


def student_config_from_args(args: argparse.Namespace) -> StudentPPOConfig:
    """The :class:`StudentPPOConfig` of :func:`add_student_ppo_arguments` flags.

    With ``--config FILE.json`` the file sets every field the flags given on the
    command line do not.
    """
    from torchrl_wamopd.utils.cliargs import layered_config

    return layered_config(StudentPPOConfig, args, STUDENT_PPO_FLAGS)


def run_student_from_args(args: argparse.Namespace) -> int:
    """Loads the released student and codec (``trainers.release.load_released``), trains, prints."""
    from torchrl_wamopd.trainers.release import load_released

    if args.release is not None:
        student, _teacher, codec, _card = load_released(path=args.release)
    else:
        student, _teacher, codec, _card = load_released(args.task)
    summary = train_student_ppo(
        student_config_from_args(args),
        student=student,
        codec=codec,
        out_dir=args.out,
        resume=args.resume,
        progress=not args.no_progress,
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "history"}, indent=2))
    return 0
