"""The wrapper's TorchRL interface: its specs, the checks of its inputs, its flat state.

:func:`make_specs` builds the action, observation, reward and done specs of
:class:`~torchrl_wamopd.envs.ManiSkillWrapper` from ManiSkill's spaces;
:func:`check_action` and :func:`reset_seeds` check what a step and a reset are
given, with errors that name the entry at fault; :func:`flat_state` flattens
ManiSkill's state dict in one ``torch.cat``.
"""

from __future__ import annotations

import math
import numbers

import numpy as np
import torch
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from torchrl_wamopd.utils.checks import SEED_HIGH

__all__ = ["action_bounds", "check_action", "flat_state", "make_specs", "reset_seeds"]

_DRAW_HIGH = 2**31 - 1


def action_bounds(base, arm_slice: slice | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(low, high)`` of one control action; relative arm targets where ``arm_slice`` is set.

    A relative arm target lies in ``[-span, span]`` with ``span = high - low`` of
    the absolute target, so every absolute target stays reachable from any start.

    Examples:
        >>> import gymnasium as gym, mani_skill.envs
        >>> env = gym.make("PushCube-v1", control_mode="pd_joint_pos", render_backend="none")
        >>> low, high = action_bounds(env.unwrapped, slice(0, 7))
        >>> bool((low[:7] == -high[:7]).all()), low.shape
        (True, torch.Size([8]))
        >>> env.close()
    """
    space = base.single_action_space
    low = torch.as_tensor(space.low, dtype=torch.float32)
    high = torch.as_tensor(space.high, dtype=torch.float32)
    if arm_slice is not None:
        span = high[arm_slice] - low[arm_slice]
        low, high = low.clone(), high.clone()
        low[arm_slice], high[arm_slice] = -span, span
    return low, high


def make_specs(
    base,
    *,
    action_chunk: int,
    arm_slice: slice | None,
    camera: str | None,
    task_info: bool,
    task_cond_dim: int,
    device,
) -> dict:
    """The specs of a wrapped ManiSkill env, by name.

    Args:
        base: the unwrapped ManiSkill env (``obs_mode`` ``"state"`` or ``"rgb"``).

    Keyword Args:
        action_chunk: ``H``; the action is ``[B, H, A]`` for ``H > 1``, else ``[B, A]``.
        arm_slice: relative arm targets there (see :func:`action_bounds`), or ``None``.
        camera: the sensor whose rgb is ``"pixels"`` (rgb mode).
        task_info: include ``"task_cond"`` and ``("info", "progress")``.
        task_cond_dim: width G of ``"task_cond"``.
        device: the specs' device.

    Returns:
        ``{"action", "observation", "reward", "done"}`` specs, and ``"proprio_dim"``.
    """
    B, H = base.num_envs, action_chunk
    low, high = action_bounds(base, arm_slice)
    A = low.numel()
    shape = (B, H, A) if H > 1 else (B, A)
    action = Bounded(
        low=low.expand(shape).clone(),
        high=high.expand(shape).clone(),
        shape=shape,
        dtype=torch.float32,
        device=device,
    )
    P = 2 * base.agent.robot.get_qpos().shape[-1]
    info = {"success": Categorical(2, shape=(B, 1), dtype=torch.bool, device=device)}
    obs = {
        "proprio": Unbounded(shape=(B, P), dtype=torch.float32, device=device),
        "scene_seed": Unbounded(shape=(B,), dtype=torch.int64, device=device),
    }
    if task_info:
        obs["task_cond"] = Unbounded(shape=(B, task_cond_dim), dtype=torch.float32, device=device)
        info["progress"] = Unbounded(shape=(B, 1), dtype=torch.float32, device=device)
    obs["info"] = Composite(info, shape=(B,), device=device)
    if base.obs_mode == "state":
        D = int(np.prod(base.single_observation_space.shape))
        obs["observation"] = Unbounded(shape=(B, D), dtype=torch.float32, device=device)
    else:
        cam = base.scene.sensors[camera].config
        obs["pixels"] = Bounded(
            low=0, high=255, shape=(B, cam.height, cam.width, 3), dtype=torch.uint8, device=device
        )
    done = Categorical(2, shape=(B, 1), dtype=torch.bool, device=device)
    return {
        "action": action,
        "observation": Composite(obs, shape=(B,), device=device),
        "reward": Unbounded(shape=(B, 1), dtype=torch.float32, device=device),
        "done": Composite(
            done=done.clone(),
            terminated=done.clone(),
            truncated=done.clone(),
            shape=(B,),
            device=device,
        ),
        "proprio_dim": P,
    }


def _flat_leaves(state: dict, leaves: list) -> bool:
    for value in state.values():
        if isinstance(value, dict):
            if not _flat_leaves(value, leaves):
                return False
        elif isinstance(value, torch.Tensor):
            leaves.append(value[:, None] if value.ndim == 1 else value)
        else:
            return False  # numpy or Python values: left to ManiSkill's flattening
    return True


def flat_state(state: dict) -> torch.Tensor | None:
    """ManiSkill's state dict as one ``[B, D]`` tensor (``None``: not all torch leaves).

    Same leaves, order and type promotion as ``mani_skill.utils.common.flatten_state_dict``
    (1-D leaves become columns), in one ``torch.cat``; the wrapper checks the two
    are equal at its first state-mode reset before it relies on this.

    Examples:
        >>> flat_state({"a": torch.ones(2, 3), "b": {"c": torch.zeros(2)}}).shape
        torch.Size([2, 4])
        >>> flat_state({"a": 1.0}) is None
        True
    """
    leaves: list = []
    if not _flat_leaves(state, leaves) or not leaves:
        return None
    return torch.cat(leaves, dim=1)


def check_action(action, shape: torch.Size, device: torch.device) -> torch.Tensor:
    """``action`` as a float32 tensor of ``shape`` on ``device``, else a clear error.

    Raises:
        KeyError: no action (``None``).
        TypeError: not a tensor, or not floating point.
        ValueError: wrong shape, or NaN / inf entries.

    Examples:
        >>> check_action(torch.zeros(1, 8, dtype=torch.float64), torch.Size([1, 8]), "cpu").dtype
        torch.float32
        >>> check_action(torch.zeros(1, 7), torch.Size([1, 8]), "cpu")
        Traceback (most recent call last):
        ...
        ValueError: 'action' has shape (1, 7), expected (1, 8) (batch 1, ..., action dim 8)
    """
    if action is None:
        raise KeyError("'action' is missing from the step's input TensorDict")
    if not isinstance(action, torch.Tensor):
        raise TypeError(f"'action' must be a torch.Tensor, got {type(action).__name__}")
    if not action.is_floating_point():
        raise TypeError(f"'action' must be a floating-point tensor, got dtype {action.dtype}")
    if action.shape != shape:
        chunk = f"chunk {shape[1]}" if len(shape) == 3 else "chunk 1"
        raise ValueError(
            f"'action' has shape {tuple(action.shape)}, expected {tuple(shape)} "
            f"(batch {shape[0]}, {chunk}, action dim {shape[-1]})"
        )
    # A NaN or inf makes the sum non-finite; a non-finite sum of finite
    # entries (overflow) is told apart by the exact test.
    if not math.isfinite(action.sum().item()) and not bool(torch.isfinite(action).all()):
        raise ValueError("'action' contains NaN or inf")
    if action.dtype is not torch.float32 or action.device != device:
        action = action.to(device=device, dtype=torch.float32)
    return action


def misuse(env, call: str, *, closed: bool) -> RuntimeError:
    """The error of ``env.<call>()`` on a closed env, or a step before the first reset.

    Examples:
        >>> misuse(type("Env", (), {"task": "PushCube-v1"})(), "step", closed=False)
        RuntimeError('Env(PushCube-v1): step() before reset(); call env.reset() first')
    """
    name = f"{type(env).__name__}({getattr(env, 'task', '?')})"
    if closed:
        return RuntimeError(f"{name}: {call}() after close(); build a new env")
    return RuntimeError(f"{name}: {call}() before reset(); call env.reset() first")


def _check_seed_tensor(seeds: torch.Tensor, name: str) -> None:
    bad = (seeds < 0) | (seeds >= SEED_HIGH)
    if bool(bad.any()):
        raise ValueError(f"{name} must be in [0, 2**32), got {seeds[bad].tolist()}")


def _seed_tensor(seed) -> torch.Tensor:
    """An explicit reset seed (an int, a sequence or an integer tensor) as int64 (CPU)."""
    what = "reset seed must be an int, a sequence of ints or an integer tensor"
    if isinstance(seed, torch.Tensor):
        if seed.dtype.is_floating_point or seed.dtype.is_complex or seed.dtype == torch.bool:
            raise TypeError(f"{what}, got a tensor of dtype {seed.dtype}")
        return seed.detach().to("cpu", torch.int64).reshape(-1)
    if isinstance(seed, (bool, float, str, bytes, dict)) or seed is Ellipsis:
        raise TypeError(f"{what}, got {seed!r} ({type(seed).__name__})")
    try:
        arr = np.asarray(seed)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{what}, got {seed!r}") from err
    if (
        arr.dtype.kind == "O"
        and arr.size
        and all(
            isinstance(s, numbers.Integral) and not isinstance(s, bool) for s in arr.reshape(-1)
        )
    ):  # ints numpy cannot hold (beyond 64 bits): out of range
        raise ValueError(f"reset seed must be in [0, 2**32), got {seed!r}")
    if arr.ndim > 1:
        raise ValueError(f"reset seed must be one int or a flat sequence, got shape {arr.shape}")
    if arr.dtype.kind not in "iu" or arr.size == 0:
        raise TypeError(f"{what}, got {seed!r} (dtype {arr.dtype})")
    if arr.size and (int(arr.min()) < 0 or int(arr.max()) >= SEED_HIGH):
        bad = arr[(arr < 0) | (arr >= SEED_HIGH)].reshape(-1).tolist()
        raise ValueError(f"reset seed must be in [0, 2**32), got {bad if arr.ndim else bad[0]}")
    return torch.as_tensor(arr.astype(np.int64)).reshape(-1)


def reset_seeds(seed, tensordict, num_envs: int, rng: np.random.Generator) -> torch.Tensor:
    """The ``[num_envs]`` int64 scene seeds of a reset (CPU).

    Explicit ones first (the ``seed`` keyword, then a ``"scene_seed"`` entry of the
    reset TensorDict), else drawn from the env's own generator ``rng``, so every
    episode can be replayed from its seed. One int seed ``s`` gives env ``i`` of a
    batch ``s + i``.

    Examples:
        >>> reset_seeds(5, None, 3, np.random.default_rng(0)).tolist()
        [5, 6, 7]
        >>> reset_seeds([1, 2], None, 3, np.random.default_rng(0))
        Traceback (most recent call last):
        ...
        ValueError: reset seed has 2 entries, expected 1 or 3
    """
    if seed is not None:
        seeds = _seed_tensor(seed)
        if seeds.numel() == 1:
            seeds = seeds + torch.arange(num_envs)
        if seeds.numel() != num_envs:
            raise ValueError(f"reset seed has {seeds.numel()} entries, expected 1 or {num_envs}")
        _check_seed_tensor(seeds, "reset seed")
        return seeds
    if tensordict is not None and "scene_seed" in tensordict.keys():
        seeds = tensordict.get("scene_seed")
        if seeds.dtype.is_floating_point or seeds.dtype in (torch.bool, torch.complex64):
            raise TypeError(f"'scene_seed' must be an integer tensor, got dtype {seeds.dtype}")
        if seeds.numel() != num_envs:
            raise ValueError(
                f"'scene_seed' has shape {tuple(seeds.shape)}, expected {num_envs} entries"
            )
        seeds = seeds.reshape(num_envs).to(torch.int64)
        _check_seed_tensor(seeds, "'scene_seed'")
        return seeds
    return torch.as_tensor(rng.integers(0, _DRAW_HIGH, size=num_envs), dtype=torch.int64)
