"""Env throughput, side by side in one run: raw ManiSkill vs ManiSkillEnv vs collectors.

For each (obs_mode, action_chunk): a raw ManiSkill gym loop, ``ManiSkillEnv.rollout``,
and ``make_collector`` with 1 and 2 workers (forkserver). Prints control steps/s,
the ratio to raw, and sensor renders per macro-step (rgb).

    .venv/bin/python benchmarks/env_throughput.py --task PickCube-v1
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mani_skill.envs  # noqa: F401  (registers the tasks)
import torch

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.envs.collectors import make_collector, make_env_fn

CONTROL_MODE = "pd_joint_delta_pos"
# A multiple of 8, so every chunk of an episode executes all its control steps.
EPISODE_STEPS = 48
# Control steps run before timing starts, by every runner alike.
WARMUP_STEPS = 16


def raw_loop(task: str, obs_mode: str, steps: int, image_size: int) -> float:
    """Control steps/s of a plain ManiSkill gym loop (one render per control step in rgb)."""
    kwargs = dict(obs_mode=obs_mode, control_mode=CONTROL_MODE, max_episode_steps=EPISODE_STEPS)
    if obs_mode == "rgb":
        kwargs.update(
            render_backend="cpu", sensor_configs=dict(width=image_size, height=image_size)
        )
    else:
        kwargs.update(render_backend="none")
    env = gym.make(task, **kwargs)
    space = env.unwrapped.single_action_space
    low, high = torch.as_tensor(space.low), torch.as_tensor(space.high)
    gen = torch.Generator().manual_seed(0)
    env.reset(seed=0)
    for _ in range(WARMUP_STEPS):  # same untimed warm-up as the other runners
        env.step(low + (high - low) * torch.rand(1, low.numel(), generator=gen))
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        action = low + (high - low) * torch.rand(1, low.numel(), generator=gen)
        _, _, terminated, truncated, _ = env.step(action)
        if bool((terminated | truncated).any()):
            env.reset()
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def env_rollout(task: str, obs_mode: str, chunk: int, steps: int, image_size: int):
    """(control steps/s, renders per macro-step) of ``ManiSkillEnv.rollout``."""
    env = ManiSkillEnv(
        task,
        obs_mode=obs_mode,
        image_size=image_size,
        action_chunk=chunk,
        control_mode=CONTROL_MODE,
        max_episode_steps=EPISODE_STEPS,
    )
    env.set_seed(0)
    # Untimed warm-up: the first TorchRL steps pay one-off costs (spec and key caches).
    env.rollout(max(1, WARMUP_STEPS // chunk), break_when_any_done=False)
    td = env.reset()
    macro = max(1, steps // chunk)
    env.render_count = env.control_steps = 0
    start = time.perf_counter()
    out = env.rollout(macro, break_when_any_done=False, auto_reset=False, tensordict=td)
    seconds = time.perf_counter() - start
    resets = int(out["next", "done"][:, :-1].sum())  # auto-resets inside the rollout
    renders = (env.render_count - resets) / macro if obs_mode == "rgb" else 0.0
    rate = env.control_steps / seconds
    env.close()
    return rate, renders


def collector_rate(task: str, obs_mode: str, chunk: int, steps: int, image_size: int, workers: int):
    """Control steps/s of ``make_collector`` (steady state: first batch excluded)."""
    env_fn = make_env_fn(
        task,
        obs_mode=obs_mode,
        image_size=image_size,
        action_chunk=chunk,
        control_mode=CONTROL_MODE,
        max_episode_steps=EPISODE_STEPS,
    )
    macro = max(workers * 4, steps // chunk)
    per_batch = max(workers, macro // 4 // workers * workers)
    collector = make_collector(
        env_fn, frames_per_batch=per_batch, total_frames=per_batch * 5, num_workers=workers
    )
    frames, start = 0, None
    for i, batch in enumerate(collector):
        if i == 0:
            start = time.perf_counter()  # workers started and reset: steady state from here
            continue
        frames += batch.numel()
    seconds = time.perf_counter() - start
    collector.shutdown()
    return frames * chunk / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="PickCube-v1")
    parser.add_argument("--state-steps", type=int, default=800, help="control steps per state run")
    parser.add_argument("--rgb-steps", type=int, default=96, help="control steps per rgb run")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--chunks", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    torch.set_num_threads(1)

    rows = []
    for obs_mode, steps in (("state", args.state_steps), ("rgb", args.rgb_steps)):
        raw = raw_loop(args.task, obs_mode, steps, args.image_size)
        rows.append(
            (obs_mode, 1, "raw ManiSkill gym loop", raw, raw, "1" if obs_mode == "rgb" else "-")
        )
        for chunk in args.chunks:
            rate, renders = env_rollout(args.task, obs_mode, chunk, steps, args.image_size)
            shown = f"{renders:.2f}" if obs_mode == "rgb" else "-"
            rows.append((obs_mode, chunk, "ManiSkillEnv.rollout", rate, raw, shown))
            for workers in args.workers:
                rate = collector_rate(args.task, obs_mode, chunk, steps, args.image_size, workers)
                rows.append((obs_mode, chunk, f"collector, {workers} worker(s)", rate, raw, shown))
            print(f"... {obs_mode} chunk {chunk} done", flush=True)

    print(f"\n{args.task}, {torch.get_num_threads()} torch thread(s); rates in control steps/s")
    print("| obs | chunk | runner | steps/s | x raw | renders / macro-step |")
    print("|---|---|---|---|---|---|")
    for obs_mode, chunk, name, rate, raw, renders in rows:
        print(f"| {obs_mode} | {chunk} | {name} | {rate:.0f} | {rate / raw:.2f} | {renders} |")


if __name__ == "__main__":
    main()
