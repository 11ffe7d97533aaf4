"""PPO from scratch on ManiSkill state observations, built from TorchRL parts.

The algorithm is ManiSkill's reference PPO (``examples/baselines/ppo/ppo.py``,
itself CleanRL's ``ppo_continuous_action``) re-expressed with TorchRL's own
components, so that it sits next to OPD in the same framework:

* policy: :class:`~torchrl.modules.ProbabilisticActor` over a
  :class:`~torchrl.modules.TanhNormal` whose location is an MLP of the state and
  whose log-std is a learned, state-independent parameter;
* critic: :class:`~torchrl.modules.ValueOperator`;
* the run: :class:`StatePPOTrainer`, a
  :class:`~torchrl_wamopd.baselines.ppo_runner.PPOTrainer` (TorchRL's
  ``Trainer`` with a :class:`~torchrl.collectors.Collector` or, for several CPU env
  processes started with spawn (SAPIEN hangs under fork), a
  :class:`~torchrl.collectors.MultiSyncCollector`; GAE, then
  :class:`~torchrl.objectives.ClipPPOLoss` on minibatches drawn without replacement;
  a TorchRL logger, :class:`~torchrl.record.CSVLogger` by default).

Hyper-parameters kept from ManiSkill's reference (state PPO): gamma 0.8,
GAE lambda 0.9, clip 0.2, 4 update epochs, 32 minibatches, Adam lr 3e-4
(eps 1e-5), no entropy bonus, value coefficient 0.5, gradient-norm clip 0.5,
target KL 0.1 (the defaults of its ``Args``; its per-task scripts raise the
epochs to 8), per-minibatch advantage normalisation, 3x256 tanh MLPs with
orthogonal init, initial log-std -0.5, ``pd_joint_delta_pos`` control, dense
(normalised) reward, episodes that end on success. Scaled for a CPU: 512 GPU
envs x 50 steps become ``num_workers`` CPU env processes sharing
``frames_per_batch`` = 2000 control steps. One deliberate change: the Gaussian is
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

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import (
    Compose,
    EnvBase,
    RewardScaling,
    RewardSum,
    StepCounter,
    Transform,
    TransformedEnv,
)
from torchrl.modules import ProbabilisticActor

from torchrl_wamopd.baselines.ppo_config import REWARD_MODES, PPOConfig
from torchrl_wamopd.baselines.ppo_modules import _action_bounds, make_ppo_modules
from torchrl_wamopd.baselines.ppo_parts import (
    SUCCESS_KEY,
    SnapshotKeys,
    evaluate_policy,
    num_threads,
    ppo_update,
)
from torchrl_wamopd.baselines.ppo_runner import CHECKPOINT_NAME, PPOParts, PPOTrainer
from torchrl_wamopd.models._checkpoint import load_torch_file, validate_state

__all__ = [
    "PPOConfig",
    "REWARD_MODES",
    "SUCCESS_KEY",
    "SnapshotKeys",
    "StatePPOTrainer",
    "evaluate_policy",
    "load_ppo_actor",
    "load_ppo_checkpoint",
    "make_ppo_env",
    "make_ppo_modules",
    "ppo_update",
    "train_ppo",
]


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
    if config.update.reward_scale != 1.0:
        transforms.append(RewardScaling(loc=0.0, scale=config.update.reward_scale))
    transforms += [RewardSum(), StepCounter()]
    return TransformedEnv(base, Compose(*transforms))


def load_ppo_checkpoint(path: str | Path) -> dict[str, Any]:
    """Loads a checkpoint written by :func:`train_ppo` (``torch.load(weights_only=True)``).

    Args:
        path: a ``checkpoint.pt`` file or the run folder that holds one.

    Returns:
        ``{"config", "actor", "critic", "optimizer", "iteration", "frames"}`` and, from
        checkpoints written since budgets are counted by the shared runner,
        ``"env_steps"`` and ``"budget_unit"`` (``frames`` = ``env_steps`` = control steps).
    """
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    ckpt = load_torch_file(path, what="PPO checkpoint")
    _check_checkpoint_keys(ckpt, path)
    return ckpt


def _check_checkpoint_keys(ckpt: dict, path: Path) -> None:
    if not isinstance(ckpt, dict):
        raise ValueError(f"PPO checkpoint {str(path)!r} holds a {type(ckpt).__name__}, not a dict")
    missing = {"config", "actor", "critic", "optimizer", "iteration", "frames"} - set(ckpt)
    if missing:
        raise KeyError(f"PPO checkpoint {str(path)!r} lacks {sorted(missing)}")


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


class StatePPOTrainer(PPOTrainer):
    """PPO from scratch on state observations: :class:`PPOTrainer` with the TanhNormal MLP agent.

    Writes to ``out_dir``: ``config.json``, ``checkpoint.pt`` (``config``, ``actor``,
    ``critic``, ``optimizer``, ``iteration``, ``frames``, ``env_steps``;
    :func:`load_ppo_checkpoint` reads it with ``weights_only=True``), the logger's
    files (``csv`` by default: ``out_dir/logs/ppo/scalars/<name>.csv``, one
    ``step,value`` row per iteration, ``step`` = env control steps) and ``summary.json``.

    Args:
        config: hyper-parameters (see :class:`PPOConfig`); ``total_frames`` and
            ``frames_per_batch`` are env control steps.

    Keyword Args:
        out_dir: run folder.
        resume: continue from ``out_dir/checkpoint.pt`` (networks, optimiser,
            iteration and step counters); ``config`` must equal the stored one except
            for ``total_frames`` and the evaluation / checkpoint / thread settings.
        progress: a tqdm bar over env control steps.
        env_fn: picklable zero-argument env factory; defaults to
            ``functools.partial(make_ppo_env, config)``.

    Examples:
        >>> import tempfile
        >>> cfg = PPOConfig(total_frames=100, frames_per_batch=100, num_workers=1, hidden=(16,),
        ...                 update={"num_minibatches": 2}, run={"eval_episodes": 0})
        >>> summary = StatePPOTrainer(cfg, out_dir=tempfile.mkdtemp(), progress=False).train()
        >>> summary["env_steps"], summary["iterations"], len(summary["history"])
        (100, 1, 1)
    """

    experiment_name = "ppo"
    checkpoint_kind = "PPO"

    def __init__(
        self,
        config: PPOConfig,
        *,
        out_dir: str | Path,
        resume: bool = False,
        progress: bool = True,
        env_fn: Callable[[], EnvBase] | None = None,
    ) -> None:
        if not isinstance(config, PPOConfig):
            raise TypeError(
                f"StatePPOTrainer config must be a PPOConfig, got {type(config).__name__}"
            )
        self._env_fn = env_fn or functools.partial(make_ppo_env, config)
        super().__init__(config, out_dir=out_dir, resume=resume, progress=progress)

    def _build(self) -> PPOParts:
        c = self.config
        eval_env = self._env_fn()
        obs_dim = eval_env.observation_spec["observation"].shape[-1]
        low, high = _action_bounds(eval_env)
        actor, critic = make_ppo_modules(
            obs_dim, low.numel(), config=c, action_low=low, action_high=high
        )
        self._log_std_param = actor.module[0].module[1].state_independent_scale
        return PPOParts(actor=actor, critic=critic, env_fn=self._env_fn, eval_env=eval_env,
                        frames_per_batch=c.frames_per_batch, total_env_steps=c.total_frames,
                        num_workers=c.num_workers)  # fmt: skip

    def _param_groups(self, loss_module) -> list[dict[str, Any]]:
        params = [p for p in loss_module.parameters() if p.requires_grad]
        return [{"params": params, "lr": self.config.update.lr}]

    def _ppo_state(self) -> dict[str, Any]:
        return {"actor": self.parts.actor.state_dict(), "critic": self.parts.critic.state_dict()}

    def _load_ppo_state(self, state: dict[str, Any]) -> None:
        _check_checkpoint_keys(state, self.checkpoint_path)
        src = self.checkpoint_path
        validate_state(self.parts.actor.state_dict(), state["actor"], f"{src} actor")
        validate_state(self.parts.critic.state_dict(), state["critic"], f"{src} critic")
        self.parts.actor.load_state_dict(state["actor"])
        self.parts.critic.load_state_dict(state["critic"])

    def _log_std(self) -> float:
        return float(self._log_std_param.detach().mean())

    def _summary_extras(self) -> dict[str, Any]:
        return {"checkpoint": str(self.checkpoint_path)}


def train_ppo(
    config: PPOConfig,
    *,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    env_fn: Callable[[], EnvBase] | None = None,
) -> dict[str, Any]:
    """Trains PPO from scratch for ``config.total_frames`` env control steps; logs, checkpoints, resumes.

    Runs :class:`StatePPOTrainer` with torch's global RNG seeded from
    ``config.seed`` (the caller's RNG state is restored after) and
    ``config.run.num_threads`` intra-op threads.

    Args:
        config: hyper-parameters (see :class:`PPOConfig`).

    Keyword Args:
        out_dir: run folder (see :class:`StatePPOTrainer` for what it holds).
        resume: continue from ``out_dir/checkpoint.pt``; refused (before anything is
            written) when ``config`` differs from the stored one beyond ``total_frames``
            and the evaluation / checkpoint / thread settings.
        progress: show a tqdm bar over env control steps.
        env_fn: picklable zero-argument env factory; defaults to
            ``functools.partial(make_ppo_env, config)``.

    Returns:
        A summary: ``frames`` and ``env_steps`` (both control steps here),
        ``iterations``, ``wall_s``, ``steps_per_s``, ``final_eval`` and ``history``
        (one dict of logged scalars per iteration, with ``frames``).
    """
    # actions are sampled from torch's global RNG: seed it, and leave the caller's untouched
    with num_threads(config.run.num_threads), torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        trainer = StatePPOTrainer(
            config, out_dir=out_dir, resume=resume, progress=progress, env_fn=env_fn
        )
        return trainer.train()
