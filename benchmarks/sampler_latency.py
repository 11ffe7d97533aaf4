"""Teacher (many-step Euler) vs student (one-step consistency) per-chunk latency, one run.

Prints per batch size: latencies, the measured ratio, the ideal ratio (network
evaluations teacher / student) and their quotient, plus parameter counts and peak memory.

    .venv/bin/python benchmarks/sampler_latency.py [--repeats 5] [--batches 1 16]
"""

from __future__ import annotations

import argparse
import resource
import time

import torch
from tensordict import TensorDict

from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import WorldActionModel


def make_td(cfg: WAMConfig, b: int) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict(
        {
            ("history", "latents"): torch.randn(b, cfg.history, *cfg.latent_shape, generator=g),
            ("history", "actions"): torch.randn(
                b, cfg.history, cfg.chunk, cfg.action_dim, generator=g
            ),
            ("history", "mask"): torch.ones(b, cfg.history, dtype=torch.bool),
            "proprio": torch.randn(b, cfg.proprio_dim, generator=g),
            "task_cond": torch.randn(b, cfg.task_cond_dim, generator=g),
        },
        [b],
    )


def timed(model, td, repeats):
    with torch.no_grad():
        model(td.clone())  # warm-up
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            model(td.clone())
            best = min(best, time.perf_counter() - t0)
    return best


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 16])
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    cfg = WAMConfig()
    torch.manual_seed(0)
    teacher = WorldActionModel(cfg, sampler="euler")  # 10 video + 10 action steps
    student = WorldActionModel(cfg, sampler="consistency")
    student.load_state_dict(teacher.state_dict())
    nfe_t = teacher.video_steps + teacher.action_steps
    nfe_s = student.video_steps + student.action_steps
    print(f"config: {cfg}")
    print(f"parameters: total {teacher.network.num_parameters():,}, "
          f"shared blocks {teacher.network.num_parameters(shared_only=True):,}")  # fmt: skip
    print(f"network evaluations per chunk: teacher {nfe_t}, student {nfe_s}")
    for b in args.batches:
        td = make_td(cfg, b)
        t_t, t_s = timed(teacher, td, args.repeats), timed(student, td, args.repeats)
        measured, ideal = t_t / t_s, nfe_t / nfe_s
        print(f"batch {b:3d}: teacher {t_t * 1e3:8.1f} ms/chunk, student {t_s * 1e3:7.1f} ms/chunk, "
              f"measured ratio {measured:5.2f}, ideal ratio {ideal:5.2f}, quotient {measured / ideal:4.2f}")  # fmt: skip
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory (process): {peak_mib:.0f} MiB")


if __name__ == "__main__":
    main()
