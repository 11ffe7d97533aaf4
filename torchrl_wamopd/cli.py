"""The ``wamopd`` command line.

Each sub-command writes its config, logs and results to an output folder.

Examples:
    >>> from torchrl_wamopd.cli import build_parser
    >>> build_parser().parse_args(["smoke", "--out", "/tmp/x"]).command
    'smoke'
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def _cmd_smoke(args: argparse.Namespace) -> int:
    """Build a ManiSkill task with CPU rendering, roll it out and save a frame."""
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers the tasks)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    env = gym.make(
        args.task,
        obs_mode="rgb",
        render_backend="cpu",
        sensor_configs=dict(width=args.image_size, height=args.image_size),
    )
    obs, _ = env.reset(seed=args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    low = torch.as_tensor(env.action_space.low)
    high = torch.as_tensor(env.action_space.high)
    total_reward = 0.0
    for _ in range(args.steps):
        action = low + (high - low) * torch.rand(low.shape, generator=gen)
        obs, reward, terminated, truncated, info = env.step(action)
        total_reward += float(reward.sum())
    frame = obs["sensor_data"]["base_camera"]["rgb"][0].cpu().numpy()
    env.close()
    path = out / "frame.png"
    plt.imsave(path, frame)
    summary = {
        "task": args.task,
        "steps": args.steps,
        "seed": args.seed,
        "return": total_reward,
        "success": bool(info["success"].any()),
        "frame": str(path),
        "frame_shape": list(frame.shape),
        "frame_std": float(frame.std()),
        "wall_s": round(time.time() - t0, 2),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``wamopd`` (one sub-parser per sub-command)."""
    parser = argparse.ArgumentParser(prog="wamopd", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    smoke = sub.add_parser("smoke", help="roll out a ManiSkill task with random actions")
    smoke.add_argument("--task", default="PickCube-v1")
    smoke.add_argument("--steps", type=int, default=20)
    smoke.add_argument("--seed", type=int, default=0)
    smoke.add_argument("--image-size", type=int, default=64)
    smoke.add_argument("--out", default="outputs/smoke")
    smoke.set_defaults(func=_cmd_smoke)
    quick = sub.add_parser("quickstart", help="the main job (currently: the smoke roll-out)")
    quick.add_argument("--task", default="PickCube-v1")
    quick.add_argument("--steps", type=int, default=20)
    quick.add_argument("--seed", type=int, default=0)
    quick.add_argument("--image-size", type=int, default=64)
    quick.add_argument("--out", default="outputs/quickstart")
    quick.set_defaults(func=_cmd_smoke)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``wamopd`` console script."""
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
