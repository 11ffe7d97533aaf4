"""Collector factory over :class:`~torchrl_wamopd.envs.ManiSkillEnv`.

One process: :class:`torchrl.collectors.Collector`. Several CPU processes:
:class:`torchrl.collectors.MultiSyncCollector` with the ``forkserver`` start
method (``fork`` hangs with SAPIEN; ``spawn`` works but starts slower). Each
worker builds its own env from a picklable factory and gets its own seed, so
workers draw different scene seeds.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch.multiprocessing as mp
from torchrl.collectors import Collector, MultiSyncCollector

from torchrl_wamopd.envs.build import check_task_assets
from torchrl_wamopd.envs.maniskill import ManiSkillEnv
from torchrl_wamopd.utils.checks import check_int, check_seed

__all__ = ["make_env_fn", "make_collector"]


def make_env_fn(task: str, **env_kwargs) -> Callable[[], ManiSkillEnv]:
    """A picklable factory of ``ManiSkillEnv(task, **env_kwargs)`` (for collector workers).

    The task is checked here (a registered ManiSkill task whose assets are downloaded),
    not in a worker later.

    Raises:
        TypeError: ``task`` is not a non-empty str.
        KeyError: ``task`` is not a registered ManiSkill task (names the known ones).
        ValueError: an asset group the task needs is missing.

    Examples:
        >>> env_fn = make_env_fn("PushCube-v1", obs_mode="state", action_chunk=4)
        >>> env = env_fn()
        >>> env.action_spec.shape
        torch.Size([1, 4, 8])
        >>> env.close()
    """
    if not isinstance(task, str) or not task:
        raise TypeError(f"make_env_fn task must be a task id (str), got {task!r}")
    check_task_assets(task, robot_uids=env_kwargs.get("robot_uids"))
    return functools.partial(ManiSkillEnv, task, **env_kwargs)


class _SeededEnvFn:
    """Picklable factory that seeds the env before its first reset."""

    def __init__(self, env_fn: Callable[[], ManiSkillEnv], seed: int):
        self.env_fn, self.seed = env_fn, seed

    def __call__(self) -> ManiSkillEnv:
        env = self.env_fn()
        env.set_seed(self.seed)
        return env


def _use_start_method(method: str) -> None:
    if method == "fork":
        raise ValueError("start_method='fork' hangs with SAPIEN; use 'forkserver' or 'spawn'")
    if method not in ("forkserver", "spawn"):
        raise ValueError(f"unknown start_method {method!r}; use 'forkserver' or 'spawn'")
    # TorchRL's multi-process collectors read the global start method.
    if mp.get_start_method(allow_none=True) != method:
        mp.set_start_method(method, force=True)


def make_collector(
    create_env_fn: Callable[[], ManiSkillEnv],
    policy=None,
    *,
    frames_per_batch: int,
    total_frames: int = -1,
    num_workers: int = 1,
    seed: int | None = 0,
    start_method: str = "forkserver",
    **collector_kwargs,
):
    """Build a TorchRL collector over ManiSkill envs for ``policy``.

    Args:
        create_env_fn: an env factory, e.g. :func:`make_env_fn` (collectors take
            factories so every worker builds its own simulator).
        policy: a TensorDict policy writing ``"action"``; ``None`` samples
            uniformly from the action spec.

    Keyword Args:
        frames_per_batch: macro-steps per batch (all workers together).
        total_frames: macro-steps in all (``-1``: endless).
        num_workers: 1 gives a :class:`~torchrl.collectors.Collector` in this
            process; more give a :class:`~torchrl.collectors.MultiSyncCollector`
            of that many ``forkserver`` processes.
        seed: seeds the envs' scene-seed generators before their first reset
            (worker ``i`` gets ``seed + i``); ``None`` leaves them unseeded.
        start_method: worker start method for ``num_workers > 1``
            (``"forkserver"`` or ``"spawn"``; set globally, as TorchRL reads it).
        **collector_kwargs: passed to the TorchRL collector.

    Returns:
        ``Collector`` or ``MultiSyncCollector``; iterate it for batches of
        shape ``[num_workers, num_envs, frames_per_batch // (num_workers * num_envs)]``
        (one worker: ``[num_envs, frames_per_batch // num_envs]``).

    Raises:
        TypeError, ValueError: ``num_workers`` or ``frames_per_batch`` not an int >= 1,
            ``total_frames`` not ``-1`` or an int >= 1, a bad ``seed``, or
            ``start_method`` is ``"fork"`` / unknown.

    Examples:
        >>> collector = make_collector(make_env_fn("PushCube-v1", action_chunk=4),
        ...                            frames_per_batch=4, total_frames=8)
        >>> [batch["next", "reward"].shape for batch in collector]
        [torch.Size([1, 4, 1]), torch.Size([1, 4, 1])]
        >>> collector.shutdown()
    """
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers must be a positive int, got {num_workers!r}")
    check_int(frames_per_batch, "make_collector frames_per_batch", low=1)
    if check_int(total_frames, "make_collector total_frames", low=-1) == 0:
        raise ValueError("make_collector total_frames must be -1 (endless) or >= 1, got 0")
    if seed is not None:
        check_seed(seed, "make_collector seed")
    env_fns = [create_env_fn] * num_workers
    if seed is not None:
        env_fns = [_SeededEnvFn(create_env_fn, seed + i) for i in range(num_workers)]
    if num_workers == 1:
        return Collector(
            env_fns[0],
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            **collector_kwargs,
        )
    _use_start_method(start_method)
    return MultiSyncCollector(
        env_fns,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        **collector_kwargs,
    )
