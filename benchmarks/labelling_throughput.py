"""Teacher labelling throughput (internal batching vs one at a time) and its share of an OPD epoch.

Part 1 labels the same synthetic contexts with :class:`TeacherLabeler` at ``batch_size=1``
and at each ``--batch-sizes`` entry, and prints contexts/s and the speed-up ratio (the
labels must agree across batch sizes). Part 2 times, on the release-sized model, what one
fixed-package OPD epoch costs: labelling a ``--package``-context package, ``--opd-steps``
OPD optimiser steps at ``--opd-batch`` (OPDLoss forward + backward + AdamW on the LoRA
parameters), and -- unless ``--collect-steps 0`` -- collecting the package, estimated
from a short real rollout of ``make_wam_env`` with a random codec; then the teacher's share.

    .venv/bin/python benchmarks/labelling_throughput.py
    .venv/bin/python benchmarks/labelling_throughput.py --contexts 4 --batch-sizes 4 \\
        --package 8 --opd-steps 2 --collect-steps 0          # smallest (the test's)

Part 0 (``--pool-workers N``; default 0: skipped) labels the same contexts with the local
labeller and with a :class:`~torchrl_wamopd.transforms.TeacherLabelerPool` of N Ray actors
(one thread each, actor start-up excluded), checks the labels are bit-identical and
prints both labels/s and their ratio, side by side in one run; ``--only-pool`` stops
after it (``--device cuda``: both on the GPU, the actors sharing it).

    .venv/bin/python benchmarks/labelling_throughput.py --pool-workers 2 --only-pool --contexts 512

Threads default to 1: on a shared 2-core machine two intra-op threads spin against other
jobs and run ~10x slower than one.
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict import TensorDict

from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import (
    LockedNoiseBank,
    WAMPolicy,
    WorldActionModel,
    apply_joint_lora,
    lora_parameters,
)
from torchrl_wamopd.objectives import OPDLoss
from torchrl_wamopd.trainers.release import ReleaseConfig
from torchrl_wamopd.transforms.teacher_labeler import TeacherLabeler


def make_contexts(cfg: WAMConfig, student: WorldActionModel, n: int, seed: int) -> TensorDict:
    """``n`` synthetic student contexts: history, ids (noise keys) and the student's outputs."""
    g = torch.Generator().manual_seed(seed)
    k, h, a = cfg.history, cfg.chunk, cfg.action_dim
    td = TensorDict(
        {
            ("history", "latents"): torch.randn(n, k, *cfg.latent_shape, generator=g),
            ("history", "actions"): 0.05 * torch.randn(n, k, h, a, generator=g),
            ("history", "mask"): torch.ones(n, k, dtype=torch.bool),
            "proprio": torch.randn(n, cfg.proprio_dim, generator=g),
            "task_cond": torch.randn(n, cfg.task_cond_dim, generator=g),
            "scene_seed": torch.arange(n, dtype=torch.int64) // 20,  # 20 macro-steps / episode
            "macro_step": torch.arange(n, dtype=torch.int64) % 20,
            ("noise", "flow"): torch.randn(n, h, a, generator=g),
        },
        [n],
    )
    WAMPolicy(student, generator=g)(td)  # the plan, chunk and noise the student used
    return td


def label_rate(teacher, contexts, batch_size: int, task: str) -> tuple[float, TensorDict]:
    """Contexts labelled per second (after a warm-up call) and the labelled contexts."""
    labeler = TeacherLabeler(
        teacher, noise_bank=LockedNoiseBank(task, "teacher"), batch_size=batch_size
    )
    labeler.label(contexts[: min(batch_size, contexts.shape[0])].clone())  # warm-up
    t0 = time.perf_counter()
    out = labeler.label(contexts.clone())
    return contexts.shape[0] / (time.perf_counter() - t0), out


