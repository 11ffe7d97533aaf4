"""Collect random ManiSkill rollouts with a TorchRL collector.

Reads top to bottom: config, env factory, collector, loop, summary.

    .venv/bin/python examples/collect_random.py --task PickCube-v1 --workers 2
    .venv/bin/python examples/collect_random.py --obs-mode rgb --action-chunk 8
"""

import argparse
import time

from torchrl_wamopd.envs.collectors import make_collector, make_env_fn


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="PickCube-v1")
    parser.add_argument("--obs-mode", default="state", choices=["state", "rgb"])
    parser.add_argument("--action-chunk", type=int, default=1)
    parser.add_argument("--workers", type=int, default=1, help="1: in-process; >1: forkserver")
    parser.add_argument("--frames-per-batch", type=int, default=64, help="macro-steps per batch")
    parser.add_argument("--batches", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    # Collectors take a factory: every worker builds its own simulator.
    env_fn = make_env_fn(
        args.task,
        obs_mode=args.obs_mode,
        image_size=64,
        action_chunk=args.action_chunk,
        control_mode="pd_joint_delta_pos",
    )
    collector = make_collector(
        env_fn,
        None,  # None: uniform random actions from the env's action spec
        frames_per_batch=args.frames_per_batch,
        total_frames=args.frames_per_batch * args.batches,
        num_workers=args.workers,
        seed=args.seed,
    )

    start, macro_steps, episodes, successes = time.perf_counter(), 0, 0, 0
    for i, batch in enumerate(collector):
        done = batch["next", "done"]
        macro_steps += batch.numel()
        episodes += int(done.sum())
        successes += int(batch["next", "info", "success"][done].sum())
        print(
            f"batch {i}: shape {tuple(batch.shape)}, mean reward "
            f"{batch['next', 'reward'].mean():.3f}, scene seeds {batch['scene_seed'].unique().numel()}"
        )
    seconds = time.perf_counter() - start
    collector.shutdown()
    control_steps = macro_steps * args.action_chunk
    print(
        f"{macro_steps} macro-steps ({control_steps} control steps) in {seconds:.1f} s: "
        f"{control_steps / seconds:.0f} control steps/s; {episodes} episodes ended, "
        f"{successes} successful"
    )


if __name__ == "__main__":
    main()
