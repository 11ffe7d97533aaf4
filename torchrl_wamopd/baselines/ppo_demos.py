"""Demonstrations from a state-based PPO expert, in ManiSkill's own trajectory format.

A task with no motion planner has no demonstrations; a state-based expert trained with
the project's PPO (``wamopd ppo``, :func:`~torchrl_wamopd.baselines.train_ppo`) gives
them. :func:`record_ppo_demos` rolls the expert out deterministically (its squashed
mean) on demo-split scene seeds under ManiSkill's own ``RecordEpisode`` wrapper and keeps
the episodes that succeed, cut at their first success as the planner's demos are. The
project's demos are ``pd_joint_pos`` targets, so the expert acts in a ``pd_joint_pos`` env
and each of its ``pd_joint_delta_pos`` actions (PPO's default mode) is sent as the target
that action sets: the arm's joint positions plus the clipped, scaled delta (the two
Panda arm controllers share their PD gains, so the motion is the delta controller's;
ManiSkill's ``replay_trajectory`` converts the same way, but its delta-to-position path
fails on this ManiSkill version's numpy actions). The result is a ``.h5`` + ``.json`` pair that
``wamopd release --demos FILE.h5`` reads
(:func:`~torchrl_wamopd.envs.trajectory_demos.import_maniskill_demos`), like any file a
user brings.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

import torch

from torchrl_wamopd.envs.trajectory_files import CONTROL_MODE, json_path_of
from torchrl_wamopd.utils.checks import DEMO_SEEDS, check_int, check_seed

__all__ = ["record_ppo_demos"]


def _expert(checkpoint: str | Path, env):
    """The checkpoint's deterministic actor (sized by the gym env's spaces)."""
    from torchrl_wamopd.baselines.ppo import load_ppo_actor

    space = env.action_space
    low = torch.as_tensor(space.low, dtype=torch.float32).reshape(-1, space.shape[-1])[0]
    high = torch.as_tensor(space.high, dtype=torch.float32).reshape(-1, space.shape[-1])[0]
    obs_dim = env.observation_space.shape[-1]
    return load_ppo_actor(checkpoint, obs_dim=obs_dim, action_dim=low.numel(), action_low=low,
                          action_high=high)  # fmt: skip


def _to_joint_targets(agent, mode: str):
    """``action -> pd_joint_pos action``: the expert's ``mode`` actions as the targets they set.

    ``pd_joint_pos`` passes through; ``pd_joint_delta_pos`` (delta from the current joint
    positions, normalised to [-1, 1]) becomes ``qpos + clip(a) * scale`` on the arm, the
    gripper unchanged. Other modes are refused.
    """
    if mode == CONTROL_MODE:
        return lambda action: action
    cfg = agent._controller_configs.get(mode)
    arm = cfg.get("arm") if isinstance(cfg, dict) else None
    if mode != "pd_joint_delta_pos" or arm is None or getattr(arm, "use_target", False) or not (
        getattr(arm, "use_delta", False) and getattr(arm, "normalize_action", False)):  # fmt: skip
        raise ValueError(
            f"a PPO expert in control mode {mode!r} cannot be recorded as {CONTROL_MODE} "
            "demonstrations (supported: pd_joint_delta_pos, pd_joint_pos)"
        )
    controller = agent.controller
    start, end = controller.action_mapping["arm"]
    low, high = float(arm.lower), float(arm.upper)

    def convert(action: torch.Tensor) -> torch.Tensor:
        out = action.clone()
        delta = action[..., start:end].clamp(-1, 1)
        delta = low + (delta + 1) * 0.5 * (high - low)
        out[..., start:end] = controller.controllers["arm"].qpos.to(out.dtype) + delta
        return out

    return convert


def record_ppo_demos(
    checkpoint: str | Path,
    out_path: str | Path,
    *,
    num_episodes: int,
    first_seed: int = 0,
    max_attempts: int | None = None,
    max_steps: int | None = None,
    success_only: bool = True,
    overwrite: bool = False,
    progress: bool = True,
) -> dict:
    """Record a PPO expert's successful episodes as a ManiSkill ``pd_joint_pos`` trajectory pair.

    Args:
        checkpoint: a ``wamopd ppo`` run folder or its ``checkpoint.pt`` (task, control
            mode and episode limit come from its config).
        out_path: the ``.h5`` to write (its ``.json`` beside it).

    Keyword Args:
        num_episodes: successful episodes to keep.
        first_seed: the first scene seed tried (demo split, ``0 .. 899999``); seeds go up
            by one per attempt.
        max_attempts: episodes tried at most (``None``: ``4 * num_episodes + 10``).
        max_steps: control-step limit of an episode (``None``: the checkpoint's
            ``max_episode_steps``, else the task's).
        success_only: keep only successful episodes (demonstrations); ``False`` keeps
            every episode tried (``num_episodes`` of them), e.g. to inspect an expert.
        overwrite: replace an existing pair.
        progress: show a progress bar.

    Returns:
        ``path``, ``json_path``, ``episodes`` (kept), ``attempts``, ``seeds`` (kept),
        ``control_mode`` (the expert's), ``converted`` (its actions were sent as the
        joint targets they set) and ``success_rate`` (kept / tried).

    Raises:
        ValueError: ``out_path`` is not an ``.h5``, the seeds leave the demo split, or
            fewer than ``num_episodes`` attempts succeed (nothing is written).
        FileExistsError: the pair exists and ``overwrite`` is ``False``.

    Examples:
        >>> record_ppo_demos("run", "/tmp/demos.txt", num_episodes=1)
        Traceback (most recent call last):
        ...
        ValueError: out_path /tmp/demos.txt must end in .h5 (ManiSkill's trajectory files)
    """
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401
    from mani_skill.utils.wrappers import RecordEpisode
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from tqdm.auto import tqdm

    out_path = Path(out_path)
    if out_path.suffix != ".h5":
        raise ValueError(f"out_path {out_path} must end in .h5 (ManiSkill's trajectory files)")
    num_episodes = check_int(num_episodes, "num_episodes", low=1)
    attempts = max_attempts or 4 * num_episodes + 10
    attempts = check_int(attempts, "max_attempts", low=num_episodes)
    first_seed = check_seed(first_seed, "first_seed")
    if first_seed + attempts > DEMO_SEEDS.stop:
        raise ValueError(
            f"seeds {first_seed}..{first_seed + attempts - 1} leave the demo split "
            f"[0, {DEMO_SEEDS.stop})"
        )
    json_path = json_path_of(out_path)
    if not overwrite and (out_path.exists() or json_path.exists()):
        raise FileExistsError(f"{out_path} or {json_path.name} exists; pass overwrite=True")
    from torchrl_wamopd.baselines.ppo import load_ppo_checkpoint

    raw = load_ppo_checkpoint(checkpoint)["config"]
    task, mode = raw["task"], raw.get("control_mode", "pd_joint_delta_pos")
    limit = max_steps or raw.get("max_episode_steps")
    kwargs = {} if limit is None else {"max_episode_steps": int(limit)}
    # the expert's action space (bounds of its own mode), then the env it acts in
    probe = gym.make(task, obs_mode="state", control_mode=mode, render_backend="none",
                     sim_backend="physx_cpu", **kwargs)  # fmt: skip
    try:
        actor = _expert(checkpoint, probe)
    finally:
        probe.close()
    env = gym.make(task, obs_mode="state", control_mode=CONTROL_MODE, render_backend="none",
                   sim_backend="physx_cpu", **kwargs)  # fmt: skip
    to_targets = _to_joint_targets(env.unwrapped.agent, mode)
    work = out_path.parent / f".{out_path.stem}.{uuid.uuid4().hex[:8]}.tmp"
    work.mkdir(parents=True)
    rec = RecordEpisode(env, str(work), trajectory_name="expert", save_video=False,
                        save_on_reset=False, source_type="rl",
                        source_desc=f"torchrl_wamopd PPO expert {checkpoint} (deterministic), "
                                    "successful episodes cut at their first success")  # fmt: skip
    kept: list[int] = []
    tried = 0
    bar = tqdm(total=num_episodes, desc=f"PPO demos {task}", disable=not progress)
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            while len(kept) < num_episodes and tried < attempts:
                seed = first_seed + tried
                tried += 1
                obs, _ = rec.reset(seed=seed)
                success = False
                while True:
                    td = TensorDict(
                        {"observation": torch.as_tensor(obs).float().reshape(1, -1)}, [1]
                    )
                    action = to_targets(actor(td)["action"].reshape(1, -1))
                    obs, _, terminated, truncated, info = rec.step(action)
                    success = bool(torch.as_tensor(info["success"]).any())
                    if success or bool(
                        torch.as_tensor(terminated).any() | torch.as_tensor(truncated).any()
                    ):
                        break
                keep = success or not success_only
                rec.flush_trajectory(save=keep)
                if keep:
                    kept.append(seed)
                    bar.update()
                bar.set_postfix(tried=tried)
    finally:
        bar.close()
        rec.close()
    tmp_h5 = work / "expert.h5"
    if len(kept) < num_episodes:
        shutil.rmtree(work, ignore_errors=True)
        raise ValueError(
            f"the PPO expert {checkpoint} succeeded on {len(kept)} of {tried} {task} scenes, "
            f"fewer than num_episodes={num_episodes} (max_attempts={attempts}); nothing was written"
        )
    converted = mode != CONTROL_MODE
    try:
        os.replace(tmp_h5, out_path)
        os.replace(json_path_of(tmp_h5), json_path)  # last: the .json names the episodes
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return dict(path=str(out_path), json_path=str(json_path), episodes=len(kept), attempts=tried,
                seeds=kept, control_mode=mode, converted=converted,
                success_rate=len(kept) / tried)  # fmt: skip
