"""Is a release's WAM video-first? Plan quality and plan reliance on held-out roll-outs.

For the teacher and the released student of a release, on held-out scene seeds
(``EVAL_SEED_BASE + i``) x noise banks, closed loop:

- plan MSE to the real next latent / copy-the-latest-frame MSE (target <= 0.5),
- action change under another context's plan / action-noise spread (target >= 2),
- reliance (1 = the action ignores its plan).

Usage::

    python benchmarks/plan_diagnostics.py --task PullCube-v1 --seeds 10
    python benchmarks/plan_diagnostics.py --release runs/pull/release --seeds 10 --json out.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from torchrl_wamopd.evaluation import plan_quality
from torchrl_wamopd.releases import Release
from torchrl_wamopd.workflows import EVAL_SEED_BASE


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default=None, help="a packaged release")
    p.add_argument("--release", default=None, help="a release folder instead")
    p.add_argument("--seeds", type=int, default=10, help="held-out scene seeds")
    p.add_argument("--banks", type=int, nargs="+", default=[0])
    p.add_argument("--json", default=None, help="write the numbers here")
    args = p.parse_args(argv)
    if (args.task is None) == (args.release is None):
        p.error("give exactly one of --task / --release")
    torch.set_num_threads(1)
    release = Release.load(args.task, path=args.release)
    task, horizon, codec = release.task, release.horizon, release.codec
    seeds = list(range(EVAL_SEED_BASE, EVAL_SEED_BASE + args.seeds))
    out = {"task": task, "seeds": [seeds[0], seeds[-1]], "banks": args.banks}
    env_fn = release.env_fn()  # (Release.load checked that both models share one config)
    for name, model in (("teacher", release.teacher), ("student", release.student)):
        t0 = time.time()
        d = plan_quality(model, codec, env_fn, seeds, banks=args.banks, max_macro_steps=horizon,
                         task=task)  # fmt: skip
        d["wall_s"] = round(time.time() - t0, 1)
        out[name] = d
        r = d["reliance"]
        print(
            f"{task} {name:8s} contexts={d['contexts']:4d} plan={d['plan_mse']:.4f} "
            f"copy={d['copy_mse']:.4f} mean-frame={d['mean_frame_mse']:.4f} "
            f"ratio={d['ratio']:.3f} | other-plan/noise={r['other_plan_ratio']:.2f} "
            f"real-future/noise={r['real_future_ratio']:.2f} reliance={r['reliance']:.2f} "
            f"({d['wall_s']} s)",
            flush=True,
        )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
