"""GPU-sim throughput, side by side in one run: ManiSkill's own vector-env loop vs ManiSkillEnv.

For each obs mode (``state``, ``rgb`` at ``--image-size``) and batch size B
(default 16, 64, 256, 1024), on ManiSkill's GPU sim (``physx_cuda``, GPU rendering):

* **raw**: ``ManiSkillVectorEnv(gym.make(task, num_envs=B, ...))`` stepped with
  uniform random actions drawn on the GPU (its own auto-reset of finished envs);
* **ManiSkillEnv**: ``ManiSkillEnv(task, num_envs=B, sim_backend="physx_cuda",
  device="cuda")`` in a collector's inner loop (``rand_action``, then
  ``step_and_maybe_reset``: TorchRL's partial resets of finished envs through
  ``"_reset"``), once with the default keys and once with ``task_info=False`` (the
  keys a raw loop computes too).

Both sides are timed in ``--rounds`` interleaved rounds (raw, ours, raw, ...) on envs
built and warmed up once, with ``torch.cuda.synchronize()`` around every timed
stretch. Printed: env steps/s (B x control steps per second), the median per-round
ratio to raw, and sensor renders per macro-step (rgb: 1 means one batched render for
all B envs per step). Target (issue 23): state at B = 1024 at least 0.50x raw.

    python benchmarks/gpu_throughput.py                     # needs CUDA
    python benchmarks/gpu_throughput.py --batches 16 256    # fewer sizes
    python benchmarks/gpu_throughput.py --cpu-smoke         # B = 1 on the CPU sim: a
                                                            # check that it runs, no numbers
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time

import torch

CONTROL_MODE = "pd_joint_delta_pos"
TARGET = ("state", 1024, 0.50)  # obs mode, batch, ratio to raw (issue 23)


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


class RawVectorLoop:
    """ManiSkill's own vector env (``ManiSkillVectorEnv``), random GPU actions."""

    def __init__(self, task, obs_mode, num_envs, image_size, sim_backend, render_backend):
        import gymnasium as gym
        import mani_skill.envs  # noqa: F401  (registers the tasks)
        from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

        kwargs = dict(
            num_envs=num_envs,
            obs_mode=obs_mode,
            control_mode=CONTROL_MODE,
            sim_backend=sim_backend,
            render_backend=render_backend,
        )
        if obs_mode == "rgb":
            kwargs["sensor_configs"] = dict(width=image_size, height=image_size)
        self.env = ManiSkillVectorEnv(
            gym.make(task, **kwargs), num_envs, auto_reset=True, ignore_terminations=False
        )
        space = self.env.single_action_space
        self.device = "cuda" if sim_backend == "physx_cuda" else "cpu"
        self.low = torch.as_tensor(space.low, device=self.device)
        self.span = torch.as_tensor(space.high, device=self.device) - self.low
        self.num_envs = num_envs
        self.env.reset(seed=0)

    def rate(self, steps: int) -> float:
        """Env steps/s (``num_envs`` x control steps per second)."""
        env, shape = self.env, (self.num_envs, self.low.numel())
        _sync(self.device)
        start = time.perf_counter()
        for _ in range(steps):
            env.step(torch.rand(shape, device=self.device) * self.span + self.low)
        _sync(self.device)
        return self.num_envs * steps / (time.perf_counter() - start)

    def close(self) -> None:
        self.env.close()


class EnvLoop:
    """``ManiSkillEnv(num_envs=B)`` stepped as a collector steps it (partial resets)."""

    def __init__(self, task, obs_mode, num_envs, image_size, sim_backend, render_backend, **kw):
        from torchrl_wamopd.envs import ManiSkillEnv

        self.device = "cuda" if sim_backend == "physx_cuda" else "cpu"
        self.env = ManiSkillEnv(
            task,
            obs_mode=obs_mode,
            image_size=image_size,
            num_envs=num_envs,
            control_mode=CONTROL_MODE,
            sim_backend=sim_backend,
            render_backend=render_backend,
            device=self.device,
            seed=0,
            **kw,
        )
        self.num_envs = num_envs
        self.td = self.env.reset()

    def rate(self, steps: int) -> tuple[float, float]:
        """(env steps/s, renders per macro-step), over a collector's inner loop."""
        env, td, ended = self.env, self.td, []
        env.render_count = 0
        _sync(self.device)
        start = time.perf_counter()
        for _ in range(steps):
            out, td = env.step_and_maybe_reset(env.rand_action(td))
            ended.append(out["next", "done"].any())  # (no sync: read after the clock stops)
        _sync(self.device)
        seconds = time.perf_counter() - start
        self.td = td
        # a partial reset renders once for the whole batch: not a step's render
        resets = int(torch.stack(ended).sum())
        renders = (env.render_count - resets) / steps if env.obs_mode == "rgb" else 0.0
        return self.num_envs * steps / seconds, renders

    def close(self) -> None:
        self.env.close()


