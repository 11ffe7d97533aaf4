"""Data-parallel OPD updates vs one process: seconds per step and the adapters' difference.

One labelled synthetic package and the same global minibatches (``--batch`` contexts,
consecutive windows of the package): ``--steps`` optimiser steps of
:class:`~torchrl_wamopd.trainers.OPDOptimizationStepper` in this process, then the same
steps by ``--ranks`` ``torchrun`` ranks with
:class:`~torchrl_wamopd.trainers.opd_distributed.DistributedOPDStepper` (each rank its
shard of every minibatch, DDP over the LoRA adapters). Printed side by side: seconds per
step of each, their ratio, and max |adapters(DDP) - adapters(one process)|.

    .venv/bin/python benchmarks/ddp_update.py                       # release-sized, 2 gloo ranks
    .venv/bin/python benchmarks/ddp_update.py --tiny --steps 10     # seconds (a smoke run)
    .venv/bin/python benchmarks/ddp_update.py --device cuda --ranks 1   # 1-GPU nccl smoke

Each process runs torch on ``--threads`` threads (default 1: N ranks use N cores, the
single process one; on a machine whose cores are busy the ratio says little).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import torch
from tensordict import TensorDict

from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import (
    LockedNoiseBank,
    WorldActionModel,
    apply_joint_lora,
    lora_parameters,
    lora_state_dict,
)
from torchrl_wamopd.objectives import OPDLoss
from torchrl_wamopd.trainers.opd_distributed import OPDDistributed
from torchrl_wamopd.trainers.release import ReleaseConfig
from torchrl_wamopd.transforms.teacher_labeler import TeacherLabeler

sys.path.insert(0, str(Path(__file__).parent))
from labelling_throughput import make_contexts  # noqa: E402

TINY = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=8, action_dim=8,
                 latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip


def _models(args, device: str) -> tuple[WorldActionModel, WorldActionModel]:
    torch.manual_seed(args.seed)
    cfg = TINY if args.tiny else ReleaseConfig(task=args.task).model_config()
    teacher = WorldActionModel(cfg, sampler="euler", video_steps=2, action_steps=2)
    student = WorldActionModel(copy.deepcopy(teacher.network), sampler="consistency")
    apply_joint_lora(student, rank=8)
    return student.to(device), teacher.to(device)


def _run_steps(args, student, package: TensorDict, dist: OPDDistributed) -> float:
    """``args.steps`` steps (after one warm-up step); returns seconds per timed step."""
    params = [p for _, p in lora_parameters(student)]
    trainer = SimpleNamespace(loss_module=OPDLoss(student),
                              optimizer=torch.optim.AdamW(params, lr=args.lr))  # fmt: skip
    stepper = dist.stepper(params=params, grad_interaction_every=0, clip_norm=1.0)
    n = package.shape[0]

    def step(i):
        idx = torch.arange(i * args.batch, (i + 1) * args.batch) % n
        stepper.step(trainer, package[idx.to(package.device)])

    step(0)
    dist.barrier()
    if package.device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for i in range(1, args.steps + 1):
        step(i)
    if package.device.type == "cuda":
        torch.cuda.synchronize()
    dist.barrier()
    return (time.perf_counter() - t0) / args.steps


def worker(args) -> None:
    """One ``torchrun`` rank: the same steps on its shards; rank 0 writes the result."""
    torch.set_num_threads(args.threads)
    device = args.device
    if device == "cuda":
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}"
    dist = OPDDistributed.from_env(device)
    student, _ = _models(args, device)
    work = Path(args.worker)
    student.load_state_dict(torch.load(work / "student.pt", weights_only=True))
    package = TensorDict.load_memmap(work / "package").to(device)
    per_step = _run_steps(args, student, package, dist)
    if dist.is_main:
        torch.save({k: v.cpu() for k, v in lora_state_dict(student).items()}, work / "ddp.pt")
        (work / "ddp.json").write_text(json.dumps({"s_per_step": per_step,
                                                   "world_size": dist.world_size}))  # fmt: skip
    dist.shutdown()


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Run both, print them side by side and return ``{"ratio", "max_abs_diff", ...}``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="PushCube-v1")
    p.add_argument("--tiny", action="store_true", help="a one-block model (a smoke run)")
    p.add_argument("--ranks", type=int, default=2, help="torchrun ranks")
    p.add_argument("--device", default="cpu", help="cpu (gloo) or cuda (nccl, one GPU per rank)")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--batch", type=int, default=8, help="global minibatch")
    p.add_argument("--contexts", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-diff", type=float, default=1e-5, help="exit 1 above this difference")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker is not None:
        worker(args)
        return {}
    torch.set_num_threads(args.threads)
    student, teacher = _models(args, args.device)
    package = make_contexts(student.config, student.cpu(), args.contexts, args.seed)
    student.to(args.device)
    package = TeacherLabeler(teacher, noise_bank=LockedNoiseBank(args.task, "teacher"),
                             batch_size=32)(package.to(args.device))  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="ddp_update_") as tmp:
        work = Path(tmp)
        torch.save(student.state_dict(), work / "student.pt")
        package.cpu().memmap(work / "package")
        start = {k: v.clone() for k, v in lora_state_dict(student).items()}
        single = _run_steps(args, student, package, OPDDistributed())
        ref = {k: v.cpu() for k, v in lora_state_dict(student).items()}
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
               "--nproc-per-node", str(args.ranks), __file__, "--worker", str(work)]  # fmt: skip
        cmd += [a for a in (argv if argv is not None else sys.argv[1:])]
        env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
        subprocess.run(cmd, check=True, env=env)
        ddp = torch.load(work / "ddp.pt", weights_only=True)
        info = json.loads((work / "ddp.json").read_text())
    diff = max(float((ddp[k] - ref[k]).abs().max()) for k in ref)
    moved = max(float((ref[k] - start[k].cpu()).abs().max()) for k in ref)
    ratio = single / info["s_per_step"]
    print(f"model: {'tiny' if args.tiny else 'release-sized'}; device {args.device}; global batch "
          f"{args.batch}; {args.steps} timed steps; torch threads {args.threads} per process")  # fmt: skip
    print(f"one process        : {single * 1e3:8.1f} ms/step")
    print(f"DDP, {info['world_size']} rank(s)      : {info['s_per_step'] * 1e3:8.1f} ms/step")
    print(f"speed-up (one process / DDP): {ratio:.2f}x")
    print(f"max |adapters(DDP) - adapters(one process)| = {diff:.2e} "
          f"(the adapters moved up to {moved:.2e})")  # fmt: skip
    if diff > args.max_diff:
        raise SystemExit(f"the DDP adapters differ by {diff:.2e} > --max-diff {args.max_diff:g}")
    return {"ratio": ratio, "max_abs_diff": diff, "single_s": single, "ddp_s": info["s_per_step"]}


if __name__ == "__main__":
    main()
