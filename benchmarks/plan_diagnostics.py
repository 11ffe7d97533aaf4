"""Is a release's WAM video-first? Plan quality and plan reliance on held-out roll-outs.

For the teacher and the released student of a release, on held-out scene seeds
(``EVAL_SEED_BASE + i``) x noise banks, closed loop:

- plan MSE to the real next latent / copy-the-latest-frame MSE (target <= 0.5),
- plan reliance, RMS: how far the action chunk moves under another context's plan over
  how far two action-noise draws move it (``sqrt(other_plan_ratio)``, target >= 2),

each printed beside its target as a ratio. Without ``--task`` / ``--release`` every
packaged release is measured; a multi-task release is measured on each of its tasks
(one entry per task).

Usage::

    python benchmarks/plan_diagnostics.py                 # every packaged teacher, 20 seeds
    python benchmarks/plan_diagnostics.py --task PushCube-v1 --seeds 10
    python benchmarks/plan_diagnostics.py --release runs/pull/release --seeds 10 --json out.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from torchrl_wamopd.evaluation import plan_quality
from torchrl_wamopd.releases import RELEASED_ROOT, Release
from torchrl_wamopd.trainers.release_rule import rms_plan_reliance
from torchrl_wamopd.utils.io import atomic_write_json
from torchrl_wamopd.workflows import EVAL_SEED_BASE


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default=None, help="a packaged release")
    p.add_argument("--release", default=None, help="a release folder instead")
    p.add_argument("--seeds", type=int, default=20, help="held-out scene seeds")
    p.add_argument("--models", nargs="+", default=["teacher"], choices=["teacher", "student"])
    p.add_argument("--banks", type=int, nargs="+", default=[0])
    p.add_argument("--json", default=None, help="write the numbers here")
    args = p.parse_args(argv)
    if args.task is not None and args.release is not None:
        p.error("give at most one of --task / --release")
    torch.set_num_threads(1)
    if args.task is None and args.release is None:
        tasks = sorted(q.name for q in RELEASED_ROOT.glob("*") if (q / "card.json").exists())
        releases = [Release.load(t) for t in tasks]
    else:
        releases = [Release.load(args.task, path=args.release)]
    results = [measure(rel, args, task=t) for rel in releases for t in rel.tasks]
    if args.json:
        atomic_write_json(Path(args.json), results)  # (a killed run leaves no torn file)
    return 0


def measure(release: Release, args, *, task: str | None = None) -> dict:
    """Plan diagnostics of ``args.models`` of one release on held-out roll-outs of ``task``."""
    task = task or release.task
    horizon, codec = release.horizon, release.codec
    seeds = list(range(EVAL_SEED_BASE, EVAL_SEED_BASE + args.seeds))
    out = {"task": task, "seeds": [seeds[0], seeds[-1]], "banks": args.banks}
    env_fn = release.env_fn(task=task)  # (Release.load checked that both models share one config)
    for name in args.models:
        model = getattr(release, name)
        t0 = time.time()
        d = plan_quality(model, codec, env_fn, seeds, banks=args.banks, max_macro_steps=horizon,
                         task=task)  # fmt: skip
        d["wall_s"] = round(time.time() - t0, 1)
        out[name] = d
        rms = rms_plan_reliance(d["reliance"])
        d["plan_reliance_rms"] = rms
        print(
            f"{task} {name:8s} episodes={d['units']} contexts={d['contexts']:4d} "
            f"plan/copy={d['ratio']:.3f} (target <= 0.5: {d['ratio'] / 0.5:.2f}x) | "
            f"plan reliance (RMS)={rms:.2f} (target >= 2: {rms / 2:.2f}x) ({d['wall_s']} s)",
            flush=True,
        )
    return out


if __name__ == "__main__":
    raise SystemExit(main())
