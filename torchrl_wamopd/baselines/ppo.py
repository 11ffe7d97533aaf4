"""PPO from scratch on ManiSkill state observations, built from TorchRL parts.

The algorithm is ManiSkill's reference PPO (``examples/baselines/ppo/ppo.py``,
itself CleanRL's ``ppo_continuous_action``) re-expressed with TorchRL's own
components, so that it sits next to OPD in the same framework:

* policy: :class:`~torchrl.modules.ProbabilisticActor` over a
  :class:`~torchrl.modules.TanhNormal` whose location is an MLP of the state and
  whose log-std is a learned, state-independent parameter;
* critic: :class:`~torchrl.modules.ValueOperator`;
* data: :class:`~torchrl.collectors.Collector` (one process) or
  :class:`~torchrl.collectors.MultiSyncCollector` (several CPU env processes,
  started with spawn: SAPIEN hangs under fork) feeding a
  :class:`~torchrl.data.TensorDictReplayBuffer` with
  :class:`~torchrl.data.SamplerWithoutReplacement` (one pass = one epoch);
* objective: :class:`~torchrl.objectives.value.GAE` then
  :class:`~torchrl.objectives.ClipPPOLoss`;
* logging: a TorchRL logger (:class:`~torchrl.record.CSVLogger` by default).

Hyper-parameters kept from ManiSkill's reference (state PPO): gamma 0.8,
GAE lambda 0.9, clip 0.2, 4 update epochs, 32 minibatches, Adam lr 3e-4
(eps 1e-5), no entropy bonus, value coefficient 0.5, gradient-norm clip 0.5,
target KL 0.1 (the defaults of its ``Args``; its per-task scripts raise the
epochs to 8), per-minibatch advantage normalisation, 3x256 tanh MLPs with
orthogonal init, initial log-std -0.5, ``pd_joint_delta_pos`` control, dense
(normalised) reward, episodes that end on success. Scaled for a CPU: 512 GPU
envs x 50 steps become ``num_workers`` CPU env processes sharing
``frames_per_batch`` = 2000 frames. One deliberate change: the Gaussian is
squashed by tanh (TorchRL's ``TanhNormal``) instead of being clipped after
sampling, so the log-probabilities are those of the executed actions.

Examples:
    >>> from torchrl_wamopd.baselines.ppo import PPOConfig, make_ppo_modules
    >>> config = PPOConfig(task="PushCube-v1", total_frames=10_000)
    >>> config.minibatch_size
    62
    >>> actor, critic = make_ppo_modules(35, 8, config=config)
    >>> sorted(actor.out_keys)
    ['action', 'action_log_prob', 'loc', 'scale']
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import (
    Compose,
    EnvBase,
    ExplorationType,
    RewardScaling,
    RewardSum,
    StepCounter,
    Transform,
    TransformedEnv,
    set_exploration_type,
)
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from torchrl.record.loggers import get_logger
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_wamopd.utils.checks import check_bool, check_float, check_int, check_seed
from torchrl_wamopd.utils.io import atomic_write_json

__all__ = [
    "PPOConfig",
    "SnapshotKeys",
    "add_ppo_arguments",
    "config_from_args",
    "evaluate_policy",
    "load_ppo_actor",
    "load_ppo_checkpoint",
    "make_ppo_env",
    "make_ppo_modules",
    "ppo_update",
    "run_from_args",
    "train_ppo",
]

SUCCESS_KEY = ("info", "success")
REWARD_MODES = {"dense": "normalized_dense", "sparse": "sparse"}
"""``PPOConfig.reward`` -> ManiSkill ``reward_mode``."""
CHECKPOINT_NAME = "checkpoint.pt"
_RESUME_FREE = ("total_frames", "eval_every", "eval_episodes", "checkpoint_every", "num_threads")


@dataclasses.dataclass
class PPOConfig:
    """Everything that determines a PPO-from-scratch run (and its checkpoint's shape).

    Attributes:
        task: ManiSkill task id.
        control_mode: ManiSkill controller; ManiSkill's PPO uses joint deltas.
        reward: ``"dense"`` (ManiSkill's ``normalized_dense`` reward, in [0, 1]
            per step) or ``"sparse"`` (ManiSkill's ``sparse``: 1 on success).
        max_episode_steps: episode limit; ``None`` keeps the task's (50 for PushCube/PickCube).
        total_frames: env steps to train for.
        frames_per_batch: env steps per PPO iteration, summed over workers.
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
        _check_ppo_floats(self)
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


class SnapshotKeys(Transform):
    """Stores copies of entries an env hands out as views of its own, mutable state.

    ``ManiSkillEnv`` writes ``("info", "success")`` as a view of its latched-success
    buffer, which it then updates in place (and clears on reset). A collector
    stacks a batch after many steps and resets, so without a copy every stored
    flag reads the buffer's *current* value: the success of finished episodes is
    lost. This transform clones the entries on every step and reset.

    Args:
        keys: the entries to copy.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> state = torch.zeros(1, 1, dtype=torch.bool)
        >>> nxt = SnapshotKeys()._step(TensorDict(), TensorDict({("info", "success"): state}, [1]))
        >>> state.fill_(True); bool(nxt["info", "success"])
        tensor([[True]])
        False
    """

    def __init__(self, keys=(SUCCESS_KEY,)) -> None:
        super().__init__(in_keys=list(keys), out_keys=list(keys))

    def _snapshot(self, td: TensorDictBase) -> TensorDictBase:
        for key in self.in_keys:
            value = td.get(key, None)
            if value is not None:
                td.set(key, value.clone())
        return td

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._snapshot(next_tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._snapshot(tensordict_reset)


def _check_ppo_floats(cfg) -> None:
    """The float fields shared by :class:`PPOConfig` and ``StudentPPOConfig``."""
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


@contextlib.contextmanager
def _num_threads(n: int | None):
    """Sets torch's intra-op thread count for the block, then restores it."""
    previous = torch.get_num_threads()
    if n is not None:
        if n < 1:
            raise ValueError(f"num_threads must be >= 1 or None, got {n}")
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _maniskill_env(config: PPOConfig) -> EnvBase:
    from torchrl_wamopd.envs import ManiSkillEnv  # late import: envs is a peer package

    return ManiSkillEnv(
        config.task,
        obs_mode="state",
        control_mode=config.control_mode,
        max_episode_steps=config.max_episode_steps,
        reward_mode=REWARD_MODES[config.reward],
    )


def make_ppo_env(
    config: PPOConfig, *, base_env_fn: Callable[[PPOConfig], EnvBase] | None = None
) -> TransformedEnv:
    """Builds one training / evaluation env: the state env plus reward and episode bookkeeping.

    Args:
        config: the run's config (task, control mode, reward, episode limit).
        base_env_fn: builds the raw env from the config; defaults to
            :class:`torchrl_wamopd.envs.ManiSkillEnv` with ``obs_mode="state"``.
            Must be picklable (a module-level function or a ``functools.partial``)
            when ``num_workers > 1``.

    Returns:
        A :class:`~torchrl.envs.TransformedEnv` whose step output holds
        ``"reward"`` (ManiSkill's dense or sparse reward, scaled), ``"episode_reward"``
        and ``"step_count"``.
    """
    base = (base_env_fn or _maniskill_env)(config)
    transforms: list[Transform] = [SnapshotKeys()]
    if config.reward_scale != 1.0:
        transforms.append(RewardScaling(loc=0.0, scale=config.reward_scale))
    transforms += [RewardSum(), StepCounter()]
    return TransformedEnv(base, Compose(*transforms))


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


def evaluate_policy(
    env: EnvBase, actor: ProbabilisticActor, *, episodes: int, max_steps: int = 1000
) -> dict[str, float]:
    """Runs the deterministic policy (``tanh`` of the location) for whole episodes.

    Args:
        env: an env from :func:`make_ppo_env` (batch size 1); seed it beforehand
            for a reproducible set of scenes.
        actor: the PPO actor.
        episodes: number of episodes.
        max_steps: safety cap on one episode's length.

    Returns:
        ``{"success_rate", "return", "length"}`` averaged over the episodes
        (success is the latched flag at the episode's last step).
    """
    successes, returns, lengths = [], [], []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            td = env.rollout(max_steps, actor, break_when_any_done=True)
            last = td[..., -1]["next"]
            successes.append(float(last.get(SUCCESS_KEY).float().mean()))
            returns.append(float(td["next", "reward"].sum(-2).mean()))
            lengths.append(td.shape[-1])
    n = max(len(successes), 1)
    return {
        "success_rate": sum(successes) / n,
        "return": sum(returns) / n,
        "length": sum(lengths) / n,
    }


def ppo_update(
    loss_module: ClipPPOLoss,
    buffer: TensorDictReplayBuffer,
    optimizer: torch.optim.Optimizer,
    params: list[nn.Parameter],
    *,
    update_epochs: int,
    num_minibatches: int,
    max_grad_norm: float,
    target_kl: float | None,
) -> dict[str, float]:
    """The PPO update of one batch: ``update_epochs`` passes of ``num_minibatches`` steps.

    ``buffer`` holds the batch (with advantages) and samples without replacement,
    so one pass visits every transition once. The loss is the sum of the
    ``loss_*`` entries of ``loss_module``; gradients are clipped to
    ``max_grad_norm``. Like ManiSkill's PPO, the remaining epochs are skipped
    once an epoch's mean approximate KL exceeds ``target_kl``.

    Returns:
        Means over the gradient steps of ``loss_objective``, ``loss_critic``,
        ``kl_approx``, ``clip_fraction``, ``grad_norm``; and ``update_steps``.
    """
    sums: dict[str, float] = {}
    steps = 0
    for _epoch in range(update_epochs):
        epoch_kl = 0.0
        for _ in range(num_minibatches):
            losses = loss_module(buffer.sample())
            total = sum(v for k, v in losses.items() if k.startswith("loss_"))
            optimizer.zero_grad()
            total.backward()
            grad_norm = nn.utils.clip_grad_norm_(params, max_grad_norm)
            optimizer.step()
            steps += 1
            epoch_kl += float(losses["kl_approx"].detach())
            for k in ("loss_objective", "loss_critic", "kl_approx", "clip_fraction"):
                sums[k] = sums.get(k, 0.0) + float(losses[k].detach())
            sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(grad_norm)
        if target_kl is not None and epoch_kl / num_minibatches > target_kl:
            break
    out = {k: v / max(steps, 1) for k, v in sums.items()}
    out["update_steps"] = float(steps)
    return out


def _episode_stats(data: TensorDictBase, length_key: str = "step_count") -> dict[str, float]:
    done = data["next", "done"].squeeze(-1)
    n = int(done.sum())
    if n == 0:
        return {}
    nxt = data["next"]
    return {
        "train/episodes": float(n),
        "train/success_rate": float(nxt.get(SUCCESS_KEY).squeeze(-1)[done].float().mean()),
        "train/episode_return": float(nxt["episode_reward"].squeeze(-1)[done].mean()),
        "train/episode_length": float(nxt[length_key].squeeze(-1)[done].float().mean()),
    }


def load_ppo_checkpoint(path: str | Path) -> dict[str, Any]:
    """Loads a checkpoint written by :func:`train_ppo` (``torch.load(weights_only=True)``).

    Args:
        path: a ``checkpoint.pt`` file or the run folder that holds one.

    Returns:
        ``{"config", "actor", "critic", "optimizer", "iteration", "frames", "rng"}``.
    """
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.is_file():
        raise ValueError(f"no PPO checkpoint at {str(path)!r}")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    missing = {"config", "actor", "critic", "optimizer", "iteration", "frames"} - set(ckpt)
    if missing:
        raise KeyError(f"PPO checkpoint {str(path)!r} lacks {sorted(missing)}")
    return ckpt


def load_ppo_actor(
    path: str | Path,
    *,
    env: EnvBase | None = None,
    obs_dim: int | None = None,
    action_dim: int | None = None,
    action_low: float | torch.Tensor = -1.0,
    action_high: float | torch.Tensor = 1.0,
) -> ProbabilisticActor:
    """The trained actor of a :func:`train_ppo` checkpoint, for evaluation or deployment.

    The networks are rebuilt from the checkpoint's config; sizes and action bounds
    come from ``env`` (its ``"observation"`` spec and bounded action spec) or are
    given explicitly.

    Args:
        path: a ``checkpoint.pt`` or the run folder holding one.

    Keyword Args:
        env: an env like the one trained on (e.g. :func:`make_ppo_env`).
        obs_dim, action_dim, action_low, action_high: used when ``env`` is ``None``.

    Returns:
        The :class:`~torchrl.modules.ProbabilisticActor` (``eval()`` mode); under
        ``ExplorationType.DETERMINISTIC`` it acts with the squashed mean.

    Examples:
        >>> import tempfile
        >>> cfg = PPOConfig(hidden=(16,))
        >>> actor, critic = make_ppo_modules(5, 2, config=cfg)
        >>> path = Path(tempfile.mkdtemp()) / "checkpoint.pt"
        >>> torch.save({"config": cfg.to_dict(), "actor": actor.state_dict(),
        ...             "critic": critic.state_dict(), "optimizer": {}, "iteration": 1,
        ...             "frames": 10}, path)
        >>> loaded = load_ppo_actor(path, obs_dim=5, action_dim=2)
        >>> all(torch.equal(a, b) for a, b in zip(actor.parameters(), loaded.parameters()))
        True
    """
    ckpt = load_ppo_checkpoint(path)
    config = PPOConfig.from_dict({**ckpt["config"], "hidden": tuple(ckpt["config"]["hidden"])})
    if env is not None:
        obs_dim = env.observation_spec["observation"].shape[-1]
        action_low, action_high = _action_bounds(env)
        action_dim = action_low.numel()
    if obs_dim is None or action_dim is None:
        raise ValueError("load_ppo_actor needs env= or both obs_dim= and action_dim=")
    actor, _ = make_ppo_modules(
        int(obs_dim), int(action_dim), config=config, action_low=action_low, action_high=action_high
    )
    actor.load_state_dict(ckpt["actor"])
    return actor.eval()


def _make_collector(
    env_fn: Callable[[], EnvBase], actor, config: PPOConfig, total_frames: int, seed: int
):
    if config.num_workers == 1:
        collector = Collector(
            env_fn,
            actor,
            frames_per_batch=config.frames_per_batch,
            total_frames=total_frames,
            auto_register_policy_transforms=False,
        )
    else:
        # TorchRL starts its workers with the global start method (spawn unless set);
        # SAPIEN hangs in forked children, so refuse fork outright
        if torch.multiprocessing.get_start_method(allow_none=True) == "fork":
            raise ValueError(
                "num_workers > 1 needs the 'spawn' or 'forkserver' start method; SAPIEN hangs"
                " under 'fork' (torch.multiprocessing.set_start_method('spawn', force=True))"
            )
        collector = MultiSyncCollector(
            [env_fn] * config.num_workers,
            actor,
            frames_per_batch=config.frames_per_batch,
            total_frames=total_frames,
            cat_results="stack",
            auto_register_policy_transforms=False,
            # workers see new weights only at update_policy_weights_(), never mid-step
            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
        )
    collector.set_seed(seed)
    collector.reset()  # the first episodes were drawn before seeding
    return collector


def train_ppo(
    config: PPOConfig,
    *,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    env_fn: Callable[[], EnvBase] | None = None,
) -> dict[str, Any]:
    """Trains PPO from scratch; logs, checkpoints, resumes.

    Writes to ``out_dir``: ``config.json``, ``checkpoint.pt`` (state dicts,
    loadable with ``weights_only=True``), the logger's files (``csv`` by default:
    ``out_dir/logs/ppo/scalars/<name>.csv``, one ``step,value`` row per
    iteration, ``step`` = env frames) and ``summary.json``.

    Args:
        config: hyper-parameters (see :class:`PPOConfig`).
        out_dir: run folder.
        resume: continue from ``out_dir/checkpoint.pt`` (networks, optimiser,
            iteration and frame counters). ``config`` must equal the stored one
            except for ``total_frames`` and the evaluation / checkpoint / thread settings.
        progress: show a tqdm bar over env frames.
        env_fn: picklable zero-argument env factory; defaults to
            ``functools.partial(make_ppo_env, config)``.

    Returns:
        A summary: ``frames``, ``iterations``, ``wall_s``, ``steps_per_s``,
        ``final_eval`` and ``history`` (one dict of logged scalars per iteration,
        with ``frames``).
    """
    # actions are sampled from torch's global RNG: seed it, and leave the caller's untouched
    with _num_threads(config.num_threads), torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        return _train_ppo(config, out_dir=out_dir, resume=resume, progress=progress, env_fn=env_fn)


def _train_ppo(
    config: PPOConfig,
    *,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    env_fn: Callable[[], EnvBase] | None = None,
) -> dict[str, Any]:
    """The body of :func:`train_ppo` (run under its thread setting)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = None
    if resume:
        ckpt = load_ppo_checkpoint(out / CHECKPOINT_NAME)
        saved = PPOConfig.from_dict({**ckpt["config"], "hidden": tuple(ckpt["config"]["hidden"])})
        free = {name: getattr(config, name) for name in _RESUME_FREE}
        if dataclasses.replace(saved, **free) != config:
            diff = [
                f.name
                for f in dataclasses.fields(config)
                if getattr(saved, f.name) != getattr(config, f.name) and f.name not in free
            ]
            raise ValueError(
                f"resume: config differs from the one stored in {str(out / CHECKPOINT_NAME)!r}"
                f" in {diff} (only {list(_RESUME_FREE)} may change)"
            )
    atomic_write_json(out / "config.json", config.to_dict())
    env_fn = env_fn or functools.partial(make_ppo_env, config)

    eval_env = env_fn()
    eval_env.set_seed(config.seed + 10_000)
    obs_dim = eval_env.observation_spec["observation"].shape[-1]
    low, high = _action_bounds(eval_env)
    actor, critic = make_ppo_modules(
        obs_dim, low.numel(), config=config, action_low=low, action_high=high
    )
    gae = GAE(gamma=config.gamma, lmbda=config.gae_lambda, value_network=critic, average_gae=False)
    loss_module = ClipPPOLoss(
        actor,
        critic,
        clip_epsilon=config.clip_epsilon,
        entropy_bonus=config.entropy_coeff > 0,
        entropy_coeff=config.entropy_coeff if config.entropy_coeff > 0 else None,
        # CleanRL's value loss is vf_coef * 0.5 * (V - R)^2; TorchRL's "l2" has no 1/2
        critic_coeff=0.5 * config.vf_coeff,
        loss_critic_type="l2",
        normalize_advantage=True,
    )
    params = [p for p in loss_module.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=config.lr, eps=1e-5)
    log_std = actor.module[0].module[1].state_independent_scale
    iteration, frames = 0, 0
    if ckpt is not None:
        actor.load_state_dict(ckpt["actor"])
        critic.load_state_dict(ckpt["critic"])
        optimizer.load_state_dict(ckpt["optimizer"])
        iteration, frames = int(ckpt["iteration"]), int(ckpt["frames"])

    logger = get_logger(config.logger, logger_name=str(out / "logs"), experiment_name="ppo")
    generator = torch.Generator().manual_seed(config.seed + iteration)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(config.frames_per_batch),
        sampler=SamplerWithoutReplacement(drop_last=True),
        batch_size=config.minibatch_size,
    )
    buffer.set_rng(generator)
    remaining = config.total_frames - frames
    history: list[dict[str, float]] = []
    final_eval: dict[str, float] = {}
    t_start = time.time()
    frames_at_start = frames

    def save() -> None:
        state = {
            "config": config.to_dict(),
            "actor": actor.state_dict(),
            "critic": critic.state_dict(),
            "optimizer": optimizer.state_dict(),
            "iteration": iteration,
            "frames": frames,
        }
        tmp = out / (CHECKPOINT_NAME + ".tmp")
        torch.save(state, tmp)
        tmp.replace(out / CHECKPOINT_NAME)

    if remaining > 0:
        from tqdm.auto import tqdm

        n_iters_total = math.ceil(config.total_frames / config.frames_per_batch)
        # a resumed run draws fresh scenes rather than replaying the first iterations'
        collector = _make_collector(
            env_fn, actor, config, remaining, seed=config.seed + 1000 * iteration
        )
        bar = tqdm(total=config.total_frames, initial=frames, disable=not progress, unit="step")
        t_last = time.time()
        try:
            for data in collector:
                n = data.numel()
                frames += n
                iteration += 1
                if config.anneal_lr:
                    frac = 1.0 - (iteration - 1) / n_iters_total
                    for group in optimizer.param_groups:
                        group["lr"] = frac * config.lr
                row = {"frames": float(frames), **_episode_stats(data)}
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
                collector.update_policy_weights_()
                now = time.time()
                row.update({f"train/{k}": v for k, v in stats.items()})
                row["train/log_std"] = float(log_std.detach().mean())
                row["train/lr"] = float(optimizer.param_groups[0]["lr"])
                row["time/steps_per_s"] = n / max(now - t_last, 1e-9)
                t_last = now
                last = frames >= config.total_frames
                if (config.eval_every and iteration % config.eval_every == 0) or last:
                    final_eval = evaluate_policy(eval_env, actor, episodes=config.eval_episodes)
                    row.update({f"eval/{k}": v for k, v in final_eval.items()})
                for k, v in row.items():
                    if k != "frames":
                        logger.log_scalar(k, v, step=frames)
                history.append(row)
                if iteration % config.checkpoint_every == 0 or last:
                    save()
                bar.update(n)
                bar.set_postfix(
                    {
                        k.split("/")[-1]: round(row[k], 3)
                        for k in ("train/success_rate", "eval/success_rate")
                        if k in row
                    }
                )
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
        "final_eval": final_eval,
        "checkpoint": str(out / CHECKPOINT_NAME),
        "history": history,
    }
    atomic_write_json(out / "summary.json", summary)
    return summary


def add_ppo_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the ``wamopd ppo`` options to ``parser`` (flags mirror :class:`PPOConfig`).

    Examples:
        >>> import argparse
        >>> p = add_ppo_arguments(argparse.ArgumentParser())
        >>> args = p.parse_args(["--task", "PushCube-v1", "--frames", "5000", "--workers", "1"])
        >>> config_from_args(args).total_frames, config_from_args(args).num_workers
        (5000, 1)
    """
    d = PPOConfig()
    parser.add_argument("--task", default=d.task, help="ManiSkill task id")
    parser.add_argument(
        "--config", default=None, help="PPOConfig JSON (flags given on the command line win)"
    )
    parser.add_argument("--frames", type=int, default=d.total_frames, help="env steps to train")
    parser.add_argument("--frames-per-batch", type=int, default=d.frames_per_batch)
    parser.add_argument("--workers", type=int, default=d.num_workers, help="CPU env processes")
    parser.add_argument("--reward", choices=("dense", "sparse"), default=d.reward)
    parser.add_argument("--max-episode-steps", type=int, default=None)
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--gamma", type=float, default=d.gamma)
    parser.add_argument("--gae-lambda", type=float, default=d.gae_lambda)
    parser.add_argument("--update-epochs", type=int, default=d.update_epochs)
    parser.add_argument("--num-minibatches", type=int, default=d.num_minibatches)
    parser.add_argument("--eval-every", type=int, default=d.eval_every)
    parser.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--logger", default=d.logger, help="TorchRL logger type")
    parser.add_argument("--out", default="outputs/ppo", help="run folder")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


#: ``wamopd ppo`` flag ``dest`` -> :class:`PPOConfig` field.
PPO_FLAGS = {
    "task": "task",
    "frames": "total_frames",
    "frames_per_batch": "frames_per_batch",
    "workers": "num_workers",
    "reward": "reward",
    "max_episode_steps": "max_episode_steps",
    "lr": "lr",
    "gamma": "gamma",
    "gae_lambda": "gae_lambda",
    "update_epochs": "update_epochs",
    "num_minibatches": "num_minibatches",
    "eval_every": "eval_every",
    "eval_episodes": "eval_episodes",
    "seed": "seed",
    "logger": "logger",
}


def config_from_args(args: argparse.Namespace) -> PPOConfig:
    """The :class:`PPOConfig` of parsed :func:`add_ppo_arguments` flags.

    With ``--config FILE.json`` the file sets every field the flags given on the
    command line do not.
    """
    from torchrl_wamopd.utils.cliargs import layered_config

    return layered_config(PPOConfig, args, PPO_FLAGS)


def run_from_args(args: argparse.Namespace) -> int:
    """Runs ``wamopd ppo``: trains, prints the summary (without history), returns 0."""
    summary = train_ppo(
        config_from_args(args),
        out_dir=args.out,
        resume=args.resume,
        progress=not args.no_progress,
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "history"}, indent=2))
    return 0