def pool_vs_local(teacher, contexts, *, workers: int, batch_size: int, task: str,
                  device: str) -> dict[str, float]:  # fmt: skip
    """Labels/s of the local labeller and of a pool of ``workers`` Ray actors on ``contexts``."""
    from torchrl_wamopd.transforms.teacher_pool import TeacherLabelerPool

    bank = LockedNoiseBank(task, "teacher")
    teacher = teacher.to(device)
    contexts = contexts.to(device)
    local = TeacherLabeler(teacher, noise_bank=bank, batch_size=batch_size)
    local.label(contexts[:batch_size].clone())  # warm-up
    t0 = time.perf_counter()
    want = local.label(contexts.clone())
    local_rate = contexts.shape[0] / (time.perf_counter() - t0)
    with TeacherLabelerPool(teacher, num_workers=workers, noise_bank=bank, batch_size=batch_size,
                            device=device) as pool:  # fmt: skip
        t0 = time.perf_counter()
        pool.label(contexts[: batch_size * workers].clone())  # start-up and warm-up
        start_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        got = pool.label(contexts.clone())
        pool_rate = contexts.shape[0] / (time.perf_counter() - t0)
    same = all(torch.equal(got[k], want[k]) for k in (("teacher", "video_plan"),
                                                      ("teacher", "action_chunk")))  # fmt: skip
    print(f"local labeller      : {local_rate:8.2f} labels/s (batch {batch_size}, "
          f"{torch.get_num_threads()} thread(s))")  # fmt: skip
    print(f"pool of {workers} Ray actors: {pool_rate:8.2f} labels/s (1 thread each; start-up "
          f"{start_s:.1f} s excluded)")  # fmt: skip
    print(f"pool / local ratio  : {pool_rate / local_rate:.2f}x; labels bit-identical: {same}")
    if not same:
        raise SystemExit("the pool's labels differ from the local labeller's")
    return {"local_rate": local_rate, "pool_rate": pool_rate, "pool_ratio": pool_rate / local_rate}


def opd_epoch_seconds(student, package: TensorDict, steps: int, batch: int, lr: float) -> float:
    """Wall time of ``steps`` OPD optimiser steps over consecutive minibatches of ``package``."""
    loss_fn = OPDLoss(student, video_coeff=1.0, action_coeff=1.0, flow_coeff=0.2)
    params = [p for _, p in lora_parameters(student)]
    optim = torch.optim.AdamW(params, lr=lr)
    n = package.shape[0]

    def step(i):
        idx = torch.arange(i * batch, (i + 1) * batch) % n
        losses = loss_fn(package[idx])
        total = sum(v for k, v in losses.items() if k.startswith("loss_"))
        optim.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optim.step()

    step(0)  # warm-up (optimiser state, autograd graph caches)
    t0 = time.perf_counter()
    for i in range(steps):
        step(i)
    return time.perf_counter() - t0


