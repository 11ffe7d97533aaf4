"""The pieces both PPO baselines share: success snapshots, evaluation, the PPO update step.

* :class:`SnapshotKeys`: copies the entries an env hands out as views of its own state;
* :func:`evaluate_policy`: whole deterministic episodes, success / return / length;
* :class:`PPOStepper`: one PPO gradient step, a TorchRL
  :class:`~torchrl.trainers.trainers.OptimizationStepper` (the step of
  :class:`~torchrl_wamopd.baselines.ppo_runner.PPOTrainer`), with ManiSkill's
  target-KL epoch rule;
* :func:`ppo_update`: the same update for a loop of one's own;
* :func:`make_collector`: a seeded collector over one or several env processes.

Examples:
    >>> from torchrl_wamopd.baselines.ppo_parts import PPOStepper
    >>> PPOStepper(params=[], max_grad_norm=0.5, target_kl=0.1).state_dict()
    {'steps': 0}
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import EnvBase, ExplorationType, Transform, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from torchrl.trainers.trainers import OptimizationStepper
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_wamopd.baselines.ppo_config import REWARD_MODES, check_ppo_floats
from torchrl_wamopd.utils.checks import check_float

__all__ = [
    "REWARD_MODES",
    "PPOStepper",
    "SnapshotKeys",
    "check_ppo_floats",
    "evaluate_policy",
    "make_collector",
    "num_threads",
    "ppo_update",
]

SUCCESS_KEY = ("info", "success")
_STATS = ("loss_objective", "loss_critic", "kl_approx", "clip_fraction")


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


def evaluate_policy(
    env: EnvBase, actor, *, episodes: int, max_steps: int = 1000
) -> dict[str, float]:
    """Runs the deterministic policy (the Gaussian's mean, squashed if it is) for whole episodes.

    Args:
        env: a PPO env (batch size 1, e.g. :func:`~torchrl_wamopd.baselines.make_ppo_env`);
            seed it beforehand for a reproducible set of scenes.
        actor: the PPO actor (or a policy wrapping it).
        episodes: number of episodes.
        max_steps: safety cap on one episode's length, in env (TorchRL) steps.

    Returns:
        ``{"success_rate", "return", "length"}`` averaged over the episodes
        (success is the latched flag at the episode's last step; length in env steps).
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


class PPOStepper(OptimizationStepper):
    """One PPO gradient step: the sum of the ``loss_*`` terms, clipped, one optimiser step.

    Accumulates the means :func:`ppo_update` reports over the steps since
    :meth:`reset_stats`, and the approximate KL of the current epoch: like
    ManiSkill's PPO, :meth:`end_epoch` says to skip the remaining epochs of a
    batch once an epoch's mean approximate KL exceeds ``target_kl``.

    Keyword Args:
        params: the parameters whose gradient norm is clipped.
        max_grad_norm: the clip.
        target_kl: the KL rule's threshold (``None``: never skip).

    Examples:
        >>> from tensordict import TensorDict
        >>> w = torch.nn.Parameter(torch.ones(2))
        >>> class Loss(torch.nn.Module):
        ...     def forward(self, td):
        ...         obj = (w * td["x"]).sum()
        ...         return TensorDict({"loss_objective": obj, "loss_critic": obj * 0,
        ...                            "kl_approx": obj * 0 + 0.5, "clip_fraction": obj * 0})
        >>> stepper = PPOStepper(params=[w], max_grad_norm=1.0, target_kl=0.1)
        >>> optimizer = torch.optim.SGD([w], lr=0.1)
        >>> _ = stepper.update(Loss(), optimizer, TensorDict({"x": torch.ones(2)}))
        >>> w.detach().tolist(), stepper.end_epoch(1), stepper.stats()["update_steps"]
        ([0.929..., 0.929...], True, 1.0)
    """

    def __init__(
        self, *, params: list[nn.Parameter], max_grad_norm: float, target_kl: float | None
    ) -> None:
        check_float(max_grad_norm, "PPOStepper max_grad_norm", low=0.0, low_open=True)
        if target_kl is not None:
            check_float(target_kl, "PPOStepper target_kl", low=0.0, low_open=True)
        self.params = list(params)
        self.max_grad_norm = float(max_grad_norm)
        self.target_kl = target_kl
        self.steps = 0  # gradient steps over the whole run
        self.reset_stats()

    def reset_stats(self) -> None:
        """Starts the means of a new batch (and a new epoch)."""
        self._sums: dict[str, float] = {}
        self._batch_steps = 0
        self._epoch_kl = 0.0

    def update(
        self, loss_module: ClipPPOLoss, optimizer: torch.optim.Optimizer, sub_batch
    ) -> TensorDictBase:
        """One step on ``sub_batch``; returns the detached loss entries and ``grad_norm``."""
        losses = loss_module(sub_batch)
        total = sum(v for k, v in losses.items() if k.startswith("loss_"))
        optimizer.zero_grad()
        total.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.params, self.max_grad_norm)
        optimizer.step()
        self.steps += 1
        self._batch_steps += 1
        self._epoch_kl += float(losses["kl_approx"].detach())
        for k in _STATS:
            self._sums[k] = self._sums.get(k, 0.0) + float(losses[k].detach())
        self._sums["grad_norm"] = self._sums.get("grad_norm", 0.0) + float(grad_norm)
        return TensorDict({k: losses[k].detach() for k in _STATS} | {"grad_norm": grad_norm})

    def step(self, trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        return self.update(trainer.loss_module, trainer.optimizer, sub_batch)

    def end_epoch(self, num_minibatches: int) -> bool:
        """Closes an epoch of ``num_minibatches`` steps: ``True`` when the KL rule stops the batch."""
        kl = self._epoch_kl / max(int(num_minibatches), 1)
        self._epoch_kl = 0.0
        return self.target_kl is not None and kl > self.target_kl

    def stats(self) -> dict[str, float]:
        """Means over the batch's steps of the losses, KL, clip fraction and grad norm; ``update_steps``."""
        out = {k: v / max(self._batch_steps, 1) for k, v in self._sums.items()}
        out["update_steps"] = float(self._batch_steps)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"steps": self.steps}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.steps = int(state_dict.get("steps", 0))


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
    so one pass visits every transition once. Each step is :meth:`PPOStepper.update`;
    the remaining epochs are skipped once an epoch's mean approximate KL exceeds
    ``target_kl`` (the rule :class:`~torchrl_wamopd.baselines.ppo_runner.PPOTrainer`
    applies through its epoch hooks).

    Returns:
        Means over the gradient steps of ``loss_objective``, ``loss_critic``,
        ``kl_approx``, ``clip_fraction``, ``grad_norm``; and ``update_steps``.
    """
    stepper = PPOStepper(params=params, max_grad_norm=max_grad_norm, target_kl=target_kl)
    for _epoch in range(update_epochs):
        for _ in range(num_minibatches):
            stepper.update(loss_module, optimizer, buffer.sample())
        if stepper.end_epoch(num_minibatches):
            break
    return stepper.stats()


def make_collector(
    env_fn: Callable[[], EnvBase],
    policy,
    *,
    frames_per_batch: int,
    total_frames: int,
    num_workers: int,
    seed: int,
):
    """A seeded :class:`Collector` (one process) or :class:`MultiSyncCollector` (spawned CPU workers).

    ``frames_per_batch`` and ``total_frames`` are TorchRL frames (env steps of ``env_fn``'s env).
    """
    if num_workers == 1:
        collector = Collector(
            env_fn,
            policy,
            frames_per_batch=frames_per_batch,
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
            [env_fn] * num_workers,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            cat_results="stack",
            auto_register_policy_transforms=False,
            # workers see new weights only at update_policy_weights_(), never mid-step
            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
        )
    collector.set_seed(seed)
    collector.reset()  # the first episodes were drawn before seeding
    return collector


def episode_stats(data: TensorDictBase, length_key: str = "step_count") -> dict[str, float]:
    """``train/*`` statistics of the episodes that ended in a collected batch (``{}``: none)."""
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


@contextlib.contextmanager
def num_threads(n: int | None):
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
