"""The networks of PPO from scratch: ManiSkill's ``Agent`` as a TorchRL actor and critic.

A :class:`~torchrl.modules.ProbabilisticActor` over a :class:`~torchrl.modules.TanhNormal`
whose location is a tanh MLP of the state and whose log-std is a learned,
state-independent parameter; a :class:`~torchrl.modules.ValueOperator` MLP critic;
orthogonal init as in CleanRL.

Examples:
    >>> from torchrl_wamopd.baselines import PPOConfig
    >>> actor, critic = make_ppo_modules(35, 8, config=PPOConfig(hidden=(32,)))
    >>> actor.module[0].module[1].state_independent_scale.shape
    torch.Size([8])
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

if TYPE_CHECKING:
    from torchrl_wamopd.baselines.ppo import PPOConfig

__all__ = ["make_ppo_modules"]


def _layer_init(layer: nn.Module, std: float) -> None:
    nn.init.orthogonal_(layer.weight, std)
    nn.init.zeros_(layer.bias)


def make_ppo_modules(
    obs_dim: int,
    action_dim: int,
    *,
    config: PPOConfig,
    action_low: float | torch.Tensor = -1.0,
    action_high: float | torch.Tensor = 1.0,
    obs_key: str = "observation",
) -> tuple[ProbabilisticActor, ValueOperator]:
    """Builds the TanhNormal actor and the value operator (ManiSkill's ``Agent``).

    Networks are initialised from ``config.seed`` without touching the global RNG.

    Args:
        obs_dim: flat state size ``D``.
        action_dim: action size ``A``.
        config: widths, initial log-std and seed.
        action_low: lower action bound (TanhNormal's ``low``).
        action_high: upper action bound.
        obs_key: the observation entry both networks read.

    Returns:
        ``(actor, critic)``: the actor writes ``"loc"``, ``"scale"``, ``"action"``
        and ``"action_log_prob"``; the critic writes ``"state_value"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_wamopd.baselines import PPOConfig
        >>> actor, critic = make_ppo_modules(5, 2, config=PPOConfig(hidden=(16,)))
        >>> td = actor(TensorDict({"observation": torch.zeros(3, 5)}, [3]))
        >>> td["action"].shape, bool(td["action"].abs().max() <= 1)
        (torch.Size([3, 2]), True)
        >>> critic(td)["state_value"].shape
        torch.Size([3, 1])
    """
    if obs_dim < 1 or action_dim < 1:
        raise ValueError(f"obs_dim and action_dim must be >= 1, got {obs_dim}, {action_dim}")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        actor_mlp = MLP(
            in_features=obs_dim,
            out_features=action_dim,
            num_cells=list(config.hidden),
            activation_class=nn.Tanh,
        )
        critic_mlp = MLP(
            in_features=obs_dim,
            out_features=1,
            num_cells=list(config.hidden),
            activation_class=nn.Tanh,
        )
        for mlp, last_std in ((actor_mlp, 0.01 * math.sqrt(2)), (critic_mlp, 1.0)):
            linears = [m for m in mlp.modules() if isinstance(m, nn.Linear)]
            for lin in linears[:-1]:
                _layer_init(lin, math.sqrt(2))
            _layer_init(linears[-1], last_std)
    loc_scale = nn.Sequential(
        actor_mlp, AddStateIndependentNormalScale(action_dim, init_value=config.init_log_std)
    )
    actor = ProbabilisticActor(
        TensorDictModule(loc_scale, in_keys=[obs_key], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_low, "high": action_high},
        return_log_prob=True,
    )
    critic = ValueOperator(critic_mlp, in_keys=[obs_key])
    return actor, critic


def _action_bounds(env: EnvBase) -> tuple[torch.Tensor, torch.Tensor]:
    spec = env.full_action_spec[env.action_key]
    low = getattr(spec.space, "low", None)
    high = getattr(spec.space, "high", None)
    if low is None or high is None:
        raise TypeError(
            f"PPO needs a bounded action spec at {env.action_key!r}, got {type(spec).__name__}"
        )
    # one bound per action dim, shared over the env batch
    return low.reshape(-1, low.shape[-1])[0].clone(), high.reshape(-1, high.shape[-1])[0].clone()