def measure(task, obs_mode, num_envs, args, sim_backend, render_backend):
    """Median rates and per-round ratios for one (obs mode, batch)."""
    common = (task, obs_mode, num_envs, args.image_size, sim_backend, render_backend)
    raw = RawVectorLoop(*common)
    ours = {"ManiSkillEnv": EnvLoop(*common)}
    if obs_mode == "state":
        ours["ManiSkillEnv, task_info=False"] = EnvLoop(*common, task_info=False)
    raw.rate(args.warmup)
    for runner in ours.values():
        runner.rate(args.warmup)
    raw_rates, rates, ratios, renders = [], {}, {}, {}
    for _ in range(args.rounds):
        before = raw.rate(args.steps)
        results = {name: runner.rate(args.steps) for name, runner in ours.items()}
        after = raw.rate(args.steps)
        raw_rates += [before, after]
        for name, (rate, rend) in results.items():
            rates.setdefault(name, []).append(rate)
            ratios.setdefault(name, []).append(rate / ((before + after) / 2))
            renders[name] = max(renders.get(name, 0.0), rend)
    raw.close()
    for runner in ours.values():
        runner.close()
    del raw, ours
    gc.collect()
    if sim_backend == "physx_cuda":
        torch.cuda.empty_cache()
    rows = [
        (
            "raw ManiSkillVectorEnv loop",
            statistics.median(raw_rates),
            1.0,
            "1" if obs_mode == "rgb" else "-",
        )
    ]
    for name in rates:
        shown = f"{renders[name]:.2f}" if obs_mode == "rgb" else "-"
        rows.append((name, statistics.median(rates[name]), statistics.median(ratios[name]), shown))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="PickCube-v1")
    parser.add_argument("--batches", type=int, nargs="+", default=[16, 64, 256, 1024])
    parser.add_argument("--modes", nargs="+", default=["state", "rgb"], choices=["state", "rgb"])
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--steps", type=int, default=50, help="control steps per timed round")
    parser.add_argument("--warmup", type=int, default=20, help="untimed control steps first")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    parser.add_argument(
        "--cpu-smoke",
        action="store_true",
        help="B = 1 on the CPU sim (physx_cpu, CPU rendering): checks that the script "
        "runs on a machine without CUDA; its numbers say nothing about the GPU path",
    )
    args = parser.parse_args()
    if args.cpu_smoke:
        sim_backend, render_backend, batches = "physx_cpu", "cpu", [1]
    else:
        if not torch.cuda.is_available():
            print(
                "gpu_throughput.py needs CUDA: ManiSkill's GPU sim (physx_cuda) runs on an "
                f"NVIDIA GPU, and torch sees none (torch {torch.__version__}, built with "
                f"CUDA {torch.version.cuda}). Run it on a GPU machine "
                "(scripts/gpu_check.sh sets one up), or pass --cpu-smoke to check the "
                "script itself on the CPU.",
                file=sys.stderr,
            )
            return 2
        sim_backend, render_backend, batches = "physx_cuda", "gpu", args.batches
    device = torch.cuda.get_device_name() if sim_backend == "physx_cuda" else "CPU"
    table = []
    for obs_mode in args.modes:
        for B in batches:
            rows = measure(args.task, obs_mode, B, args, sim_backend, render_backend)
            table += [(obs_mode, B, *row) for row in rows]
            print(f"... {obs_mode} B={B} done", flush=True)
    print(
        f"\n{args.task} on {device} ({sim_backend}), {args.steps} control steps x "
        f"{args.rounds} interleaved rounds; env steps/s = B x control steps/s; "
        "x raw = median per-round ratio"
    )
    print("| obs | B | runner | env steps/s | x raw | renders / macro-step |")
    print("|---|---|---|---|---|---|")
    for obs_mode, B, name, rate, ratio, renders in table:
        print(f"| {obs_mode} | {B} | {name} | {rate:.0f} | {ratio:.3f} | {renders} |")
    mode, size, need = TARGET
    for obs_mode, B, name, _, ratio, _ in table:
        if (obs_mode, B, name) == (mode, size, "ManiSkillEnv"):
            verdict = "meets" if ratio >= need else "misses"
            print(f"\ntarget: {mode} at B = {size} >= {need:.2f}x raw: {ratio:.3f}, {verdict} it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