@torch.no_grad()
def collect_seconds_per_step(task: str, cfg: WAMConfig, student, steps: int, seed: int) -> float:
    """Seconds per macro-step of the student in ``make_wam_env`` (random codec), reset excluded."""
    from torchrl_wamopd.models import FrameAutoencoder
    from torchrl_wamopd.transforms.wam_env import make_wam_env

    codec = FrameAutoencoder(ReleaseConfig().codec_config()).eval()
    env = make_wam_env(task, codec=codec, config=cfg, seed=seed)
    policy = WAMPolicy(student, generator=torch.Generator().manual_seed(seed))
    try:
        td = env.reset()
        td = env.step_and_maybe_reset(policy(td))[1]  # warm-up step
        t0 = time.perf_counter()
        for _ in range(steps):
            td = td.exclude(("noise", "video"), ("noise", "action"))  # fresh noise per chunk
            td = env.step_and_maybe_reset(policy(td))[1]
        return (time.perf_counter() - t0) / steps
    finally:
        env.close()


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Run both measurements, print them, and return the headline numbers.

    Args:
        argv: command-line arguments (``None``: ``sys.argv``).

    Returns:
        ``{"speedup": ..., "label_s": ..., "opd_s": ..., "collect_s": ..., "teacher_share": ...}``
        (``collect_s`` is NaN with ``--collect-steps 0``).
    """
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="PushCube-v1")
    p.add_argument("--contexts", type=int, default=64, help="synthetic contexts for part 1")
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 64])
    p.add_argument("--package", type=int, default=160, help="contexts labelled per package")
    p.add_argument("--opd-steps", type=int, default=40, help="optimiser steps in one epoch")
    p.add_argument("--opd-batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=2e-5)
    p.add_argument("--epochs", type=int, default=3, help="epochs one labelled package serves")
    p.add_argument("--collect-steps", type=int, default=4, help="0: skip the env rollout")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pool-workers", type=int, default=0, help="Ray actors of part 0 (0: skip)")
    p.add_argument("--only-pool", action="store_true", help="run part 0 only")
    p.add_argument("--device", default="cpu", help="part 0's device (cuda: actors share a GPU)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)

    rel = ReleaseConfig(task=args.task)
    cfg = rel.model_config()
    teacher = WorldActionModel(cfg, sampler="euler", video_steps=rel.teacher.teacher_video_steps,
                               action_steps=rel.teacher.teacher_action_steps).eval()  # fmt: skip
    student = WorldActionModel(cfg, sampler="consistency", video_steps=1, action_steps=1)
    student.load_state_dict(teacher.state_dict())
    apply_joint_lora(student, rank=8)
    print(f"model: {cfg}")
    print(f"parameters {teacher.network.num_parameters():,}; teacher Euler "
          f"{teacher.video_steps}/{teacher.action_steps} steps; torch threads {args.threads}")  # fmt: skip

    contexts = make_contexts(cfg, student, args.contexts, args.seed)
    pool = {}
    if args.pool_workers > 0:  # -- part 0: a pool of Ray actors vs the local labeller ------
        pool = pool_vs_local(teacher, contexts, workers=args.pool_workers, task=args.task,
                             batch_size=max(args.batch_sizes), device=args.device)  # fmt: skip
        teacher.to("cpu")
        if args.only_pool:
            return pool

    # -- part 1: internal batching vs one at a time, same contexts --------------------------
    base_rate, base = label_rate(teacher, contexts, 1, args.task)
    print(f"label batch   1: {base_rate:8.2f} contexts/s")
    best_rate = base_rate
    for b in args.batch_sizes:
        rate, out = label_rate(teacher, contexts, b, args.task)
        diff = (out["teacher", "action_chunk"] - base["teacher", "action_chunk"]).abs().max()
        print(f"label batch {b:3d}: {rate:8.2f} contexts/s, speed-up {rate / base_rate:5.2f}x "
              f"(max |a_T - a_T(batch 1)| = {float(diff):.1e})")  # fmt: skip
        best_rate = max(best_rate, rate)
    speedup = best_rate / base_rate
    print(f"speed-up ratio (best batched / one at a time): {speedup:.2f}")

    # -- part 2: the teacher's share of one fixed-package OPD epoch -------------------------
    package = make_contexts(cfg, student, args.package, args.seed + 1)
    label_bs = max(args.batch_sizes)
    t0 = time.perf_counter()
    TeacherLabeler(teacher, noise_bank=LockedNoiseBank(args.task, "teacher"),
                   batch_size=label_bs).label(package)  # fmt: skip
    label_s = time.perf_counter() - t0
    opd_s = opd_epoch_seconds(student, package, args.opd_steps, args.opd_batch, args.lr)
    collect_s = float("nan")
    if args.collect_steps > 0:
        per_step = collect_seconds_per_step(args.task, cfg, student, args.collect_steps, args.seed)
        collect_s = per_step * args.package
        print(f"collection: {per_step * 1e3:.0f} ms/macro-step over {args.collect_steps} steps")
    print(f"label {args.package} contexts (batch {label_bs}): {label_s:7.2f} s")
    print(f"OPD epoch ({args.opd_steps} steps x batch {args.opd_batch}): {opd_s:7.2f} s")
    share = label_s / (label_s + opd_s)
    print(f"teacher share of label + OPD epoch: {share:.1%}")
    if args.collect_steps > 0:
        print(f"collect {args.package} macro-steps (estimated): {collect_s:7.2f} s")
        share = label_s / (label_s + opd_s + collect_s)
        print(f"teacher share of collect + label + OPD epoch: {share:.1%}")
    run_share = label_s / (label_s + args.epochs * opd_s + (collect_s if args.collect_steps else 0))
    print(f"teacher share of a whole package run (labelled once, {args.epochs} epochs): "
          f"{run_share:.1%}")  # fmt: skip
    return {"speedup": speedup, "label_s": label_s, "opd_s": opd_s, "collect_s": collect_s,
            "teacher_share": share, **pool}  # fmt: skip


if __name__ == "__main__":
    main()
