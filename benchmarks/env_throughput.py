"""Env throughput, side by side in one run: raw ManiSkill vs ManiSkillEnv vs collectors.

For each (obs_mode, action_chunk): a raw ManiSkill gym loop, ``ManiSkillEnv.rollout``,
and ``make_collector`` with 1 and 2 workers (forkserver). Prints control steps/s,
the ratio to raw, and sensor renders per macro-step (rgb).

The raw loop and the rollouts are timed in ``--rounds`` (state) / ``--rgb-rounds``
short interleaved rounds (raw, then each chunk size, then raw again, ...) on envs
built and warmed up once, so a load change on a shared machine hits both sides of
a ratio alike. The ratio
printed is the median of the per-round ratios (each rollout round against the
raw round next to it); steps/s are medians over rounds. Collectors start worker
processes, so each is timed once and compared with the median raw rate.

    .venv/bin/python benchmarks/env_throughput.py --task PickCube-v1
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import mani_skill.envs  # noqa: F401  (registers the tasks)
import torch
from torchrl.envs import EnvBase

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.envs.collectors import make_collector, make_env_fn

CONTROL_MODE = "pd_joint_delta_pos"
# A multiple of 8, so every chunk of an episode executes all its control steps.
EPISODE_STEPS = 48
# Control steps run before timing starts, by every runner alike.
WARMUP_STEPS = 16
# The in-process runners' clock (``--clock``): wall time, or this process's CPU time,
# which other processes on the same core do not inflate. Collectors use wall time.
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
clock = CLOCKS["wall"]


def bench_env_fn(task: str, obs_mode: str, chunk: int, image_size: int, task_info: bool = True):
    """The ``ManiSkillEnv`` factory every wrapped runner uses (same settings as raw)."""
    return make_env_fn(
        task,
        obs_mode=obs_mode,
        image_size=image_size,
        action_chunk=chunk,
        control_mode=CONTROL_MODE,
        max_episode_steps=EPISODE_STEPS,
        task_info=task_info,
    )


class RawLoop:
    """A plain ManiSkill gym loop (one render per control step in rgb).

    ``seeded=True`` passes a fresh seed to every reset, as ``ManiSkillEnv`` does so
    that each episode can be replayed from its ``"scene_seed"`` (ManiSkill re-seeds
    its generators then, which costs about 1 ms per reset).
    """

    def __init__(self, task: str, obs_mode: str, image_size: int, *, seeded: bool = False):
        kwargs = dict(obs_mode=obs_mode, control_mode=CONTROL_MODE, max_episode_steps=EPISODE_STEPS)
        if obs_mode == "rgb":
            kwargs.update(
                render_backend="cpu", sensor_configs=dict(width=image_size, height=image_size)
            )
        else:
            kwargs.update(render_backend="none")
        self.env = gym.make(task, **kwargs)
        space = self.env.unwrapped.single_action_space
        self.low, self.high = torch.as_tensor(space.low), torch.as_tensor(space.high)
        self.gen = torch.Generator().manual_seed(0)
        self.seeded, self.next_seed = seeded, 1
        self.env.reset(seed=0)
        self._run(WARMUP_STEPS)  # same untimed warm-up as the other runners

    def _run(self, steps: int) -> None:
        env, low, high, gen = self.env, self.low, self.high, self.gen
        for i in range(steps):
            action = low + (high - low) * torch.rand(1, low.numel(), generator=gen)
            _, _, terminated, truncated, _ = env.step(action)
            # reset before the next step (as the rollout does: none after its last step)
            if bool((terminated | truncated).any()) and i + 1 < steps:
                if self.seeded:
                    env.reset(seed=self.next_seed)
                    self.next_seed += 1
                else:
                    env.reset()

    def rate(self, steps: int) -> float:
        """Control steps/s over ``steps`` steps from a fresh episode."""
        self.env.reset(seed=0)
        start = clock()
        self._run(steps)
        return steps / (clock() - start)

    def close(self) -> None:
        self.env.close()


class EnvRollout:
    """``ManiSkillEnv.rollout`` (random actions from the env's action spec)."""

    def __init__(self, task: str, obs_mode: str, chunk: int, image_size: int, task_info=True):
        self.obs_mode, self.chunk = obs_mode, chunk
        self.env = bench_env_fn(task, obs_mode, chunk, image_size, task_info)()
        self.env.set_seed(0)
        # Untimed warm-up: the first TorchRL steps pay one-off costs (spec and key caches).
        self.env.rollout(max(1, WARMUP_STEPS // chunk), break_when_any_done=False)

    def rate(self, steps: int) -> tuple[float, float]:
        """(control steps/s, renders per macro-step) over ``steps`` control steps."""
        env = self.env
        td = env.reset()
        macro = max(1, steps // self.chunk)
        env.render_count = env.control_steps = 0
        start = clock()
        out = env.rollout(macro, break_when_any_done=False, auto_reset=False, tensordict=td)
        seconds = clock() - start
        resets = int(out["next", "done"][:, :-1].sum())  # auto-resets inside the rollout
        renders = (env.render_count - resets) / macro if self.obs_mode == "rgb" else 0.0
        return env.control_steps / seconds, renders

    def bare_rate(self, steps: int) -> float:
        """Control steps/s of a plain loop over ``ManiSkillEnv._step`` (no TorchRL layer).

        Same work inside the wrapper as :meth:`rate`, without ``EnvBase.step``,
        ``step_mdp``, the policy call and the stacking of the roll-out: the gap
        between the two is the TorchRL layer's cost.
        """
        env = self.env
        td = env.reset()
        macro = max(1, steps // self.chunk)
        env.control_steps = 0
        start = clock()
        for _ in range(macro):
            td = env._step(env.rand_action(td))
            if bool(td["done"].any()):
                td = env.reset()
        return env.control_steps / (clock() - start)

    def close(self) -> None:
        self.env.close()


class NullEnv(EnvBase):
    """A simulator-free env with a ``ManiSkillEnv``'s specs, ``rand_action`` and ``_step_proc_data``.

    Its ``_step`` returns a shallow copy of a stored output, so its roll-out costs
    only TorchRL's layer (``EnvBase.step``, ``step_mdp``, the policy call, the
    stacking) for the same keys: the floor under any TorchRL wrapper of this task.
    """

    rand_action = ManiSkillEnv.rand_action
    _step_proc_data = ManiSkillEnv._step_proc_data

    def __init__(self, like: ManiSkillEnv):
        super().__init__(batch_size=like.batch_size)
        self.observation_spec = like.observation_spec.clone()
        self.action_spec = like.action_spec.clone()
        self.reward_spec = like.reward_spec.clone()
        self.done_spec = like.done_spec.clone()
        self._rand_cache = None
        self._out = like.full_observation_spec.zero()
        self._out.update(like.full_done_spec.zero())
        self._out.update(like.full_reward_spec.zero())

    def _reset(self, tensordict=None, **kwargs):
        return self._out.exclude("reward")

    def _step(self, tensordict):
        return self._out.copy()

    def _set_seed(self, seed):
        pass


def null_step_seconds(like: ManiSkillEnv, macro: int, rounds: int = 5) -> float:
    """Median seconds per macro-step of a :class:`NullEnv` roll-out."""
    env = NullEnv(like)
    env.rollout(8, break_when_any_done=False)  # warm-up
    times = []
    for _ in range(rounds):
        td = env.reset()
        start = clock()
        env.rollout(macro, break_when_any_done=False, auto_reset=False, tensordict=td)
        times.append((clock() - start) / macro)
    return statistics.median(times)


def collector_rate(task: str, obs_mode: str, chunk: int, steps: int, image_size: int, workers: int):
    """Control steps/s of ``make_collector`` (steady state: first batch excluded)."""
    env_fn = bench_env_fn(task, obs_mode, chunk, image_size)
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


def interleaved(task: str, obs_mode: str, chunks, steps: int, image_size: int, rounds: int):
    """Median raw rate, and per chunk (median rate, median ratio, renders, ratios)."""
    raw = RawLoop(task, obs_mode, image_size)
    envs = {chunk: EnvRollout(task, obs_mode, chunk, image_size) for chunk in chunks}
    raw_rates, rates = [], {c: [] for c in chunks}
    ratios, renders = {c: [] for c in chunks}, {c: [] for c in chunks}
    bare = [] if obs_mode == "state" and 1 in chunks else None
    seeded_raw = RawLoop(task, obs_mode, image_size, seeded=True) if bare is not None else None
    seeded = []
    # the keys only: no task_cond / progress (what a raw loop computes too)
    plain = EnvRollout(task, obs_mode, 1, image_size, task_info=False) if bare is not None else None
    plain_runs = []
    for _ in range(rounds):
        before = raw.rate(steps)
        results = {chunk: env.rate(steps) for chunk, env in envs.items()}
        if bare is not None:
            bare_rate = envs[1].bare_rate(steps)
            seeded_rate = seeded_raw.rate(steps)
            plain_rate = plain.rate(steps)[0]
        after = raw.rate(steps)
        raw_rates += [before, after]
        for chunk, (rate, rend) in results.items():
            rates[chunk].append(rate)
            renders[chunk].append(rend)
            # each rollout round against the mean of the raw rounds around it
            ratios[chunk].append(rate / ((before + after) / 2))
        if bare is not None:
            bare.append((bare_rate, bare_rate / ((before + after) / 2)))
            seeded.append((seeded_rate, seeded_rate / ((before + after) / 2)))
            plain_runs.append((plain_rate, plain_rate / ((before + after) / 2)))
    raw.close()
    if seeded_raw is not None:
        seeded_raw.close()
        plain.close()
    out = {
        c: (statistics.median(rates[c]), statistics.median(ratios[c]), max(renders[c]), ratios[c])
        for c in chunks
    }
    if bare is not None:
        out["null_s"] = null_step_seconds(envs[1].env, steps)
        for name, runs in (("bare", bare), ("seeded", seeded), ("plain", plain_runs)):
            out[name] = (
                statistics.median(r for r, _ in runs),
                statistics.median(q for _, q in runs),
                0.0,
                [q for _, q in runs],
            )
    for env in envs.values():
        env.close()
    return statistics.median(raw_rates), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="PickCube-v1")
    # Short rounds, many of them: on a shared machine the speed drifts over
    # seconds, so a ratio of two runners is only fair when they alternate often.
    parser.add_argument("--state-steps", type=int, default=96, help="control steps per state round")
    parser.add_argument("--rgb-steps", type=int, default=48, help="control steps per rgb round")
    parser.add_argument("--rounds", type=int, default=25, help="interleaved state rounds")
    parser.add_argument("--rgb-rounds", type=int, default=7, help="interleaved rgb rounds")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--chunks", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument(
        "--modes", nargs="+", default=["state", "rgb"], choices=["state", "rgb"], help="obs modes"
    )
    parser.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="in-process runners' clock; 'cpu' (process CPU time) is robust to other jobs "
        "on the same core",
    )
    args = parser.parse_args()
    global clock
    clock = CLOCKS[args.clock]
    torch.set_num_threads(1)

    rows, spread, floors = [], [], []
    for obs_mode, steps, rounds in (
        ("state", args.state_steps, args.rounds),
        ("rgb", args.rgb_steps, args.rgb_rounds),
    ):
        if obs_mode not in args.modes:
            continue
        raw, results = interleaved(args.task, obs_mode, args.chunks, steps, args.image_size, rounds)
        rows.append(
            (obs_mode, 1, "raw ManiSkill gym loop", raw, 1.0, "1" if obs_mode == "rgb" else "-")
        )
        for chunk in args.chunks:
            rate, ratio, renders, all_ratios = results[chunk]
            shown = f"{renders:.2f}" if obs_mode == "rgb" else "-"
            rows.append((obs_mode, chunk, "ManiSkillEnv.rollout", rate, ratio, shown))
            spread.append((obs_mode, chunk, all_ratios))
            for workers in args.workers:
                # (as many control steps as the rounds of 240 / 48 this script used to time)
                total = 5 * steps if obs_mode == "state" else 2 * steps
                rate = collector_rate(args.task, obs_mode, chunk, total, args.image_size, workers)
                name = f"collector, {workers} worker(s)"
                rows.append((obs_mode, chunk, name, rate, rate / raw, shown))
            print(f"... {obs_mode} chunk {chunk} done", flush=True)
        for name, label in (
            ("seeded", "raw gym loop, seeded resets"),
            ("bare", "ManiSkillEnv._step loop (no TorchRL layer)"),
            ("plain", "ManiSkillEnv.rollout, task_info=False (the issue's keys only)"),
        ):
            if name in results:
                rate, ratio, _, all_ratios = results[name]
                rows.append((obs_mode, 1, label, rate, ratio, "-"))
                spread.append((obs_mode, f"1, {label}", all_ratios))
        if "null_s" in results:
            floor = (1 / raw) / (1 / raw + results["null_s"])
            floors.append((obs_mode, results["null_s"], raw, floor))

    print(
        f"\n{args.task}, {torch.get_num_threads()} torch thread(s), {args.clock} clock; "
        "rates in control steps/s "
        f"(medians of {args.rounds} interleaved state / {args.rgb_rounds} rgb rounds; "
        "rollout x raw = median per-round ratio, "
        "collector x raw = its rate / median raw rate)"
    )
    print("| obs | chunk | runner | steps/s | x raw | renders / macro-step |")
    print("|---|---|---|---|---|---|")
    for obs_mode, chunk, name, rate, ratio, renders in rows:
        print(f"| {obs_mode} | {chunk} | {name} | {rate:.0f} | {ratio:.3f} | {renders} |")
    for obs_mode, null_s, raw, floor in floors:
        print(
            f"\nTorchRL layer alone ({obs_mode}, chunk 1; NullEnv with the same specs): "
            f"{null_s * 1e6:.0f} us per step against {1e6 / raw:.0f} us per raw step, "
            f"so no EnvBase wrapper of this task can exceed {floor:.2f}x raw"
        )
    print("\nper-round rollout / raw ratios:")
    for obs_mode, chunk, all_ratios in spread:
        print(f"  {obs_mode} chunk {chunk}: " + " ".join(f"{r:.3f}" for r in all_ratios))


if __name__ == "__main__":
    main()
