"""What plain pixel behaviour cloning reaches on a release's demonstrations.

A diagnostic for the release rule (teacher >= 50 % on the screening seeds): it
trains the simplest strong policy on the same demos as a release's teacher -- a
convolutional net on the raw 64x64 frame plus proprio and ``task_cond``, regressing
the normalised action chunk with an MSE, with +-4 px random shifts -- and runs it
open-loop chunk by chunk on the screening seeds. If this policy cannot succeed,
the demos (not the WAM) bound what a behaviour-cloned teacher can do.

It prints the success count, how many episodes grasped the task's object (where
the task has one), the closest approach of the end effector to it, and the final
progress.

Example (a release's demos, as ``wamopd release`` writes them)::

    python benchmarks/bc_ceiling.py --demos <release>/work/demos --iters 6000 --seeds 10

Measured on this project's 2-core CPU (one core, 6000 steps x batch 64, ~7 min):
PickCube-v1 (``camera_fov=1.0`` demos) succeeds 0/10 while grasping the cube 9/10;
PlaceSphere-v1 (same camera) 1/10, grasping 4/10.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn
from torchrl.envs.utils import step_mdp
from tqdm.auto import tqdm

from torchrl_wamopd.envs import ManiSkillEnv, load_demos, read_demo_metadata

SHIFT = 4


class PixelBC(nn.Module):
    """Conv net on a uint8 frame + a low-dimensional vector -> ``[H, A]`` chunk."""

    def __init__(self, low_dim: int, chunk: int, action_dim: int, image_size: int):
        super().__init__()
        self.chunk, self.action_dim = chunk, action_dim
        convs, ch = [], 3
        for out in (32, 64, 64, 64):
            convs += [nn.Conv2d(ch, out, 3, 2, 1), nn.ReLU()]
            ch = out
        self.cnn = nn.Sequential(*convs, nn.Flatten())
        feat = 64 * (image_size // 16) ** 2
        self.mlp = nn.Sequential(
            nn.Linear(feat + low_dim, 256), nn.ReLU(),
            nn.Linear(256, 256), nn.ReLU(),
            nn.Linear(256, chunk * action_dim),
        )  # fmt: skip

    def forward(self, frames: torch.Tensor, low: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([self.cnn(frames), low], -1)).reshape(
            -1, self.chunk, self.action_dim
        )


def _frames(pixels: torch.Tensor, gen: torch.Generator | None) -> torch.Tensor:
    x = pixels.permute(0, 3, 1, 2).float() / 255.0
    if gen is None:
        return x
    s = x.shape[-1]
    x = nn.functional.pad(x, (SHIFT,) * 4, mode="replicate")
    i, j = torch.randint(0, 2 * SHIFT + 1, (2,), generator=gen).tolist()
    return x[..., i : i + s, j : j + s]


def _object(base):
    for name in ("cube", "obj", "cubeA", "peg"):
        if hasattr(base, name):
            return getattr(base, name)
    return None


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demos", required=True, help="a demonstrations folder (demos.json)")
    p.add_argument("--iters", type=int, default=6000)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seeds", type=int, default=10, help="screening seeds 900000, ...")
    p.add_argument("--max-macro-steps", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    meta = read_demo_metadata(args.demos)
    task, fov, size = meta["task"], meta.get("camera_fov"), meta["image_size"]
    data = load_demos(args.demos)[:]
    low = torch.cat([data["proprio"].float(), data["task_cond"].float()], -1)
    act, mask = data["action"].float(), data["action_mask"]
    if act.ndim != 3:
        raise ValueError(f"{args.demos}: 'action' must be [N, H, A] chunks, got {tuple(act.shape)}")
    low_mean, low_std = low.mean(0), low.std(0).clamp_min(1e-3)
    flat = act.reshape(-1, act.shape[-1])
    act_mean, act_std = flat.mean(0), flat.std(0).clamp_min(1e-3)

    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed + 1)
    net = PixelBC(low.shape[-1], act.shape[1], act.shape[2], size)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    n, t0 = data.shape[0], time.time()
    bar = tqdm(range(args.iters), desc=f"pixel BC {task}")
    for _ in bar:
        idx = torch.randint(0, n, (args.batch_size,), generator=gen)
        pred = net(_frames(data["pixels"][idx], gen), (low[idx] - low_mean) / low_std)
        err = ((pred - (act[idx] - act_mean) / act_std) ** 2).mean(-1)
        loss = (err * mask[idx]).sum() / mask[idx].sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        bar.set_postfix(mse=float(loss))
    train_s = time.time() - t0

    net.eval()
    env = ManiSkillEnv(task, obs_mode="rgb", image_size=size, camera_fov=fov,
                       action_chunk=act.shape[1], control_mode="pd_joint_pos",
                       relative_actions=True,
                       max_episode_steps=args.max_macro_steps * act.shape[1])  # fmt: skip
    base, rows = env.unwrapped, []
    try:
        for seed in range(900_000, 900_000 + args.seeds):
            td, grasped, closest = env.reset(seed=seed), False, float("inf")
            for _ in range(args.max_macro_steps):
                x = torch.cat([td["proprio"].float(), td["task_cond"].float()], -1)
                with torch.no_grad():
                    chunk = net(_frames(td["pixels"], None), (x - low_mean) / low_std)
                td.set("action", chunk * act_std + act_mean)
                td = env.step(td)
                obj = _object(base)
                if obj is not None:
                    if hasattr(base.agent, "is_grasping"):
                        grasped = grasped or bool(base.agent.is_grasping(obj)[0])
                    gap = (base.agent.tcp.pose.p - obj.pose.p).norm(dim=-1)[0]
                    closest = min(closest, float(gap))
                if td["next", "done"].item():
                    break
                td = step_mdp(td)
            rows.append(dict(seed=seed, success=bool(td["next", "info", "success"].item()),
                             grasped=grasped, closest_m=round(closest, 3),
                             progress=round(float(td["next", "info", "progress"]), 2)))  # fmt: skip
    finally:
        env.close()
    for r in rows:
        print(r)
    summary = dict(task=task, demos=meta["num_episodes"], iters=args.iters,
                   successes=sum(r["success"] for r in rows),
                   grasped=sum(r["grasped"] for r in rows), episodes=len(rows),
                   train_s=round(train_s, 1))  # fmt: skip
    print(f"{task}: success {summary['successes']}/{len(rows)}, grasped "
          f"{summary['grasped']}/{len(rows)} (pixel BC, {args.iters} steps, "
          f"{meta['num_episodes']} demos, {train_s:.0f} s training)")  # fmt: skip
    return summary


if __name__ == "__main__":
    main()
