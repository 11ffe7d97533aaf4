"""A tiny OPD run for the data-parallel tests: ``python`` (one process) or ``torchrun`` (N ranks).

Synthetic demonstration contexts (no simulator; some with an empty history, which the
loss weighs 0), a one-block WAM pair, a fixed package of 15 contexts at batch 4 (the
last minibatch of each epoch holds 3, so shards are uneven) for 15 epochs: 60 optimiser
steps, a checkpoint per epoch. Rank 0 writes ``<out>/final.safetensors``.

    python tests/opd_ddp_run.py --out /tmp/single
    torchrun --standalone --nproc-per-node 2 tests/opd_ddp_run.py --out /tmp/ddp
    torchrun --standalone --nproc-per-node 2 --max-restarts 1 tests/opd_ddp_run.py \\
        --out /tmp/killed --kill-rank 1 --kill-step 30     # SIGKILL rank 1 once, mid-epoch
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import signal
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import WorldActionModel, save_lora_adapters
from torchrl_wamopd.trainers import OPDConfig, OPDTrainer

CFG = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=8, action_dim=8,
                latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
CONTEXTS, BATCH, EPOCHS = 15, 4, 15  # 4 steps per epoch: 60 optimiser steps


def demo_source(frames: int, *, seed: int) -> tuple[TensorDict, int]:
    """``frames`` synthetic demonstration contexts drawn from ``seed`` (every 5th: no history)."""
    g = torch.Generator().manual_seed(int(seed) % (2**63 - 1))
    c = CFG
    mask = torch.ones(frames, c.history, dtype=torch.bool)
    mask[::5] = False
    td = {
        ("history", "latents"): torch.randn(frames, c.history, *c.latent_shape, generator=g),
        ("history", "actions"): 0.1
        * torch.randn(frames, c.history, c.chunk, c.action_dim, generator=g),  # fmt: skip
        ("history", "mask"): mask,
        "proprio": torch.randn(frames, c.proprio_dim, generator=g),
        "scene_seed": torch.full((frames, 1), 900_000, dtype=torch.int64),
        "macro_step": torch.arange(frames, dtype=torch.int64),
        "episode": torch.zeros(frames, dtype=torch.int64),
        "success": torch.zeros(frames, dtype=torch.bool),
    }
    if c.task_cond_dim > 0:
        td["task_cond"] = torch.randn(frames, c.task_cond_dim, generator=g)
    return TensorDict(td, [frames]), frames * c.chunk


def config(**overrides) -> OPDConfig:
    kw = dict(task="PushCube-v1", num_trajectories=1, contexts=CONTEXTS, epochs=EPOCHS,
              batch_size=BATCH, lr=1e-3, screening_seeds=(), calibration_trajectories=0,
              context_source="demos", label_batch_size=4, grad_interaction_every=7)  # fmt: skip
    kw.update(overrides)
    return OPDConfig(**kw)


def models() -> tuple[WorldActionModel, WorldActionModel]:
    torch.manual_seed(0)
    teacher = WorldActionModel(CFG, sampler="euler", video_steps=2, action_steps=2)
    student = WorldActionModel(copy.deepcopy(teacher.network), sampler="consistency")
    return student, teacher


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--kill-rank", type=int, default=None)
    p.add_argument("--kill-step", type=int, default=30)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    student, teacher = models()
    trainer = OPDTrainer(student, teacher, lambda: None, config=config(), out_dir=args.out,
                         progress=False, screen=False, demo_source=demo_source)  # fmt: skip
    dist = trainer.dist
    if args.kill_rank is not None and dist.rank == args.kill_rank and dist.restart_count == 0:

        def kill():  # once, in the first attempt: the restarted job must resume
            if trainer.stepper.steps == args.kill_step:
                os.kill(os.getpid(), signal.SIGKILL)

        trainer.register_op("post_optim", kill)
    trainer.train()
    if dist.is_main:
        out = Path(args.out)
        save_lora_adapters(trainer.student, out / "final.safetensors")
        info = {"world_size": dist.world_size, "steps": trainer.stepper.steps,
                "restart_count": dist.restart_count, "iteration": trainer.iteration}  # fmt: skip
        (out / "final.json").write_text(json.dumps(info))
    dist.shutdown()


if __name__ == "__main__":
    main()
