"""The networks of PPO post-training of a WAM student: the Gaussian-chunk actor and the history critic.

The student's one-step action chunk ``a_S(h, sg(z_S))`` is the **mean** of a
Gaussian over the whole chunk (:class:`ChunkGaussianScale`: a learned,
state-independent log-std per (step, action dim), scaled by the student's action
std); the critic (:class:`HistoryCritic`) is an MLP on the student's history
window. :func:`make_student_ppo_modules` puts JointLoRA adapters on the student
(only they, the log-std and the critic train).

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_wamopd.baselines import StudentPPOConfig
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

import copy
import math
from typing import TYPE_CHECKING

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

if TYPE_CHECKING:
    from torchrl_wamopd.baselines.ppo_student import StudentPPOConfig

__all__ = ["ChunkGaussianScale", "HistoryCritic", "make_student_ppo_modules"]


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


def student_of(actor: ProbabilisticActor):
    from torchrl_wamopd.modules import find_world_action_model

    return find_world_action_model(actor)


def fresh_noise_policy(actor: ProbabilisticActor, *, seed: int) -> TensorDictModuleBase:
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
